"""How many gradient steps a task's flow policy gets: the preset's budget, doubled while the
policy is still far from its expert.

A fixed budget is not enough on every task (a reactive task held out from the project reached
0.70x its expert at the ``cpu`` preset's 2000 steps), and a per-task budget would be tuning. The
rule here is task-agnostic and reads only the ``Task`` interface: train at ``train.steps``;
measure the policy at d = 0 (naive, s = 1: every step re-planned, so only the policy's quality
counts) and the expert closed loop on the same held-out episodes; while the policy solves under
``target`` x the expert's rate, train again from scratch at twice the steps, up to
``max_steps``. A task that meets the target at the base budget keeps exactly the policy it had
(same config, same cache key), so results made before this rule existed stay valid.

The validation loss was the other candidate: under a cosine schedule it keeps falling to the
last step whether or not the policy still improves, so it does not say when to stop; the
solve-rate ratio is the quantity the benchmark's quality table checks.

The evaluation episodes use a key apart from the sweep's (``HELD_OUT_KEY``), so the rule never
sees the benchmark's own noise.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

HELD_OUT_KEY = 7919  # added to the preset's seed: the budget check's episodes, never the sweep's


@dataclasses.dataclass(frozen=True)
class TrainBudget:
    """``BenchConfig.budget``: ``max_steps`` 0 keeps ``train.steps`` fixed (no check is run)."""

    target: float = 0.9  # policy at d = 0 / expert closed loop, to stop doubling
    max_steps: int = 0  # the cap on the doubled budget; 0: fixed at train.steps
    rollouts: int = 256  # episodes of the check, for the policy and the expert alike

    def __post_init__(self) -> None:
        if not 0.0 < self.target <= 1.0:
            raise ValueError(f"budget target must be in (0, 1], got {self.target}")
        if self.max_steps < 0 or self.rollouts < 1:
            raise ValueError(f"need budget max_steps >= 0 and rollouts >= 1, got {self.max_steps}, {self.rollouts}")

    def candidates(self, base: int) -> list[int]:
        """The budgets tried in order: ``base``, then doubled while <= ``max_steps``."""
        if self.max_steps and self.max_steps < base:
            raise ValueError(f"budget max_steps must be 0 or >= train.steps ({base}), got {self.max_steps}")
        steps = [base]
        while self.max_steps and steps[-1] * 2 <= self.max_steps:
            steps.append(steps[-1] * 2)
        return steps


def choose_steps(budget: TrainBudget, base: int, ratio_at: Callable[[int], float]) -> tuple[int, dict[int, float]]:
    """``(chosen steps, {steps: ratio measured})``: the first candidate whose ratio reaches the
    target; if none does, the one with the best ratio (the fewest steps among ties): more steps
    that do not help are not kept. ``ratio_at(steps)`` trains (or loads) and measures."""
    ratios: dict[int, float] = {}
    for steps in budget.candidates(base):
        ratios[steps] = ratio_at(steps)
        if ratios[steps] >= budget.target:
            return steps, ratios
    best = max(ratios, key=lambda s: (ratios[s], -s))
    return best, ratios
