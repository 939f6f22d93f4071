"""The wire format of `anyview serve`: one msgpack map per websocket binary message.

Every message is a map with a ``type`` (``hello``, ``reset``, ``infer``, ``close``; replies
also ``error``). A numpy array travels as the map ``{"__ndarray__": true, "dtype": "<f4",
"shape": [9], "data": <bytes>}`` (numpy's ``dtype.str``: explicit byte order; the raw bytes in
C order), which any msgpack library can write, from Python or C++ alike. Decoding accepts only
plain numeric dtypes, so a message can never make the server build objects.

No torch, no websockets here: the robot's client imports this module alone.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

PROTOCOL_VERSION = 1
ARRAY_TAG = "__ndarray__"
# Little-endian (or byte-order-free) numeric dtypes: what observations and actions are made of.
DTYPES = frozenset({"|b1", "|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8"})


class ProtocolError(ValueError):
    """A message that cannot be served; its text is the error reply the client gets."""


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        return {ARRAY_TAG: True, "dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot send a {type(obj).__name__} (send numbers, strings, lists, maps or numpy arrays)")


def _decode_array(m: dict) -> Any:
    if m.get(ARRAY_TAG) is not True:
        return m
    dtype, shape, data = m.get("dtype"), m.get("shape"), m.get("data")
    if set(m) != {ARRAY_TAG, "dtype", "shape", "data"}:
        raise ProtocolError(f"an array map has exactly the keys {ARRAY_TAG}, dtype, shape, data; got {sorted(map(str, m))}")
    if dtype not in DTYPES:
        raise ProtocolError(f"array dtype {dtype!r} is not one of {', '.join(sorted(DTYPES))}")
    if not (isinstance(shape, list) and len(shape) <= 8 and all(type(n) is int and n >= 0 for n in shape)):
        raise ProtocolError(f"array shape must be a list of at most 8 non-negative ints, got {shape!r}")
    if not isinstance(data, bytes):
        raise ProtocolError(f"array data must be bytes (msgpack bin), got {type(data).__name__}")
    dt = np.dtype(dtype)
    if int(np.prod(shape, dtype=np.int64)) * dt.itemsize != len(data):
        raise ProtocolError(f"array of shape {shape} and dtype {dtype} needs {int(np.prod(shape)) * dt.itemsize} bytes, got {len(data)}")
    return np.frombuffer(bytearray(data), dtype=dt).reshape(shape)  # one copy, writable: torch.from_numpy wants that


def pack(msg: dict) -> bytes:
    """One message as bytes (numpy arrays and scalars included)."""
    return msgpack.packb(msg, default=_encode, use_bin_type=True)


def unpack(data: bytes | str) -> dict:
    """One message from bytes; :class:`ProtocolError` names what is wrong with anything else."""
    if isinstance(data, str):
        raise ProtocolError("got a text frame; messages are binary msgpack maps")
    try:
        msg = msgpack.unpackb(data, object_hook=_decode_array, raw=False, strict_map_key=True)
    except ProtocolError:
        raise
    except Exception as e:  # noqa: BLE001 (msgpack raises ValueError, ExtraData, FormatError, StackError, ...)
        raise ProtocolError(f"not a msgpack message ({type(e).__name__}: {e})") from None
    if not isinstance(msg, dict):
        raise ProtocolError(f"a message is a msgpack map with a 'type'; got a {type(msg).__name__}")
    if not isinstance(msg.get("type"), str):
        raise ProtocolError("a message needs a 'type' string (hello, reset, infer, close)")
    return msg
