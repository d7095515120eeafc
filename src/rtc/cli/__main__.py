"""``python -m rtc.cli``: the ``rtc`` command (``rtc bench --jobs N`` starts its units this way)."""

from rtc.cli import main

main()
