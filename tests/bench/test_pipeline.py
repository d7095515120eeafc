"""`rtc bench --preset smoke` end to end: checkpoints, CSV, figures, summary; a rerun resumes."""

import csv

from rtc import cli
from rtc.bench.presets import CPU, PAPER, SMOKE


def test_bench_smoke_end_to_end_and_resume(tmp_path, capsys):
    cli.main(["bench", "--preset", "smoke", "--out", str(tmp_path), "--no-progress"])
    out = capsys.readouterr().out
    rows = list(csv.DictReader((tmp_path / "results-smoke.csv").open()))
    assert len(rows) == len(SMOKE.cells("obstacle"))
    for r in rows:
        assert 0.0 <= float(r["ci_low"]) <= float(r["solve_rate"]) <= float(r["ci_high"]) <= 1.0
        assert int(r["rollouts"]) == SMOKE.rollouts
    sync = [r for r in rows if r["method"] == "synchronous" and r["d"] == "2"]
    assert float(sync[0]["pauses_mean"]) > 0  # the world waited
    for name in ("fig5_solve_vs_delay", "fig5_solve_vs_horizon", "fig7_beta", "fig8_schedules", "throughput_vs_delay"):
        assert (tmp_path / f"{name}.png").stat().st_size > 5_000, name
    summary = (tmp_path / "summary-smoke.md").read_text()
    assert "| rtc |" in summary and "rtc bench --preset smoke" in summary
    assert "| method |" in out

    cli.main(["bench", "--preset", "smoke", "--out", str(tmp_path), "--no-progress"])
    again = capsys.readouterr().out
    assert "reusing policy checkpoints" in again and "swept 0 new cells" in again
    assert len(list(csv.DictReader((tmp_path / "results-smoke.csv").open()))) == len(rows)


def test_presets_grids_are_valid():
    for cfg in (CPU, PAPER, SMOKE):
        for task in cfg.tasks:
            cells = cfg.cells(task)
            assert len(cells) == len(set(cells))
            assert all(max(1, c.d) <= c.s <= cfg.horizon - c.d for c in cells)
    # the paper preset sweeps every valid s for every d
    paper = {(c.method, c.d, c.s) for c in PAPER.cells("obstacle")}
    assert ("rtc", 4, 4) in paper and ("naive", 0, 8) in paper and ("bid_weak", 2, 6) in paper
