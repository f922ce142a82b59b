"""The protocol's client side: one request, one reply, bounded in time, retried, never hanging.

``HardwareClient`` talks to a hand server over a ZeroMQ DEALER socket with a fixed identity, so a
reconnected socket is still the same client to the server. Every request has a timeout; on a
timeout the socket is rebuilt and the same request (same ``seq``) is sent again, which the server
answers from its cache if it had already acted on it. After ``retries`` retries it raises
:class:`HardwareConnectionError`; an ``error`` reply raises :class:`HardwareError` with its code.

The client speaks the newest protocol version and falls back to version 1 when a server refuses
its ``hello`` with ``version`` (an older server); the session then speaks version 1 (no slip
velocity), and :attr:`HardwareClient.version` says which.
"""

from __future__ import annotations

import os
import time
import uuid

import numpy as np
import zmq

from envs.hardware.protocol import (
    PROTOCOL_VERSION,
    TOKEN_ENV,
    ErrorCode,
    ProtocolError,
    decode,
    encode,
)
from torchrl_energy.errors import EnvFault

__all__ = ["HardwareClient", "HardwareConnectionError", "HardwareError", "SessionLost"]


class HardwareError(EnvFault):
    """The hand server refused a request; ``code`` is its ``ErrorCode``."""

    def __init__(self, code: str, message: str):
        super().__init__(f"hand server error [{code}]: {message}")
        self.code = code


class HardwareConnectionError(HardwareError, ConnectionError):
    """No (usable) reply: the server is down, restarted, or unreachable."""

    def __init__(self, message: str):
        super().__init__("connection", message)


class SessionLost(HardwareConnectionError):
    """The server no longer knows this client's session (it restarted, or another client took
    the hand over): whatever episode was running is lost; ``connect`` and ``reset`` again."""

    def __init__(self, message: str):
        super().__init__(message)
        self.code = ErrorCode.NO_SESSION


class HardwareClient:
    """Blocking request/reply client of a hand server.

    Args:
        address: the server's endpoint, e.g. ``tcp://192.168.1.20:5555``.
        timeout: seconds to wait for a reply to ``command`` (and ``hello``).
        reset_timeout: seconds to wait for a ``reset`` (a real hand may need an operator).
        retries: resends after a timeout before giving up.
        token: the server's owner token (sent in ``hello``); ``None`` reads
            ``$TORCHRL_ENERGY_HAND_TOKEN``, if set. Never shown in ``repr`` or errors.
        takeover: ``hello`` with ``takeover``: replace a session another client still owns
            (the server puts the hand in its safe state first). Off by default: a busy hand is
            refused with ``busy``.
        version: the protocol version to open sessions in (default the newest; a server that
            refuses it with ``version`` gets version 1).
    """

    def __init__(
        self,
        address: str,
        timeout: float = 2.0,
        reset_timeout: float = 30.0,
        retries: int = 2,
        name: str = "torchrl-energy",
        token: str | None = None,
        takeover: bool = False,
        version: int = PROTOCOL_VERSION,
    ):
        self.address = address
        self.preferred_version = int(version)
        self.version = self.preferred_version  # the session's (after connect)
        self._token = token if token is not None else (os.environ.get(TOKEN_ENV) or None)
        self.takeover = bool(takeover)
        self.timeout = timeout
        self.reset_timeout = reset_timeout
        self.retries = retries
        self.name = name
        self.identity = uuid.uuid4().bytes
        self._ctx = zmq.Context.instance()
        self._sock = None
        self._seq = 0
        self.welcome: dict | None = None
        self.last_exchange = (0.0, 0.0)  # (sent, reply received) of the last request, monotonic
        self._open()

    def _open(self) -> None:
        if self._sock is not None:
            self._sock.close(0)
        self._sock = self._ctx.socket(zmq.DEALER)
        self._sock.setsockopt(zmq.ROUTING_ID, self.identity)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.connect(self.address)

    # --- requests ---
    def request(self, msg: dict, timeout: float | None = None) -> dict:
        """Send ``msg``, return the validated reply (retrying on timeouts)."""
        timeout = self.timeout if timeout is None else timeout
        raw = encode(msg, self.version)
        seq = msg.get("seq")
        tries = self.retries + 1
        for _ in range(tries):
            sent = time.monotonic()
            self._sock.send(raw)
            deadline = time.monotonic() + timeout
            while (left := deadline - time.monotonic()) > 0:
                if not self._sock.poll(left * 1000):
                    break
                try:
                    reply = decode(self._sock.recv())
                except ProtocolError as e:
                    raise HardwareError(e.code, f"unreadable reply from the server: {e}") from None
                ref = reply.get("seq", reply.get("ref"))
                if seq is not None and ref is not None and ref != seq:
                    continue  # a late reply to an earlier, retried request
                if reply["type"] == "error":
                    if reply["code"] == ErrorCode.NO_SESSION and msg["type"] != "hello":
                        raise SessionLost(
                            f"{self.address} no longer knows this client's session (the server "
                            f"restarted, or another client took the hand over): the episode is "
                            f"lost; reset to start a new one ({reply['message']})"
                        )
                    raise HardwareError(reply["code"], reply["message"])
                self.last_exchange = (sent, time.monotonic())
                return reply
            self._open()  # a timed-out socket may hold a stale request: start afresh
        raise HardwareConnectionError(
            f"no reply from {self.address} to {msg['type']} after {tries} tries of {timeout:g} s: "
            "is the hand server running (torchrl-energy serve ...) and reachable?"
        )

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def connect(self) -> dict:
        """``hello``: open a session; returns the server's ``welcome``. In the newest version
        this client speaks, or in version 1 when the server refuses that (an older server)."""
        self._seq = 0
        hello = {"type": "hello", "client": self.name}
        if self._token is not None:
            hello["token"] = self._token
        if self.takeover:
            hello["takeover"] = True
        self.version = self.preferred_version
        try:
            self.welcome = self.request(hello)
        except HardwareError as e:
            if e.code != ErrorCode.VERSION or self.version == 1:
                raise
            self.version = 1  # an older server: the session speaks version 1
            self.welcome = self.request(hello)
        return self.welcome

    def reset(self, seed: int | None = None) -> dict:
        if self.welcome is None:
            self.connect()
        msg = {"type": "reset", "seq": self._next_seq(), "seed": seed}
        return self.request(msg, timeout=self.reset_timeout)

    def command(
        self,
        step: int,
        velocity: np.ndarray,
        grasp_force: float | None = None,
        finger_forces: np.ndarray | None = None,
        deadline: float | None = None,
    ) -> dict:
        msg = {
            "type": "command",
            "seq": self._next_seq(),
            "step": int(step),
            "deadline": deadline,
            "velocity": np.asarray(velocity, dtype=np.float64).reshape(6),
            "grasp_force": None if grasp_force is None else float(grasp_force),
            "finger_forces": (
                None if finger_forces is None else np.asarray(finger_forces, dtype=np.float64)
            ),
        }
        return self.request(msg)

    def close(self) -> None:
        """Say goodbye (best effort, never blocks) and close the socket."""
        if self._sock is None:
            return
        if self.welcome is not None:
            try:
                self._sock.send(encode({"type": "bye"}, self.version), zmq.NOBLOCK)
            except zmq.ZMQError:
                pass
        self._sock.close(linger=100)
        self._sock = None
