"""Session recordings: every message a hand server receives and sends, appended as it happens.

A recording is a stream of msgpack records, one per message::

    {"t": server wall time, "dir": "in" | "out", "peer": hex id, "msg": raw message bytes}
    {"t": ..., "dir": "in", "peer": ..., "error": code}      # a rejected request (body dropped)

The first record is a header ``{"recording": 1, "created": ..., "server": ..., "hand": {...}}``.
Each record is flushed to the OS when written, so a killed server or client loses nothing that
was sent; a record cut short by a crash mid-write is dropped by :func:`read_recording`, which
reads everything before it.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import msgpack

from envs.hardware.protocol import decode

__all__ = ["SessionRecorder", "episodes", "read_recording"]

RECORDING_VERSION = 1


class SessionRecorder:
    """Appends records to ``path`` (created with its header)."""

    def __init__(self, path: str | Path, header: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "ab", buffering=0)  # unbuffered: each write reaches the OS
        self._write({"recording": RECORDING_VERSION, "created": time.time(), **header})

    def _write(self, record: dict) -> None:
        self._fh.write(msgpack.packb(record, use_bin_type=True))

    def incoming(self, peer: bytes, raw: bytes) -> None:
        self._write({"t": time.time(), "dir": "in", "peer": peer.hex(), "msg": raw})

    def rejected(self, peer: bytes, code: str) -> None:
        self._write({"t": time.time(), "dir": "in", "peer": peer.hex(), "error": code})

    def outgoing(self, peer: bytes, raw: bytes) -> None:
        self._write({"t": time.time(), "dir": "out", "peer": peer.hex(), "msg": raw})

    def internal(self, raw: bytes) -> None:
        """A period the server ran on its own (watchdog hold, safe state): no peer got it."""
        self._write({"t": time.time(), "dir": "internal", "peer": "", "msg": raw})

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def read_recording(path: str | Path) -> tuple[dict, list[dict]]:
    """(header, records) of a recording; message bodies decoded (``"message"`` key).

    A truncated last record (the writer died mid-write) is dropped; anything else malformed
    raises ``ValueError`` naming the record."""
    unpacker = msgpack.Unpacker(raw=False, max_buffer_size=1 << 30)
    unpacker.feed(Path(path).read_bytes())
    header, records = None, []
    try:
        for i, rec in enumerate(unpacker):
            if i == 0:
                if not isinstance(rec, dict) or rec.get("recording") != RECORDING_VERSION:
                    raise ValueError(f"{path} is not a version-{RECORDING_VERSION} recording")
                header = rec
                continue
            if "msg" in rec:
                rec["message"] = decode(rec["msg"])
            records.append(rec)
    except msgpack.OutOfData:  # pragma: no cover - Unpacker iteration stops on its own
        pass
    if header is None:
        raise ValueError(f"{path} is empty or not a recording")
    return header, records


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
