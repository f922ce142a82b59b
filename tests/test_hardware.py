"""Hardware env: kinematics, protocol, equivalence with the sim env, faults, replay, the loop."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import mujoco
import numpy as np
import pytest
import torch
import zmq

from envs.hardware import HardwareClient, HardwareConnectionError, HardwareError, load_hand
from envs.hardware.env import HardwareHandEnv, SimServerProcess
from envs.hardware.protocol import ErrorCode, decode, encode
from envs.hardware.recording import episodes, read_recording
from envs.hardware.server import HandServer, ReplayBackend, ServerConfig, SimBackend
from envs.shadow_hand import make_env as make_sim_env

HOLD = torch.tensor([0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 6.0])  # lift at 5 cm/s, F* 6 N


@contextlib.contextmanager
def running(server: HandServer):
    """``server`` serving in a thread of this process until the block ends."""
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, kwargs={"stop": stop.is_set}, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        stop.set()
        thread.join(10)


@contextlib.contextmanager
def serving(backend=None, **cfg):
    """A hand server (``backend``, ``ServerConfig(**cfg)``) in a thread of this process."""
    cfg.setdefault("address", "tcp://127.0.0.1:*")
    with running(HandServer(backend or SimBackend(mass=0.5), ServerConfig(**cfg))) as server:
        yield server


def steps(env, n, action=HOLD):
    td = env.reset()
    out = []
    for _ in range(n):
        td = env.step(td.set("action", action.clone()))["next"]
        out.append(td.clone())
        if td["done"].item():
            break
    return out


def recording_of(directory: Path):
    (path,) = list(Path(directory).glob("*.msgpack"))
    return read_recording(path)


def observations(records):
    return [r["message"] for r in records if r.get("message", {}).get("type") == "observation"]


# --- kinematics ---
def _random_joints(model, rng):
    q = model.qpos0.copy()
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            lo, hi = model.jnt_range[j] if model.jnt_limited[j] else (-1.0, 1.0)
            q[model.jnt_qposadr[j]] = rng.uniform(lo, hi)
    return q


@pytest.mark.parametrize("hand", ["shadow", "four_finger"])
def test_fingertip_fk_matches_mujoco(hand):
    desc = load_hand(hand)
    kin = desc.kinematics()
    model = mujoco.MjModel.from_xml_string(desc.mjcf_text())
    data = mujoco.MjData(model)
    joints = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in desc.joints]
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, desc.root)
    tips = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in desc.fingertips]
    rng = np.random.default_rng(0)
    qs, bases, quats, want_p, want_r = [], [], [], [], []
    for _ in range(32):
        data.qpos[:] = _random_joints(model, rng)
        if hand == "shadow":  # move the base joints too: the root pose is then arbitrary
            data.qpos[:6] = rng.uniform(-0.3, 0.3, 6)
        mujoco.mj_kinematics(model, data)
        qs.append(data.qpos[[model.jnt_qposadr[j] for j in joints]].copy())
        bases.append(data.xpos[root].copy())
        quats.append(data.xquat[root].copy())
        want_p.append(data.xpos[tips].copy())
        want_r.append(data.xmat[tips].reshape(-1, 3, 3).copy())
    pos, rot = kin.fingertip_frames(
        torch.tensor(np.array(qs)), torch.tensor(np.array(bases)), torch.tensor(np.array(quats))
    )
    assert np.abs(pos.numpy() - np.array(want_p)).max() < 1e-6  # m
    assert np.abs(rot.numpy() - np.array(want_r)).max() < 1e-6


def test_point_jacobian_matches_mujoco():
    desc = load_hand("four_finger")
    kin = desc.kinematics()
    model = mujoco.MjModel.from_xml_string(desc.mjcf_text())
    data = mujoco.MjData(model)
    data.qpos[:] = _random_joints(model, np.random.default_rng(1))
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    loc = np.array([0.011, 0.002, 0.015])
    q = torch.tensor(data.qpos.copy()).unsqueeze(0)  # model order == description order here
    jac = kin.point_jacobian(q, torch.tensor(loc).expand(1, 4, 3))[0]
    for f, name in enumerate(desc.fingertips):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        point = data.xpos[body] + data.xmat[body].reshape(3, 3) @ loc
        jacp = np.zeros((3, model.nv))
        mujoco.mj_jac(model, data, jacp, None, point, body)
        assert np.abs(jac[f].numpy() - jacp).max() < 1e-6


def test_description_errors_name_the_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nmjcf: nothere.xml\nroot: palm\nfingertips: [a]\njoints: [b]\n")
    with pytest.raises(ValueError, match="'mjcf'"):
        load_hand(str(bad))
    with pytest.raises(ValueError, match="not found"):
        load_hand("no_such_hand")


# --- protocol ---
def test_protocol_round_trip_and_rejections():
    msg = {"type": "command", "seq": 3, "step": 2, "deadline": None,
           "velocity": np.arange(6.0), "grasp_force": 4.0, "finger_forces": None}  # fmt: skip
    out = decode(encode(msg))
    assert out["seq"] == 3 and np.array_equal(out["velocity"], np.arange(6.0))
    cases = {
        ErrorCode.MALFORMED: [b"\xc1garbage", encode({**msg, "velocity": np.arange(5.0)}),
                              encode({**msg, "velocity": np.full(6, np.nan)}),
                              encode({**msg, "seq": "3"}),
                              encode({**msg, "finger_forces": np.ones(3)})],
        ErrorCode.VERSION: [msgpack.packb({"v": 0, "type": "hello", "client": "x"})],
        ErrorCode.UNKNOWN_TYPE: [encode({"type": "launch"})],
        ErrorCode.TOO_LARGE: [b"\x00" * (2 << 20)],
    }  # fmt: skip
    for code, raws in cases.items():
        for raw in raws:
            with pytest.raises(Exception) as info:
                decode(raw)
            assert getattr(info.value, "code", None) == code, (code, info.value)


# --- equivalence with the direct sim env ---
def test_hardware_env_reproduces_the_sim_env():
    from torchrl.envs.utils import check_env_specs

    with serving(SimBackend(mass=0.5)) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5, seed=7)
        check_env_specs(env)
        sim = make_sim_env(mass=0.5, seed=7)
        env.set_seed(7)
        sim.set_seed(7)
        hw, ref = steps(env, 15), steps(sim, 15)
        env.close()
    assert len(hw) == len(ref) == 15
    for a, b in zip(hw, ref, strict=True):
        for key in ("force", "position"):
            err = (a["tactile", key].double() - b["tactile", key].double()).abs().max()
            assert err < 1e-5, (key, err)  # float32 rounding of N and m
        assert torch.equal(a["tactile", "time"], b["tactile", "time"])
        assert torch.equal(a["tactile", "contact"], b["tactile", "contact"])
        assert torch.allclose(a["privileged", "slip"], b["privileged", "slip"])
        assert torch.equal(a["done"], b["done"])


def test_wrong_hand_description_is_refused():
    with serving() as server:
        with pytest.raises(HardwareError, match="four_finger"):
            HardwareHandEnv(server.endpoint, hand="four_finger")


# --- safety and faults ---
def test_forces_are_clamped_to_the_limits(tmp_path):
    with serving(max_grasp_force=8.0, max_finger_force=6.0, record_dir=str(tmp_path)) as server:
        client = HardwareClient(server.endpoint)
        client.connect()
        client.reset(seed=0)
        for k, (grasp, fingers) in enumerate(
            [(50.0, None), (None, [30.0, -5.0, 100.0]), (7.9, None), (-3.0, None)]
        ):
            obs = client.command(k, np.zeros(6), grasp_force=grasp, finger_forces=fingers)
            assert obs["applied"]["finger_forces"].max() <= 6.0 + 1e-12
            assert obs["applied"]["clamped"] == (k != 2)
        client.close()
    _, records = recording_of(tmp_path)
    applied = np.array([m["applied"]["finger_forces"] for m in observations(records)])
    assert len(applied) == 5 and applied.max() <= 6.0 + 1e-12 and applied.min() >= 0


def test_retries_get_the_same_reply_and_old_seqs_are_refused():
    with serving() as server:
        client = HardwareClient(server.endpoint)
        client.connect()
        client.reset(seed=0)
        first = client.command(0, np.zeros(6), grasp_force=5.0)
        steps_done = server.stats["steps"]
        # the same seq again (a retry after a lost reply): the cached reply, no second period
        client._seq -= 1
        again = client.command(0, np.zeros(6), grasp_force=5.0)
        assert server.stats["steps"] == steps_done
        assert np.array_equal(again["force"], first["force"]) and again["seq"] == first["seq"]
        client._seq -= 2  # a lower, still valid (non-negative) seq
        with pytest.raises(HardwareError, match="not above") as info:
            client.command(1, np.zeros(6), grasp_force=5.0)
        assert info.value.code == ErrorCode.OUT_OF_ORDER
        client.close()


def test_fuzzed_malformed_messages_never_stop_the_server(tmp_path):
    rng = np.random.default_rng(0)
    valid = encode({"type": "command", "seq": 1, "step": 0, "deadline": None,
                    "velocity": np.zeros(6), "grasp_force": 3.0,
                    "finger_forces": None})  # fmt: skip
    with serving(record_dir=str(tmp_path)) as server:
        ctx = zmq.Context.instance()
        fuzz = ctx.socket(zmq.DEALER)
        fuzz.setsockopt(zmq.LINGER, 0)
        fuzz.connect(server.endpoint)
        codes = {}
        n = 10_000
        for i in range(n):
            kind = i % 5
            if kind == 0:  # random bytes
                raw = rng.bytes(int(rng.integers(0, 200)))
            elif kind == 1:  # a valid message with flipped bytes
                b = bytearray(valid)
                for j in rng.integers(0, len(b), 3):
                    b[j] = int(rng.integers(0, 256))
                raw = bytes(b)
            elif kind == 2:  # truncated
                raw = valid[: int(rng.integers(0, len(valid)))]
            elif kind == 3:  # wrong version or type or field types
                raw = msgpack.packb({"v": int(rng.integers(-3, 9)), "type": "command", "seq": "x"})
            else:  # well-formed, but no session / out of order
                raw = valid
            fuzz.send(raw)
            assert fuzz.poll(2000), f"no reply to fuzz message {i}"
            reply = decode(fuzz.recv())
            codes[reply.get("code")] = codes.get(reply.get("code"), 0) + 1
        fuzz.close()
        assert sum(codes.values()) == n and None not in codes, codes  # every one an error
        assert codes.get(ErrorCode.NO_SESSION, 0) >= n // 5
        # and it still serves a proper client
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5)
        assert len(steps(env, 3)) == 3
        env.close()
        assert server.stats["requests"] >= n
    header, records = recording_of(tmp_path)
    # a peer without a session leaves a few small records and a count, never its bytes
    from envs.hardware.recording import MAX_FOREIGN_RECORDS

    foreign = [r for r in records if r["dir"] == "in" and "error" in r]
    assert len(foreign) == MAX_FOREIGN_RECORDS and all("msg" not in r for r in foreign)
    assert records[-1]["dir"] == "summary" and records[-1]["foreign_messages"] == n


def test_server_killed_mid_trial_gives_a_clear_error_then_reconnects(tmp_path):
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    args = ["--mass", "0.5", "--record", str(tmp_path)]
    server = _start_server(address, args)
    env = HardwareHandEnv(address, hand="shadow", mass=0.5, timeout=0.5, retries=1)
    td = env.reset()
    for _ in range(5):
        td = env.step(td.set("action", HOLD.clone()))["next"]
    server.send_signal(signal.SIGKILL)
    server.wait()
    t0 = time.monotonic()
    with pytest.raises(HardwareConnectionError, match="no reply"):
        env.step(td.set("action", HOLD.clone()))
    assert time.monotonic() - t0 < 1.5  # 2 tries x 0.5 s, not a hang
    # the recording holds everything the dead server sent
    _, records = recording_of(tmp_path)
    assert len(observations(records)) == 6  # reset + 5 steps
    # a new server on the same address: the next reset opens a new session
    server = _start_server(address, ["--mass", "0.5"])
    try:
        assert len(steps(env, 3)) == 3
    finally:
        env.close()
        server.kill()
        server.wait()


CLIENT_SCRIPT = """
import sys, time, torch
from envs.hardware.env import HardwareHandEnv
env = HardwareHandEnv(sys.argv[1], hand="shadow", mass=0.5)
td = env.reset()
action = torch.tensor([0, 0, 0.05, 0, 0, 0, 6.0])
for k in range(1000):
    td = env.step(td.set("action", action.clone()))["next"]
    print(k, flush=True)
"""


def test_client_killed_mid_trial_server_goes_safe_and_keeps_serving(tmp_path):
    with serving(realtime=True, speed=4.0, grace=0.3, record_dir=str(tmp_path)) as server:
        client = subprocess.Popen(
            [sys.executable, "-c", CLIENT_SCRIPT, server.endpoint],
            stdout=subprocess.PIPE, text=True, env=_child_env(),
        )  # fmt: skip
        for _ in range(5):  # it is stepping
            client.stdout.readline()
        client.send_signal(signal.SIGKILL)
        client.wait()
        time.sleep(1.0)
        assert server.state == "safe" and server.stats["safe_periods"] > 0
        # (a generous command deadline: this test is about the safe state and the takeover, and
        # a loaded machine may take longer than the 0.3 s grace to turn a reply into a command)
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5, command_validity=5.0)
        assert len(steps(env, 3)) == 3  # a new client takes the hand over and runs
        env.close()
    _, records = recording_of(tmp_path)
    internal = [r["message"]["status"]["internal"] for r in records if r["dir"] == "internal"]
    assert "safe_state" in internal
    applied = np.array([m["applied"]["finger_forces"] for m in observations(records)])
    assert applied.max() <= ServerConfig().max_finger_force


@pytest.mark.parametrize("grace, survives", [(1.0, True), (0.2, False)])
def test_a_500ms_stall_holds_then_goes_safe(grace, survives):
    with serving(realtime=True, speed=4.0, grace=grace) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5)
        td = env.reset()
        for _ in range(3):
            td = env.step(td.set("action", HOLD.clone()))["next"]
        force_before = server._last_force.copy()
        time.sleep(0.5)
        if survives:
            td = env.step(td.set("action", HOLD.clone()))["next"]
            assert not td["done"].item()
            # held through the stall: every period of it ran as a hold, or, where this process
            # got no CPU in time, was dropped and counted (never caught up in a burst)
            ran = server.stats["holds"] + server.stats["dropped_periods"]
            assert server.stats["holds"] >= 1 and ran >= 0.5 / server.period - 3
            assert server.stats["safe_periods"] == 0
        else:
            with pytest.raises(HardwareError, match="safe state") as info:
                env.step(td.set("action", HOLD.clone()))
            assert info.value.code == ErrorCode.SAFE_STATE
            assert np.allclose(server._last_force, force_before)  # safe state "hold"
            assert len(steps(env, 2)) == 2  # a reset resumes
        env.close()


def test_replay_server_plays_a_recorded_session_back(tmp_path):
    with serving(SimBackend(mass=0.5), record_dir=str(tmp_path / "rec")) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5, seed=1)
        live = steps(env, 8)
        env.close()
    (path,) = (tmp_path / "rec").glob("*.msgpack")
    _, records = read_recording(path)
    # reset + 8 steps, and the safe-state period the bye mid-episode drove the hand into
    (episode,) = list(episodes(records))
    assert len(episode) == 10 and episode[-1]["status"]["internal"] == "bye"
    with serving(ReplayBackend(path)) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5)
        played = steps(env, 8)
        with pytest.raises(HardwareError, match="end_of_recording"):
            steps(env, 1)
        env.close()
    for a, b in zip(live, played, strict=True):
        assert torch.equal(a["tactile", "force"], b["tactile", "force"])
        assert torch.equal(a["tactile", "position"], b["tactile", "position"])


def test_truncated_recording_reads_up_to_the_cut(tmp_path):
    with serving(record_dir=str(tmp_path)) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5)
        steps(env, 4)
        env.close()
    (path,) = tmp_path.glob("*.msgpack")
    full = len(read_recording(path)[1])
    data = path.read_bytes()
    path.write_bytes(data[:-7])  # a writer killed mid-record
    assert len(read_recording(path)[1]) == full - 1


class DroppingSensor:
    """A backend whose second fingertip sensor drops out (NaN) for two samples of every period."""

    def __init__(self, backend):
        self.inner = backend
        for k in ("description", "timing", "privileged"):
            setattr(self, k, getattr(backend, k))

    def reset(self, seed):
        return self.inner.reset(seed)

    def step(self, *args):
        obs = self.inner.step(*args)
        obs["force"][3:5, 1] = np.nan
        obs["location"][3:5, 1] = np.nan
        return obs


def test_a_sensor_dropout_reaches_the_energy_transform_flagged_never_as_nan():
    from torchrl.envs import TransformedEnv

    from torchrl_energy.transforms import EnergyAbstraction

    with serving(DroppingSensor(SimBackend(mass=0.5))) as server:
        env = TransformedEnv(
            HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5), EnergyAbstraction()
        )
        out = steps(env, 6)
        env.close()
    assert len(out) == 6
    assert torch.isnan(out[-1]["tactile", "force"][3:5, 1]).all()  # passed on as measured
    for td in out:
        for key in td["energy"].keys(True, True):
            if td["energy", key].is_floating_point():
                assert torch.isfinite(td["energy", key]).all(), key
    # the window with the dropout is flagged and not used for a mass estimate
    assert all(td["energy", "fault"].all() and not td["energy", "valid"].any() for td in out)


# --- the learning loop through env=hardware_sim ---
def test_learning_loop_through_the_hardware_env_matches_the_sim(tmp_path):
    from torchrl_energy.config import load_config
    from torchrl_energy.loop import _clip_states, train
    from torchrl_energy.models import FourierGaussianModel

    tiny = ["task.duration=2.0", "loop.trials=2", "model.num_features=32",
            "model.iterations=10", "log.rerun=false", "log.plots=false",
            f"out_dir={tmp_path}"]  # fmt: skip
    cfg_hw = load_config([*tiny, "env=hardware_sim", "run_name=hw"])
    hw = train(cfg_hw, echo=lambda *_: None)
    sim = train(load_config([*tiny, "run_name=sim"]), echo=lambda *_: None)
    assert len(hw) == len(sim) == 2
    # the random trial sees the same physics: equal to float32 rounding
    assert hw[0]["grasp_duration"] == sim[0]["grasp_duration"]
    assert abs(hw[0]["mean_force"] - sim[0]["mean_force"]) < 1e-3
    assert abs(hw[0]["mass_estimate_final"] - sim[0]["mass_estimate_final"]) < 1e-3
    # ... and its data teach the same model: fitted on each path's first trial, the two predict
    # the same next states (the data differ by ~1e-7: float32 transport, FK contact points)
    data = {}
    for name in ("hw", "sim"):
        stored = torch.load(tmp_path / name / "checkpoint.pt", weights_only=False)["data"]
        data[name] = stored[: int(round(hw[0]["duration"] / cfg_hw.task.control_period))]
    assert (data["hw"]["energy", "state"] - data["sim"]["energy", "state"]).abs().max() < 1e-5
    preds = []
    for name in ("hw", "sim"):
        model = FourierGaussianModel(state_dim=10, num_features=32, seed=cfg_hw.seed)
        model.fit(_clip_states(data[name], cfg_hw.model.clip_quantile), iterations=10,
                  lr=cfg_hw.model.learning_rate)  # fmt: skip
        preds.append(model.predict(data["sim"]["energy", "state"], data["sim"]["action"]))
    for a, b in zip(preds[0], preds[1], strict=True):
        assert torch.allclose(a, b, rtol=1e-3, atol=1e-6)
    # The learned trial: both hold and estimate the same mass. Their forces are not compared:
    # with 20 points of data the planner's cost is flat in F*, so CEM's elite ranking and
    # Adam's first, sign-like steps turn those 1e-7 state differences into forces at opposite
    # rate limits (measured: 7.27 vs 9.77 N at the second learned step; trial means 11.1 vs 12.3
    # N with the gradient planner, 11.6 vs 13.5 N with CEM).
    assert hw[1]["policy"] == sim[1]["policy"] == "learned"
    assert hw[1]["grasp_duration"] == sim[1]["grasp_duration"] == 2.0
    assert abs(hw[1]["mass_estimate_final"] - sim[1]["mass_estimate_final"]) < 0.02


def test_train_killed_server_exits_with_a_resume_hint_and_resumes(tmp_path):
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    server = _start_server(address, ["--mass", "0.9"])
    args = [sys.executable, "-m", "torchrl_energy.cli", "train", "env=hardware",
            f"env.kwargs.address={address}", "env.kwargs.timeout=0.5", "env.kwargs.retries=1",
            "env.kwargs.reset_timeout=1.0",
            "task.duration=10.0", "loop.trials=4", "loop.random_hold=0.3",
            "model.num_features=32", "model.iterations=10", "planner.candidates=16",
            "planner.iterations=2", "log.rerun=false", f"out_dir={tmp_path}",
            "run_name=hw"]  # fmt: skip
    train = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=_child_env())  # fmt: skip
    metrics = tmp_path / "hw" / "metrics.jsonl"
    deadline = time.monotonic() + 120
    while not (metrics.exists() and metrics.read_text().count("\n") >= 1):
        assert time.monotonic() < deadline, "no trial finished in 120 s"
        assert train.poll() is None, train.communicate()
        time.sleep(0.05)
    server.send_signal(signal.SIGKILL)
    server.wait()
    _, err = train.communicate(timeout=60)
    assert train.returncode == 3, err
    assert "resume=" in err and "no reply" in err
    done = metrics.read_text().count("\n")
    assert 1 <= done < 4
    server = _start_server(address, ["--mass", "0.9"])
    try:
        resumed = subprocess.run([*args[:4], f"resume={tmp_path / 'hw'}"], capture_output=True,
                                 text=True, env=_child_env(), timeout=300)  # fmt: skip
    finally:
        server.kill()
        server.wait()
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert metrics.read_text().count("\n") == 4


# --- helpers ---
def _child_env():
    root = str(Path(__file__).resolve().parents[1])
    return dict(os.environ, PYTHONPATH=root, MUJOCO_GL="disable", OMP_NUM_THREADS="1")


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_server(address: str, args: list[str]) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "envs.hardware.server", "sim", "--address", address, *args],
        stdout=subprocess.PIPE, text=True, env=_child_env(),
    )  # fmt: skip
    line = proc.stdout.readline()
    assert "serving" in line, line
    return proc


def test_spawned_sim_server_stops_with_the_env():
    from envs.hardware.env import make_env

    env = make_env(mass=0.5, spawn="sim")
    proc = env.server_process
    assert isinstance(proc, SimServerProcess) and proc.proc.poll() is None
    assert len(steps(env, 2)) == 2
    env.close()
    assert proc.proc.wait(10) is not None


def test_spawned_sim_server_applies_the_whole_force_range_as_the_sim_env():
    """At F* = 14 N the thumb's target is 21 N: a spawned server's finger limit must not scale it
    down (under the server's default 15 N limit the thumb measured 15.1 N, the sim's 21.4 N)."""
    from tensordict.nn import TensorDictSequential

    from envs.hardware.env import make_env
    from torchrl_energy.baselines import FixedForce
    from torchrl_energy.motion import MotionPolicy, NominalMotion

    policy = TensorDictSequential(MotionPolicy(NominalMotion("z_lift"), 0.1), FixedForce(14.0))
    forces = []
    for env in (make_sim_env(mass=0.9, duration=1.0, seed=0),
                make_env(mass=0.9, duration=1.0, seed=0, spawn="sim")):  # fmt: skip
        td = env.rollout(10, policy, break_when_any_done=True)
        forces.append(td["next", "tactile", "force"].norm(dim=-1)[3:].mean((0, 1)))
        env.close()
    assert forces[0][0] > 20.0  # the thumb carries 1.5 F*
    torch.testing.assert_close(forces[1], forces[0], rtol=1e-3, atol=1e-3)
