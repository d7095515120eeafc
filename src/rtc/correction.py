"""Moved to ``rtc.models.correction``; this path keeps working (it is that module)."""

import importlib
import sys

sys.modules[__name__] = importlib.import_module("rtc.models.correction")
