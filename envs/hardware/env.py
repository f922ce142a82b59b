"""A real (or served) hand as a TorchRL env with the simulated env's keys and specs.

``HardwareHandEnv`` speaks the hand protocol (``PROTOCOL.md``) to a hand server and emits what
``envs.shadow_hand.ShadowHandGraspEnv`` emits, so every transform, model, planner and recipe runs
unchanged:

* ``("tactile", "force")`` / ``("tactile", "position")`` [W, F, 3]: the fingertip sensors'
  readings (fingertip frame) turned into world frame with the fingertip poses from
  :class:`torchrl_energy.kinematics.HandKinematics` (forward kinematics of the reported joint
  positions, on the reported base pose); ``("tactile", "contact")`` [W, F]; ``("tactile",
  "time")`` [W] s since the grasp was acquired;
* ``("tactile", "slip_velocity")`` [W, F, 3] (m/s, world) when the server announces ``slip`` in
  its ``welcome`` (a hand with taxel arrays, protocol version 2): the reported slip velocity
  (fingertip frame) turned into world frame with the same fingertip rotations as the force;
* ``("proprio", "qpos")`` [J]: the joint positions of the last sample;
* ``("privileged", ...)``: only the ground-truth keys the server announces in its ``welcome``
  (a simulator all of them; a real hand usually none), plus ``mass`` when the ``mass`` argument
  gives the weighed object (evaluation only) and ``grasp_duration`` (counted here) whenever any
  is present. A server with no ground truth and no ``mass`` gives no ``"privileged"`` entry at
  all: the learning loop, its metrics and ``eval`` run on tactile and proprioceptive keys alone.

``terminated`` when the server reports the object lost or fewer than two fingertips touch for a
whole period; ``truncated`` at ``duration``. Faults raise: :class:`HardwareConnectionError` when
the server does not answer (after retries) or restarted, :class:`HardwareError` for a refused
command (the watchdog's safe state, a late command); the next ``reset`` starts afresh.

``make_env(spawn="sim", ...)`` starts a sim server on a free loopback port as a child process
(stopped with the env): one command for a loopback run, ``torchrl-energy train env=hardware_sim``.
"""

from __future__ import annotations

import atexit
import math
import os
import subprocess
import sys
import threading

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from envs.hardware.client import (
    HardwareClient,
    HardwareConnectionError,
    HardwareError,
    SessionLost,
)
from envs.hardware.hands import load_hand
from envs.specs import PRIVILEGED_SHAPES, done_flags, grasp_env_specs
from torchrl_energy.motion import NominalMotion

__all__ = ["HardwareHandEnv", "SimServerProcess", "make_env"]

# a spawned sim server's per-fingertip force limit, N: twice the thumb's largest target (1.5 x the
# 15 N of F*'s bound), so the limiter never binds where the direct sim env has no limit
SPAWNED_MAX_FINGER_FORCE = 45.0


class HardwareHandEnv(EnvBase):
    """A hand behind a hand server, batch size () (see the module docstring).

    Args:
        address: the server's endpoint.
        hand: hand description (name or YAML path); must be the one the server serves.
        mass: the object's known mass (kg), reported as ``("privileged", "mass")`` when the
            server does not measure it; evaluation only, the method never sees it.
        motion: the trial's nominal motion (carried as ``env.motion``, as the sim env does).
        duration: episode length, s (``truncated`` after it).
        seed: sent with the next reset (a simulator seeds itself; a real hand ignores it).
        timeout, reset_timeout, retries: client timeouts (s) and resends.
        command_validity: a command must reach the server within this many seconds of the
            observation it answers (its ``deadline``); default: the server's grace on a real-time
            server, no deadline on a lock-step one.
        token: the server's owner token (``env.kwargs.token``; default
            ``$TORCHRL_ENERGY_HAND_TOKEN``), sent in ``hello``.
        takeover: replace a session another client still owns (the hand goes to its safe
            state first); off: a busy hand is refused.
        taxels: require the hand to send the fingertips' slip velocity (its ``welcome``
            announces ``slip``): refused otherwise. Either way the env emits
            ``("tactile", "slip_velocity")`` exactly when the hand sends it. A server that
            restarts (a new session at the next reset) without the slip velocity, where the env
            requires or already emitted it, is refused at that reset and every one after until
            it sends it again (``HardwareError`` naming ``env.kwargs.taxels``).
    """

    batch_locked = True

    def __init__(
        self,
        address: str = "tcp://127.0.0.1:5555",
        hand: str = "shadow",
        mass: float | None = None,
        motion: str | NominalMotion = "z_lift",
        duration: float = 25.0,
        seed: int | None = None,
        timeout: float = 2.0,
        reset_timeout: float = 30.0,
        retries: int = 2,
        command_validity: float | None = None,
        token: str | None = None,
        takeover: bool = False,
        dtype: torch.dtype = torch.float32,
        device: str | torch.device = "cpu",
        taxels: bool = False,
    ):
        super().__init__(device=device, batch_size=torch.Size([]))
        self.description = load_hand(hand)
        self.kinematics = self.description.kinematics()
        self.motion = motion if isinstance(motion, NominalMotion) else NominalMotion(motion)
        self.duration = float(duration)
        self.known_mass = mass
        self.dtype = dtype
        self.client = HardwareClient(
            address, timeout, reset_timeout, retries, token=token, takeover=takeover
        )
        welcome = self.client.connect()
        self._check_welcome(welcome)
        self.taxels = bool(taxels)
        self.sensors = tuple(str(k) for k in welcome.get("sensors") or ())
        self.has_slip = "slip" in self.sensors
        if taxels and not self.has_slip:
            self.client.close()
            raise HardwareError(
                "taxels",
                f"env.kwargs.taxels: the hand at {self.client.address} sends no slip velocity "
                f"(its welcome announces {list(self.sensors)}, protocol version "
                f"{self.client.version}): a hand with taxel arrays, a sim server with --taxels, "
                "or taxels=false",
            )
        timing = welcome["timing"]
        self.window = int(timing["window"])
        self.control_period = float(timing["control_period"])
        self.n_fingers = self.description.num_fingers
        self.realtime = bool(welcome["mode"]["realtime"])
        grace = float(welcome["mode"]["grace"])
        self.command_validity = command_validity or (grace if self.realtime else None)
        self._seed = seed
        self._refused_session = False
        self._steps = 0
        self._held_time = 0.0
        self._stamp = 0.0
        served = [k for k in PRIVILEGED_SHAPES if k in set(welcome.get("privileged") or [])]
        if mass is not None and "mass" not in served:
            served.append("mass")
        self.privileged_keys = tuple(served)
        self._make_specs(welcome["limits"])

    def _check_welcome(self, welcome: dict) -> None:
        served = welcome["hand"]
        if served.get("digest") != self.description.digest():
            raise HardwareError(
                "hand",
                f"the server at {self.client.address} serves hand {served.get('name')!r} "
                f"(digest {served.get('digest')}), this env was configured for "
                f"{self.description.name!r} ({self.description.digest()}): pass the server's "
                "hand description (hand=...)",
            )

    def _new_session(self) -> None:
        """Open a new session (``hello``) and check it against the env's (:meth:`_check_session`);
        a refused one is refused again at every reset until the hand's server sends what the
        env needs."""
        self._refused_session = True
        self._check_session(self.client.connect())
        self._refused_session = False

    def _check_session(self, welcome: dict) -> None:
        """A new session's ``welcome`` (the server restarted) against the one the env was built
        on: the same hand, and the slip velocity still sent wherever the env requires it
        (``taxels``) or its specs promise it (it emitted the slip before)."""
        self._check_welcome(welcome)
        sensors = tuple(str(k) for k in welcome.get("sensors") or ())
        if self.has_slip and "slip" not in sensors:
            why = (
                "env.kwargs.taxels requires it"
                if self.taxels
                else "the env emitted ('tactile', 'slip_velocity') in this run and its specs "
                "promise it"
            )
            raise HardwareError(
                "taxels",
                f"env.kwargs.taxels: the hand at {self.client.address} came back in a new "
                f"session without the slip velocity (its welcome announces {list(sensors)}, "
                f"protocol version {self.client.version}; the session before announced "
                f"{list(self.sensors)}) and {why}: restart the hand's server with its taxel "
                "arrays (a sim server with --taxels, protocol version 2), or build a new env",
            )

    def _make_specs(self, limits: dict) -> None:
        specs = grasp_env_specs(
            self.window, self.n_fingers, self.description.num_joints,
            limits["max_linear_velocity"], limits["max_angular_velocity"],
            limits["max_grasp_force"], self.dtype, privileged=self.privileged_keys,
            slip=self.has_slip,
        )  # fmt: skip
        for name, spec in specs.items():
            setattr(self, name, spec)

    # --- EnvBase API ---
    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        seed, self._seed = self._seed, None  # seeds the server once, as set_seed seeds a sim
        try:
            if self._refused_session:  # the last new session was refused: try another
                self._new_session()
            try:
                obs = self.client.reset(seed)
            except SessionLost:
                self._new_session()  # the server restarted: a new session
                obs = self.client.reset(seed)
        except HardwareError:
            self._seed = seed  # not used: the next reset sends it
            raise
        self._steps = 0
        self._held_time = 0.0
        out = self._observation(obs)
        out.update(done_flags(False, False, self.device))
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = tensordict.get("action").detach().to("cpu", torch.float64).numpy().reshape(-1)
        if a.shape != (7,) or not np.isfinite(a).all():
            raise ValueError(
                f"action must be 7 finite numbers [v (3), omega (3), F* (1)], got {a.tolist()}; "
                "check the policy writing 'action'"
            )
        spec = self.action_spec.space
        a = np.clip(a, spec.low.double().numpy(), spec.high.double().numpy())
        deadline = self._stamp + self.command_validity if self.command_validity else None
        obs = self.client.command(self._steps, a[:6], grasp_force=a[6], deadline=deadline)
        self.last_observation = obs
        self._steps += 1
        contact = np.asarray(obs["contact"], dtype=bool)
        lost = bool(obs["status"]["lost"]) or bool((contact.sum(-1) < 2).all())
        if not lost:
            self._held_time = self._steps * self.control_period
        truncated = not lost and self._steps * self.control_period >= self.duration - 1e-9
        out = self._observation(obs)
        out.set("reward", torch.zeros(1, dtype=self.dtype, device=self.device))
        out.update(done_flags(lost, truncated, self.device))
        return out

    # --- helpers ---
    def _observation(self, obs: dict) -> TensorDict:
        w, f = self.window, self.n_fingers
        got = tuple(obs["force"].shape[:2])
        if got != (w, f) or obs["qpos"].shape != (w, self.description.num_joints):
            raise HardwareError(
                "malformed",
                f"observation window {got} / joints {obs['qpos'].shape} do not match the "
                f"announced window {w} x {f} fingers x {self.description.num_joints} joints",
            )
        for name in ("force", "location", "slip"):
            value = obs.get(name)
            if value is not None and np.shape(value) != (w, f, 3):
                raise HardwareError(
                    "malformed",
                    f"observation.{name} has shape {tuple(np.shape(value))}, expected "
                    f"(W, F, 3) = {(w, f, 3)} (the announced window x fingers x 3)",
                )
        self._stamp = float(obs["stamp"])

        def d64(x):
            return torch.as_tensor(np.asarray(x), dtype=torch.float64)

        slip = None
        if not self.has_slip:
            force, position = self.kinematics.to_world(
                d64(obs["qpos"]), d64(obs["force"]), d64(obs["location"]),
                d64(obs["base_position"]), d64(obs["base_quaternion"]),
            )  # fmt: skip
        else:
            # to_world's products, with the same fingertip rotations for the slip velocity
            kin = self.kinematics
            pos, rot = kin.fingertip_frames(
                d64(obs["qpos"]), d64(obs["base_position"]), d64(obs["base_quaternion"])
            )

            def rotate(x):
                return (rot @ x.to(kin.dtype).unsqueeze(-1)).squeeze(-1)

            force = rotate(d64(obs["force"]))
            position = pos + rotate(d64(obs["location"]))
            # an announced field missing from one observation (a dropped sensor): NaN
            local = obs.get("slip")
            local = np.full((w, f, 3), np.nan) if local is None else np.asarray(local, float)
            slip = rotate(d64(local))

        def t(x):
            return torch.as_tensor(x, device=self.device).to(self.dtype)

        served = obs.get("privileged") or {}
        privileged = {}
        for key in self.privileged_keys:
            shape = PRIVILEGED_SHAPES[key](w, f)
            value = served.get(key)
            if value is None and key == "mass" and self.known_mass is not None:
                value = [self.known_mass]
            # an announced key missing from one observation (a dropped sensor): NaN, not absent
            value = np.full(shape, np.nan) if value is None else np.asarray(value, float)
            privileged[key] = t(value.reshape(shape))
        if privileged:
            privileged["grasp_duration"] = t([self._held_time])
        tactile = {
            "force": t(force),
            "position": t(position),
            "contact": torch.as_tensor(np.asarray(obs["contact"], dtype=bool), device=self.device),
            "time": t(np.asarray(obs["time"], float)),
        }
        if slip is not None:
            tactile["slip_velocity"] = t(slip)
        out = TensorDict(
            {"tactile": tactile, "proprio": {"qpos": t(np.asarray(obs["qpos"][-1], float))}},
            batch_size=(),
            device=self.device,
        )
        if privileged:
            out["privileged"] = TensorDict(privileged, batch_size=(), device=self.device)
        return out

    def close(self, *, raise_if_closed: bool = True) -> None:
        if getattr(self, "client", None) is not None:
            self.client.close()
        server = getattr(self, "server_process", None)
        if server is not None:
            server.stop()
        super().close(raise_if_closed=raise_if_closed)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(address={self.client.address}, hand={self.description.name}, "
            f"window={self.window}, fingers={self.n_fingers}, realtime={self.realtime}"
            + (", slip" if self.has_slip else "")
            + ")"
        )


class SimServerProcess:
    """A sim hand server in a child process on a free loopback port (``endpoint``)."""

    def __init__(self, args: list[str], startup_timeout: float = 120.0, token: str | None = None):
        cmd = [sys.executable, "-m", "torchrl_energy.cli", "serve", "sim",
               "--address", "tcp://127.0.0.1:*", *args]  # fmt: skip
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "disable"))
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
        if token is not None:  # through the environment: argv is readable by other users
            env["TORCHRL_ENERGY_HAND_TOKEN"] = token
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        line: list[str] = []
        reader = threading.Thread(target=lambda: line.append(self.proc.stdout.readline()))
        reader.start()
        reader.join(startup_timeout)
        if not line or " on " not in line[0]:
            self.stop()
            err = self.proc.stderr.read() if self.proc.stderr else ""
            raise HardwareConnectionError(
                f"the sim server did not start within {startup_timeout:g} s: {err.strip()[-500:]}"
            )
        self.endpoint = line[0].strip().rsplit(" on ", 1)[1]
        atexit.register(self.stop)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def make_env(
    address: str = "tcp://127.0.0.1:5555",
    hand: str = "shadow",
    mass: float | None = None,
    motion: str | NominalMotion = "z_lift",
    duration: float = 25.0,
    seed: int | None = None,
    sensor: str | None = None,
    spawn: str | None = None,
    server_args: list[str] | None = None,
    truth: bool = True,
    shape: str | None = None,
    size: tuple[float, ...] | None = None,
    friction: float | None = None,
    com_offset: tuple[float, float, float] | None = None,
    taxels: bool = False,
    **kwargs,
) -> HardwareHandEnv:
    """Factory for :class:`HardwareHandEnv` (the ``env.factory`` of ``recipes/env/hardware*``).

    ``spawn="sim"`` starts a sim server first (object ``mass``, fingertip ``sensor`` preset,
    ``server_args`` extra ``serve sim`` options) and connects to it; otherwise ``sensor`` is the
    hand's business and is ignored. A spawned server's fingertip force limit is
    ``SPAWNED_MAX_FINGER_FORCE`` unless ``server_args`` sets ``--max-finger-force`` (a real
    hand's server sets its own). ``truth=False`` uses no ground truth at all, as on a real
    hand without a scale: the weighed ``mass`` is not reported, and a spawned sim server runs
    with ``--no-truth``. ``shape``, ``size``, ``friction`` and ``com_offset`` (the task's object)
    go to a spawned sim server; a real hand's object is what it is, and they are ignored.
    ``taxels=True`` gives a spawned sim server taxel arrays (``serve sim --taxels``), and on any
    hand requires the slip velocity (see :class:`HardwareHandEnv`).
    """
    process = None
    if not isinstance(truth, bool):
        raise ValueError(f"env.kwargs.truth must be true or false, got {truth!r}")
    if not isinstance(taxels, bool):
        raise ValueError(
            f"env.kwargs.taxels must be true or false on a hardware env (a spawned sim server's "
            f"arrays are the default ones), got {taxels!r}"
        )
    if spawn is not None:
        if spawn != "sim":
            raise ValueError(f"spawn must be 'sim' or None, got {spawn!r}")
        args = ["--mass", f"{mass if mass is not None else 0.9:g}",
                "--sensor", sensor or "ideal", *(server_args or [])]  # fmt: skip
        if not truth:
            args.append("--no-truth")
        if taxels:
            args.append("--taxels")
        if "--max-finger-force" not in args:
            # the thumb's target is 1.5 F*: under the server's default 15 N finger limit every F*
            # above 10 N would be scaled down here and not in env=sim (measured at F* = 14 N: the
            # thumb 15.1 vs 21.4 N); a spawned sim server lets the action's whole range through
            args += ["--max-finger-force", f"{SPAWNED_MAX_FINGER_FORCE:g}"]
        for flag, value in (("--shape", shape), ("--friction", friction)):
            if value is not None:
                args += [flag, f"{value:g}" if isinstance(value, float) else str(value)]
        for flag, values in (("--size", size), ("--com-offset", com_offset)):
            if values is not None:
                args += [flag, *(f"{float(v):.9g}" for v in values)]
        process = SimServerProcess(args, token=kwargs.get("token"))
        address = process.endpoint
    if mass is not None and not (math.isfinite(mass) and mass > 0):
        raise ValueError(f"mass must be a positive number of kg, got {mass!r}")
    if not truth:
        mass = None
    try:
        env = HardwareHandEnv(address=address, hand=hand, mass=mass, motion=motion,
                              duration=duration, seed=seed, taxels=taxels, **kwargs)  # fmt: skip
    except BaseException:
        if process is not None:
            process.stop()
        raise
    env.server_process = process
    return env
