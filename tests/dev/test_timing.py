"""The benchmarks' timer: calls are timed one by one, interleaved in turn, and summarised."""

import json

import numpy as np
import pytest

from rtc.dev import timing


def test_interleaved_times_every_function_in_turn():
    order: list[str] = []
    samples = timing.interleaved([lambda: order.append("a"), lambda: order.append("b")], repeats=3, warmup=1)
    assert order == ["a", "b"] + ["a", "b"] * 3  # the warm-up of each, then A, B, A, B, ...
    assert [len(s) for s in samples] == [3, 3] and all((s >= 0).all() for s in samples)
    with pytest.raises(ValueError, match="repeats must be >= 1"):
        timing.interleaved([lambda: None], repeats=0)


def test_percentiles_and_units():
    p = timing.percentiles(np.linspace(0.0, 1e-3, 101), "us")
    assert p == pytest.approx({"p50": 500.0, "p99": 990.0, "max": 1000.0})
    assert len(timing.time_calls(lambda: None, 4)) == 4
    with pytest.raises(ValueError, match="unit must be one of"):
        timing.percentiles([1.0], "h")


def test_a_result_file_says_what_made_it(tmp_path):
    path = timing.write_json(tmp_path / "r.json", "demo", [{"ms": 1.5}], repeats=3)
    data = json.loads(path.read_text())
    assert data["benchmark"] == "demo" and data["rows"] == [{"ms": 1.5}] and data["settings"] == {"repeats": 3}
    assert data["command"].startswith("python ") and timing.write_json(None, "demo", []) is None


def test_summed_speedup_weighs_each_row_by_its_time():
    rows = [{"whole_s": 10.0, "compact_s": 5.0}, {"whole_s": 1.0, "compact_s": 1.0}]
    assert timing.summed_speedup(rows) == pytest.approx(11.0 / 6.0)  # not the mean ratio, 1.5
    assert timing.summed_speedup([{"a": 3.0, "b": 2.0}], base="a", candidate="b") == pytest.approx(1.5)
    with pytest.raises(ValueError, match="rows"):
        timing.summed_speedup([])
