"""The wall-clock closed loop, tiny: real threads, injected latency, a world that never waits."""

import numpy as np
import pytest

from rtc import wallclock


@pytest.mark.slow
def test_wallclock_small_run(tmp_path):
    cfg = wallclock.WallClockConfig(
        task="obstacle", methods=("synchronous", "rtc"), latencies_ms=(0.0, 40.0), dt=0.01, episodes=2, preset="smoke"
    )
    models = wallclock.load_models(cfg, tmp_path, log=lambda *_: None)
    episodes = wallclock.run(cfg, tmp_path, log=lambda *_: None, models=models)
    assert len(episodes) == 2 * 2 * 2
    for e in episodes:  # the simulator advanced one step per dt of wall time (sleeps never end early)
        assert (e.steps - 1) * cfg.dt <= e.wall_s < 3 * e.steps * cfg.dt + 1.0
        assert len(e.tick_late_ms) == e.steps and min(e.tick_late_ms) >= 0.0
    sync = [e for e in episodes if e.method == "synchronous" and e.latency_ms == 40.0]
    assert all(e.pauses > 0 for e in sync)  # it paused while the world ran on
    rtc_slow = [e for e in episodes if e.method == "rtc" and e.latency_ms == 40.0]
    delays = [x for e in rtc_slow for x in e.observed_delays]
    assert delays and np.median(delays) >= 4  # >= 40 ms at 10 ms per step
    assert all(e.pauses == 0 for e in episodes if e.method == "rtc")
    assert all(e.breakdown["injected"] == e.latency_ms and e.breakdown["total"] >= e.latency_ms for e in episodes)
    rows = wallclock.summary(episodes)
    assert {r["method"] for r in rows} == {"synchronous", "rtc"}
    assert "injected" in wallclock.format_breakdown(rows)
    agree = wallclock.agreement(cfg, episodes, tmp_path, models)
    assert len(agree) == 2  # synchronous is not comparable: on the simulated clock the world waits
    assert all(0 <= r["sim"] <= 1 for r in agree if r["latency_ms"] == 0.0)
    assert all(r["sim"] is None for r in agree if r["d"] > 4)  # d > H/2: not comparable, not clamped
    assert "intervals overlap" in wallclock.format_agreement(agree)
    for p in wallclock.plots(episodes, tmp_path, cfg.dt):
        assert p.stat().st_size > 5_000
    assert (tmp_path / "wallclock-obstacle.json").exists()


@pytest.mark.slow
def test_remote_run_reports_the_network_breakdown(tmp_path):
    cfg = wallclock.WallClockConfig(
        task="obstacle", methods=("rtc",), latencies_ms=(30.0,), dt=0.01, episodes=1, preset="smoke", remote=True
    )
    (e,) = wallclock.run(cfg, tmp_path, log=lambda *_: None)
    b = e.breakdown
    assert b["injected"] == 30.0 and b["network"] >= 0 and b["model"] > 0
    assert b["total"] >= b["injected"] + b["model"]
    assert np.median(e.observed_delays) >= 3 and e.pauses == 0


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="methods must be among"):
        wallclock.WallClockConfig(methods=("rtc", "fast"))
    with pytest.raises(ValueError, match="dt > 0"):
        wallclock.WallClockConfig(dt=0)
    models = wallclock.Models(task=None, bench_cfg=None, policy=None, obs0=None)
    assert models.corrector_for("rtc") is None
    with pytest.raises(ValueError, match="needs the correction head"):
        models.corrector_for("rtc_a2c2")


@pytest.mark.slow
def test_a2c2_corrects_every_executed_action_on_the_wall_clock(tmp_path, monkeypatch):
    """The head is trained (rtc bench's cache) and runs in the controller at every tick; the
    simulated clock then sweeps the same corrected method for the agreement check."""
    cfg = wallclock.WallClockConfig(
        task="obstacle", methods=("a2c2",), latencies_ms=(20.0,), dt=0.01, episodes=1, preset="smoke"
    )
    models = wallclock.load_models(cfg, tmp_path, log=lambda *_: None)
    assert models.correction is not None and not models.twins
    calls = []
    head = models.corrector_for("a2c2")

    def counted(obs, base, index, delay):
        calls.append(index)
        return head(obs, base, index, delay)

    monkeypatch.setattr(models, "corrector_for", lambda method: counted)
    (e,) = wallclock.run(cfg, tmp_path, log=lambda *_: None, models=models)
    # one correction per action taken from a chunk; a held action (an underrun, when a slow
    # machine lets the chunk run out) repeats the last corrected one and calls nothing
    assert len(calls) == e.steps - e.pauses - e.underruns > 0
    (row,) = wallclock.agreement(cfg, [e], tmp_path, models)
    assert 0.0 <= row["sim"] <= 1.0


@pytest.mark.slow
def test_vlash_runs_through_the_server_with_the_forecast_made_robot_side(tmp_path, monkeypatch):
    """The offset-trained twin is served; the controller rolls the robot forward over each
    inference's committed prefix before it sends the observation."""
    cfg = wallclock.WallClockConfig(
        task="obstacle", methods=("vlash",), latencies_ms=(20.0,), dt=0.01, episodes=1, preset="smoke", remote=True
    )
    models = wallclock.load_models(cfg, tmp_path, log=lambda *_: None)
    assert set(models.twins) == {"vlash"} and models.model_for("vlash") is models.twins["vlash"]
    committed = []
    forecast = models.forecaster_for("vlash")

    def counted(obs, actions):
        committed.append(len(actions))
        return forecast(obs, actions)

    monkeypatch.setattr(models, "forecaster_for", lambda method: counted)
    (e,) = wallclock.run(cfg, tmp_path, log=lambda *_: None, models=models)
    assert e.pauses == 0 and len(committed) == len(e.observed_delays) > 0
    assert max(committed) >= 2 and all(0 <= k <= models.horizon // 2 for k in committed)
    (row,) = wallclock.agreement(cfg, [e], tmp_path, models)  # the engine's vlash at the delay it met
    assert row["sim"] is None or 0.0 <= row["sim"] <= 1.0
