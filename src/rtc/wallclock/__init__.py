"""``rtc wallclock``: the paper's real-world protocol against a simulator, on the wall clock.

The simulator advances one control step every ``dt`` of wall time in its own loop and never waits:
each tick it asks the ``RealTimeController`` for an action without blocking; when there is none
(``synchronous`` pausing for inference) it holds the previous action, as a robot holds position.
The policy runs in the controller's background thread, in-process or through ``rtc serve`` on
loopback, with latency injected (``+0 / +100 / +200 ms`` by default, as in the paper). Per episode
we record success, wall time, throughput, the observed delays and horizons, the latency breakdown,
deadline misses of the loop, underruns, pauses, smoothness and an excess-acceleration count (steps
whose acceleration exceeds the task's limit: a stand-in for the robots' protective stops).

Then the same policy is swept on the *simulated* clock at the delay the wall clock produced, to
check that the simulated protocol the benchmark relies on predicts real-time behaviour.

Read top to bottom: ``config`` (what to run), ``setup`` (the task and its policies, loaded once),
``loop`` (the wall-clock episodes), ``report`` (tables, Table 2, figures), ``agreement`` (the
simulated clock at the observed delay).
"""

from rtc.wallclock.agreement import agreement, format_agreement
from rtc.wallclock.config import WallClockConfig
from rtc.wallclock.loop import Episode, run, run_episode
from rtc.wallclock.report import format_breakdown, format_summary, plots, summary
from rtc.wallclock.setup import Models, load_models

__all__ = [
    "Episode",
    "Models",
    "WallClockConfig",
    "agreement",
    "format_agreement",
    "format_breakdown",
    "format_summary",
    "load_models",
    "plots",
    "run",
    "run_episode",
    "summary",
]
