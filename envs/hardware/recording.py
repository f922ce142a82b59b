"""Session recordings: every message a hand server's session owner sends and receives, appended
as it happens, each record checksummed.

A recording (version 2) is a stream of msgpack frames ``[crc32, body]``: ``body`` is the packed
record (bytes) and ``crc32`` its :func:`zlib.crc32`, so any flipped byte is found and named. The
records::

    {"t": server wall time, "dir": "in" | "out", "peer": hex id, "msg": raw message bytes}
    {"t": ..., "dir": "in", "peer": ..., "error": code, "bytes": size}   # rejected (body dropped)
    {"t": ..., "dir": "internal", "peer": "", "msg": ...}      # a period the watchdog ran
    {"t": ..., "dir": "summary", ...counts}                     # written when the server closes

The first record is a header ``{"recording": 2, "created": ..., "server": ..., "hand": {...}}``
(also the timing, privileged keys, limits and, since protocol version 2, ``sensors``: the optional
observation fields the server sent, e.g. ``["slip"]``). Messages of both protocol versions decode.
Only the session owner's traffic is recorded in full: peers that never said ``hello`` (or were
refused) leave at most :data:`MAX_FOREIGN_RECORDS` small records and a count, never their bytes.

Each record is flushed to the OS when written, so a killed server loses nothing that was sent; a
record cut short by a crash mid-write (the file ends inside it) is dropped by
:func:`read_recording`, which reads everything before it. Any other damage raises
:class:`RecordingError`, one line naming the record. Version-1 recordings (plain msgpack maps, no
checksums) are still read.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Iterator
from pathlib import Path

import msgpack

from envs.hardware.protocol import ProtocolError, decode

__all__ = ["RecordingError", "SessionRecorder", "episodes", "read_recording"]

RECORDING_VERSION = 2
READABLE_VERSIONS = (1, 2)
MAX_FOREIGN_RECORDS = 32  # per recording: refused peers' records (code and size only)
_DIRS = ("in", "out", "internal", "summary")


class RecordingError(ValueError):
    """A recording is damaged or not a recording; the message names the file and the record
    (0 = the header)."""


class SessionRecorder:
    """Appends checksummed records to ``path`` (created with its header)."""

    def __init__(self, path: str | Path, header: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "ab", buffering=0)  # unbuffered: each write reaches the OS
        self.foreign = 0  # refused peers' messages seen (recorded or not)
        self._write({"recording": RECORDING_VERSION, "created": time.time(), **header})

    def _write(self, record: dict) -> None:
        body = msgpack.packb(record, use_bin_type=True)
        # one write per record: a crash leaves at most the last record cut short
        self._fh.write(msgpack.packb([zlib.crc32(body), body], use_bin_type=True))

    def incoming(self, peer: bytes, raw: bytes) -> None:
        self._write({"t": time.time(), "dir": "in", "peer": peer.hex(), "msg": raw})

    def rejected(self, peer: bytes, code: str, size: int = 0) -> None:
        """A request refused before it reached the session (its body is not kept)."""
        self._write({"t": time.time(), "dir": "in", "peer": peer.hex(), "error": code,
                     "bytes": int(size)})  # fmt: skip

    def foreign_rejected(self, peer: bytes, code: str, size: int) -> None:
        """A message from a peer that does not own the session: counted; the first
        :data:`MAX_FOREIGN_RECORDS` leave a small record (never the bytes), so no peer without a
        session can grow the recording."""
        self.foreign += 1
        if self.foreign <= MAX_FOREIGN_RECORDS:
            self.rejected(peer, code, size)

    def outgoing(self, peer: bytes, raw: bytes) -> None:
        self._write({"t": time.time(), "dir": "out", "peer": peer.hex(), "msg": raw})

    def internal(self, raw: bytes) -> None:
        """A period the server ran on its own (watchdog hold, safe state): no peer got it."""
        self._write({"t": time.time(), "dir": "internal", "peer": "", "msg": raw})

    def close(self, summary: dict | None = None) -> None:
        if not self._fh.closed:
            self._write({"t": time.time(), "dir": "summary", "peer": "",
                         "foreign_messages": self.foreign, **(summary or {})})  # fmt: skip
            self._fh.close()


def _fail(path, index: int, what: str) -> RecordingError:
    return RecordingError(f"{path}: record {index}: {what}")


def _frame_at(data: bytes, pos: int) -> tuple[int, int, int] | str:
    """The v2 frame starting at ``pos``: (crc, body start, body end), or why not: ``"short"``
    (the file ends inside it) or ``"bad"`` (not a frame's header). Parsed by hand rather than by
    msgpack so that a damaged length is told apart from a crash's cut-short tail."""
    n = len(data)
    if pos >= n:
        return "short"
    if data[pos] != 0x92:  # a msgpack array of 2
        return "bad"
    p = pos + 1
    if p >= n:
        return "short"
    tag = data[p]
    sizes = {0xCC: 1, 0xCD: 2, 0xCE: 4}  # uint8/16/32; positive fixints hold themselves
    if tag <= 0x7F:
        crc, p = tag, p + 1
    elif tag in sizes:
        k = sizes[tag]
        if p + 1 + k > n:
            return "short"
        crc, p = int.from_bytes(data[p + 1 : p + 1 + k], "big"), p + 1 + k
    else:
        return "bad"
    if p >= n:
        return "short"
    sizes = {0xC4: 1, 0xC5: 2, 0xC6: 4}  # bin8/16/32
    k = sizes.get(data[p])
    if k is None:
        return "bad"
    if p + 1 + k > n:
        return "short"
    length = int.from_bytes(data[p + 1 : p + 1 + k], "big")
    body = p + 1 + k
    if body + length > n:
        return "short"
    return crc, body, body + length


def _valid_frame_after(data: bytes, pos: int) -> bool:
    """Whether a whole, checksummed frame starts anywhere after ``pos`` (then what ends the file
    at ``pos`` is damage, not a crash's cut-short last record)."""
    at = data.find(b"\x92", pos + 1)
    while at >= 0:
        got = _frame_at(data, at)
        if not isinstance(got, str) and zlib.crc32(data[got[1] : got[2]]) == got[0]:
            return True
        at = data.find(b"\x92", at + 1)
    return False


def _records_v2(path, data: bytes) -> Iterator[tuple[int, object]]:
    pos, index = 0, 0
    while pos < len(data):
        got = _frame_at(data, pos)
        if got == "short":
            if _valid_frame_after(data, pos):
                raise _fail(path, index, "frame length damaged (whole records follow): corrupted")
            return  # the writer died mid-record: everything before it stands
        if got == "bad":
            raise _fail(path, index, "not a [crc32, body] frame: corrupted")
        crc, start, end = got
        body = data[start:end]
        if zlib.crc32(body) != crc:
            raise _fail(path, index, "checksum mismatch: corrupted")
        try:
            yield index, msgpack.unpackb(body, raw=False, strict_map_key=False)
        except Exception as e:  # noqa: BLE001 - msgpack raises many types on garbage
            raise _fail(path, index, f"body is not msgpack ({type(e).__name__})") from None
        pos, index = end, index + 1


def _records_v1(path, data: bytes) -> Iterator[tuple[int, object]]:
    unpacker = msgpack.Unpacker(raw=False, max_buffer_size=max(len(data), 1 << 20),
                                strict_map_key=False)  # fmt: skip
    unpacker.feed(data)
    index = 0
    while True:
        try:
            rec = unpacker.unpack()
        except msgpack.OutOfData:
            return  # the end, or a last record cut short by a crash
        except Exception as e:  # noqa: BLE001
            raise _fail(path, index, f"not msgpack ({type(e).__name__}): corrupted") from None
        yield index, rec
        index += 1


def read_recording(path: str | Path) -> tuple[dict, list[dict]]:
    """(header, records) of a recording; message bodies decoded (``"message"`` key).

    A last record cut short (the writer died mid-write) is dropped; anything else damaged, a
    checksum mismatch, a record that is not a record, a message that does not decode, raises
    :class:`RecordingError` naming the record (0 = the header).
    """
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise RecordingError(f"{path}: cannot read ({e.strerror or type(e).__name__})") from None
    # version 2 starts with a [crc, body] frame (0x92); version 1 with the header map
    version = 2 if data[:1] == b"\x92" else 1
    reader = _records_v2 if version == 2 else _records_v1
    header, records = None, []
    for index, rec in reader(path, data):
        if not isinstance(rec, dict):
            raise _fail(path, index, f"a {type(rec).__name__}, not a map: corrupted")
        if index == 0:
            got = rec.get("recording")
            if type(got) is not int or got != version:
                raise RecordingError(
                    f"{path} is not a recording this version reads (header 'recording' "
                    f"{str(got)[:20]!r}; readable: {list(READABLE_VERSIONS)})"
                )
            for key in ("hand", "timing"):
                if not isinstance(rec.get(key), dict):
                    raise _fail(path, 0, f"header field {key!r} missing or not a map")
            header = rec
        else:
            _check_record(path, index, rec)
            records.append(rec)
    if header is None:
        raise RecordingError(f"{path} is empty or not a recording")
    return header, records


def _check_record(path, index: int, rec: dict) -> None:
    """A record's own fields; its message is decoded (``rec["message"]``)."""
    if rec.get("dir") not in _DIRS or type(rec.get("t")) not in (int, float):
        raise _fail(path, index, "not a record ('dir' or 't' missing or invalid): corrupted")
    if "msg" in rec:
        if not isinstance(rec["msg"], bytes):
            raise _fail(path, index, "'msg' is not bytes: corrupted")
        try:
            rec["message"] = decode(rec["msg"])
        except ProtocolError as e:
            raise _fail(path, index, f"message does not decode ({e.code}): corrupted") from None


def episodes(records: list[dict]) -> Iterator[list[dict]]:
    """The episodes of a recording: per reset, the server's observations in order (the reset's
    reply first), internal periods (watchdog) included."""
    current: list[dict] = []
    for rec in records:
        msg = rec.get("message")
        if msg is None or rec["dir"] == "in" or msg["type"] != "observation":
            continue
        if msg["status"].get("reset") and current:
            yield current
            current = []
        current.append(msg)
    if current:
        yield current
