"""Developer tooling, outside the library's import graph: the generator of the results pages
(``python -m rtc.dev.pages``) and the timing helpers of ``benchmarks/``. Nothing a robot-side
install loads imports it (``tests/runtime/test_policy.py``)."""
