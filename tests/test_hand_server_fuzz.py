"""Fuzzing the hand server: >= 10,000 messages against each backend (sim and replay).

Random bytes, flipped and cut-short valid messages, wrong types, long strings, oversized
messages, version and sequence abuse and a second peer's hellos, interleaved with an owner's valid
hello / reset / command traffic (``VALID_SHARE`` of the messages: >= 400 sim periods per 10,000,
a motion over the whole velocity range, forces far above the limits), driven through
``HandServer.handle`` (no sockets: fast and deterministic), plus a short part over a real
socket. Afterwards: no call raised, every reply
decodes on the client side with every string within the protocol's limit, the session recording
reads back, and the measured fingertip normal force in it never stayed above
``max_finger_force + force_tolerance`` for longer than one control period.

``run_fuzz`` is also what ``benchmarks/hardware_loop.py`` reports.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq

from envs.hardware.protocol import MAX_MESSAGE_BYTES, MAX_STRING, decode, encode
from envs.hardware.recording import read_recording
from envs.hardware.server import (
    HandServer,
    OverLimitWatch,
    ReplayBackend,
    ServerConfig,
    SimBackend,
    measured_normal,
    pad_normals,
)

LIMIT, TOLERANCE = 8.0, 1.0  # N: the fuzzed servers' fingertip limit and its tolerance
OWNER, INTRUDER = b"owner-0000000000", b"intruder-0000000"
# the owner's share of the messages: a realistic client's traffic (>= 400 sim periods per 10,000
# messages, velocities over their whole range), the rest is abuse
VALID_SHARE = 0.07


VELOCITY_LIMITS = np.array([0.5] * 3 + [3.0] * 3)  # m/s, rad/s: ServerConfig's defaults


def _valid_command(rng, seq: int, step: int, nf: int, velocity=None) -> dict:
    """A command as a client sends it: ``velocity`` (a motion over the whole velocity range,
    see ``_next_velocity``; random when not given, sometimes beyond the limits), F* or per-finger
    targets, often far above every limit, sometimes negative or unbalanced."""
    if velocity is None:
        velocity = rng.uniform(-1.2, 1.2, 6) * VELOCITY_LIMITS
    msg = {"type": "command", "seq": seq, "step": step, "deadline": None,
           "velocity": np.asarray(velocity, float), "grasp_force": None,
           "finger_forces": None}  # fmt: skip
    r = rng.random()
    if r < 0.75:
        msg["grasp_force"] = float(rng.uniform(2.0, 40.0))  # often far above every limit
    elif r < 0.8:
        msg["grasp_force"] = float(rng.uniform(-5.0, 2.0))  # too little to hold, or negative
    elif r < 0.95:  # per-finger targets near force closure (thumb 1.5 F*, fingers 0.75 F*)
        f = rng.uniform(2.0, 40.0) * np.array([1.5] + [0.75] * (nf - 1))
        msg["finger_forces"] = f * rng.uniform(0.7, 1.3, nf)
    else:  # unbalanced, negative, or the wrong count
        msg["finger_forces"] = rng.uniform(-5.0, 40.0, nf if rng.random() < 0.8 else nf + 1)
    return msg


def _next_velocity(rng, v: np.ndarray) -> np.ndarray:
    """The next period's velocity of a client's motion: a random walk over the whole range
    (steps of 15% of the limit per axis), with jumps anywhere in it (10%), stops (5%) and values
    beyond the limits (the caller's: the server clamps them)."""
    r = rng.random()
    if r < 0.1:
        v = rng.uniform(-1.0, 1.0, 6) * VELOCITY_LIMITS
    elif r < 0.15:
        v = np.zeros(6)
    else:
        v = np.clip(v + rng.normal(0.0, 0.15, 6) * VELOCITY_LIMITS, -VELOCITY_LIMITS,
                    VELOCITY_LIMITS)  # fmt: skip
    return v


def _garbage(rng, template: bytes) -> tuple[bytes, bytes]:
    """(peer, raw) of one abusive message."""
    peer = OWNER if rng.random() < 0.5 else INTRUDER
    kind = int(rng.integers(0, 9))
    long = "x" * int(rng.integers(MAX_STRING, 5000))
    if kind == 0:  # random bytes
        return peer, rng.bytes(int(rng.integers(0, 300)))
    if kind == 1:  # a valid message with flipped bytes
        b = bytearray(template)
        for j in rng.integers(0, len(b), 3):
            b[j] = int(rng.integers(0, 256))
        return peer, bytes(b)
    if kind == 2:  # cut short
        return peer, template[: int(rng.integers(0, len(template)))]
    if kind == 3:  # wrong types
        value = [True, 1.5, "7", None, [1], {"a": 1}, -1, 2**63 - 1][int(rng.integers(0, 8))]
        field = ["seq", "step", "seed", "velocity", "grasp_force", "client", "deadline"][
            int(rng.integers(0, 7))
        ]
        mtype = ["command", "reset", "hello"][int(rng.integers(0, 3))]
        return peer, msgpack.packb({"v": 1, "type": mtype, "seq": 5, "step": 0, field: value})
    if kind == 4:  # long strings anywhere
        return peer, msgpack.packb({"v": 1, "type": [long, "hello", "command"][kind % 3],
                                    "client": long, long[:300]: long})  # fmt: skip
    if kind == 5:  # version abuse
        v = [0, 3, True, 1.0, "1", None, -1, long][int(rng.integers(0, 8))]
        return peer, msgpack.packb({"v": v, "type": "hello", "client": "x"})
    if kind == 6:  # oversized (rarely: they cost memory)
        if rng.random() < 0.1:
            return peer, b"\x00" * (MAX_MESSAGE_BYTES + 1)
        # large but invalid (a reset without its seq): a valid bye would end the episode
        return peer, msgpack.packb({"v": 1, "type": "reset", "pad": rng.bytes(20_000)})
    if kind == 7:  # sequence abuse: low, repeated, huge, negative seqs
        seq = [0, 1, -5, 2**62, 2**64 - 1][int(rng.integers(0, 5))]
        return peer, msgpack.packb({"v": 1, "type": "reset", "seq": seq, "seed": None})
    # the intruder's hellos (and, rarely, a takeover it is allowed on a loopback server)
    return INTRUDER, encode({"type": "hello", "client": "intruder", "takeover": None})


def run_fuzz(backend, n: int, seed: int, record_dir: str | Path) -> dict:
    """Fuzz a server over ``backend`` with ``n`` messages; returns the counts the test and the
    benchmark check (``crashes``, ``undecodable_replies``, ``measured_force_violations``...)."""
    rng = np.random.default_rng(seed)
    cfg = ServerConfig(address=f"inproc://fuzz-{seed}-{time.monotonic_ns()}",
                       record_dir=str(record_dir), max_finger_force=LIMIT, max_grasp_force=15.0,
                       force_tolerance=TOLERANCE, safe_force=4.0)  # fmt: skip
    server = HandServer(backend, cfg)
    nf = backend.description.num_fingers
    template = encode(_valid_command(rng, 3, 0, nf))
    counts = {"messages": 0, "crashes": 0, "undecodable_replies": 0, "observations": 0,
              "errors": 0}  # fmt: skip
    seq, step, running = 0, 0, False

    def send(peer: bytes, raw: bytes) -> dict | None:
        counts["messages"] += 1
        try:
            reply = server.handle(peer, raw)
        except Exception:  # noqa: BLE001 - counted: the test wants none
            counts["crashes"] += 1
            return None
        try:
            msg = decode(reply)
        except Exception:  # noqa: BLE001
            counts["undecodable_replies"] += 1
            return None
        if any(isinstance(v, str) and len(v) > MAX_STRING for v in msg.values()):
            counts["undecodable_replies"] += 1
        counts["observations" if msg["type"] == "observation" else "errors"] += 1
        return msg

    send(OWNER, encode({"type": "hello", "client": "owner"}))
    velocity = np.zeros(6)
    while counts["messages"] < n:
        r = rng.random()
        if r < VALID_SHARE:  # the owner's valid traffic
            if not running or rng.random() < 0.005:
                seq += 1
                msg = {"type": "reset", "seq": seq, "seed": int(rng.integers(0, 2**32))}
                velocity = np.zeros(6)
            else:
                seq += 1
                velocity = _next_velocity(rng, velocity)
                beyond = 1.3 if rng.random() < 0.05 else 1.0  # the server clamps it
                msg = _valid_command(rng, seq, step, nf, velocity * beyond)
            reply = send(OWNER, encode(msg))
            if reply is None:
                continue
            if reply["type"] == "observation":
                step = reply["step"]
                running = reply["status"]["state"] == "running"
            elif reply["code"] in ("no_session", "safe_state", "not_running", "end_of_recording"):
                running = False
                if reply["code"] == "no_session":  # the intruder took over: say hello again
                    send(OWNER, encode({"type": "hello", "client": "owner", "takeover": True}))
                    seq = 0
        elif r < VALID_SHARE + 0.0025:  # the owner says bye or hello mid-episode (safe state)
            again = {"type": "bye"} if rng.random() < 0.5 else {"type": "hello", "client": "o"}
            send(OWNER, encode(again))
            send(OWNER, encode({"type": "hello", "client": "owner"}))
            seq, running = 0, False
        else:
            send(*_garbage(rng, template))
    server.close()
    (path,) = Path(record_dir).glob("*.msgpack")
    counts.update(_recorded_force_violations(path, backend))
    counts["server_violations"] = server.measured_force_violations
    counts["stats"] = dict(server.stats)
    return counts


def _recorded_force_violations(path: Path, backend) -> dict:
    """From the recording alone (the test's own reading, not the server's counter): runs of a
    fingertip's measured normal force above LIMIT + TOLERANCE longer than one control period, over
    every observation the hand produced (replies and the server's own periods), in order."""
    header, records = read_recording(path)
    normals = pad_normals(backend)
    watch = OverLimitWatch(backend.description.num_fingers, LIMIT + TOLERANCE,
                           header["timing"]["window"])  # fmt: skip
    for rec in records:
        msg = rec.get("message")
        if rec["dir"] == "in" or msg is None or msg["type"] != "observation":
            continue
        if msg["status"]["reset"]:
            watch.reset()
        watch.update(measured_normal(msg["force"], normals))
    return {"measured_force_violations": watch.violations, "recorded_records": len(records),
            "peak_measured_force": round(watch.peak, 3)}  # fmt: skip


def _replay_recording(tmp: Path, sim: SimBackend) -> Path:
    """A short sim session to replay, recorded with a 15 N limit (so its forces exceed 8 N)."""
    srv = HandServer(sim, ServerConfig(address="inproc://fuzz-rec", record_dir=str(tmp)))
    peer = b"recorder"
    srv.handle(peer, encode({"type": "hello", "client": "r"}))
    srv.handle(peer, encode({"type": "reset", "seq": 1, "seed": 0}))
    for k in range(12):
        srv.handle(peer, encode({"type": "command", "seq": k + 2, "step": k, "deadline": None,
                                 "velocity": np.zeros(6), "grasp_force": 10.0,
                                 "finger_forces": None}))  # fmt: skip
    srv.close()
    (path,) = tmp.glob("*.msgpack")
    return path


def _check(counts: dict, n: int) -> None:
    assert counts["messages"] >= n
    assert counts["crashes"] == 0 and counts["undecodable_replies"] == 0, counts
    assert counts["measured_force_violations"] == 0 == counts["server_violations"], counts
    assert counts["observations"] > 100, counts  # the valid traffic did drive the hand


@pytest.fixture(scope="module")
def sim():
    """One simulated hand for the module's servers (building it costs seconds; every episode
    starts from a seeded reset)."""
    return SimBackend(mass=0.9)


def test_fuzz_10000_messages_against_the_sim_backend(tmp_path, sim):
    counts = run_fuzz(sim, 10_000, seed=0, record_dir=tmp_path / "sim")
    _check(counts, 10_000)
    assert counts["stats"]["force_limited"] > 0  # the limiter had work to do
    assert counts["stats"]["steps"] >= 400, counts["stats"]  # a realistic client's traffic


def test_fuzz_10000_messages_against_the_replay_backend(tmp_path, sim):
    path = _replay_recording(tmp_path / "rec", sim)
    assert read_recording(path)[1]
    counts = run_fuzz(ReplayBackend(path, loop=True), 10_000, seed=1,
                      record_dir=tmp_path / "replay")  # fmt: skip
    _check(counts, 10_000)
    assert counts["stats"]["served_clipped"] > 0  # recorded above 8 N, served at most 8 N


def test_fuzz_over_the_socket(tmp_path, sim):
    """The same abuse through ZeroMQ: every message answered within 2 s, every reply decodes."""
    rng = np.random.default_rng(2)
    server = HandServer(sim, ServerConfig(address="tcp://127.0.0.1:*", record_dir=str(tmp_path)))
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, kwargs={"stop": stop.is_set}, daemon=True)
    thread.start()
    ctx = zmq.Context.instance()
    socks = {}
    try:
        for peer in (OWNER, INTRUDER):
            s = ctx.socket(zmq.DEALER)
            s.setsockopt(zmq.ROUTING_ID, peer)
            s.setsockopt(zmq.LINGER, 0)
            s.connect(server.endpoint)
            socks[peer] = s
        template = encode(_valid_command(rng, 3, 0, 3))
        script = [(OWNER, encode({"type": "hello", "client": "o"})),
                  (OWNER, encode({"type": "reset", "seq": 1, "seed": 0}))]  # fmt: skip
        script += [_garbage(rng, template) for _ in range(300)]
        # garbage may have been a valid hello or bye of the owner's: a fresh episode, then a step
        script += [(OWNER, encode({"type": "hello", "client": "o"})),
                   (OWNER, encode({"type": "reset", "seq": 1, "seed": 0})),
                   (OWNER, encode(_valid_command(rng, 2, 0, 3)))]  # fmt: skip
        for i, (peer, raw) in enumerate(script):
            socks[peer].send(raw)
            assert socks[peer].poll(2000), f"no reply to message {i}"
            reply = decode(socks[peer].recv())
            assert all(len(v) <= MAX_STRING for v in reply.values() if isinstance(v, str))
        assert reply["type"] == "observation", reply  # the owner's session survived
    finally:
        for s in socks.values():
            s.close(0)
        stop.set()
        thread.join(10)
    (path,) = tmp_path.glob("*.msgpack")
    read_recording(path)
