"""Hand servers: the protocol's server side, safety layer and recording, over a backend.

``HandServer`` owns the socket (ZeroMQ ROUTER), the session, the safety layer and the recording;
a backend owns the hand: :class:`SimBackend` (the MuJoCo Shadow Hand scene of ``envs.shadow_hand``)
or :class:`ReplayBackend` (plays a recording back). A driver for a real hand is a third backend
with the same four members (``description``, ``timing``, ``privileged``, ``reset``/``step``).

Safety, enforced here whatever the backend and the client do:

* commanded forces are clamped to ``limits`` (F* and every per-finger target), velocities too;
* a command past its ``deadline`` is refused (``late``) and not applied;
* real-time servers run a watchdog: while no command comes the hand holds (zero motion, the last
  applied force), and after ``grace`` seconds without one it goes to the configured safe state
  (``hold``: zero motion at ``safe_force``; ``release``: zero force) until the next ``reset``;
* any message that fails validation gets an ``error`` reply; nothing a peer sends stops the server.

Start one with ``torchrl-energy serve sim ...`` or ``torchrl-energy serve replay FILE``
(``--help`` lists the options).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import zmq

from envs.hardware.hands import HandDescription, load_hand
from envs.hardware.protocol import (
    REQUESTS,
    ErrorCode,
    ProtocolError,
    decode,
    encode,
    error_message,
)
from envs.hardware.recording import SessionRecorder, episodes, read_recording

__all__ = ["HandServer", "ReplayBackend", "ServerConfig", "SimBackend", "main"]

SERVER_NAME = "torchrl-energy-hand-server/1"
MAX_RECORDED_SAFE_PERIODS = 100  # per safe state


@dataclasses.dataclass
class ServerConfig:
    """Socket, timing and safety settings of a hand server.

    Args:
        address: ZeroMQ endpoint to bind (``tcp://127.0.0.1:*`` picks a free port).
        realtime: run the hand's clock at wall time (``speed`` x): each period takes
            ``control_period / speed`` s and the watchdog runs. Off, the simulated hand waits for
            its commands (lock-step, as fast as the physics goes) and no watchdog is needed:
            nothing moves while the client thinks.
        speed: real-time factor of a real-time server.
        grace: seconds without a command before the safe state (real-time servers).
        safe_state: ``hold`` (zero motion, ``safe_force``) or ``release`` (zero force).
        safe_force: F* held in the safe state; ``None`` holds the last applied one.
        max_grasp_force, max_finger_force: force limits, N (F* and each fingertip's target).
        max_linear_velocity, max_angular_velocity: motion limits, m/s and rad/s per axis.
        record_dir: directory of the session recordings (``None``: no recording).
    """

    address: str = "tcp://127.0.0.1:5555"
    realtime: bool = False
    speed: float = 1.0
    grace: float = 0.5
    safe_state: str = "hold"
    safe_force: float | None = None
    max_grasp_force: float = 15.0
    max_finger_force: float = 15.0
    max_linear_velocity: float = 0.5
    max_angular_velocity: float = 3.0
    record_dir: str | None = None

    def __post_init__(self) -> None:
        if self.safe_state not in ("hold", "release"):
            raise ValueError(f"safe_state must be hold or release, got {self.safe_state!r}")
        for name in ("speed", "grace", "max_grasp_force", "max_finger_force",
                     "max_linear_velocity", "max_angular_velocity"):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")

    def limits(self) -> dict:
        return {
            "max_grasp_force": self.max_grasp_force,
            "max_finger_force": self.max_finger_force,
            "max_linear_velocity": self.max_linear_velocity,
            "max_angular_velocity": self.max_angular_velocity,
        }


# --- backends ---
class SimBackend:
    """The simulated Shadow Hand grasp (``envs.shadow_hand``) behind the protocol.

    Reproduces :class:`envs.shadow_hand.ShadowHandGraspEnv` exactly: the same scene, task,
    controller and sensor model, seeded the same way, so a client that turns the reported
    fingertip-frame readings into world frame gets what the direct env emits.
    """

    def __init__(
        self,
        mass: float = 0.9,
        size: tuple[float, float, float] | None = None,
        friction: float | None = None,
        sensor: str = "ideal",
        control_rate: float = 10.0,
        sensor_rate: float = 100.0,
    ):
        from envs.shadow_hand.env import make_env

        # the env builds (and validates) exactly what the direct sim uses; we drive its task
        self.env = make_env(
            mass=mass, size=size, friction=friction, sensor=sensor,
            task=_task_config(control_rate, sensor_rate),
        )  # fmt: skip
        self._task = self.env._task
        self._physics = self.env.physics
        self.description: HandDescription = load_hand("shadow")
        names = self._physics.index.hand_joint_names
        if tuple(names) != self.description.joints:
            raise RuntimeError("the shadow hand description's joint order differs from the sim's")
        cfg = self.env.task_cfg
        self.timing = {
            "control_period": 1.0 / cfg.control_rate,
            "window": cfg.samples_per_step,
            "sensor_rate": cfg.sensor_rate,
        }
        self.privileged = [
            "object_position", "object_orientation", "object_linear_velocity",
            "object_angular_velocity", "object_trajectory", "contact_position", "mass", "slip",
        ]  # fmt: skip
        self.mass = float(mass)
        self.max_finger_force = math.inf

    def seed(self, seed: int) -> None:
        self.env._set_seed(seed)

    def reset(self, seed: int | None) -> dict:
        if seed is not None:
            self.seed(seed)
        ts = self.env._dm.reset()
        self.env._sensor.reset(self.env._rng)
        return self._observation(ts.observation)

    def step(self, velocity: np.ndarray, grasp_force, finger_forces) -> dict:
        task, physics = self._task, self._physics
        task.base.command(physics, velocity, self.timing["control_period"])
        if finger_forces is None:
            task.fingers.set_grasp_force(grasp_force)
        else:
            task.fingers.set_finger_forces(finger_forces)
        task.fingers.desired = np.minimum(task.fingers.desired, self.max_finger_force)
        applied = task.fingers.desired.copy()
        task.run_control_period(physics)
        out = self._observation(task.get_observation(physics))
        out["applied_finger_forces"] = applied
        return out

    def _observation(self, obs: dict) -> dict:
        from envs.shadow_hand.env import _quat_rotate

        force, location, contact = self.env._sensor.measure(obs, self.env._rng)
        q = obs["object_quaternion"]
        vel = obs["object_velocity"]
        return {
            "time": obs["tactile_time"],
            "force": force,
            "location": location,
            "contact": contact,
            "qpos": obs["joint_positions"],
            "qvel": obs["joint_velocities"],
            "base_position": obs["base_position"],
            "base_quaternion": obs["base_quaternion"],
            "lost": bool(obs["lost"][0]),
            "applied_finger_forces": self._task.fingers.desired.copy(),
            "privileged": {
                "object_position": obs["object_position"],
                "object_orientation": q,
                "object_linear_velocity": vel[:3],
                "object_angular_velocity": _quat_rotate(q, vel[3:]),
                "object_trajectory": obs["object_position_window"],
                "contact_position": obs["tactile_position"],
                "mass": np.array([self.mass]),
                "slip": obs["slip"],
            },
        }


def _task_config(control_rate: float, sensor_rate: float):
    from envs.shadow_hand.task import TaskConfig

    return TaskConfig(control_rate=control_rate, sensor_rate=sensor_rate, record_proprio=True)


class ReplayBackend:
    """Plays a recording back: each ``reset`` starts the next recorded episode, each ``command``
    returns its next observation (the commands are recorded, not obeyed)."""

    def __init__(self, path: str | Path, loop: bool = False):
        header, records = read_recording(path)
        self.path = Path(path)
        self.episodes = [ep for ep in episodes(records) if ep]
        if not self.episodes:
            raise ValueError(f"{path}: the recording holds no episode")
        self.description = load_hand(header["hand"]["name"])
        if self.description.digest() != header["hand"]["digest"]:
            raise ValueError(f"{path}: recorded with another version of hand description "
                             f"{header['hand']['name']!r}")  # fmt: skip
        self.timing = header["timing"]
        self.privileged = header.get("privileged", [])
        self.loop = loop
        self._next_episode = 0
        self._episode: list[dict] = []
        self._k = 0

    def seed(self, seed: int) -> None:
        pass

    def reset(self, seed: int | None) -> dict:
        if self._next_episode >= len(self.episodes):
            if not self.loop:
                played = len(self.episodes)
                raise ProtocolError(ErrorCode.END_OF_RECORDING, f"all {played} episodes played")
            self._next_episode = 0
        self._episode = self.episodes[self._next_episode]
        self._next_episode += 1
        self._k = 0
        return self._replayed(self._episode[0])

    def step(self, velocity, grasp_force, finger_forces) -> dict:
        self._k += 1
        if self._k >= len(self._episode):
            raise ProtocolError(ErrorCode.END_OF_RECORDING,
                                f"recorded episode has {len(self._episode) - 1} steps")  # fmt: skip
        return self._replayed(self._episode[self._k])

    @staticmethod
    def _replayed(msg: dict) -> dict:
        keys = ("time", "force", "location", "contact", "qpos", "qvel", "base_position",
                "base_quaternion")  # fmt: skip
        out = {k: msg[k] for k in keys}
        out["lost"] = bool(msg["status"].get("lost"))
        out["applied_finger_forces"] = np.asarray(msg["applied"]["finger_forces"])
        out["privileged"] = msg.get("privileged") or {}
        return out


# --- the server ---
class HandServer:
    """Serves one hand to one client at a time (the latest ``hello`` takes the hand over)."""

    def __init__(self, backend, cfg: ServerConfig | None = None, context=None):
        self.backend = backend
        self.cfg = cfg or ServerConfig()
        backend.max_finger_force = self.cfg.max_finger_force
        self._ctx = context or zmq.Context.instance()
        self.socket = self._ctx.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.ROUTER_HANDOVER, 1)  # a reconnecting client keeps its id
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.MAXMSGSIZE, 16 << 20)  # hard cap; the protocol's is lower
        self.socket.bind(self.cfg.address)
        self.endpoint = self.socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self.recorder = None
        if self.cfg.record_dir:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            path = Path(self.cfg.record_dir) / f"session-{stamp}-{os.getpid()}.msgpack"
            self.recorder = SessionRecorder(path, {
                "server": SERVER_NAME, "hand": backend.description.summary(),
                "timing": backend.timing, "privileged": backend.privileged,
                "limits": self.cfg.limits(),
            })  # fmt: skip
        self.owner: bytes | None = None
        self.session = ""
        self.state = "idle"  # idle | running | safe | ended
        self.step_index = 0
        self._last_seq = -1
        self._last_reply: bytes | None = None
        self._last_force = np.zeros(backend.description.num_fingers)
        self._last_command_at = 0.0
        self._period_end = 0.0  # when the last period (commanded or held) ended, server clock
        self._next_hold_at = math.inf
        self.missed_periods = 0
        self._safe_run = 0  # periods run in the current safe state
        self.stats = {"requests": 0, "errors": 0, "steps": 0, "holds": 0, "safe_periods": 0}

    @property
    def period(self) -> float:
        return self.backend.timing["control_period"] / self.cfg.speed

    # --- main loop ---
    def serve(self, stop=None, duration: float | None = None) -> None:
        """Serve until ``stop()`` is true, ``duration`` s have passed or the process ends."""
        end = time.monotonic() + duration if duration else math.inf
        poller = zmq.Poller()
        poller.register(self.socket, zmq.POLLIN)
        try:
            while not (stop and stop()) and time.monotonic() < end:
                wait = 0.1
                if self.cfg.realtime and self.state in ("running", "safe"):
                    wait = max(0.0, min(wait, self._next_hold_at - time.monotonic()))
                if poller.poll(wait * 1000):
                    peer, raw = self._receive()
                    if peer is not None:
                        self._send(peer, self.handle(peer, raw))
                if self.cfg.realtime and self.state in ("running", "safe"):
                    self._watchdog()
        finally:
            self.close()

    def _receive(self) -> tuple[bytes | None, bytes]:
        frames = self.socket.recv_multipart(zmq.NOBLOCK)
        if len(frames) < 2:
            return None, b""
        # DEALER peers send [id, payload]; REQ peers [id, b"", payload]: reply the same shape
        self._envelope = frames[1:-1]
        return frames[0], frames[-1]

    def _send(self, peer: bytes, raw: bytes) -> None:
        if self.recorder is not None:
            self.recorder.outgoing(peer, raw)
        self.socket.send_multipart([peer, *self._envelope, raw])

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
        self.socket.close(0)

    # --- one request ---
    def handle(self, peer: bytes, raw: bytes) -> bytes:
        """The reply to one request (never raises)."""
        self.stats["requests"] += 1
        try:
            msg = decode(raw, expect=REQUESTS)
        except ProtocolError as e:
            return self._error(peer, e.code, e.message, None, raw_rejected=True)
        if self.recorder is not None:
            self.recorder.incoming(peer, raw)
        try:
            return self._dispatch(peer, msg)
        except ProtocolError as e:
            return self._error(peer, e.code, e.message, msg.get("seq"))
        except Exception as e:  # noqa: BLE001 - a backend failure must not kill the server
            self.state = "ended" if self.state == "running" else self.state
            return self._error(peer, ErrorCode.INTERNAL, f"{type(e).__name__}: {e}", msg.get("seq"))

    def _error(self, peer, code, message, ref, raw_rejected=False) -> bytes:
        self.stats["errors"] += 1
        if raw_rejected and self.recorder is not None:
            self.recorder.rejected(peer, code)
        return encode(error_message(code, message, ref))

    def _dispatch(self, peer: bytes, msg: dict) -> bytes:
        mtype = msg["type"]
        if mtype == "hello":
            return self._hello(peer)
        if peer != self.owner:
            raise ProtocolError(
                ErrorCode.NO_SESSION,
                "no session for this client (never said hello, or another client took the hand "
                "over, or the server restarted): send hello, then reset",
            )
        if mtype == "bye":
            self.owner, self.state = None, "idle"
            return encode({"type": "goodbye"})
        seq = msg["seq"]
        if seq == self._last_seq and self._last_reply is not None:
            return self._last_reply  # a retried request: the same reply, not a second action
        if seq < self._last_seq:
            raise ProtocolError(
                ErrorCode.OUT_OF_ORDER, f"seq {seq} is not above the last one ({self._last_seq})"
            )
        self._last_seq = seq
        reply = self._reset(msg) if mtype == "reset" else self._command(msg)
        self._last_reply = reply
        return reply

    def _hello(self, peer: bytes) -> bytes:
        self.owner = peer
        self.session = uuid.uuid4().hex[:12]
        self.state = "idle"
        self._last_seq, self._last_reply = -1, None
        cfg = self.cfg
        return encode({
            "type": "welcome", "session": self.session, "server": SERVER_NAME,
            "hand": self.backend.description.summary(), "timing": self.backend.timing,
            "limits": cfg.limits(), "privileged": list(self.backend.privileged),
            "mode": {"realtime": cfg.realtime, "speed": cfg.speed, "grace": cfg.grace,
                     "safe_state": cfg.safe_state, "backend": type(self.backend).__name__},
        })  # fmt: skip

    def _reset(self, msg: dict) -> bytes:
        obs = self.backend.reset(msg["seed"])
        self.state = "ended" if obs["lost"] else "running"
        self.step_index = 0
        self.missed_periods = 0
        self._safe_run = 0
        self._last_force = np.asarray(obs["applied_finger_forces"], dtype=float)
        now = time.monotonic()
        self._last_command_at = self._period_end = now
        self._next_hold_at = now + self.period
        return self._observation(msg["seq"], obs, None, reset=True)

    def _command(self, msg: dict) -> bytes:
        if self.state == "safe":
            raise ProtocolError(
                ErrorCode.SAFE_STATE,
                f"the hand went to its safe state ({self.cfg.safe_state}) after "
                f"{self.cfg.grace} s without commands: send reset to start a new episode",
            )
        if self.state != "running":
            raise ProtocolError(ErrorCode.NOT_RUNNING, f"no episode running ({self.state}): reset")
        arrival = time.monotonic()
        if msg["deadline"] is not None and arrival > msg["deadline"]:
            raise ProtocolError(
                ErrorCode.LATE,
                f"command arrived {1000 * (arrival - msg['deadline']):.1f} ms after its deadline; "
                "not applied (the hand holds)",
            )
        cfg = self.cfg
        lim = np.array([cfg.max_linear_velocity] * 3 + [cfg.max_angular_velocity] * 3)
        velocity = np.clip(msg["velocity"], -lim, lim)
        grasp, fingers = msg["grasp_force"], msg["finger_forces"]
        nf = self.backend.description.num_fingers
        if fingers is not None and fingers.shape != (nf,):
            raise ProtocolError(
                ErrorCode.MALFORMED,
                f"command: 'finger_forces' needs {nf} values, got {fingers.shape}",
            )
        clamped = bool((velocity != msg["velocity"]).any())
        if grasp is not None:
            clamped |= not 0 <= grasp <= cfg.max_grasp_force
            grasp = float(np.clip(grasp, 0.0, cfg.max_grasp_force))
        else:
            clamped |= bool(((fingers < 0) | (fingers > cfg.max_finger_force)).any())
            fingers = np.clip(fingers, 0.0, cfg.max_finger_force)
        obs = self.backend.step(velocity, grasp, fingers)
        self._last_force = np.minimum(obs["applied_finger_forces"], cfg.max_finger_force)
        self.step_index += 1
        self.stats["steps"] += 1
        # the hand's clock: this period ends one period after the last one ended (the command
        # took effect when it arrived; the sim applies it from the period's start), whatever
        # time the client took, so a client faster than the period sustains the full rate
        end = max(self._period_end + self.period, arrival) if cfg.realtime else arrival
        if cfg.realtime and (remaining := end - time.monotonic()) > 0:
            time.sleep(remaining)
        self._period_end = end
        self._last_command_at = arrival
        self._next_hold_at = end + self.period
        if obs["lost"]:
            self.state = "ended"
        missed, self.missed_periods = self.missed_periods, 0
        return self._observation(
            msg["seq"],
            obs,
            {"velocity": velocity, "grasp_force": grasp, "clamped": clamped},
            missed=missed,
            received=arrival,
        )

    def _observation(
        self, seq, obs, applied, reset=False, missed=0, internal=None, received=None
    ) -> bytes:
        forces = np.minimum(np.asarray(obs["applied_finger_forces"], dtype=float),
                            self.cfg.max_finger_force)  # fmt: skip
        applied = dict(applied or {"velocity": np.zeros(6), "grasp_force": None, "clamped": False})
        applied["finger_forces"] = forces
        return encode({
            "type": "observation", "seq": seq, "step": self.step_index,
            "stamp": time.monotonic(), "time": obs["time"], "force": obs["force"],
            "location": obs["location"], "contact": obs["contact"], "qpos": obs["qpos"],
            "qvel": obs["qvel"], "base_position": obs["base_position"],
            "base_quaternion": obs["base_quaternion"], "applied": applied,
            "status": {"lost": bool(obs["lost"]), "reset": reset, "state": self.state,
                       "missed_periods": missed, "internal": internal,
                       "received": received},
            "privileged": obs.get("privileged") or None,
        })  # fmt: skip

    # --- watchdog (real-time servers) ---
    def _safe_command(self) -> tuple[float | None, np.ndarray | None]:
        """(F*, per-finger targets) of the safe state."""
        if self.cfg.safe_state == "release":
            return 0.0, None
        if self.cfg.safe_force is not None:
            return float(np.clip(self.cfg.safe_force, 0.0, self.cfg.max_grasp_force)), None
        return None, self._last_force

    def _watchdog(self) -> None:
        now = time.monotonic()
        while self.state in ("running", "safe") and now >= self._next_hold_at:
            if self.state == "running" and now - self._last_command_at > self.cfg.grace:
                self.state = "safe"
            kind = "safe_state" if self.state == "safe" else "hold"
            command = self._safe_command() if kind == "safe_state" else (None, self._last_force)
            try:
                obs = self.backend.step(np.zeros(6), *command)
            except Exception:  # noqa: BLE001 - the hand failed on its own: end the episode
                self.state = "ended"
                return
            if kind == "safe_state":
                self.stats["safe_periods"] += 1
                self._safe_run += 1
            else:
                self.stats["holds"] += 1
                self.missed_periods += 1
            self.step_index += 1
            if obs["lost"]:
                self.state = "ended"
            raw = self._observation(-1, obs, None, internal=kind)
            # a hand left in its safe state keeps running; its first periods are recorded, not
            # hours of them
            if self.recorder is not None and self._safe_run <= MAX_RECORDED_SAFE_PERIODS:
                self.recorder.internal(raw)
            self._period_end = self._next_hold_at
            self._next_hold_at += self.period
            now = time.monotonic()


# --- command line ---
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="torchrl-energy serve",
        description="Serve a hand over the hand protocol (envs/hardware/PROTOCOL.md).",
    )
    p.add_argument("backend", choices=("sim", "replay"))
    p.add_argument("recording", nargs="?", help="replay: the recording to play back")
    p.add_argument(
        "--address",
        default="tcp://127.0.0.1:5555",
        help="endpoint to bind; tcp://127.0.0.1:* picks a free port",
    )
    p.add_argument("--mass", type=float, default=0.9, help="sim: object mass, kg")
    p.add_argument("--friction", type=float, default=None, help="sim: friction coefficient")
    p.add_argument("--sensor", default="ideal", choices=("ideal", "realistic"))
    p.add_argument("--control-rate", type=float, default=10.0, help="sim: Hz")
    p.add_argument("--sensor-rate", type=float, default=100.0, help="sim: Hz")
    p.add_argument("--realtime", action="store_true", help="run the hand's clock at wall time")
    p.add_argument("--speed", type=float, default=1.0, help="real-time factor with --realtime")
    p.add_argument(
        "--grace",
        type=float,
        default=0.5,
        help="s without commands before the safe state (--realtime)",
    )
    p.add_argument("--safe-state", default="hold", choices=("hold", "release"))
    p.add_argument("--safe-force", type=float, default=None)
    p.add_argument("--max-grasp-force", type=float, default=15.0)
    p.add_argument("--max-finger-force", type=float, default=15.0)
    p.add_argument("--record", default=None, metavar="DIR", help="write session recordings here")
    p.add_argument("--loop", action="store_true", help="replay: start over after the last episode")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    return p  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        cfg = ServerConfig(
            address=args.address, realtime=args.realtime, speed=args.speed, grace=args.grace,
            safe_state=args.safe_state, safe_force=args.safe_force,
            max_grasp_force=args.max_grasp_force, max_finger_force=args.max_finger_force,
            record_dir=args.record,
        )  # fmt: skip
        if args.backend == "sim":
            backend = SimBackend(
                mass=args.mass,
                friction=args.friction,
                sensor=args.sensor,
                control_rate=args.control_rate,
                sensor_rate=args.sensor_rate,
            )
        else:
            if not args.recording:
                raise ValueError("replay needs the recording to play: serve replay FILE")
            backend = ReplayBackend(args.recording, loop=args.loop)
        server = HandServer(backend, cfg)
    except (ValueError, zmq.ZMQError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    # the line a parent process (HardwareHandEnv(spawn=...)) waits for
    print(f"serving {args.backend} ({backend.description.name}) on {server.endpoint}", flush=True)
    try:
        server.serve(duration=args.duration)
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
