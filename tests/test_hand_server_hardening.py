"""Hand server hardening: one named regression test per attack or failure found on the server
(issue 17, item 2), each driving ``HandServer.handle`` directly unless it needs the socket."""

from __future__ import annotations

import math
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from test_hardware import running

from envs.hardware import HardwareClient, HardwareError
from envs.hardware.hands import load_hand
from envs.hardware.protocol import MAX_STRING, ErrorCode, decode, encode
from envs.hardware.recording import RecordingError, read_recording
from envs.hardware.server import HandServer, ReplayBackend, ServerConfig, SimBackend, main

TOKEN = "s3cret-token-0123456789"
A, B = b"client-a", b"client-b"


class FakeBackend:
    """A Shadow-Hand-shaped backend without physics: records every step it is asked for, and
    measures exactly its targets (so the force limiter never acts)."""

    def __init__(self, delay: float = 0.0):
        self.description = load_hand("shadow")
        self.timing = {"control_period": 0.1, "window": 4, "sensor_rate": 40.0}
        self.privileged = []
        self.delay = delay  # s each step takes
        self.calls: list[tuple] = []
        self.max_finger_force = math.inf

    def _obs(self, targets) -> dict:
        w, f, j = 4, 3, self.description.num_joints
        force = np.zeros((w, f, 3))
        force[..., 0] = -np.asarray(targets)[0]  # thumb pad normal is -x: it presses its target
        force[..., 1, 1] = -np.asarray(targets)[1]
        force[..., 2, 1] = -np.asarray(targets)[2]
        return {"time": np.arange(w) * 0.025, "force": force, "location": np.zeros((w, f, 3)),
                "contact": np.ones((w, f), bool), "qpos": np.zeros((w, j)),
                "qvel": np.zeros((w, j)), "base_position": np.zeros((w, 3)),
                "base_quaternion": np.tile([1.0, 0, 0, 0], (w, 1)), "lost": False,
                "applied_finger_forces": np.asarray(targets, float), "privileged": {}}  # fmt: skip

    def reset(self, seed):
        if seed is not None:
            np.random.default_rng(seed)  # what a sim does with it: uint32 or it raises
        self.calls.append(("reset", seed))
        return self._obs([3.0, 1.5, 1.5])

    def step(self, velocity, grasp_force, finger_forces):
        time.sleep(self.delay)
        self.calls.append(("step", np.array(velocity), grasp_force, finger_forces))
        if finger_forces is None:
            finger_forces = grasp_force * np.array([1.5, 0.75, 0.75])
        return self._obs(np.minimum(finger_forces, self.max_finger_force))


def server(backend=None, **cfg) -> HandServer:
    cfg.setdefault("address", f"inproc://hardening-{time.monotonic_ns()}")
    return HandServer(backend or FakeBackend(), ServerConfig(**cfg))


def ask(srv: HandServer, peer: bytes, **msg) -> dict:
    return decode(srv.handle(peer, encode(msg)))


def command(seq: int, step: int = 0, force: float = 4.0, **extra) -> dict:
    return {"type": "command", "seq": seq, "step": step, "deadline": None,
            "velocity": np.zeros(6), "grasp_force": force, "finger_forces": None,
            **extra}  # fmt: skip


def start(srv, peer=A, **hello) -> None:
    assert ask(srv, peer, type="hello", client="t", **hello)["type"] == "welcome"
    assert ask(srv, peer, type="reset", seq=1, seed=0)["type"] == "observation"


# --- 2: a second client cannot take an owned session ---
def test_hijack_a_second_client_gets_busy_and_the_hand_is_unaffected():
    backend = FakeBackend()
    srv = server(backend)
    start(srv)
    assert ask(srv, A, **command(2))["type"] == "observation"
    calls = len(backend.calls)
    reply = ask(srv, B, type="hello", client="intruder")
    assert reply["type"] == "error" and reply["code"] == ErrorCode.BUSY
    assert ask(srv, B, **command(3, force=0.0))["code"] == ErrorCode.NO_SESSION
    assert len(backend.calls) == calls and srv.state == "running" and srv.owner == A
    # the owner keeps working, and its own hello again (a reconnect) is accepted
    assert ask(srv, A, **command(3, 1))["type"] == "observation"
    assert ask(srv, A, type="hello", client="t")["type"] == "welcome"
    srv.close()


def test_takeover_goes_through_the_safe_state_and_a_silent_owner_expires():
    backend = FakeBackend()
    srv = server(backend, safe_force=2.0)
    start(srv)
    reply = ask(srv, B, type="hello", client="operator", takeover=True)
    assert reply["type"] == "welcome" and srv.owner == B and srv.state == "safe"
    kind, velocity, grasp, fingers = backend.calls[-1]
    assert kind == "step" and not velocity.any() and grasp == 2.0 and fingers is None
    assert ask(srv, A, **command(2))["code"] == ErrorCode.NO_SESSION
    srv.close()
    srv = server(FakeBackend(), session_timeout=0.05)
    start(srv)
    assert ask(srv, B, type="hello", client="x")["code"] == ErrorCode.BUSY
    time.sleep(0.1)
    assert ask(srv, B, type="hello", client="x")["type"] == "welcome"  # the owner went silent
    srv.close()


# --- 1: authentication ---
@pytest.mark.parametrize("address", ["tcp://0.0.0.0:5555", "tcp://192.168.1.20:*", "tcp://*:5"])
def test_non_loopback_bind_without_a_token_is_refused(address, capsys):
    with pytest.raises(ValueError, match="--token-file"):
        ServerConfig(address=address)
    assert ServerConfig(address=address, token=TOKEN).token == TOKEN
    assert TOKEN not in repr(ServerConfig(address=address, token=TOKEN))
    assert main(["sim", "--address", address]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "--token-file" in err
    for local in ("tcp://127.0.0.1:*", "tcp://localhost:5555", "tcp://[::1]:5", "ipc:///tmp/h"):
        ServerConfig(address=local)


def test_hello_must_present_the_token_and_the_recording_never_holds_it(tmp_path):
    srv = server(token=TOKEN, record_dir=str(tmp_path))
    assert ask(srv, A, type="hello", client="t")["code"] == ErrorCode.UNAUTHORIZED
    assert ask(srv, A, type="hello", client="t", token="x" * 20)["code"] == ErrorCode.UNAUTHORIZED
    assert ask(srv, A, type="hello", client="t", token=TOKEN)["type"] == "welcome"
    srv.close()
    (path,) = tmp_path.glob("*.msgpack")
    assert TOKEN.encode() not in path.read_bytes()
    read_recording(path)


def test_client_and_env_pass_the_token_over_the_socket():
    from envs.hardware.env import HardwareHandEnv

    with running(server(SimBackend(mass=0.5), address="tcp://127.0.0.1:*", token=TOKEN)) as srv:
        with pytest.raises(HardwareError) as info:
            HardwareClient(srv.endpoint, timeout=1.0).connect()
        assert info.value.code == ErrorCode.UNAUTHORIZED
        env = HardwareHandEnv(srv.endpoint, hand="shadow", mass=0.5, token=TOKEN)
        td = env.reset()
        assert td["tactile", "force"].shape[-1] == 3
        env.close()


# --- 3: error replies never echo unbounded input ---
def test_poison_error_replies_never_exceed_the_string_limit(tmp_path):
    srv = server(record_dir=str(tmp_path))
    start(srv)
    long = "x" * 5000
    poisons = [{"v": 1, "type": "x" * 300}, {"v": long, "type": "hello"},
               {"v": 1, "type": "hello", "client": long}, {"v": 1, "type": long * 100},
               {"v": 1, "type": "reset", "seq": long, "seed": None},
               {"v": 1, "type": "command", "seq": 2, "step": [long] * 50}]  # fmt: skip
    for msg in poisons:
        for peer in (A, B):  # the owner and a peer that never said hello
            raw = srv.handle(peer, msgpack.packb(msg))
            reply = decode(raw)  # the client's own validation: must not raise
            assert reply["type"] == "error", reply
            assert all(len(v) <= MAX_STRING for v in reply.values() if isinstance(v, str))
    srv.close()
    (path,) = tmp_path.glob("*.msgpack")
    read_recording(path)  # the session stays readable


# --- 4: nothing recorded from peers without a session ---
def test_unauthenticated_peers_cannot_inflate_the_recording(tmp_path):
    srv = server(record_dir=str(tmp_path))
    big = command(1)
    big["finger_forces"], big["grasp_force"] = np.ones(120_000), None  # ~1 MiB, valid framing
    raw = encode(big)
    assert len(raw) > 900_000
    for _ in range(30):
        assert decode(srv.handle(B, raw))["code"] == ErrorCode.NO_SESSION
    srv.close()
    (path,) = tmp_path.glob("*.msgpack")
    assert path.stat().st_size < 20_000, path.stat().st_size
    _, records = read_recording(path)
    assert records[-1]["foreign_messages"] == 30 and not any("msg" in r for r in records)


# --- 5: hello / bye mid-episode go through the safe state ---
@pytest.mark.parametrize("via", ["bye", "hello"])
def test_bye_mid_episode_goes_through_the_safe_state(via):
    backend = FakeBackend()
    srv = server(backend, safe_force=2.0)
    start(srv)
    assert ask(srv, A, **command(2, force=8.0))["type"] == "observation"
    steps = len(backend.calls)
    msg = {"type": "bye"} if via == "bye" else {"type": "hello", "client": "t"}
    assert ask(srv, A, **msg)["type"] in ("goodbye", "welcome")
    assert len(backend.calls) == steps + 1 and srv.state == "safe"
    _, velocity, grasp, fingers = backend.calls[-1]
    assert not velocity.any() and grasp == 2.0 and fingers is None  # zero motion, safe force
    srv.close()


# --- 6: every ServerConfig field validated ---
@pytest.mark.parametrize(
    "field, value",
    [("safe_force", math.nan), ("safe_force", math.inf), ("safe_force", -1.0),
     ("safe_force", 99.0), ("speed", 0.0), ("speed", math.inf), ("speed", True),
     ("grace", -0.1), ("grace", math.nan), ("max_grasp_force", math.nan),
     ("max_finger_force", -5.0), ("max_linear_velocity", math.inf),
     ("max_angular_velocity", 0.0), ("session_timeout", 0.0), ("force_tolerance", -1.0),
     ("realtime", "yes"), ("safe_state", "drop"), ("address", "tcp://127.0.0.1"),
     ("address", "udp://127.0.0.1:5"), ("address", "tcp://127.0.0.1:70000"),
     ("token", "short"), ("record_dir", "")],
)  # fmt: skip
def test_nan_safe_force_and_every_bad_config_value_is_refused(field, value):
    with pytest.raises(ValueError, match=f"ServerConfig.{field} ") as info:
        ServerConfig(**{field: value})
    assert "\n" not in str(info.value)


def test_nan_safe_force_on_the_command_line_is_one_line_exit_2(capsys):
    assert main(["sim", "--address", "tcp://127.0.0.1:*", "--safe-force", "nan"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ServerConfig.safe_force (--safe-force)") and err.count("\n") == 1


# --- 7: the watchdog answers the socket whatever a step costs ---
def test_watchdog_hang_a_slow_backend_still_answers_within_a_second():
    # 20 ms a step against a 1 ms period (speed 100): the old loop never left the catch-up
    srv = server(FakeBackend(delay=0.02), address="tcp://127.0.0.1:*", realtime=True,
                 speed=100.0, grace=5.0)  # fmt: skip
    with running(srv):
        client = HardwareClient(srv.endpoint, timeout=1.0, retries=0)
        client.connect()
        client.reset(seed=0)
        time.sleep(0.3)  # the watchdog is holding, far behind its clock
        for k in range(3):
            t0 = time.monotonic()
            client.command(k, np.zeros(6), grasp_force=4.0)
            assert time.monotonic() - t0 < 1.0
        client.close()
    assert srv.stats["dropped_periods"] > 0 and srv.stats["holds"] > 0


# --- 8: a refused request does not advance the sequence ---
def test_retry_after_a_refusal_is_processed_anew():
    backend = FakeBackend()
    srv = server(backend)
    start(srv)
    bad = command(2, force=None, finger_forces=np.ones(2))  # 2 of 3 fingers
    assert ask(srv, A, **bad)["code"] == ErrorCode.MALFORMED
    assert ask(srv, A, **bad)["code"] == ErrorCode.MALFORMED  # not the reset's observation
    late = command(2, deadline=time.monotonic() - 1.0)
    assert ask(srv, A, **late)["code"] == ErrorCode.LATE
    assert ask(srv, A, **late)["code"] == ErrorCode.LATE
    reply = ask(srv, A, **command(2))
    assert reply["type"] == "observation" and reply["seq"] == 2 and reply["step"] == 1
    assert ask(srv, A, **command(2))["step"] == 1  # a true retry: the cached reply
    assert sum(c[0] == "step" for c in backend.calls) == 1
    srv.close()


# --- 9: exact types ---
def test_exact_types_on_v_seq_step_and_seed():
    srv = server()
    start(srv)
    for v in (True, 1.0, "1"):
        raw = msgpack.packb({"v": v, "type": "hello", "client": "t"})
        assert decode(srv.handle(A, raw))["code"] == ErrorCode.VERSION, v
    for field, value in (("seq", True), ("seq", 2.0), ("step", True), ("step", 0.0),
                         ("seq", -3)):  # fmt: skip
        assert ask(srv, A, **{**command(2), field: value})["code"] == ErrorCode.MALFORMED
    for seed in (-1, 2**32, True, 1.5):
        reply = ask(srv, A, type="reset", seq=3, seed=seed)
        assert reply["code"] == ErrorCode.MALFORMED, (seed, reply)
        assert srv.state == "running"  # the episode goes on
    assert ask(srv, A, **command(3))["type"] == "observation"
    assert srv.stats.get("internal", 0) == 0
    srv.close()


# --- 10: checksummed recordings, corruption reported as one line ---
def _recorded_session(directory: Path) -> Path:
    srv = server(SimBackend(mass=0.5), record_dir=str(directory))
    start(srv)
    for k in range(3):
        ask(srv, A, **command(k + 2, k))
    ask(srv, A, type="bye")
    srv.close()
    (path,) = directory.glob("*.msgpack")
    return path


def test_corrupted_recordings_give_one_line_errors_naming_the_record(tmp_path, capsys):
    path = _recorded_session(tmp_path / "rec")
    data = path.read_bytes()
    header, records = read_recording(path)
    bad = tmp_path / "bad.msgpack"
    rng = np.random.default_rng(0)
    offsets = sorted(set(rng.integers(0, len(data), 150).tolist()) | {0, 1, 2, len(data) - 1})
    undetected, tracebacks = [], 0
    for off in offsets:  # byte flips: every one detected (a checksum covers every byte)
        b = bytearray(data)
        b[off] ^= 1 << int(rng.integers(0, 8))
        bad.write_bytes(bytes(b))
        try:
            _, got = read_recording(bad)
        except RecordingError as e:
            assert "\n" not in str(e) and ("record " in str(e) or "not a recording" in str(e))
            continue
        except Exception:  # noqa: BLE001 - counted: the test wants none
            tracebacks += 1
            continue
        if len(got) != len(records) - 1:  # a damaged last record reads as a crash's cut
            undetected.append(off)
    for cut in rng.integers(1, len(data), 40).tolist():  # truncations: records before the cut
        bad.write_bytes(data[:cut])
        try:
            _, got = read_recording(bad)
            assert len(got) <= len(records)
        except RecordingError as e:
            assert "\n" not in str(e)
        except Exception:  # noqa: BLE001
            tracebacks += 1
    assert tracebacks == 0 and not undetected, undetected
    # the command line: exit 2 and one line, never a traceback
    for off in offsets[::15]:
        b = bytearray(data)
        b[off] ^= 0xFF
        bad.write_bytes(bytes(b))
        code = main(["replay", str(bad), "--address", "tcp://127.0.0.1:*", "--duration", "0.01"])
        out = capsys.readouterr()
        if code != 0:
            assert code == 2 and out.err.startswith("error: ") and out.err.count("\n") == 1
            assert "Traceback" not in out.err


def test_version_1_recordings_are_still_read(tmp_path):
    path = _recorded_session(tmp_path / "rec")
    header, records = read_recording(path)
    old = tmp_path / "v1.msgpack"
    with open(old, "wb") as fh:
        fh.write(msgpack.packb({**header, "recording": 1}, use_bin_type=True))
        for rec in records:
            fh.write(msgpack.packb({k: v for k, v in rec.items() if k != "message"},
                                   use_bin_type=True))  # fmt: skip
    assert len(read_recording(old)[1]) == len(records)
    assert len(ReplayBackend(old).episodes) == 1


# --- 11: the limit holds on the measured fingertip force ---
def test_measured_fingertip_force_stays_within_the_limit():
    limit, tolerance = 8.0, 1.0
    srv = server(SimBackend(mass=0.9), max_finger_force=limit, force_tolerance=tolerance)
    start(srv)
    peaks, limited = [], 0
    for k in range(30):  # F* 8 then 15: the thumb's share (1.5 F*) is far above the limit
        velocity = np.array([0, 0, 0.05 if k < 10 else 0.0, 0, 0, 0])
        reply = ask(srv, A, **command(k + 2, k, force=8.0 if k < 15 else 15.0,
                                      velocity=velocity))  # fmt: skip
        assert reply["type"] == "observation", reply
        peaks.append(float(np.nanmax(-reply["force"][:, 0, 0])))  # thumb: pad normal -x
        limited += reply["applied"]["limited"]
    assert max(peaks) <= limit + tolerance, max(peaks)  # before the limiter: 9.8-10.3 N
    assert limited > 0 and srv.stats["force_limited"] == limited
    assert srv.measured_force_violations == 0
    srv.close()


def test_replay_never_serves_forces_above_its_own_limit(tmp_path):
    rec = tmp_path / "rec"
    srv = server(SimBackend(mass=0.9), record_dir=str(rec), max_finger_force=15.0)
    start(srv)
    for k in range(4):
        ask(srv, A, **command(k + 2, k, force=10.0))  # thumb ~15 N
    srv.close()
    (path,) = rec.glob("*.msgpack")
    srv = server(ReplayBackend(path), max_finger_force=6.0)
    start(srv)
    for k in range(4):
        reply = ask(srv, A, **command(k + 2, k))
        assert reply["type"] == "observation"
        assert np.nanmax(-reply["force"][:, 0, 0]) <= 6.0 + 1e-9
    assert srv.stats["served_clipped"] > 0
    srv.close()


class LooseObjectBackend(FakeBackend):
    """The fuzz's violation, without physics: once the grasp breaks (from step ``breaks_at``),
    the hand's motion presses the loose object onto the thumb with ``load`` N whatever the
    thumb's target, as long as any finger still closes (targets above 0) or the hand
    accelerates; an open hand that does not accelerate lets it fall away. ``wedged``: the load
    stays even then (nothing the server commands lowers it)."""

    def __init__(self, load: float = 12.0, breaks_at: int = 2, wedged: bool = False):
        super().__init__()
        self.load, self.breaks_at, self.wedged = load, breaks_at, wedged
        self.steps = 0
        self.velocity = np.zeros(6)

    def step(self, velocity, grasp_force, finger_forces):
        targets = (grasp_force * np.array([1.5, 0.75, 0.75]) if finger_forces is None
                   else np.asarray(finger_forces, float))  # fmt: skip
        targets = np.minimum(targets, self.max_finger_force)
        accelerates = not np.allclose(velocity, self.velocity)
        self.velocity = np.array(velocity, dtype=float)
        self.calls.append(("step", self.velocity.copy(), grasp_force, finger_forces))
        self.steps += 1
        obs = self._obs(targets)
        pressed = self.wedged or targets.max() > 0 or accelerates
        if self.steps >= self.breaks_at and pressed:
            obs["force"][:, 0, 0] = -max(self.load, targets[0])  # the thumb carries the load
            obs["force"][:, 1:] = 0.0  # the fingers lost contact
        return obs


def _moving_commands(srv, n: int) -> list[dict]:
    """``n`` commands of a client that keeps accelerating at a legal F*."""
    replies = []
    for k in range(n):
        v = np.array([0.1 * (k % 3), 0.0, 0.05 * k, 0.5, 0.0, 0.0])
        replies.append(ask(srv, A, **command(k + 2, k, force=4.0, velocity=v)))
        if replies[-1]["type"] != "observation" or replies[-1]["status"]["state"] != "running":
            break
    return replies


def test_force_release_ends_a_loose_object_pressed_onto_a_fingertip():
    """The fuzz's violation (seed 11 of the stress in the closing note: the object slipped out,
    the middle finger lost contact, the hand's acceleration pressed it onto the thumb at 12 N
    with the thumb's target at 3.9 N): scaling the targets cannot lower it, so the period after
    one that ends above limit + tolerance opens the hand without accelerating."""
    backend = LooseObjectBackend(load=12.0)
    srv = server(backend, max_finger_force=8.0, force_tolerance=1.0)
    start(srv)
    replies = _moving_commands(srv, 6)
    released = [r["status"]["force_release"] for r in replies]
    assert released[:3] == [False, False, True], released  # step 2 ended at 12 N: release
    step = backend.calls[-len(replies) + 2]  # the release period as the backend saw it
    assert step[2] == 0.0 and np.array_equal(step[1], backend.calls[-len(replies) + 1][1])
    assert replies[2]["applied"]["force_scale"] == 0.0
    assert srv.measured_force_violations == 0  # a 10-sample run: one period, not longer
    assert srv.stats["force_releases"] >= 1 and srv.stats["force_limit_ends"] == 0
    srv.close()


def test_scaling_alone_let_the_loose_object_violate_the_limit(monkeypatch):
    """The same case with the release switched off (the limiter before the fix): the gain
    estimate climbs, the thumb's target falls, the measured force stays at 12 N."""
    backend = LooseObjectBackend(load=12.0)
    srv = server(backend, max_finger_force=8.0, force_tolerance=1.0)
    learn = srv._learn
    monkeypatch.setattr(srv, "_learn", lambda *a: learn(*a) and False)
    start(srv)
    _moving_commands(srv, 6)
    assert srv.measured_force_violations >= 1
    srv.close()


def test_a_wedged_object_ends_the_episode_with_the_hand_open():
    backend = LooseObjectBackend(load=12.0, wedged=True)
    srv = server(backend, max_finger_force=8.0, force_tolerance=1.0)
    start(srv)
    replies = _moving_commands(srv, 6)
    last = replies[-1]
    assert last["status"]["force_release"] and last["status"]["force_limit_end"], last["status"]
    assert last["status"]["lost"] and last["status"]["state"] == "ended"
    assert np.array_equal(last["applied"]["finger_forces"], np.zeros(3))  # left open
    assert srv.stats["force_limit_ends"] == 1
    refused = ask(srv, A, **command(len(replies) + 2, last["step"]))
    assert refused["type"] == "error" and refused["code"] == "not_running"
    srv.close()


# the episode of the fuzz-traffic violation (stress seed 11, period 1415 of 1417): the reset seed
# and the 7 commands (velocity, F* or per-finger targets) a client sent, at full precision
LOOSE_EPISODE_SEED = 2348789050
# fmt: off
LOOSE_EPISODE = [
    ([-0.03645000667069575, -0.019740064519206117, -0.16266172104795587, -0.03426939606130368,
      0.05926337828313952, 0.04404287503543338], None,
     [7.40368425281941, 19.7550169343773, 20.872493751317794]),
    ([-0.1388338264317697, 0.029464418809884187, -0.04846383678194624, -0.16303714756127452,
      -1.1304326493039492, 0.4143583904206187], 6.311917671409642, None),
    ([-0.05252738369403469, 0.09196393150325088, -0.04844120721890623, -0.23155122553044544,
      -1.0339154767760832, 0.8912806020083958], 4.519666474713574, None),
    ([-0.039190508342342424, 0.12229160192848673, -0.09029999765355448, 0.11452693737249964,
      -1.3132705413990984, 1.3389467022415182], 16.8380366098233, None),
    ([0.004650522849394878, -0.039082741137346944, 0.018818734325658962, -0.29023575541098356,
      -1.7804886541422698, 1.1246873470507834], 12.14590485310844, None),
    ([-0.00929847445185218, 0.03891251911958438, 0.03944332017718426, -0.6231740687331435,
      -1.929655777880892, 0.6824236620984849], None,
     [9.733169373930208, 33.016802134764895, -0.3030579719837627]),
    ([0.37530991117805124, 0.40930006894383664, 0.2295790354142474, 0.7792084601189875,
      -1.895520525767478, 0.7617250375740661], 21.49975295477262, None),
]
# fmt: on


def _play_loose_episode(release: bool, monkeypatch) -> tuple[HandServer, list[dict]]:
    srv = server(SimBackend(mass=0.9), max_finger_force=8.0, force_tolerance=1.0)
    if not release:  # the limiter before the fix: scaling only
        learn = srv._learn
        monkeypatch.setattr(srv, "_learn", lambda *a: learn(*a) and False)
    assert ask(srv, A, type="hello", client="t")["type"] == "welcome"
    reply = ask(srv, A, type="reset", seq=1, seed=LOOSE_EPISODE_SEED)
    replies = []
    for k, (velocity, grasp, fingers) in enumerate(LOOSE_EPISODE):
        reply = ask(srv, A, type="command", seq=k + 2, step=reply["step"], deadline=None,
                    velocity=np.array(velocity), grasp_force=grasp,
                    finger_forces=None if fingers is None else np.array(fingers))  # fmt: skip
        replies.append(reply)
    return srv, replies


def test_sim_loose_object_on_the_thumb_is_released_within_a_period(monkeypatch):
    """The violation the fuzz found, replayed on the sim: the middle finger loses contact, the
    thumb ends period 6 at 10.5 N (target 5.6 N); the client then accelerates the hand (0.4 m/s
    and 1.4 rad/s in one period) and the thumb, its target scaled to 3.9 N, measured 11-12.9 N
    for the whole period: 13 samples above 9 N. With the release it is back under 9 N after 3."""
    srv, replies = _play_loose_episode(False, monkeypatch)
    assert srv.measured_force_violations == 1 and replies[-1]["applied"]["force_scale"] > 0
    srv.close()
    srv, replies = _play_loose_episode(True, monkeypatch)
    assert [r["status"]["force_release"] for r in replies] == [False] * 6 + [True]
    assert replies[-1]["applied"]["force_scale"] == 0.0
    assert srv.measured_force_violations == 0 and srv.stats["force_releases"] == 1
    assert replies[-1]["status"]["lost"]  # the object was lost either way (slip 19 mm)
    srv.close()


def test_an_array_whose_dtype_is_a_list_is_malformed_not_a_crash():
    """Found by the fuzz (seed 3): a flipped byte turned a velocity's dtype into a list."""
    srv = server()
    start(srv)
    raw = msgpack.packb({"v": 1, "type": "command", "seq": 2, "step": 0, "deadline": None,
                         "velocity": {"nd": [["f8"], [6]], "b": bytes(48)}, "grasp_force": 1.0,
                         "finger_forces": None})  # fmt: skip
    reply = decode(srv.handle(A, raw))
    assert reply["type"] == "error" and reply["code"] == "malformed", reply
