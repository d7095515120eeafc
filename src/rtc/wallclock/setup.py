"""The task and its ``rtc bench`` policies, loaded once per run, and the policy each method runs on."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from rtc.methods import get_method
from rtc.runtime import LatencyInjected, VelocityPolicy
from rtc.wallclock.config import WallClockConfig


@dataclasses.dataclass
class Models:
    """What a run needs: the task, the bench configuration its policy was trained with, the
    policy, the twins trained for a method (training-time RTC, VLASH) when one needs them, and
    A2C2's correction head when a corrected method runs. ``compiled`` keeps one compiled
    in-process ``VelocityPolicy`` per method, reused across latencies."""

    task: Any
    bench_cfg: Any  # rtc.bench.presets.BenchConfig
    policy: Any  # the flow model (rtc.models.FlowMixer)
    obs0: np.ndarray  # a first observation: the server's observation spec, the compile warm-up
    twins: dict[str, Any] = dataclasses.field(default_factory=dict)  # rtc.methods.Model -> its policy
    correction: Any = None  # rtc.models.correction.CorrectionHead, trained for ``policy`` (rtc bench's cache)
    compiled: dict[str, VelocityPolicy] = dataclasses.field(default_factory=dict, repr=False)

    @property
    def horizon(self) -> int:
        return self.bench_cfg.horizon

    def model_for(self, method: str) -> Any:
        model = get_method(method).model
        if model == "base":
            return self.policy
        if model not in self.twins:
            raise ValueError(f"method {method!r} needs the {model} model: load_models with it in cfg.methods")
        return self.twins[model]

    def forecaster_for(self, method: str) -> Any:
        """VLASH's roll-forward of the robot's state over the delay (None for the other methods);
        it runs in the controller, robot-side, with ``remote`` too (``rtc.runtime.forecaster``)."""
        from rtc.runtime.forecast import forecaster

        return forecaster(self.task) if get_method(method).forecasts else None

    def corrector_for(self, method: str) -> Any:
        """The per-step correction a corrected method adds in ``get_action`` (None for the others).
        It runs in the controller, robot-side, with ``remote`` too: it needs the observation of
        every step, which the server never sees between chunks."""
        from rtc.models.correction import corrector

        if not get_method(method).corrected:
            return None
        if self.correction is None:
            raise ValueError(f"method {method!r} needs the correction head: load_models with it in cfg.methods")
        return corrector(self.correction)


def _task_and_bench(cfg: WallClockConfig, out_dir: Path, log: Any) -> tuple[Any, Any]:
    """The task and the bench configuration whose cached policy drives it. ``kinetix-<level>``:
    that level with the experts ``rtc kinetix run --preset <preset>`` trained (they must exist)."""
    from rtc.bench.presets import PRESETS
    from rtc.tasks import get_task

    if not cfg.task.startswith("kinetix-"):
        return get_task(cfg.task), dataclasses.replace(PRESETS[cfg.preset], tasks=(cfg.task,))
    from rtc.kinetix.levels import levels_dir
    from rtc.kinetix.ppo_experts import demonstrator_task
    from rtc.kinetix.presets import PRESETS as KINETIX_PRESETS

    level, preset, folder = cfg.task.removeprefix("kinetix-"), KINETIX_PRESETS[cfg.preset], levels_dir(cfg.levels_dir)
    task, _ = demonstrator_task(level, preset, folder, out_dir, log=log)
    if task is None:
        raise ValueError(f"no expert reached the '{cfg.preset}' preset's threshold on {level}: no policy to run")
    return task, dataclasses.replace(preset.bench, tasks=(task.name,))


def load_models(cfg: WallClockConfig, out_dir: Path, log: Any = print) -> Models:
    """The task and its ``rtc bench`` policies (trained now or loaded from the cache, by the
    bench's own ``policies_for``); the twins trained for a method and the correction head only
    when a method in ``cfg.methods`` needs them."""
    from rtc.bench.pipeline import policies_for

    task, bench_cfg = _task_and_bench(cfg, out_dir, log)
    bench_cfg = dataclasses.replace(bench_cfg, measure_experts=False)  # the quality table is the sweep's
    loaded = policies_for(bench_cfg, task, out_dir, set(cfg.methods), progress=True, log=log)
    obs0 = np.asarray(task.reset(jax.random.key(0))[1])
    return Models(task, loaded.cfg, loaded.strong, obs0, loaded.twins, loaded.correction)


def local_policy(models: Models, method: str, latency_ms: float) -> LatencyInjected:
    """In-process: the method's policy behind ``LatencyInjected``."""
    if method not in models.compiled:
        model = models.model_for(method)
        models.compiled[method] = VelocityPolicy(model, models.horizon, models.task.action_dim, method=method)
    return LatencyInjected(models.compiled[method], latency_ms / 1e3)


def start_server(models: Models, task_name: str, methods: Sequence[str]) -> Any:
    """One loopback ``PolicyServer`` for the whole run, with the task's observation spec, serving
    (and warming up) the policy methods the run's ``methods`` use."""
    from rtc.serving.server import PolicyServer, ServerConfig
    from rtc.serving.spec import ArraySpec

    h, action_dim = models.horizon, models.task.action_dim

    def factory(method: str) -> Any:
        return VelocityPolicy(models.model_for(method), h, action_dim, method=method)

    spec = ArraySpec(tuple(models.obs0.shape), str(models.obs0.dtype))
    served = tuple(dict.fromkeys(get_method(m).policy_method for m in methods))
    config = ServerConfig(port=0, default_method=served[0])
    return PolicyServer(
        factory, h, action_dim, f"bench-policy:{task_name}", config, observation_spec=spec, methods=served
    ).start()


def remote_policy(models: Models, method: str, server: Any, latency_ms: float) -> Any:
    """A client that injects the latency itself (so it shows in the Table-2 breakdown)."""
    from rtc.serving import RemotePolicy

    h = models.horizon
    remote = RemotePolicy(f"ws://127.0.0.1:{server.port}", method=method)
    # build and compile the method's policy on the server before the clock starts (the controller's
    # own warm-up request carries no prev_chunk, so it only reaches the plain sampler)
    remote.infer(models.obs0, np.zeros((h, models.task.action_dim), np.float32), 0, h)
    remote.inject_latency_ms = latency_ms
    return remote
