"""`rtc bench --executor ray` on a real local Ray cluster, with a worker killed mid-unit."""

import csv
import shutil
import subprocess
import threading
import time

import pytest

from rtc.bench.pipeline import run_bench
from rtc.testing import small_sweep

ray = pytest.importorskip("ray")


def _rows(path):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader(path.open())]


@pytest.mark.slow
def test_ray_units_survive_a_killed_worker_and_merge_to_the_whole_run(tmp_path):
    from rtc.bench.ray_executor import run_on_ray

    cfg = small_sweep()
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    expected = _rows(run_bench(cfg, whole, progress=False, log=lambda *_: None))
    shutil.copytree(whole / "checkpoints", parts / "checkpoints")  # the units load the policy, not retrain it
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        result = {}
        # a daemon: a driver still waiting on Ray after the test must not keep the worker process alive
        driver = threading.Thread(
            target=lambda: result.update(path=run_on_ray(cfg, parts, units=2, progress=False, log=lambda *_: None)),
            daemon=True,
        )
        driver.start()
        killed, deadline = False, time.monotonic() + 600
        while driver.is_alive() and not killed and time.monotonic() < deadline:
            # once a unit has written a row, kill every running unit's worker process (SIGKILL)
            if any(len(p.read_text().splitlines()) >= 2 for p in parts.glob("results-smoke.shard-*.csv")):
                killed = subprocess.run(["pkill", "-9", "-f", "ray::_run_unit"]).returncode == 0
            time.sleep(0.1)
        if killed:  # else the test has failed already: do not wait for the run to end
            driver.join(900)
    finally:
        ray.shutdown()
    assert killed, "no unit was running to kill"
    assert not driver.is_alive(), "the Ray run did not end within 900 s of the kill"
    assert _rows(result["path"]) == expected  # retried, resumed, merged: the whole run's cells
