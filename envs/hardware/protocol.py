"""The hand protocol: versioned msgpack messages over ZeroMQ (specification: ``PROTOCOL.md``).

Every message is one msgpack map with at least ``v`` (protocol version) and ``type``. Arrays travel
as ``{"nd": [dtype, shape], "b": raw little-endian bytes}``. This module encodes, decodes and
validates messages; it knows nothing of sockets (``client.py``, ``server.py``).

Version 2 adds optional fields to version 1 (:data:`ADDED_IN`: an observation's ``slip``, the
fingertips' slip velocity; a welcome's ``sensors``, the optional fields the server sends) and
nothing else, so both versions are decoded: a version-2 peer talks version 1 to a version-1 peer
(:func:`encode` with ``version=1`` leaves the added fields out), and a session speaks the version
of its ``hello``.

Validation is strict and total: :func:`decode` either returns a message whose fields have the
declared types and shapes, or raises :class:`ProtocolError` with a machine-readable ``code`` and a
message naming the field. Nothing a peer sends can raise anything else.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

__all__ = [
    "MAX_MESSAGE_BYTES",
    "MAX_STRING",
    "PROTOCOL_VERSION",
    "SUPPORTED_VERSIONS",
    "TOKEN_ENV",
    "ErrorCode",
    "ProtocolError",
    "decode",
    "encode",
    "error_message",
]

PROTOCOL_VERSION = 2
SUPPORTED_VERSIONS = (1, 2)  # decoded; replies go out in the request's version
# fields of a message type that version 2 added (a version-1 encoding leaves them out)
ADDED_IN = {2: {"observation": ("slip",), "welcome": ("sensors",)}}
# an observation window of a 5-finger hand at 1 kHz is ~60 KiB; anything above this is refused
MAX_MESSAGE_BYTES = 1 << 20
# every string field of every message, error replies included, is at most this many characters
MAX_STRING = 256
# the environment variable both sides read the owner token from (PROTOCOL.md, "Authentication")
TOKEN_ENV = "TORCHRL_ENERGY_HAND_TOKEN"
MAX_SEED = 2**32 - 1  # seeds are uint32 (numpy's and MuJoCo's seeding accept no more)
_MAX_SEQ = 2**62  # seq and step: non-negative ints below this
_DTYPES = {"f8": np.float64, "f4": np.float32, "i8": np.int64, "i4": np.int32, "b1": np.bool_}
_MAX_DIMS = 4
_MAX_ELEMENTS = 1 << 17


class ErrorCode:
    """``code`` of an ``error`` reply."""

    MALFORMED = "malformed"  # not msgpack, not a map, missing or ill-typed field
    TOO_LARGE = "too_large"  # over MAX_MESSAGE_BYTES
    VERSION = "version"  # wrong protocol version
    UNKNOWN_TYPE = "unknown_type"
    NO_SESSION = "no_session"  # no hello yet, or another client took the hand over
    UNAUTHORIZED = "unauthorized"  # hello without the server's token, or with a wrong one
    BUSY = "busy"  # another client owns the hand: wait, or hello with takeover (see PROTOCOL.md)
    NOT_RUNNING = "not_running"  # command before reset, or after the episode ended
    OUT_OF_ORDER = "out_of_order"  # seq not above the last one
    LATE = "late"  # past its deadline (real-time servers): not applied
    SAFE_STATE = "safe_state"  # the watchdog put the hand in its safe state: reset to resume
    END_OF_RECORDING = "end_of_recording"  # replay server: nothing more recorded
    INTERNAL = "internal"  # the server failed on a valid message (a bug: please report)


class ProtocolError(Exception):
    """A message violates the protocol; ``code`` is an :class:`ErrorCode` value."""

    def __init__(self, code: str, message: str):
        super().__init__(f"[{code}] {message}")
        self.code = code
        self.message = message


# --- arrays ---
def _pack_default(obj):
    if isinstance(obj, np.ndarray):
        kind = {np.dtype(v): k for k, v in _DTYPES.items()}.get(obj.dtype)
        if kind is None:
            raise TypeError(f"cannot send arrays of dtype {obj.dtype}")
        return {"nd": [kind, list(obj.shape)], "b": np.ascontiguousarray(obj).astype(
            obj.dtype.newbyteorder("<"), copy=False).tobytes()}  # fmt: skip
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _unpack_array(d: dict, field: str) -> np.ndarray:
    spec, raw = d.get("nd"), d.get("b")
    if (
        not isinstance(spec, list)
        or len(spec) != 2
        or not isinstance(spec[0], str)  # a list or map here is unhashable: TypeError
        or spec[0] not in _DTYPES
        or not isinstance(spec[1], list)
        or len(spec[1]) > _MAX_DIMS
        or not all(isinstance(n, int) and 0 <= n <= _MAX_ELEMENTS for n in spec[1])
        or not isinstance(raw, bytes)
    ):
        raise ProtocolError(ErrorCode.MALFORMED, f"field {field!r}: not a valid array")
    dtype = np.dtype(_DTYPES[spec[0]]).newbyteorder("<")
    count = math.prod(spec[1])
    if count > _MAX_ELEMENTS or len(raw) != count * dtype.itemsize:
        raise ProtocolError(
            ErrorCode.MALFORMED,
            f"field {field!r}: {len(raw)} bytes do not hold a {spec[0]} array of shape {spec[1]}",
        )
    return np.frombuffer(raw, dtype=dtype).reshape(spec[1]).astype(_DTYPES[spec[0]])


def encode(msg: dict, version: int = PROTOCOL_VERSION) -> bytes:
    """One message -> bytes (``v`` is added): in ``version`` (one of :data:`SUPPORTED_VERSIONS`),
    without the fields later versions added."""
    if version not in SUPPORTED_VERSIONS:
        raise ValueError(f"cannot encode protocol version {version!r}; {SUPPORTED_VERSIONS}")
    later = {
        f for v, added in ADDED_IN.items() if v > version for f in added.get(msg.get("type"), ())
    }
    body = {k: val for k, val in msg.items() if k not in later and k != "v"}
    return msgpack.packb({"v": version, **body}, default=_pack_default, use_bin_type=True)


def peek_version(data) -> int:
    """The protocol version of a message to answer in: its own ``v`` when that is a version this
    side speaks, else 1 (every version reads version 1: what a refusal of an unknown version, or
    of bytes that are no message, is sent in)."""
    if not isinstance(data, bytes | bytearray | memoryview) or len(data) > MAX_MESSAGE_BYTES:
        return 1
    try:
        msg = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception:  # noqa: BLE001 - garbage: answer in the oldest version
        return 1
    v = msg.get("v") if isinstance(msg, dict) else None
    return v if type(v) is int and v in SUPPORTED_VERSIONS else 1


def bounded(text: str, limit: int = MAX_STRING) -> str:
    """``text`` cut to at most ``limit`` characters (an ellipsis marks the cut): a reply must
    never quote a peer's input beyond the protocol's own string limit."""
    text = str(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _quote(value: Any, limit: int = 40) -> str:
    """A short ``repr`` of a peer's value for an error message (never the whole of it)."""
    return bounded(repr(value), limit)


def error_message(code: str, message: str, ref: int | None = None) -> dict:
    """An ``error`` reply; ``message`` is truncated to :data:`MAX_STRING` characters and ``ref``
    dropped unless it is a valid ``seq``, so the reply always decodes on the other side."""
    if not (type(ref) is int and 0 <= ref < _MAX_SEQ):
        ref = None
    return {"type": "error", "code": bounded(code, 32), "message": bounded(message), "ref": ref}


# --- schemas: field -> kind; kinds: int, float, str, bool, map, list, any, ("array", dims) ---
# dims: a tuple of sizes (None = any); arrays must be finite unless the field allows NaN
_SCHEMAS: dict[str, dict[str, Any]] = {
    # client -> server
    # token: the server's shared secret (required when it has one); takeover: replace a
    # session another client still owns, through the safe state (PROTOCOL.md, "Sessions")
    "hello": {"client": "str", "token": "str?", "takeover": "bool?"},
    "reset": {"seq": "count", "seed": "seed?"},
    "command": {
        "seq": "count",
        "step": "count",
        "deadline": "float?",
        "velocity": ("array", (6,)),
        "grasp_force": "float?",
        "finger_forces": ("array?", (None,)),
    },
    "bye": {},
    # server -> client
    "welcome": {
        "session": "str",
        "server": "str",
        "hand": "map",
        "timing": "map",
        "limits": "map",
        "privileged": "list",
        "mode": "map",
        "sensors": "list?",  # version 2: optional observation fields sent, e.g. ["slip"]
    },  # fmt: skip
    "observation": {
        "seq": "int",
        "step": "int",
        "stamp": "float",
        "time": ("array", (None,)),
        # a sensor that drops out reports NaN: passed on, the energy transforms mask it
        "force": ("array", (None, None, 3), "nan"),
        "location": ("array", (None, None, 3), "nan"),
        "contact": ("array", (None, None)),
        "qpos": ("array", (None, None)),
        "qvel": ("array", (None, None)),
        "base_position": ("array", (None, 3)),
        "base_quaternion": ("array", (None, 4)),
        "applied": "map",
        "status": "map",
        "privileged": "map?",
        # version 2: the slip velocity of the object on each pad (fingertip frame, m/s), from a
        # taxel array; NaN from a sensor that drops out, like force
        "slip": ("array?", (None, None, 3), "nan"),
    },
    "error": {"code": "str", "message": "str", "ref": "int?"},
    "goodbye": {},
}
REQUESTS = ("hello", "reset", "command", "bye")


def _check_field(msg: dict, name: str, kind, mtype: str) -> Any:
    optional = isinstance(kind, str) and kind.endswith("?")
    if isinstance(kind, tuple):
        optional = kind[0].endswith("?")
    value = msg.get(name)
    if value is None:
        if optional:
            return None
        raise ProtocolError(ErrorCode.MALFORMED, f"{mtype}: missing field {name!r}")
    base = (kind[0] if isinstance(kind, tuple) else kind).rstrip("?")
    if base == "array":
        if not isinstance(value, dict):
            raise ProtocolError(ErrorCode.MALFORMED, f"{mtype}: field {name!r} must be an array")
        arr = _unpack_array(value, name)
        dims = kind[1]
        if arr.ndim != len(dims) or any(
            d is not None and d != n for d, n in zip(dims, arr.shape, strict=True)
        ):
            raise ProtocolError(
                ErrorCode.MALFORMED,
                f"{mtype}: field {name!r} has shape {list(arr.shape)}, expected {list(dims)}",
            )
        allow_nan = len(kind) > 2 and kind[2] == "nan"
        if arr.dtype.kind == "f" and not allow_nan and not np.isfinite(arr).all():
            raise ProtocolError(
                ErrorCode.MALFORMED,
                f"{mtype}: field {name!r} has {int((~np.isfinite(arr)).sum())} non-finite entries",
            )
        return arr
    # exact types: msgpack gives bool for true/false and float for 1.0, and neither is an int
    # here (True == 1 in Python, so isinstance alone would let them pass)
    checks = {
        "int": lambda v: type(v) is int and abs(v) < _MAX_SEQ,
        "count": lambda v: type(v) is int and 0 <= v < _MAX_SEQ,
        "seed": lambda v: type(v) is int and 0 <= v <= MAX_SEED,
        "float": lambda v: type(v) in (int, float) and math.isfinite(v),
        "str": lambda v: type(v) is str and len(v) <= MAX_STRING,
        "bool": lambda v: type(v) is bool,
        "map": lambda v: type(v) is dict,
        "list": lambda v: type(v) is list,
    }  # fmt: skip
    if not checks[base](value):
        want = {
            "int": "an integer",
            "count": f"an integer in [0, {_MAX_SEQ})",
            "seed": f"an integer in [0, {MAX_SEED}] (uint32)",
            "float": "a finite number",
            "str": f"a string of at most {MAX_STRING} characters",
            "bool": "true or false",
            "map": "a map",
            "list": "a list",
        }[base]
        raise ProtocolError(
            ErrorCode.MALFORMED,
            f"{mtype}: field {name!r} must be {want}, got {type(value).__name__} {_quote(value)}",
        )
    return float(value) if base == "float" else value


def _decode_nested(value, path: str):
    """Arrays inside maps (``privileged``, ``applied``): decoded, finite-checked."""
    if isinstance(value, dict):
        if "nd" in value and "b" in value:
            return _unpack_array(value, path)
        return {str(k): _decode_nested(v, f"{path}.{k}") for k, v in value.items()}
    return value


def decode(data: bytes, expect: tuple[str, ...] | None = None) -> dict:
    """Bytes -> a validated message (arrays as numpy).

    Args:
        expect: the message types acceptable here (e.g. :data:`REQUESTS` on a server).

    Raises:
        ProtocolError: anything malformed, oversized, of another version or unexpected type.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError(ErrorCode.MALFORMED, "message is not bytes")
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(
            ErrorCode.TOO_LARGE, f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}"
        )
    try:
        msg = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as e:  # noqa: BLE001 - msgpack raises many types on garbage
        raise ProtocolError(ErrorCode.MALFORMED, f"not msgpack ({type(e).__name__})") from None
    if not isinstance(msg, dict):
        raise ProtocolError(ErrorCode.MALFORMED, "message is not a map")
    version = msg.get("v")
    # exactly an int: True and 1.0 compare equal to 1 in Python but are other types
    if type(version) is not int or version not in SUPPORTED_VERSIONS:
        raise ProtocolError(
            ErrorCode.VERSION,
            f"protocol version {type(version).__name__} {_quote(version)}, this side speaks "
            f"{' and '.join(map(str, SUPPORTED_VERSIONS))} (an integer): update the older of "
            "client and server",
        )
    mtype = msg.get("type")
    if type(mtype) is not str or mtype not in _SCHEMAS:
        raise ProtocolError(ErrorCode.UNKNOWN_TYPE, f"unknown message type {_quote(mtype)}")
    if expect is not None and mtype not in expect:
        raise ProtocolError(
            ErrorCode.UNKNOWN_TYPE, f"message type {mtype!r} not accepted here (want {expect})"
        )
    out = {"v": version, "type": mtype}
    later = {f for v, added in ADDED_IN.items() if v > version for f in added.get(mtype, ())}
    for name, kind in _SCHEMAS[mtype].items():
        if name in later:  # not a field of this message's version: ignored, like any other
            continue
        value = _check_field(msg, name, kind, mtype)
        if isinstance(value, dict):
            try:
                value = _decode_nested(value, name)
            except ProtocolError:
                raise
            except Exception as e:  # noqa: BLE001
                raise ProtocolError(
                    ErrorCode.MALFORMED, f"field {name!r}: {type(e).__name__}"
                ) from None
        out[name] = value
    if mtype == "command":
        if (out["grasp_force"] is None) == (out["finger_forces"] is None):
            raise ProtocolError(
                ErrorCode.MALFORMED, "command: give exactly one of 'grasp_force', 'finger_forces'"
            )
    return out
