"""`rtc kinetix run --preset smoke` on one level: every stage runs, is cached, and resumes."""

import json

import pytest

from rtc import cli

from .test_env import LEVELS_DIR, needs_data

pytestmark = pytest.mark.heavy  # minutes of CPU: collected first, see tests/conftest.py

pytest.importorskip("kinetix", reason="needs the kinetix extra: pip install -e '.[kinetix]'")


@pytest.mark.slow
@needs_data
def test_smoke_pipeline_end_to_end_and_resume(tmp_path, capsys):
    argv = [
        "kinetix",
        "run",
        "--preset",
        "smoke",
        "--levels-dir",
        str(LEVELS_DIR),
        "--out",
        str(tmp_path),
        "--no-progress",
    ]
    cli.main(argv)
    out = capsys.readouterr().out
    (meta_path,) = tmp_path.glob("kinetix-experts/cartpole_thrust-*/experts.json")
    meta = json.loads(meta_path.read_text())
    assert meta["survivors"] == [0, 1] and len(meta["history"]) == 2 and "jax" in meta["versions"]
    assert (meta_path.parent / "experts.msgpack").stat().st_size > 10_000
    assert "collected" in out and "expert episodes" in out
    rows = (tmp_path / "results-kinetix-smoke.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 and all("kinetix-cartpole_thrust" in r for r in rows[1:])
    assert "rtc kinetix run --preset smoke" in (tmp_path / "summary-kinetix-smoke.md").read_text()
    # how many modes the demonstrators and the policy have, on the cached experts and policy
    cli.main(["kinetix", "modes", *argv[2:], "--episodes", "2", "--observations", "4", "--draws", "4"])
    assert "reusing policy checkpoints" in capsys.readouterr().out
    modes = json.loads((tmp_path / "modes-kinetix-smoke.json").read_text())["kinetix-cartpole_thrust"]
    assert modes["seeds"] == 2 and modes["seed_disagreement"]["mean_pair_distance"] > 0
    assert modes["train_steps"] == 4 and modes["config"]["draws"] == 4 and 0 <= modes["chunk_modes"]["gap"] <= 1
    with pytest.raises(SystemExit, match="draws must be >= 3"):
        cli.main(["kinetix", "modes", *argv[2:], "--draws", "2"])
    cli.main(argv)
    again = capsys.readouterr().out
    assert "reusing experts" in again and "reusing policy checkpoints" in again and "swept 0 new cells" in again
    # the report alone, from the CSV in a folder holding nothing else (as committed results are)
    alone = tmp_path / "alone"
    alone.mkdir()
    (alone / "results-kinetix-smoke.csv").write_bytes((tmp_path / "results-kinetix-smoke.csv").read_bytes())
    with pytest.raises(SystemExit):  # the report reads no PPO (nor sweep) option: none is a flag of it
        cli.main(["kinetix", "report", "--preset", "smoke", "--out", str(alone), "--ppo-seeds", "3"])
    cli.main(["kinetix", "report", "--preset", "smoke", "--out", str(alone)])
    summary = (alone / "summary-kinetix-smoke.md").read_text()
    assert "Reproduce: `rtc kinetix run --preset smoke" in summary  # the sweep that made the rows, not the report
    assert "kinetix-cartpole_thrust" in summary and "Policies against their experts" in summary
    assert not (alone / "checkpoints").exists() and not (alone / "kinetix-experts").exists()  # nothing trained
    with pytest.raises(SystemExit, match="no rows for kinetix-catapult"):
        cli.main(["kinetix", "report", "--preset", "smoke", "--levels", "catapult", "--out", str(alone)])
    # the paper's data protocol (what --preset paper runs at full size) on the same PPO run: the
    # demonstrators come from its snapshots, their actions are sampled, and it keys caches of its own
    protocol = ["--data-actions", "sampled", "--data-checkpoints", "eligible", "--data-eligible-solve-rate", "0"]
    cli.main([*argv, *protocol])
    paper = capsys.readouterr().out
    assert "reusing experts" in paper and "demonstrators (the paper's choice of checkpoints)" in paper
    assert "'kept': [0, 1]" in paper and "collected" in paper and "reusing policy checkpoints" not in paper
    assert len(list(tmp_path.glob("checkpoints/kinetix-cartpole_thrust-*"))) == 2  # a policy of its own


def test_unknown_level_and_missing_folder_are_refused(tmp_path, monkeypatch):
    monkeypatch.delenv("RTC_KINETIX_LEVELS", raising=False)
    with pytest.raises(SystemExit, match="levels-dir"):  # one line, not a traceback
        cli.main(["kinetix", "run", "--preset", "smoke", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="does not exist"):
        cli.main(["kinetix", "train-expert", "--levels-dir", str(tmp_path / "nowhere"), "--out", str(tmp_path)])
    if LEVELS_DIR.is_dir():
        with pytest.raises(SystemExit, match=r"^rtc kinetix: --levels must be among the paper.s.*got moon"):
            cli.main(
                [
                    "kinetix",
                    "run",
                    "--preset",
                    "smoke",
                    "--levels",
                    "moon",
                    "--levels-dir",
                    str(LEVELS_DIR),
                    "--out",
                    str(tmp_path),
                ]
            )
