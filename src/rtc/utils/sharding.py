"""Data parallelism over local devices: one mesh axis, a batch axis (rollouts, PPO seeds or one
seed's environments) split on it.

The sweep's rollouts and PPO's seeds are independent, so splitting them over devices changes no
number (up to float reassociation) and needs no communication (PPO's environments do need it: the
gradient of a minibatch drawn from every device); XLA's partitioner carries the split
through the jitted scan from a sharding constraint on its carry (or from sharded inputs). On a
plain CPU there is one device; ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` makes two
(``benchmarks/sharding_speedup.py`` measures what that buys), a GPU box has one per card.

Choice: a batch that does not divide by the requested device count uses the largest count that
divides it (``gcd``) and says so, rather than refusing: the split only changes speed.
"""

from __future__ import annotations

import math
from typing import Any

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def batch_mesh(axis: str, batch: int, devices: int = 0, log: Any = None) -> Mesh | None:
    """A 1-D mesh named ``axis`` over ``gcd(devices, batch)`` local devices (``devices=0``: all of
    them); ``None`` when that is one device (nothing to split)."""
    available = jax.local_device_count()
    if not 0 <= devices <= available:
        raise ValueError(f"devices must be in [0, {available}] (0 = all local devices), got {devices}")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    wanted = devices or available
    n = math.gcd(wanted, batch)
    if n != wanted and log is not None:
        log(f"{axis}: {batch} do not split over {wanted} devices; using {n}")
    if n == 1:
        return None
    return jax.make_mesh((n,), (axis,), axis_types=(jax.sharding.AxisType.Auto,), devices=jax.local_devices()[:n])


def check_divisible(name: str, size: int, mesh: Mesh | None) -> None:
    """A batch axis handed a mesh must split evenly over it (``batch_mesh`` picks such a mesh)."""
    if mesh is not None and size % mesh.size:
        raise ValueError(f"{name} ({size}) must be divisible by the mesh's {mesh.size} devices")


def _split(mesh: Mesh, dim: int) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec(*(None,) * dim, mesh.axis_names[0]))


def split_leading(tree: Any, mesh: Mesh | None) -> Any:
    """Inside ``jit``: constrain every leaf's leading axis to be split over the mesh (no-op without
    one)."""
    if mesh is None:
        return tree
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, _split(mesh, 0)), tree)


def put_leading(tree: Any, mesh: Mesh | None, dim: int = 0) -> Any:
    """Outside ``jit``: place every leaf split on its axis ``dim`` (the leading one by default) over
    the mesh (no-op without one)."""
    if mesh is None:
        return tree
    return jax.device_put(tree, _split(mesh, dim))


def replicate(tree: Any, mesh: Mesh | None) -> Any:
    """Outside ``jit``: a full copy of every leaf on each of the mesh's devices (no-op without one)."""
    if mesh is None:
        return tree
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec()))
