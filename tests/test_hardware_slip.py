"""The slip velocity on the hardware path: protocol version 2 (and version 1 beside it), the sim
server with taxel arrays, the hardware env, recording and replay, the spawned server."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
import torch
from test_hardware import serving, steps

from envs.hardware import HardwareClient, HardwareError
from envs.hardware.env import HardwareHandEnv
from envs.hardware.env import make_env as make_hardware_env
from envs.hardware.protocol import (
    PROTOCOL_VERSION,
    ErrorCode,
    ProtocolError,
    decode,
    encode,
    peek_version,
)
from envs.hardware.recording import episodes, read_recording
from envs.hardware.server import HandServer, ReplayBackend, SimBackend
from envs.shadow_hand import make_env as make_sim_env

SLIP = ("tactile", "slip_velocity")


def _observation(**extra) -> dict:
    w, f, j = 2, 3, 22
    return {"type": "observation", "seq": 1, "step": 0, "stamp": 0.0, "time": np.zeros(w),
            "force": np.zeros((w, f, 3)), "location": np.zeros((w, f, 3)),
            "contact": np.ones((w, f), bool), "qpos": np.zeros((w, j)),
            "qvel": np.zeros((w, j)), "base_position": np.zeros((w, 3)),
            "base_quaternion": np.tile([1.0, 0, 0, 0], (w, 1)), "applied": {},
            "status": {}, "privileged": None, **extra}  # fmt: skip


def test_protocol_version_2_adds_the_slip_and_still_speaks_version_1():
    assert PROTOCOL_VERSION == 2
    slip = np.full((2, 3, 3), 0.01)
    slip[0, 1] = np.nan  # a dropped-out sensor, as for force
    v2 = decode(encode(_observation(slip=slip)))
    assert v2["v"] == 2 and np.array_equal(v2["slip"], slip, equal_nan=True)
    assert decode(encode(_observation()))["slip"] is None  # optional
    # version 1: encoded without the field, decoded without it (an old peer's message)
    raw = encode(_observation(slip=slip), version=1)
    assert "slip" not in msgpack.unpackb(raw, raw=False)
    v1 = decode(raw)
    assert v1["v"] == 1 and "slip" not in v1
    with pytest.raises(ProtocolError) as info:  # shapes are checked like force's
        decode(encode(_observation(slip=np.zeros((2, 3, 2)))))
    assert info.value.code == ErrorCode.MALFORMED
    for v in (0, 3, True, 2.0):
        with pytest.raises(ProtocolError) as info:
            decode(msgpack.packb({"v": v, "type": "hello", "client": "x"}))
        assert info.value.code == ErrorCode.VERSION and "1 and 2" in info.value.message
    assert peek_version(encode({"type": "bye"}, 1)) == 1
    assert peek_version(encode({"type": "bye"})) == 2
    assert peek_version(msgpack.packb({"v": 7, "type": "bye"})) == 1 == peek_version(b"\xc1")


def test_hardware_env_emits_the_sim_taxel_slip_like_the_direct_env():
    """The sim server with taxel arrays and a realistic sensor model: the hardware env emits the
    direct env's slip velocity (the same noise draws, the same fingertip rotations)."""
    from torchrl.envs.utils import check_env_specs

    with serving(SimBackend(mass=0.5, taxels=True, sensor="realistic")) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5, seed=7, taxels=True)
        assert env.client.version == 2 and env.sensors == ("slip",) and env.has_slip
        check_env_specs(env)
        sim = make_sim_env(mass=0.5, seed=7, taxels=True, sensor="realistic")
        env.set_seed(7)
        sim.set_seed(7)
        hw, ref = steps(env, 6), steps(sim, 6)
        env.close()
    assert env.observation_spec[SLIP].shape == (env.window, env.n_fingers, 3)
    for a, b in zip(hw, ref, strict=True):
        err = (a[SLIP].double() - b[SLIP].double()).abs().max()
        assert err < 1e-6, err  # float32 rounding of m/s
        assert (a["tactile", "force"] - b["tactile", "force"]).abs().max() < 1e-5
        assert torch.equal(a["tactile", "contact"], b["tactile", "contact"])
    assert any(a[SLIP].abs().max() > 0 for a in hw)


def test_no_truth_taxel_server_still_sends_the_slip():
    with serving(SimBackend(mass=0.5, taxels=True, no_truth=True)) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow", seed=1)
        out = steps(env, 2)
        env.close()
    assert "privileged" not in out[-1].keys() and out[-1][SLIP].isfinite().all()


def test_version_1_client_gets_no_slip_and_a_server_without_taxels_none():
    with serving(SimBackend(mass=0.5, taxels=True)) as server:
        client = HardwareClient(server.endpoint, version=1)
        welcome = client.connect()
        obs = client.reset(0)
        obs = client.command(0, np.zeros(6), grasp_force=6.0)
        client.close()
    assert welcome["v"] == 1 and "sensors" not in welcome
    assert obs["v"] == 1 and "slip" not in obs and obs["force"].shape == (10, 3, 3)
    with serving(SimBackend(mass=0.5)) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow")
        assert env.sensors == () and not env.has_slip
        assert SLIP not in env.observation_spec.keys(True, True)
        env.close()
        with pytest.raises(HardwareError, match="env.kwargs.taxels: the hand at .* sends no slip"):
            HardwareHandEnv(server.endpoint, hand="shadow", taxels=True)


class VersionOneServer(HandServer):
    """A server of the earlier protocol: refuses anything but version 1 with ``version``, in
    version 1; speaks version 1 (no sensors, no slip) to what it accepts."""

    def handle(self, peer: bytes, raw: bytes) -> bytes:
        if peek_version(raw) != 1:
            return encode({"type": "error", "code": ErrorCode.VERSION, "ref": None,
                           "message": "protocol version 2, this side speaks 1"}, 1)  # fmt: skip
        return super().handle(peer, raw)


def test_new_client_falls_back_to_version_1_on_an_old_server():
    import contextlib

    from test_hardware import running

    from envs.hardware.server import ServerConfig

    @contextlib.contextmanager
    def old_server():
        cfg = ServerConfig(address="tcp://127.0.0.1:*")
        with running(VersionOneServer(SimBackend(mass=0.5, taxels=True), cfg)) as server:
            yield server

    with old_server() as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5, seed=2)
        assert env.client.version == 1 and not env.has_slip
        out = steps(env, 3)
        env.close()
        assert len(out) == 3 and SLIP not in out[-1].keys(True, True)
        with pytest.raises(HardwareError, match="sends no slip velocity .* protocol version 1"):
            HardwareHandEnv(server.endpoint, hand="shadow", taxels=True)


def test_recording_and_replay_carry_the_slip(tmp_path):
    with serving(SimBackend(mass=0.5, taxels=True), record_dir=str(tmp_path / "rec")) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5, seed=1)
        live = steps(env, 6)
        env.close()
    (path,) = (tmp_path / "rec").glob("*.msgpack")
    header, records = read_recording(path)
    assert header["sensors"] == ["slip"]
    (episode,) = list(episodes(records))
    assert all(msg["v"] == 2 and msg["slip"].shape == (10, 3, 3) for msg in episode)
    backend = ReplayBackend(path)
    assert backend.sensors == ["slip"]
    with serving(backend) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5, taxels=True)
        played = steps(env, 6)
        env.close()
    for a, b in zip(live, played, strict=True):
        assert torch.equal(a[SLIP], b[SLIP])
        assert torch.equal(a["tactile", "force"], b["tactile", "force"])


def test_a_version_1_session_is_recorded_and_replayed_without_the_slip(tmp_path):
    with serving(SimBackend(mass=0.5, taxels=True), record_dir=str(tmp_path)) as server:
        client = HardwareClient(server.endpoint, version=1)
        client.connect()
        client.reset(0)
        for k in range(3):
            client.command(k, np.zeros(6), grasp_force=6.0)
        client.close()
    (path,) = tmp_path.glob("*.msgpack")
    _, records = read_recording(path)
    assert all(msg["v"] == 1 for ep in episodes(records) for msg in ep)
    backend = ReplayBackend(path)
    assert backend.sensors == []
    with serving(backend) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow")
        assert not env.has_slip
        assert len(steps(env, 3)) == 3
        env.close()


def test_spawned_sim_server_with_taxels():
    env = make_hardware_env(mass=0.5, spawn="sim", taxels=True, timeout=10.0, reset_timeout=60.0)
    try:
        assert env.has_slip and SLIP in env.observation_spec.keys(True, True)
        out = steps(env, 2)
        assert out[-1][SLIP].shape == (env.window, env.n_fingers, 3)
    finally:
        env.close()
    with pytest.raises(ValueError, match="env.kwargs.taxels must be true or false"):
        make_hardware_env(spawn="sim", taxels={"pitch": 0.002})


class MalformedSlipBackend(SimBackend):
    """A taxel sim hand whose observations carry a wrong-shaped field: one sample of slip, or
    of contact location, where the window has ten."""

    def __init__(self, field: str, **kwargs):
        super().__init__(**kwargs)
        self.field = field

    def step(self, velocity, grasp_force, finger_forces) -> dict:
        out = super().step(velocity, grasp_force, finger_forces)
        out[self.field] = np.asarray(out[self.field])[:1]  # [1, F, 3] would broadcast
        return out


@pytest.mark.parametrize("field", ["slip", "location"])
def test_a_slip_or_location_not_shaped_like_the_window_is_malformed(field):
    with serving(MalformedSlipBackend(field, mass=0.5, taxels=True)) as server:
        env = HardwareHandEnv(server.endpoint, hand="shadow", mass=0.5, taxels=True)
        td = env.reset()
        with pytest.raises(HardwareError) as info:
            env.step(td.set("action", torch.tensor([0.0] * 6 + [6.0])))
        env.close()
    assert info.value.code == "malformed"
    assert f"observation.{field} has shape (1, 3, 3), expected (W, F, 3) = (10, 3, 3)" in str(
        info.value
    )


@pytest.mark.parametrize("required", [True, False])
def test_a_server_back_without_the_slip_is_refused_until_it_sends_it_again(required):
    """The hand's server restarts (SessionLost at the next reset) without its taxel arrays, then
    as a version-1 server: where the env requires the slip velocity (``taxels=True``) or only
    emitted it so far (its specs promise it), the reset is refused naming env.kwargs.taxels, not
    run with NaN slip; once the server sends it again, the env runs on."""
    from test_hardware import _free_port, running

    from envs.hardware.server import ServerConfig

    address = f"tcp://127.0.0.1:{_free_port()}"

    def on(backend, server=HandServer):
        return running(server(backend, ServerConfig(address=address)))

    with on(SimBackend(mass=0.5, taxels=True)):
        env = HardwareHandEnv(address, hand="shadow", mass=0.5, taxels=required, seed=3)
        assert env.has_slip and len(steps(env, 2)) == 2
    try:
        with on(SimBackend(mass=0.5)):  # no --taxels
            for _ in range(2):  # and again at the next reset: no episode without the slip
                with pytest.raises(HardwareError, match=r"env\.kwargs\.taxels: .*new session "
                                   r"without the slip velocity .*announces \[\], protocol "
                                   r"version 2") as info:  # fmt: skip
                    env.reset()
                assert info.value.code == "taxels"
        with on(SimBackend(mass=0.5, taxels=True), VersionOneServer):
            with pytest.raises(HardwareError, match=r"env\.kwargs\.taxels: .*protocol version 1"):
                env.reset()
        with on(SimBackend(mass=0.5, taxels=True)):  # back with its arrays
            out = steps(env, 2)
            assert len(out) == 2 and all(td[SLIP].isfinite().all() for td in out)
            assert env.client.version == 2
    finally:
        env.close()
