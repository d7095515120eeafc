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


def test_the_guidance_table_pairs_each_guided_variant_with_naive_at_the_default_beta():
    """rtc at beta 1 and 5 and linear, each minus naive at beta 5 over the same rollouts: the
    means are the hand-counted differences; a sweep with only the main grid's rtc gets no table."""
    import numpy as np

    from rtc.bench.claims import outcomes_to_hex
    from rtc.bench.report import guidance_table

    def row(method: str, d: int, beta: float, success: list[int]) -> dict:
        n = len(success)
        return {"task": "t", "method": method, "d": d, "s": max(1, d), "beta": beta, "rollouts": n,
                "acc_max": 1.0, "acc_max_sd": 0.1, "outcomes": outcomes_to_hex(np.array(success, bool))}  # fmt: skip

    naive = [row("naive", d, 5.0, [1, 1, 1, 0]) for d in (0, 1)]
    main = naive + [row("rtc", d, 5.0, [1, 0, 0, 0]) for d in (0, 1)]
    assert guidance_table(main, ["t"]) == ""
    rows = [*main, row("rtc", 0, 1.0, [1, 1, 0, 0]), row("linear", 1, 5.0, [1, 1, 1, 1])]
    lines = guidance_table(rows, ["t"]).splitlines()
    assert lines[0] == "| task | method - naive | beta | d=0 | d=1 |"
    by = {tuple(c.strip() for c in line.split("|")[2:4]): line for line in lines[2:]}
    assert set(by) == {("linear", "5"), ("rtc", "1"), ("rtc", "5")}
    assert "| -0.250 [" in by[("rtc", "1")] and by[("rtc", "1")].endswith("|  |")  # no rtc at beta 1, d = 1
    assert by[("rtc", "5")].count("-0.500 [") == 2
    assert "| +0.250 [" in by[("linear", "5")]
