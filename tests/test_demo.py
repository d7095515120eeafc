"""The default job end to end at a small size, through the CLI."""

import pytest

from rtc import cli


@pytest.mark.slow
def test_demo_cli_writes_table_and_plot(tmp_path, capsys):
    cli.main(
        [
            "demo",
            "--batch",
            "64",
            "--bid-samples",
            "4",
            "--episodes",
            "2",
            "--episode-steps",
            "16",
            "--out",
            str(tmp_path),
        ]
    )
    out = capsys.readouterr().out
    assert "rtc" in out and "naive" in out
    assert (tmp_path / "demo_chunks.png").stat().st_size > 10_000
    rows = (tmp_path / "demo_metrics.csv").read_text().splitlines()
    assert rows[0].startswith("method,frozen_err")
    metrics = {r.split(",")[0]: [float(x) for x in r.split(",")[1:]] for r in rows[1:]}
    assert set(metrics) == {"naive", "rtc", "hard", "inpaint", "bid"}
    # RTC continues the previous chunk far better than ignoring it.
    assert metrics["rtc"][0] < 0.3 * metrics["naive"][0]
    assert metrics["rtc"][3] > 0.9 > metrics["naive"][3]
