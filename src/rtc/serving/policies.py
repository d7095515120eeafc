"""What ``rtc serve`` serves: any model a factory returns, named by import path.

``rtc serve --policy package.module:factory`` (or ``path/to/file.py:factory``) calls
``factory(**kwargs)``, the keyword arguments from ``--policy-arg key=value,key2=value2`` (values
read as int, float, true/false/none when they look like one, else strings). The factory returns
either

1. a ``ServedModel``: a velocity field ``v(obs, x_t, t)`` (JAX or torch) with its horizon, action
   dimension and observation spec. rtc wraps it (``VelocityPolicy`` / ``TorchVelocityPolicy``) so
   every servable method is answered: naive, rtc, hard, bid, ..., ``bid_weak`` when a weak field is
   given and ``training_time`` when the field was trained for it. A diffusion network is one
   conversion away (``rtc.jax.diffusion.velocity_field``, ``rtc.torch.diffusion.velocity_field``);
   or
2. a runtime ``Policy`` (``infer(obs, prev_chunk, inference_delay, execution_horizon)``,
   ``horizon``, ``action_dim``), served as it is under its ``method`` attribute (default
   ``"rtc"``: it receives the previous chunk and the delay and does what it does).

The built-in choices are two factories of this module: ``--policy obstacle`` (``obstacle``) and
``--policy checkpoint --checkpoint FILE`` (``checkpoint``).
"""

from __future__ import annotations

import dataclasses
import inspect
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal, NamedTuple, Protocol

from rtc.action_space import ActionSpace, ActionSpacePolicy
from rtc.methods import FLOW_STEPS, Model, servable
from rtc.runtime.policy import Policy
from rtc.serving.server import PolicyServer, ServerConfig
from rtc.serving.spec import ArraySpec, ObservationSpec
from rtc.utils.imports import load_object

PolicyFactory = Callable[[str], Policy]  # method -> policy


@dataclasses.dataclass(frozen=True)
class ServeOptions:
    """What ``rtc serve`` serves (``build_factory``); how is ``ServerConfig``."""

    policy: str = "obstacle"  # obstacle, checkpoint, or a factory: package.module:name or path/to/file.py:name
    checkpoint: str | None = None  # with policy=checkpoint: a policy.msgpack written by rtc bench
    num_steps: int = FLOW_STEPS  # flow steps (built-in policies)
    policy_arg: tuple[str, ...] = ()  # the factory's keyword arguments: key=value,key2=value2

    def build(self) -> Served:
        kwargs = parse_policy_args(self.policy_arg)
        if self.policy in BUILTIN:
            kwargs.setdefault("num_steps", self.num_steps)
        if self.policy == "checkpoint":
            if self.checkpoint is None and "path" not in kwargs:
                raise ValueError("--checkpoint is required with --policy checkpoint")
            kwargs.setdefault("path", self.checkpoint)
        return build_factory(self.policy, **kwargs)


@dataclasses.dataclass(frozen=True)
class ServedModel:
    """A velocity field and what a client must know about it; rtc builds a policy per method."""

    velocity_fn: Callable[..., Any]  # v(obs, x_t [batch, horizon, action_dim], t [batch])
    horizon: int
    action_dim: int
    observation_spec: ObservationSpec | None = None  # None: any pytree of finite numbers
    name: str = "user-policy"
    backend: Literal["jax", "torch"] = "jax"
    num_steps: int = FLOW_STEPS  # flow steps
    weak_velocity_fn: Callable[..., Any] | None = None  # an early checkpoint: serves bid_weak
    # what the field was trained for (rtc.methods.Model): "training_time" (per-token t) serves
    # training_time, "vlash" (random offsets) serves vlash, besides every method of a base policy
    trained_for: Model = "base"
    device: str = "cpu"  # torch only
    # the model's action space when it is not the robot's (rtc.action_space): the wire stays in
    # robot units, the previous chunk enters the model's space relative to the new observation's
    # state (state_of(obs), needed for relative dimensions) and the chunk leaves it the same way
    action_space: ActionSpace | None = None
    state_of: Callable[[Any], Any] | None = None

    def __post_init__(self) -> None:
        if not callable(self.velocity_fn):
            raise ValueError(f"velocity_fn must be callable, got {type(self.velocity_fn).__name__}")
        for name in ("horizon", "action_dim", "num_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if self.backend not in ("jax", "torch"):
            raise ValueError(f"backend must be 'jax' or 'torch', got {self.backend!r}")
        if self.action_space is not None:
            self.action_space.check_use(self.action_dim, self.state_of)

    @property
    def methods(self) -> tuple[str, ...]:
        return servable(self.trained_for, weak_policy=self.weak_velocity_fn is not None)

    def policy(self, method: str) -> Policy:
        built = self._policy(method)
        return built if self.action_space is None else ActionSpacePolicy(built, self.action_space, self.state_of)

    def _policy(self, method: str) -> Policy:
        common = {"method": method, "num_steps": self.num_steps, "weak_velocity_fn": self.weak_velocity_fn}
        if self.backend == "torch":
            from rtc.torch.policy import TorchVelocityPolicy

            return TorchVelocityPolicy(self.velocity_fn, self.horizon, self.action_dim, device=self.device, **common)
        from rtc.jax.policy import VelocityPolicy

        return VelocityPolicy(self.velocity_fn, self.horizon, self.action_dim, **common)


class PolicyFactoryFn(Protocol):
    """The contract of ``--policy module:factory``."""

    def __call__(self, **kwargs: Any) -> ServedModel | Policy: ...


class Served(NamedTuple):
    """What ``rtc serve`` serves: the policy factory and everything the metadata states."""

    factory: PolicyFactory
    horizon: int
    action_dim: int
    name: str
    observation_spec: ObservationSpec | None
    methods: tuple[str, ...]

    def server(self, config: ServerConfig | None = None) -> PolicyServer:
        config = config or ServerConfig()
        offered = config.methods or self.methods
        if config.default_method not in offered:  # e.g. a plain Policy served as "naive", or --methods naive
            config = dataclasses.replace(config, default_method=offered[0])
        return PolicyServer(
            self.factory, self.horizon, self.action_dim, self.name, config, self.observation_spec, self.methods
        )


def obstacle(num_steps: int = FLOW_STEPS) -> ServedModel:
    """The analytic Figure-2 policy (H = 16, 2-D actions; ``state`` = the phase, a float32 scalar;
    no training-time RTC: it was never trained for it)."""
    from rtc.models.analytic import obstacle_field

    return ServedModel(obstacle_field(16), 16, 2, ArraySpec(()), "analytic-obstacle", num_steps=num_steps)


def checkpoint(path: str, num_steps: int = FLOW_STEPS) -> ServedModel:
    """A ``rtc bench`` checkpoint (``state`` = the task observation, ``[obs_dim]`` float32;
    ``training_time`` and ``vlash`` only for a model trained for them; a diffusion policy through
    its conversion)."""
    from rtc.models import MixerConfig, policy_velocity
    from rtc.training import TrainConfig, load_checkpoint

    file = Path(path)
    if not file.exists():
        raise ValueError(f"checkpoint {file} does not exist (rtc bench writes them under <out>/checkpoints/)")
    meta = json.loads(file.with_suffix(".json").read_text())
    cfg = MixerConfig(**meta["model"])
    model = load_checkpoint(file, meta["obs_dim"], meta["action_dim"], cfg)
    train = TrainConfig(**meta.get("train", {}))
    return ServedModel(
        policy_velocity(model, train.noise_schedule()),  # flow or diffusion
        cfg.horizon,
        meta["action_dim"],
        ArraySpec((meta["obs_dim"],)),
        f"{meta['task']}:{file.name}",
        num_steps=num_steps,
        trained_for=train.trained_for,
    )


BUILTIN = {"obstacle": f"{__name__}:obstacle", "checkpoint": f"{__name__}:checkpoint"}


def _value(text: str) -> Any:
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if lowered == "none":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_policy_args(items: Sequence[str]) -> dict[str, Any]:
    """``["key=value", ...]`` as keyword arguments (see the module docstring for the values)."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"--policy-arg must be key=value with key a Python name, got {item!r}")
        out[key] = _value(value)
    return out


def as_served(obj: Any, origin: str) -> Served:
    """A factory's result as what the server serves; anything else is refused, naming ``origin``."""
    if isinstance(obj, ServedModel):
        return Served(obj.policy, obj.horizon, obj.action_dim, obj.name, obj.observation_spec, obj.methods)
    missing = [a for a in ("infer", "horizon", "action_dim") if not hasattr(obj, a)]
    if missing:
        raise ValueError(
            f"{origin} must return a rtc.serving.ServedModel or a runtime Policy (infer, horizon, action_dim); "
            f"got {type(obj).__name__}, which lacks {', '.join(missing)}"
        )
    method = getattr(obj, "method", None) or "rtc"
    spec = getattr(obj, "observation_spec", None)
    return Served(lambda _method: obj, obj.horizon, obj.action_dim, type(obj).__name__, spec, (method,))


def build_factory(policy: str = "obstacle", **kwargs: Any) -> Served:
    """``rtc serve --policy``: a built-in name (``obstacle``, ``checkpoint``) or an import path
    ``module:factory`` / ``file.py:factory``, called with ``kwargs``."""
    factory = load_object(BUILTIN.get(policy, policy), "policy")
    if not callable(factory):
        raise ValueError(f"{policy} must name a callable factory, got {type(factory).__name__}")
    try:
        inspect.signature(factory).bind(**kwargs)
    except TypeError as exc:
        raise ValueError(f"{policy} cannot be called with {kwargs or 'no arguments'}: {exc}") from exc
    return as_served(factory(**kwargs), policy)
