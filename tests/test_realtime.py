"""The wall-clock closed loop, tiny: real threads, injected latency, a world that never waits."""

import numpy as np

from rtc import realtime


def test_realtime_small_run(tmp_path):
    cfg = realtime.RealtimeConfig(
        task="obstacle", methods=("synchronous", "rtc"), latencies_ms=(0.0, 40.0), dt=0.01, episodes=2, preset="smoke"
    )
    episodes = realtime.run(cfg, tmp_path, log=lambda *_: None)
    assert len(episodes) == 2 * 2 * 2
    sync = [e for e in episodes if e.method == "synchronous" and e.latency_ms == 40.0]
    assert all(e.pauses > 0 for e in sync)  # it paused while the world ran on
    rtc_slow = [e for e in episodes if e.method == "rtc" and e.latency_ms == 40.0]
    delays = [x for e in rtc_slow for x in e.observed_delays]
    assert delays and np.median(delays) >= 4  # >= 40 ms at 10 ms per step
    assert all(e.pauses == 0 for e in episodes if e.method == "rtc")
    rows = realtime.summary(episodes)
    assert {r["method"] for r in rows} == {"synchronous", "rtc"}
    agree = realtime.agreement(cfg, episodes, tmp_path)
    assert len(agree) == 4 and all(0 <= r["sim"] <= 1 for r in agree)
    assert "intervals overlap" in realtime.format_agreement(agree)
    for p in realtime.plots(episodes, tmp_path, cfg.dt):
        assert p.stat().st_size > 5_000
    assert (tmp_path / "realtime-obstacle.json").exists()
