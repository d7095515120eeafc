"""What a served policy accepts as its observation, checked before anything reaches the model.

A spec is an ``ArraySpec`` (shape and dtype) or a map of names to specs (a pytree of them). The
server sends it in its metadata frame and holds every request's ``"state"`` to it: same keys,
exactly the shape, a number kind that casts to the dtype without changing kind (an int to a float
is fine, a float to an int is not), finite values. The accepted value is converted to the spec's
dtype, so the model only ever sees one shape and dtype per leaf: no request can trigger a new
compilation or grow the server's memory.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from rtc.serving.wire import Limits


class RequestError(ValueError):
    """A request the client got wrong; its text goes back to the client."""


@dataclasses.dataclass(frozen=True)
class ArraySpec:
    shape: tuple[int, ...]
    dtype: str = "float32"

    def __post_init__(self) -> None:
        if any(not isinstance(n, int) or n < 0 for n in self.shape):
            raise ValueError(f"shape must be non-negative ints, got {self.shape}")
        if np.dtype(self.dtype).kind not in "fiu":
            raise ValueError(f"dtype must be a float or int type, got {self.dtype}")


ObservationSpec = ArraySpec | dict[str, "ObservationSpec"]


def spec_to_wire(spec: ObservationSpec) -> Any:
    """The spec as plain msgpack-able maps: ``{"shape": [...], "dtype": "float32"}`` per leaf."""
    if isinstance(spec, ArraySpec):
        return {"shape": list(spec.shape), "dtype": spec.dtype}
    return {k: spec_to_wire(v) for k, v in spec.items()}


def check_observation(spec: ObservationSpec, value: Any, name: str = "state") -> Any:
    """``value`` converted to ``spec``, or a ``RequestError`` naming the field, the expected and
    the received shape/dtype."""
    if isinstance(spec, dict):
        if not isinstance(value, dict):
            raise RequestError(f"{name} must be a map with keys {sorted(spec)}, got {type(value).__name__}")
        keys = {k.decode() if isinstance(k, bytes) else k: v for k, v in value.items()}
        if set(keys) != set(spec):
            raise RequestError(f"{name} must have exactly the keys {sorted(spec)}, got {sorted(map(str, keys))}")
        return {k: check_observation(spec[k], keys[k], f"{name}.{k}") for k in spec}
    want = f"shape {spec.shape} and dtype {spec.dtype}"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.ndarray, np.generic)):
        raise RequestError(f"{name} must be an array of {want}, got {type(value).__name__}")
    if isinstance(value, int) and not np.iinfo(np.int64).min <= value <= np.iinfo(np.int64).max:
        raise RequestError(f"{name} must be an array of {want}, got an integer out of range")
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu" or not np.can_cast(arr.dtype, spec.dtype, casting="same_kind"):
        raise RequestError(f"{name} must be an array of {want}, got dtype {arr.dtype}")
    if arr.shape != spec.shape:
        raise RequestError(f"{name} must be an array of {want}, got shape {arr.shape}")
    target = np.dtype(spec.dtype)
    if target.kind in "iu" and arr.size and (arr.min() < np.iinfo(target).min or arr.max() > np.iinfo(target).max):
        raise RequestError(f"{name} must be an array of {want}, got values outside the range of {spec.dtype}")
    with np.errstate(over="ignore", invalid="ignore"):
        out = arr.astype(target)
    if out.dtype.kind == "f" and not np.all(np.isfinite(out)):
        raise RequestError(f"{name} contains NaN or inf (or values too large for {spec.dtype})")
    return out


def spec_from_wire(data: Any) -> ObservationSpec:
    """The inverse of ``spec_to_wire`` (what a client reads from the metadata frame)."""
    if isinstance(data, dict) and set(data) == {"shape", "dtype"} and isinstance(data["dtype"], str):
        return ArraySpec(tuple(int(n) for n in data["shape"]), data["dtype"])
    if not isinstance(data, dict):
        raise ValueError(f"an observation spec is a map, got {type(data).__name__}")
    return {str(k): spec_from_wire(v) for k, v in data.items()}


def example_observation(spec: ObservationSpec) -> Any:
    """Zeros of the spec's shapes and dtypes: what a server compiles its methods on at start."""
    if isinstance(spec, ArraySpec):
        return np.zeros(spec.shape, spec.dtype)
    return {k: example_observation(v) for k, v in spec.items()}


def _leaves(spec: ObservationSpec) -> list[ArraySpec]:
    return [spec] if isinstance(spec, ArraySpec) else [leaf for v in spec.values() for leaf in _leaves(v)]


def _widest_map(spec: ObservationSpec) -> int:
    return 0 if isinstance(spec, ArraySpec) else max([len(spec), *(_widest_map(v) for v in spec.values())])


# What a request holds besides the observation's arrays: the request and "rtc" maps, array maps,
# keys, the method's name, dtype strings. Generous: it only has to stop frames far off the mark.
_FRAME_OVERHEAD_BYTES = 4096
_WIRE_MAP_LEN = 8  # the request map, the "rtc" map (4 fields), an array map (4 fields)
_WIRE_STR_LEN = 256  # keys, method names, dtype strings


def request_limits(spec: ObservationSpec, horizon: int, action_dim: int) -> tuple[int, Limits]:
    """``(max_frame_bytes, wire.Limits)`` for a request to a policy with this spec: twice the
    largest valid request (every leaf and the previous chunk at 8 bytes a number, the widest
    types that cast to them) plus a fixed overhead, and msgpack limits no valid request reaches.
    A frame over the size is refused by the WebSocket layer before it is read; a frame within it
    cannot make the decoder build a large object."""
    leaves = _leaves(spec)
    numbers = [int(np.prod(leaf.shape)) for leaf in leaves] + [horizon * action_dim]
    biggest = max(8 * n for n in numbers)
    max_bytes = 2 * sum(8 * n for n in numbers) + _FRAME_OVERHEAD_BYTES
    rank = max([2, *(len(leaf.shape) for leaf in leaves)])
    limits = Limits(
        max_str_len=_WIRE_STR_LEN,
        max_bin_len=biggest,
        max_array_len=rank,
        max_map_len=max(_WIRE_MAP_LEN, _widest_map(spec)),
    )
    return max_bytes, limits
