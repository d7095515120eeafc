"""Every inference-and-execution method, defined once (the paper's section 5.2 and its ablations).

A method is one ``Method`` entry: which sampler makes a chunk (and with which prefix-weight
schedule and Jacobian), how chunks become executed actions, and what it needs besides the policy.
Everything else derives from this table: the runtime's strategies (``rtc.runtime``), both
``VelocityPolicy`` backends (``rtc.jax.sample_chunk``, ``rtc.torch.sampling.sample_chunk``), the
benchmark engine, the server's advertised methods, ``rtc wallclock`` and the CLI choices. Adding a
method is one entry here (plus its sampler, if it needs a new one).

Backend-neutral: no JAX or torch import here.

Executions:

- ``switch``: asynchronous; execute the newest chunk that has arrived (naive and all the guided
  methods). The first chunk of an episode is always sampled plainly (there is nothing to continue).
- ``ensemble``: temporal ensembling (ACT): every arrived chunk covering a step votes, weight
  ``exp(-decay * k)``, k = 0 for the oldest (``te_weights``).
- ``synchronous``: run s actions, then the world waits for the next chunk.

Corrected methods (A2C2, ``rtc.models.correction``): a method with ``corrects`` set executes the chunks
of that base method, and at every step adds a per-step correction head's residual computed from
the latest observation. The chunk is the base method's (``policy_method`` is the base's); the
head runs wherever the control loop runs.

Forecasting methods (VLASH, ``rtc.jax.vlash``): the control loop rolls the robot's own part of
the observation forward over the d actions committed during the delay (the task's robot model),
a policy trained with random offsets samples the chunk that starts d steps on, and the committed
prefix is placed before it. The roll-forward runs wherever the control loop runs (it knows what
is in flight), so a server only sees the forecast observation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, Literal

from rtc.masks import Schedule

# The methods' shared defaults, defined here once: the runtime, both backends' samplers, the
# benchmark engine, its presets and its report read them from here.
GUIDANCE_LIMIT = 5.0  # beta: the clip of RTC's guidance weight (the paper's Table 4)
FLOW_STEPS = 5  # n, the Euler steps of flow sampling (the paper's)
BETA_SWEEP = (1.0, 2.0, 5.0, 10.0, 20.0)  # the guidance clips of the paper's Figure 7
ENSEMBLE_DECAY = 0.01  # temporal ensembling's weights exp(-decay * k), k = 0 for the oldest chunk (ACT's)
BID_SAMPLES = 32  # BID's candidate chunks per decision (the paper's N; the official code's sweep uses 16)
BID_MODE_SIZE = 3  # BID's positives and negatives per decision with a weak policy (the paper's K)

Sampler = Literal["flow", "guided", "inpaint", "bid", "training_time", "vlash"]
# The model a method samples from: the plain policy, or one trained for the method (the
# training-time RTC twin, VLASH's offset-aware twin); ``BenchConfig.train_for`` says how.
Model = Literal["base", "training_time", "vlash"]
Jacobian = Literal["vjp", "identity"]
Execution = Literal["switch", "ensemble", "synchronous"]


@dataclasses.dataclass(frozen=True)
class Method:
    """One method. ``schedule`` is the prefix-weight schedule of ``guided`` and ``inpaint``
    (``rtc.masks.prefix_weights``); ``jacobian`` says how ``guided`` backpropagates the error:
    ``"vjp"`` through the network (the paper's eq. 2), ``"identity"`` taking dA1_hat/dA_tau = I."""

    name: str
    summary: str
    sampler: Sampler = "flow"
    schedule: Schedule = "exp"
    jacobian: Jacobian = "vjp"
    execution: Execution = "switch"
    dense: bool = False  # infer as often as possible (te_dense), else every s steps
    weak_policy: bool = False  # BID's forward contrast needs a weaker checkpoint of the policy
    model: Model = "base"  # the model it needs (``Model``)
    guided_steps: int | None = None  # guide only the first k Euler steps (None: all); the rest are plain
    corrects: str | None = None  # A2C2: the base method whose executed actions a correction head adjusts

    @property
    def corrected(self) -> bool:
        """A per-step correction head adjusts every executed action (module doc)."""
        return self.corrects is not None

    @property
    def follow_up(self) -> bool:
        """Not one of the paper's methods: a later paper's (A2C2's head, training-time RTC, VLASH),
        each needing a model of its own beside the policy."""
        return self.corrected or self.model != "base"

    @property
    def needs_training_time(self) -> bool:
        return self.model == "training_time"

    @property
    def forecasts(self) -> bool:
        """The control loop rolls the robot's state forward over the delay (module doc)."""
        return self.sampler == "vlash"

    @property
    def uses_prev_chunk(self) -> bool:
        """The policy is handed the rest of the current chunk."""
        return self.sampler != "flow"

    def weak_field(self, weak_velocity_fn: Any) -> Any:
        """The weak field BID contrasts against: ``weak_velocity_fn`` for a method that needs one
        (a clear error when it is missing), None for every other method."""
        if not self.weak_policy:
            return None
        if weak_velocity_fn is None:
            raise ValueError(f"method {self.name!r} needs weak_velocity_fn (a weaker checkpoint of the policy)")
        return weak_velocity_fn

    @property
    def policy_method(self) -> str:
        """The method a policy (``VelocityPolicy``, a server) must be built for to serve this one:
        the method itself when it reads the previous chunk, else plain sampling (``naive``); a
        corrected method's base method's (the correction is not the policy's business)."""
        if self.corrected:
            return REGISTRY[self.corrects].policy_method
        return self.name if self.uses_prev_chunk else "naive"


REGISTRY: dict[str, Method] = {
    m.name: m
    for m in (
        Method("naive", "asynchronous, ignores the previous chunk, switches when the new one lands"),
        Method("rtc", "real-time chunking: guided inpainting, exponential soft mask (the paper)", "guided", "exp"),
        Method("hard", "RTC with a hard mask (weight 1 on the first d actions only)", "guided", "hard"),
        Method("linear", "RTC with a linear soft mask", "guided", "linear"),
        Method("ones", "RTC with weight 1 on every non-free action (no decay)", "guided", "ones"),
        Method(
            "rtc_identity",
            "RTC with the network's Jacobian taken as the identity: no backward pass (the guidance shortcut)",
            "guided",
            "exp",
            jacobian="identity",
        ),
        Method(
            "rtc_first2",
            "RTC guiding only the first 2 Euler steps (the mode is chosen early; later steps refine without a VJP)",
            "guided",
            "exp",
            guided_steps=2,
        ),
        Method("inpaint", "Diffuser-style overwrite of the frozen prefix at every step", "inpaint", "hard"),
        Method("bid", "bidirectional decoding: of N samples, the most coherent with the previous chunk", "bid"),
        Method("bid_weak", "BID with the forward contrast against a weak checkpoint", "bid", weak_policy=True),
        Method("te_sparse", "temporal ensembling, a new chunk every s steps", execution="ensemble"),
        Method("te_dense", "temporal ensembling, a new chunk as often as possible", execution="ensemble", dense=True),
        Method("synchronous", "run s actions, then pause for the next chunk", execution="synchronous"),
        Method(
            "training_time",
            "training-time RTC: the prefix is held at flow time 1 (a model trained for it)",
            "training_time",
            model="training_time",
        ),
        Method(
            "vlash",
            "VLASH: the robot's state rolled forward over the delay, a policy trained with random offsets",
            "vlash",
            model="vlash",
        ),
    )
}


def _corrected(base: str, name: str, summary: str) -> Method:
    """``base``'s chunks with A2C2's per-step correction (module doc)."""
    return dataclasses.replace(REGISTRY[base], name=name, summary=summary, corrects=base)


REGISTRY |= {
    m.name: m
    for m in (
        _corrected("naive", "a2c2", "A2C2: naive chunks plus a per-step correction head from the latest observation"),
        _corrected("rtc", "rtc_a2c2", "A2C2 stacked on RTC: RTC's chunks plus the per-step correction head"),
    )
}
METHODS: tuple[str, ...] = tuple(REGISTRY)
# What a policy object can be built for: plain sampling and every method that reads the previous chunk.
POLICY_METHODS: tuple[str, ...] = tuple(m.name for m in REGISTRY.values() if m.policy_method == m.name)
GUIDED_METHODS: tuple[str, ...] = tuple(m.name for m in REGISTRY.values() if m.uses_prev_chunk)


def check_jacobian(jacobian: str) -> None:
    if jacobian not in ("vjp", "identity"):
        raise ValueError(f"jacobian must be 'vjp' or 'identity', got {jacobian!r}")


def get_method(name: str, param: str = "method", among: tuple[str, ...] = METHODS) -> Method:
    """The entry for ``name``; a clear error naming ``param`` and the valid choices otherwise."""
    if name not in among:
        raise ValueError(f"{param} must be one of {among}, got {name!r}")
    return REGISTRY[name]


def servable(model: Model = "base", weak_policy: bool = False) -> tuple[str, ...]:
    """The policy methods a ``model`` (``Model``: what it was trained for) can run per request
    (execution is the client's business): the methods that need that model, ``bid_weak`` only
    with a weak checkpoint. A base policy serves every method but the trained twins'."""
    return tuple(
        name
        for name in POLICY_METHODS
        if REGISTRY[name].model in ("base", model) and (weak_policy or not REGISTRY[name].weak_policy)
    )


# A backend's samplers by kind (``Sampler``), each with that backend's own signature:
# ``rtc.jax.methods.SAMPLERS`` and ``rtc.torch.sampling.SAMPLERS`` (``sampler_table``).
SamplerTable = Mapping[str, Callable[..., Any]]
SAMPLER_FUNCTIONS: dict[str, str] = {
    "flow": "sample_flow",
    "guided": "sample_rtc",
    "bid": "sample_bid",
    "inpaint": "sample_inpaint",
    "training_time": "sample_training_time",
    "vlash": "sample_vlash",
}


def sampler_table(*functions: Callable[..., Any]) -> SamplerTable:
    """A backend's ``SamplerTable`` from its samplers in ``SAMPLER_FUNCTIONS``' order, each checked
    to be the function of that name (both backends name them alike)."""
    names = [getattr(f, "__name__", repr(f)) for f in functions]
    if names != list(SAMPLER_FUNCTIONS.values()):
        raise ValueError(f"samplers must be {list(SAMPLER_FUNCTIONS.values())} in this order, got {names}")
    return dict(zip(SAMPLER_FUNCTIONS, functions, strict=True))


def sample_chunk_with(
    samplers: SamplerTable,
    method: Method,
    velocity_fn: Any,
    obs: Any,
    noise: Callable[..., Any],
    prev_chunk: Any,
    inference_delay: Any,
    execution_horizon: Any,
    num_steps: Any,
    max_guidance_weight: Any = GUIDANCE_LIMIT,
    bid_samples: int = BID_SAMPLES,
    bid_mode_size: int = BID_MODE_SIZE,
    weak_velocity_fn: Any = None,
) -> Any:
    """The one dispatch from a method to its sampler, for either backend (``samplers``).
    ``noise(*lead)``: a fresh ``[*lead, batch, horizon, action_dim]`` array (BID asks for
    ``bid_samples`` leading samples). Plain flow sampling when the method ignores the previous
    chunk or there is none (an episode's first chunk); VLASH's ``obs`` is the forecast one."""
    if prev_chunk is None or not method.uses_prev_chunk:
        return samplers["flow"](velocity_fn, obs, noise(), num_steps)
    d, s = inference_delay, execution_horizon
    kind = method.sampler
    if kind == "bid":
        weak = method.weak_field(weak_velocity_fn)
        return samplers["bid"](velocity_fn, obs, noise(bid_samples), prev_chunk, d, s, num_steps, bid_mode_size, weak)
    if kind == "guided":
        beta, jacobian = max_guidance_weight, method.jacobian
        args = (prev_chunk, d, s, num_steps, method.schedule, beta, jacobian, method.guided_steps)
        return samplers["guided"](velocity_fn, obs, noise(), *args)
    if kind == "inpaint":
        return samplers["inpaint"](velocity_fn, obs, noise(), prev_chunk, d, s, num_steps, method.schedule)
    if kind in ("training_time", "vlash"):
        return samplers[kind](velocity_fn, obs, noise(), prev_chunk, d, num_steps)
    raise ValueError(f"method {method.name!r}: unknown sampler {kind!r}")
