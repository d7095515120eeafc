"""The adaptive training budget: which budgets are tried, which one is kept, and its cache."""

import dataclasses

import pytest

from rtc.bench import pipeline
from rtc.bench.budget import TrainBudget, choose_steps
from rtc.bench.presets import SMOKE
from rtc.tasks import get_task


def test_budgets_double_from_the_base_up_to_the_cap():
    assert TrainBudget(max_steps=16_000).candidates(2000) == [2000, 4000, 8000, 16_000]
    assert TrainBudget(max_steps=15_999).candidates(2000) == [2000, 4000, 8000]
    assert TrainBudget().candidates(2000) == [2000]  # fixed
    with pytest.raises(ValueError, match=r"max_steps must be 0 or >= train\.steps"):
        TrainBudget(max_steps=1000).candidates(2000)
    for bad in ({"target": 0.0}, {"target": 1.5}, {"max_steps": -1}, {"rollouts": 0}):
        with pytest.raises(ValueError, match="budget"):
            TrainBudget(**bad)


def test_the_first_budget_near_the_expert_is_kept_else_the_best_one():
    tried = []

    def ratio_at(ratios):
        return lambda steps: tried.append(steps) or ratios[steps]

    budget = TrainBudget(target=0.9, max_steps=16_000)
    steps, seen = choose_steps(budget, 2000, ratio_at({2000: 0.70, 4000: 0.85, 8000: 0.93, 16_000: 0.99}))
    assert steps == 8000 and tried == [2000, 4000, 8000] and seen == {2000: 0.70, 4000: 0.85, 8000: 0.93}
    assert choose_steps(budget, 2000, ratio_at({2000: 0.95}))[0] == 2000  # met at once: nothing else trained
    never = {2000: 0.5, 4000: 0.8, 8000: 0.8, 16_000: 0.7}
    assert choose_steps(budget, 2000, ratio_at(never))[0] == 4000  # the best; the fewest steps among ties


@pytest.mark.slow
def test_budgeted_trains_until_the_cap_records_the_choice_and_reuses_it(tmp_path, monkeypatch):
    cfg = dataclasses.replace(SMOKE, budget=TrainBudget(target=1.0, max_steps=80, rollouts=16))
    task = get_task("obstacle")
    lines = []
    chosen = pipeline.budgeted(cfg, task, tmp_path, progress=False, log=lines.append)
    assert chosen.train.steps in (40, 80) and dataclasses.replace(chosen, train=cfg.train) == cfg
    checks = [line for line in lines if "budget check at" in line]
    record = __import__("json").loads((tmp_path / "budget-smoke.json").read_text())["obstacle"]
    assert record["steps"] == chosen.train.steps and set(record["ratios"]) <= {"40", "80"}
    assert len(checks) == len(record["ratios"]) >= 1
    assert len(list((tmp_path / "checkpoints").iterdir())) == len(record["ratios"])  # each budget its own policy

    def no_training(*a, **kw):
        raise AssertionError("the cached choice should not train")

    monkeypatch.setattr(pipeline, "policy_for", no_training)
    assert pipeline.budgeted(cfg, task, tmp_path, progress=False, log=lines.append) == chosen
    assert pipeline.budgeted(SMOKE, task, tmp_path, progress=False) is SMOKE  # a fixed budget checks nothing
