"""The wire format: msgpack with NumPy arrays encoded exactly as openpi-client does.

An array is a map ``{b"__ndarray__": True, b"data": bytes, b"dtype": dtype.str, b"shape": shape}``,
a NumPy scalar ``{b"__npgeneric__": True, b"data": item, b"dtype": dtype.str}``. Object, void and
complex arrays are refused on both sides: nothing on the wire can execute code (no pickle, ever).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import msgpack
import numpy as np

_REFUSED_KINDS = ("V", "O", "c")


class WireError(ValueError):
    """A frame that is not valid msgpack, or carries an array we refuse."""


def _encode(obj: Any) -> Any:
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in _REFUSED_KINDS:
        raise WireError(f"unsupported dtype on the wire: {obj.dtype}")
    if isinstance(obj, np.ndarray):
        return {
            b"__ndarray__": True,
            b"data": np.ascontiguousarray(obj).tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": obj.shape,
        }
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot encode {type(obj).__name__} on the wire")


def _dtype(obj: dict) -> np.dtype:
    try:
        dtype = np.dtype(obj[b"dtype"])
    except Exception as exc:  # a missing key or a string NumPy does not know
        raise WireError(f"bad dtype on the wire: {exc}") from exc
    if dtype.kind in _REFUSED_KINDS:
        raise WireError(f"unsupported dtype on the wire: {dtype}")
    return dtype


def _decode(obj: dict) -> Any:
    """openpi's array and scalar maps -> NumPy (only when the flag is True; refused dtypes raise)."""
    try:
        if obj.get(b"__ndarray__") is True:
            return np.frombuffer(obj[b"data"], dtype=_dtype(obj)).reshape(obj[b"shape"]).copy()
        if obj.get(b"__npgeneric__") is True:
            return _dtype(obj).type(obj[b"data"])
    except WireError:
        raise
    except Exception as exc:  # wrong sizes, shapes or payloads
        raise WireError(f"malformed array on the wire: {exc}") from exc
    return obj


@dataclasses.dataclass(frozen=True)
class Limits:
    """The largest string, bytes, array and map a frame may hold (msgpack's ``max_*_len``; -1:
    msgpack's own default, the frame's length). Checked by msgpack while it decodes, before any
    oversized object is built: a server derives them from what its policy accepts
    (``rtc.serving.spec.request_limits``)."""

    max_str_len: int = -1
    max_bin_len: int = -1
    max_array_len: int = -1
    max_map_len: int = -1


def packb(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_encode)


def unpackb(data: bytes, limits: Limits = Limits()) -> Any:
    try:
        return msgpack.unpackb(data, object_hook=_decode, max_ext_len=0, **dataclasses.asdict(limits))
    except WireError:
        raise
    except ValueError as exc:
        if "exceeds max_" in str(exc):  # one of the limits: what a valid request never holds
            raise WireError(f"the frame holds more than any request to this policy can ({exc})") from exc
        raise WireError(f"malformed msgpack frame: {exc}") from exc
    except Exception as exc:  # msgpack raises several types for corrupt input
        raise WireError(f"malformed msgpack frame: {exc}") from exc
