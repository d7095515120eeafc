"""Figure conventions of rtc.bench.report."""

from rtc.bench.report import COLORS
from rtc.methods import REGISTRY


def test_every_method_has_its_own_colour():
    assert set(REGISTRY) <= set(COLORS), f"no colour for {sorted(set(REGISTRY) - set(COLORS))}"
    assert len(set(COLORS.values())) == len(COLORS)


def test_the_quality_table_flags_weak_policies_and_tasks_that_need_no_reactivity():
    """A task whose expert loses nothing open loop cannot separate the methods: the table says so
    (headline tasks only; a control task is meant to tie), and a policy under 0.9x its expert too."""
    from rtc.bench.report import quality_table

    def row(task: str, rate: float) -> dict:
        return {"task": task, "method": "naive", "d": 0, "s": 1, "beta": 5.0, "solve_rate": rate}

    experts = {
        "sharp": {"closed_loop": 0.95, "open_loop": 0.60, "control": False},
        "blunt": {"closed_loop": 1.00, "open_loop": 0.98, "control": False},
        "control": {"closed_loop": 1.00, "open_loop": 1.00, "control": True},
    }
    table = quality_table([row("sharp", 0.80), row("blunt", 1.0), row("control", 1.0)], experts)
    lines = {line.split(" | ")[0].strip("| "): line for line in table.splitlines()[2:]}
    assert "needs no reactivity" in lines["blunt"] and "weak policy" not in lines["blunt"]
    assert "needs no reactivity" not in lines["sharp"] and "under 0.9: weak policy" in lines["sharp"]
    assert "needs no reactivity" not in lines["control"]
