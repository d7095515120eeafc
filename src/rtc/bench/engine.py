"""The vectorised evaluation engine: the paper's simulated-delay protocol for every method, in JAX.

One jitted function per (task, method) runs ``num_rollouts`` episodes at once: ``lax.scan`` over
control steps, the task ``vmap``ped over rollouts, the policy batched over rollouts. All timing
(when an inference starts, when its chunk lands) is shared by the rollouts, so it is computed on
unbatched scalars and the inference sits behind a real ``lax.cond``: it runs only at the steps
where it starts; once every rollout has ended, a second one skips the rest of the episode. ``d``,
``s``, beta and the number of flow steps are traced: a sweep compiles once per method, not once
per cell.

The protocol is the runtime's (``rtc.runtime.simulate`` gives the same executed actions on the same
keys: tested on every method): the first chunk is computed at step 0 with no delay; then an
inference starts every ``s`` steps from step ``s`` (``te_dense``: every ``max(d, 1)`` steps from
step 1, as the runtime starts the next one as soon as the last has landed), conditioned on that step's observation and on the
rest of the newest chunk, and lands ``d`` steps later. Chunks live in a ring buffer; the action at a
step is the newest landed chunk covering it (switching methods) or the weighted mean of all landed
chunks covering it (temporal ensembling, ACT weights oldest first). ``synchronous`` lands every
chunk at once but the world stands still for ``d`` control periods per inference: counted as
pauses, so its cost shows in throughput, not in the solve rate.

Noise: inference at step t draws from ``fold_in(policy_key, t)``, the environment step t from
``fold_in(env_key, t)`` split over rollouts.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from rtc.action_space import ActionSpace, Anchor
from rtc.jax import roll_forward, sample_chunk, sample_flow
from rtc.methods import BID_MODE_SIZE, BID_SAMPLES, ENSEMBLE_DECAY, get_method
from rtc.metrics import Smoothness
from rtc.models import bind
from rtc.models.correction import Apply as CorrectionApply
from rtc.models.correction import correct
from rtc.tasks.base import COMPACT_EVERY, Task, compacts, hold, kept_rows, robot_model, take_rows
from rtc.timeline import executed_action, first_start, inference_interval
from rtc.utils.sharding import check_divisible, split_leading

Apply = Callable[[Any, Any, jax.Array, jax.Array], jax.Array]  # (params, obs, x_t, t) -> v


class RolloutStats(NamedTuple):
    """Per rollout, ``[num_rollouts]`` each."""

    success: jax.Array
    elapsed: jax.Array  # control periods until the episode ended, pauses included
    pauses: jax.Array
    vel_max: jax.Array
    vel_rms: jax.Array
    acc_max: jax.Array
    acc_rms: jax.Array
    jerk_max: jax.Array
    jerk_rms: jax.Array
    jump_max: jax.Array  # ||executed - previous chunk's plan|| at the first step of each new chunk
    jump_mean: jax.Array


def shift_chunk(chunk: jax.Array, by: jax.Array) -> jax.Array:
    """``[N, H, A]`` -> the same chunk seen ``by`` steps later, padded by repeating its last action."""
    h = chunk.shape[1]
    idx = jnp.minimum(jnp.arange(h) + by, h - 1)
    return jnp.take(chunk, idx, axis=1)


_NEVER = 1 << 30  # a start / landing time no step reaches


class Schedule(NamedTuple):
    """Algorithm 1's timeline, shared by every rollout (replicated, never split over devices):
    for each of the ``K = H + 1`` buffer slots when its chunk's inference started and when the
    chunk lands, the newest slot, and the slot executed at the previous step."""

    starts: jax.Array  # [K]
    lands: jax.Array  # [K]
    newest: jax.Array  # int32
    shown: jax.Array  # int32


class World(NamedTuple):
    """Per rollout (leading axis N): the task, the chunk buffer, the last action, the outcome."""

    state: Any
    obs: Any
    buf: jax.Array  # [N, K, H, A]
    last: jax.Array  # [N, A]
    done: jax.Array  # [N]
    success: jax.Array  # [N]
    anchor: jax.Array  # [N, S]: the robot state the newest chunk was planned from (an action space's)
    rows: jax.Array  # [N] int32: each rollout's index in the cell (a compacted run moves rollouts)


class Stats(NamedTuple):
    """Per rollout running statistics (leading axis N)."""

    smooth: Smoothness
    elapsed: jax.Array  # control periods, pauses included
    pauses: jax.Array
    jump_max: jax.Array
    jump_sum: jax.Array
    jump_count: jax.Array


class Carry(NamedTuple):
    schedule: Schedule
    world: World
    stats: Stats


class CellArgs(NamedTuple):
    """What every step of one cell reads: the models, the cell's traced settings, the keys."""

    params: Any
    weak: Any
    head_params: Any
    d: jax.Array
    every: jax.Array  # steps between inference starts
    guide_s: jax.Array  # the s a guided method's mask is computed with
    second: jax.Array  # the step the second inference starts at
    lands_after: jax.Array  # steps from an inference's start to its chunk landing
    beta: Any
    num_steps: Any
    k_policy: jax.Array
    k_env: jax.Array


def accumulate(
    stats: Stats,
    action: jax.Array,
    t: jax.Array,
    running: jax.Array,
    switched: jax.Array,
    jump: jax.Array,
    pause: jax.Array,
) -> Stats:
    """Fold step ``t`` into the statistics of the ``running`` rollouts: smoothness, time (one
    period plus ``pause``), and the chunk-boundary ``jump`` where a new chunk took over."""
    at_switch = running & switched
    return Stats(
        stats.smooth.update(action, t, running, xp=jnp),
        stats.elapsed + running * (1.0 + pause),
        stats.pauses + running * pause,
        jnp.where(at_switch, jnp.maximum(stats.jump_max, jump), stats.jump_max),
        stats.jump_sum + at_switch * jump,
        stats.jump_count + at_switch,
    )


def make_rollout_fn(
    task: Task,
    apply: Apply,
    method: str,
    horizon: int,
    action_dim: int,
    num_rollouts: int,
    bid_samples: int = BID_SAMPLES,
    bid_mode_size: int = BID_MODE_SIZE,
    ensemble_decay: float = ENSEMBLE_DECAY,
    record_actions: bool = False,
    mesh: Mesh | None = None,
    skip_finished: bool = True,
    correction: CorrectionApply | None = None,
    action_space: ActionSpace | None = None,
    state_of: Callable[[jax.Array], jax.Array] | None = None,
    anchor: Anchor = "new",
    compact: bool | None = None,
) -> Callable[..., Any]:
    """``fn(params, weak_params, key, d, s, beta, num_steps, head_params=None, mask_horizon=None)
    -> RolloutStats`` (jitted); with ``record_actions`` it returns ``(stats, actions [T, N, A],
    running [T, N])`` instead. ``mask_horizon``: the s a guided method's prefix mask is computed
    with, so its soft region ends at ``H - mask_horizon`` while ``s`` actions execute per chunk
    (the official code's ``prefix_attention_horizon`` decoupled from the execution horizon: what
    ``benchmarks/overlap_sweep.py`` varies); None: ``s``, the paper's coupling.

    ``correction``: the head's apply function (``rtc.models.correction.as_correction_fn``) that a
    corrected method (A2C2) adds to every executed action, with ``head_params``; the chunk a step
    executes from was generated under delay 0 (the episode's first) or ``d``.

    ``mesh``: split the rollouts over its devices (``rtc.utils.sharding.batch_mesh``); the schedule
    scalars stay replicated. ``skip_finished``: once every rollout has ended, skip the model and
    the physics for the remaining steps (the same statistics; ``False`` only to measure it,
    ``benchmarks/engine_skip_finished.py``). ``compact`` (None: the task's ``compact_batches``,
    ``rtc.tasks.base.compacts``, where the run records no trace): go further and drop finished rollouts
    from the batch as they end (``compacted_size``: the batch halves once half of it has ended),
    so the steps after most episodes have ended cost only the ones still running. The returned
    function then drives segments of ``COMPACT_EVERY`` steps from Python (one compilation per batch
    size it reaches) and its statistics equal the whole batch's (every rollout keeps its own noise
    and keys: the full batch's rows, gathered); it pays where a step's cost grows with the batch
    (Kinetix's physics, a paper-size network) and episodes end at very different times.

    ``action_space``: the policy samples in that space (``rtc.action_space``), relative to
    ``state_of(obs)`` (unbatched); the world and the buffer stay in robot units. ``anchor`` says
    which state the previous chunk's rest enters the model's space relative to: ``"new"`` the
    new observation's (what ``ActionSpacePolicy`` does), ``"old"`` the state its own chunk was
    planned from, ``"none"`` not converted at all: the last two are the mistakes the contract
    prevents, kept to measure them (``benchmarks/action_space_anchoring.py``)."""
    spec = get_method(method)
    if spec.corrected and correction is None:
        raise ValueError(f"method {method!r} needs correction (a head's apply: rtc.models.correction.as_correction_fn)")
    check_divisible("num_rollouts", num_rollouts, mesh)
    robot = robot_model(task) if spec.forecasts else None  # VLASH: a task without one is refused here
    if anchor not in ("new", "old", "none"):
        raise ValueError(f"anchor must be 'new', 'old' or 'none', got {anchor!r}")
    if action_space is not None:
        action_space.check_use(action_dim, state_of)
    if action_space is not None and spec.forecasts:
        raise ValueError(
            "method 'vlash' with an action_space is not supported: the chunk's reference state is ambiguous"
        )
    states = (lambda obs: jnp.zeros((_batch(obs), 0))) if state_of is None else jax.vmap(state_of)

    def to_robot(chunk: jax.Array, ref: jax.Array) -> jax.Array:
        return chunk if action_space is None else action_space.to_robot(chunk, ref, xp=jnp)

    def to_model(prev: jax.Array, new_ref: jax.Array, old_ref: jax.Array) -> jax.Array:
        if action_space is None or anchor == "none":
            return prev
        return action_space.to_model(prev, new_ref if anchor == "new" else old_ref, xp=jnp)

    n, h, a, k_buf = num_rollouts, horizon, action_dim, horizon + 1
    synchronous, ensemble = spec.execution == "synchronous", spec.execution == "ensemble"

    def sample(k: CellArgs, obs: Any, key: jax.Array, prev: jax.Array, rows: jax.Array) -> jax.Array:
        return sample_chunk(
            spec,
            bind(apply, k.params),
            obs,
            key,
            prev,
            k.d,
            k.guide_s,
            k.num_steps,
            (n, h, a),
            max_guidance_weight=k.beta,
            bid_samples=bid_samples,
            bid_mode_size=bid_mode_size,
            weak_velocity_fn=bind(apply, k.weak),
            rows=rows,
        )

    def split(c: Carry) -> Carry:
        """The per-rollout parts over the devices; the schedule stays replicated."""
        return Carry(c.schedule, split_leading(c.world, mesh), split_leading(c.stats, mesh))

    def start(
        params: Any,
        weak: Any,
        key: jax.Array,
        d: Any,
        s: Any,
        beta: Any,
        num_steps: Any,
        head_params: Any = None,
        mask_horizon: Any = None,
    ) -> tuple[CellArgs, Carry]:
        """The cell's constants and the carry after step 0's chunk (every rollout reset)."""
        d = jnp.asarray(d, jnp.int32)
        every = inference_interval(spec.dense, d, jnp.asarray(s, jnp.int32), xp=jnp)
        k_reset, k_policy, k_env = jax.random.split(key, 3)
        cell = CellArgs(
            params=params,
            weak=weak,
            head_params=head_params,
            d=d,
            every=every,
            # the s the guided methods' mask is computed with: its soft region ends at H - mask_horizon
            guide_s=every if mask_horizon is None else jnp.asarray(mask_horizon, jnp.int32),
            second=jnp.asarray(first_start(spec.dense, every), jnp.int32),  # the inference after step 0's
            lands_after=jnp.int32(0) if synchronous else d,
            beta=beta,
            num_steps=num_steps,
            k_policy=k_policy,
            k_env=k_env,
        )
        state, obs = jax.vmap(task.reset)(jax.random.split(k_reset, n))
        ref = states(obs)
        noise = jax.random.normal(jax.random.fold_in(k_policy, 0), (n, h, a))
        first = to_robot(sample_flow(bind(apply, params), obs, noise, num_steps), ref)
        zeros = jnp.zeros(n)
        carry = Carry(
            Schedule(
                starts=jnp.full((k_buf,), -_NEVER).at[0].set(0),
                lands=jnp.full((k_buf,), _NEVER).at[0].set(0),
                newest=jnp.int32(0),
                shown=jnp.int32(0),
            ),
            World(
                state=state,
                obs=obs,
                buf=jnp.zeros((n, k_buf, h, a)).at[:, 0].set(first),
                last=first[:, 0],
                done=jnp.zeros(n, bool),
                success=jnp.zeros(n, bool),
                anchor=ref,
                rows=jnp.arange(n, dtype=jnp.int32),
            ),
            Stats(Smoothness.init(n, a, xp=jnp), zeros, zeros, zeros, zeros, zeros),
        )
        return cell, split(carry)

    def infer(k: CellArgs, c: Carry, t: jax.Array) -> Carry:
        sched, world = c.schedule, c.world
        prev = shift_chunk(world.buf[:, sched.newest], t - sched.starts[sched.newest])
        obs = world.obs if robot is None else roll_forward(robot.robot_step, world.obs, prev, k.d)
        ref = states(world.obs)
        prev_m = to_model(prev, ref, world.anchor)
        new = to_robot(sample(k, obs, jax.random.fold_in(k.k_policy, t), prev_m, world.rows), ref)
        slot = (sched.newest + 1) % k_buf
        sched = sched._replace(
            starts=sched.starts.at[slot].set(t), lands=sched.lands.at[slot].set(t + k.lands_after), newest=slot
        )
        return c._replace(schedule=sched, world=world._replace(buf=world.buf.at[:, slot].set(new), anchor=ref))

    def act(k: CellArgs, c: Carry, t: jax.Array) -> tuple[Carry, Any]:
        inferring = (t >= k.second) & ((t - k.second) % k.every == 0)
        c = jax.lax.cond(inferring & ~jnp.all(c.world.done), partial(infer, k), lambda c_, _t: c_, c, t)
        sched, world = c.schedule, c.world
        offset = t - sched.starts  # [K]
        live = (offset >= 0) & (offset < h) & (sched.lands <= t)
        index = jnp.clip(offset, 0, h - 1)[None, :, None, None]
        at_t = jnp.take_along_axis(world.buf, index, axis=2)[:, :, 0]  # [N, K, A]
        action, newest_live = executed_action(at_t, live, sched.starts, ensemble, ensemble_decay, xp=jnp)
        if spec.corrected:  # A2C2: the latest observation adjusts the base action
            position, first = t - sched.starts[newest_live], sched.starts[newest_live] == 0
            full = lambda x: jnp.full(world.rows.shape, x, jnp.int32)  # noqa: E731
            delay = full(jnp.where(first, 0, k.d))  # the episode's first chunk had no delay
            action = correct(correction, k.head_params, world.obs, action, full(position), delay)
        any_live = jnp.any(live)
        action = jnp.where(any_live, action, world.last)
        shown = jnp.where(any_live, newest_live, sched.shown)
        switched = (shown != sched.shown) & (t > 0)
        old_plan = at_t[:, sched.shown]  # the old chunk's plan for t (its last action once it has run out)
        jump = jnp.linalg.norm(action - old_plan, axis=-1)
        running = ~world.done
        # every rollout's key is its own row of the full batch's split, wherever compaction moved it
        env_keys = jax.random.split(jax.random.fold_in(k.k_env, t), n)[world.rows]
        new_state, new_obs, ended, succeeded = jax.vmap(task.step)(env_keys, world.state, action)
        world = world._replace(
            state=hold(world.done, world.state, new_state),
            obs=hold(world.done, world.obs, new_obs),
            last=action,
            done=world.done | ended,
            success=world.success | (succeeded & running),
        )
        pause = jnp.where(inferring & synchronous, k.d, 0).astype(jnp.float32)
        stats = accumulate(c.stats, action, t, running, switched, jump, pause)
        c = Carry(sched._replace(shown=shown), world, stats)
        return split(c), (action, running) if record_actions else None

    def idle(k: CellArgs, c: Carry, t: jax.Array) -> tuple[Carry, Any]:
        return c, (c.world.last, ~c.world.done) if record_actions else None

    def step(k: CellArgs, c: Carry, t: jax.Array) -> tuple[Carry, Any]:
        # Once every rollout has ended no step can change a statistic: skip the model and the
        # physics. Episodes end long before the time limit on most tasks (Kinetix: ~55 of 256
        # steps), so this is most of a sweep's time; the results are the same. A compacted
        # run's last segment may also reach past the time limit: those steps are idle too.
        skip = (skip_finished & jnp.all(c.world.done)) | (t >= task.max_steps)
        return jax.lax.cond(skip, partial(idle, k), partial(act, k), c, t)

    def run(*cell: Any, **named: Any) -> RolloutStats | tuple[RolloutStats, jax.Array, jax.Array]:
        k, carry = start(*cell, **named)  # start's arguments: the cell's (see the docstring)
        c, trace = jax.lax.scan(partial(step, k), carry, jnp.arange(task.max_steps))
        stats = rollout_stats(c.world.success, c.stats)
        return (stats, *trace) if record_actions else stats

    if compact is None:
        compact = compacts(task) and skip_finished and not record_actions
    if not compact:
        return jax.jit(run)
    if record_actions or not skip_finished:
        raise ValueError("compact needs skip_finished=True and record_actions=False (a trace is per step and rollout)")

    @jax.jit
    def segment(k: CellArgs, c: Carry, t0: jax.Array) -> Carry:
        return jax.lax.scan(partial(step, k), c, t0 + jnp.arange(COMPACT_EVERY))[0]

    devices = 1 if mesh is None else mesh.size
    start_jit, stats_jit = jax.jit(start), jax.jit(rollout_stats)

    def run_compacted(*cell: Any, **named: Any) -> RolloutStats:
        k, carry = start_jit(*cell, **named)
        # what the result reads of every rollout, by row: a finished row is written here when dropped
        success, stats = carry.world.success, carry.stats
        for t0 in range(0, task.max_steps, COMPACT_EVERY):
            carry = segment(k, carry, jnp.int32(t0))
            done = np.asarray(carry.world.done)
            if done.all():
                break
            keep = kept_rows(done, devices)
            if keep is not None:
                success, stats = _written_back(success, stats, carry)
                carry = Carry(carry.schedule, take_rows(carry.world, keep), take_rows(carry.stats, keep))
        return stats_jit(*_written_back(success, stats, carry))

    return run_compacted


def _batch(tree: Any) -> int:
    """The batch a pytree of rollouts holds (its leaves' leading axis): it shrinks when compacted."""
    return jax.tree.leaves(tree)[0].shape[0]


def _written_back(success: jax.Array, stats: Stats, part: Carry) -> tuple[jax.Array, Stats]:
    """``success`` and ``stats`` (the whole batch's) with the rows ``part`` holds written back."""
    rows = part.world.rows
    put = lambda whole, p: whole.at[rows].set(p)  # noqa: E731
    return put(success, part.world.success), jax.tree.map(put, stats, part.stats)


def rollout_stats(success: jax.Array, st: Stats) -> RolloutStats:
    """The per-rollout results of a finished run."""
    smooth = st.smooth.result(xp=jnp)
    return RolloutStats(
        success=success,
        elapsed=st.elapsed,
        pauses=st.pauses,
        vel_max=smooth["vel_max"],
        vel_rms=smooth["vel_rms"],
        acc_max=smooth["acc_max"],
        acc_rms=smooth["acc_rms"],
        jerk_max=smooth["jerk_max"],
        jerk_rms=smooth["jerk_rms"],
        jump_max=st.jump_max,
        jump_mean=st.jump_sum / jnp.maximum(st.jump_count, 1),
    )
