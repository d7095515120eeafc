"""VLASH's forecast on the robot's side (``rtc.jax.vlash`` for the method).

A ``Forecaster`` is ``(obs, committed [d, action_dim]) -> obs``: the observation with the robot's
own state moved on by the d actions committed during the delay, the rest as observed. The
controller calls it when a ``vlash`` inference starts (it knows what is in flight), so a server
only ever sees the forecast observation. A real robot brings its own (for position control,
the robot's joint state replaced by the last committed target, as the VLASH paper does);
``forecaster(task)`` builds one from a benchmark task's robot model.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

Forecaster = Callable[[Any, np.ndarray], Any]


def forecaster(task: Any) -> Forecaster:
    """The forecast of a task with a robot model (``rtc.tasks.base``; a clear error otherwise),
    jitted once per number of committed actions."""
    import jax
    import jax.numpy as jnp

    from rtc.jax.vlash import roll_forward
    from rtc.tasks.base import robot_model

    robot = robot_model(task)
    rolled = jax.jit(lambda obs, actions: roll_forward(robot.robot_step, obs[None], actions[None], actions.shape[0])[0])

    def forecast(obs: Any, committed: np.ndarray) -> np.ndarray:
        if len(committed) == 0:
            return np.asarray(obs)
        return np.asarray(rolled(jnp.asarray(obs), jnp.asarray(committed, jnp.float32)))

    return forecast
