"""Figure conventions of rtc.bench.report."""

from rtc.bench.report import COLORS
from rtc.methods import REGISTRY


def test_every_method_has_its_own_colour():
    assert set(REGISTRY) <= set(COLORS), f"no colour for {sorted(set(REGISTRY) - set(COLORS))}"
    assert len(set(COLORS.values())) == len(COLORS)


def test_the_quality_table_flags_weak_policies_and_tasks_that_rank_no_method():
    """A headline task where every cell is within the margin tied every method: the table says so
    (a control task is meant to tie and is not flagged), and a policy under 0.9x its expert too."""
    from rtc.bench.report import quality_table

    def row(task: str, method: str, d: int, rate: float) -> dict:
        return {"task": task, "method": method, "d": d, "s": max(d, 1), "beta": 5.0, "solve_rate": rate}

    rows = [row("sharp", "naive", 0, 0.80), row("sharp", "naive", 3, 0.40), row("sharp", "rtc", 3, 0.75)]
    rows += [row("blunt", "naive", 0, 1.0), row("blunt", "rtc", 3, 0.98), row("blunt", "naive", 3, 0.97)]
    rows += [row("control", "naive", 0, 1.0), row("control", "naive", 3, 1.0)]
    experts = {
        "sharp": {"closed_loop": 0.95, "open_loop": 0.95, "control": False},
        "blunt": {"closed_loop": 1.00, "open_loop": 0.98, "control": False},
        "control": {"closed_loop": 1.00, "open_loop": 1.00, "control": True},
    }
    lines = {line.split(" | ")[0].strip("| "): line for line in quality_table(rows, experts).splitlines()[2:]}
    assert lines["blunt"].endswith("| 0.030 (under the margin: ranks no method) |")
    assert "weak policy" not in lines["blunt"]
    assert lines["sharp"].endswith("| 0.400 |") and "0.842 (under 0.9: weak policy)" in lines["sharp"]
    assert lines["control"].endswith("| 0.000 |")
