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
import hmac
import math
import os
import re
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import zmq

from envs.hardware.hands import HandDescription, load_hand
from envs.hardware.protocol import (
    MAX_STRING,
    PROTOCOL_VERSION,
    REQUESTS,
    TOKEN_ENV,
    ErrorCode,
    ProtocolError,
    decode,
    encode,
    error_message,
    peek_version,
)
from envs.hardware.recording import RecordingError, SessionRecorder, episodes, read_recording

__all__ = ["HandServer", "ReplayBackend", "ServerConfig", "SimBackend", "main"]

SERVER_NAME = "torchrl-energy-hand-server/1"
MAX_RECORDED_SAFE_PERIODS = 100  # per safe state


# hosts whose binds only this machine can reach: no authentication needed there
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1", "[::1]")
MIN_TOKEN_CHARS = 16  # a shared secret shorter than this is guessable
_ADDRESS = re.compile(r"^(tcp://(?P<host>\[[0-9a-fA-F:.]+\]|[^:/\s]+):(?P<port>\*|\d{1,5})"
                      r"|ipc://\S+|inproc://\S+)$")  # fmt: skip


def is_local_address(address: str) -> bool:
    """Whether a bind at ``address`` is reachable from this machine only (loopback TCP, ipc,
    inproc)."""
    m = _ADDRESS.match(address)
    if m is None:
        return False
    return not address.startswith("tcp://") or m.group("host") in LOOPBACK_HOSTS


def _number(name: str, value, low: float, high: float, unit: str, option: str,
            low_open: bool = True) -> None:  # fmt: skip
    """Refuse ``value`` unless it is a real number (not bool) in (low, high] (or [low, high])."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ValueError(
            f"ServerConfig.{name} ({option}) must be a finite number in {bracket}{low:g}, "
            f"{high:g}] {unit}, got {value!r}"
        )


@dataclasses.dataclass
class ServerConfig:
    """Socket, timing, safety and access settings of a hand server; every field is checked at
    construction (a ``ValueError`` naming the field and its command-line option).

    Args:
        address: ZeroMQ endpoint to bind (``tcp://127.0.0.1:*`` picks a free port). Anything but
            loopback TCP, ``ipc://`` or ``inproc://`` needs a ``token``.
        realtime: run the hand's clock at wall time (``speed`` x): each period takes
            ``control_period / speed`` s and the watchdog runs. Off, the simulated hand waits for
            its commands (lock-step, as fast as the physics goes) and no watchdog is needed:
            nothing moves while the client thinks.
        speed: real-time factor of a real-time server, (0, 1000].
        grace: seconds without a command before the safe state (real-time servers), (0, 3600].
        safe_state: ``hold`` (zero motion, ``safe_force``) or ``release`` (zero force).
        safe_force: F* held in the safe state, N in [0, max_grasp_force]; ``None`` holds the
            last applied fingertip forces.
        max_grasp_force, max_finger_force: force limits, N in (0, 1000] (F* and each fingertip:
            its target and, through the force limiter, its measured normal force).
        max_linear_velocity, max_angular_velocity: motion limits, m/s in (0, 10] and rad/s in
            (0, 100] per axis.
        record_dir: directory of the session recordings (``None``: no recording).
        token: the owner token, a shared secret of at least 16 characters every ``hello`` must
            present (``None``: none, loopback binds only). Never printed or recorded.
        session_timeout: seconds the owner may stay silent before another client's ``hello``
            may take the session over, (0, 86400].
        force_tolerance: N above ``max_finger_force`` a measured fingertip normal force may
            reach (dynamics, sensor noise) before it counts as a violation, [0, max_finger_force].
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
    token: str | None = dataclasses.field(default=None, repr=False)  # a secret: never shown
    session_timeout: float = 30.0
    force_tolerance: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.address, str) or _ADDRESS.match(self.address) is None:
            raise ValueError(
                f"ServerConfig.address (--address) must be tcp://HOST:PORT (PORT 1-65535 or *), "
                f"ipc://PATH or inproc://NAME, got {str(self.address)[:80]!r}"
            )
        port = _ADDRESS.match(self.address).group("port")
        if port not in (None, "*") and not 1 <= int(port) <= 65535:
            raise ValueError(f"ServerConfig.address (--address): port {port} is not in 1-65535")
        if type(self.realtime) is not bool:
            raise ValueError(f"ServerConfig.realtime (--realtime) must be true or false, "
                             f"got {self.realtime!r}")  # fmt: skip
        if self.safe_state not in ("hold", "release"):
            raise ValueError(f"ServerConfig.safe_state (--safe-state) must be hold or release, "
                             f"got {self.safe_state!r}")  # fmt: skip
        _number("speed", self.speed, 0, 1000, "(real-time factor)", "--speed")
        _number("grace", self.grace, 0, 3600, "s", "--grace")
        _number("max_grasp_force", self.max_grasp_force, 0, 1000, "N", "--max-grasp-force")
        _number("max_finger_force", self.max_finger_force, 0, 1000, "N", "--max-finger-force")
        _number("max_linear_velocity", self.max_linear_velocity, 0, 10, "m/s",
                "--max-linear-velocity")  # fmt: skip
        _number("max_angular_velocity", self.max_angular_velocity, 0, 100, "rad/s",
                "--max-angular-velocity")  # fmt: skip
        if self.safe_force is not None:
            # NaN or inf here would be sent to the hand as its safe force target
            _number("safe_force", self.safe_force, 0, self.max_grasp_force,
                    "N (at most max_grasp_force; or None: hold the last force)", "--safe-force",
                    low_open=False)  # fmt: skip
        _number("session_timeout", self.session_timeout, 0, 86400, "s", "--session-timeout")
        _number("force_tolerance", self.force_tolerance, 0, self.max_finger_force,
                "N (at most max_finger_force)", "--force-tolerance", low_open=False)  # fmt: skip
        if self.record_dir is not None:
            if not isinstance(self.record_dir, str | os.PathLike) or not str(self.record_dir):
                raise ValueError(f"ServerConfig.record_dir (--record) must be a directory path "
                                 f"or None, got {self.record_dir!r}")  # fmt: skip
            self.record_dir = str(self.record_dir)
        if self.token is not None and (
            not isinstance(self.token, str)
            or not MIN_TOKEN_CHARS <= len(self.token) <= MAX_STRING
            or not self.token.isprintable()
            or self.token != self.token.strip()
        ):
            # the value itself is a secret: never quoted
            raise ValueError(
                f"ServerConfig.token (--token-file or ${TOKEN_ENV}) must be a printable string of "
                f"{MIN_TOKEN_CHARS}-{MAX_STRING} characters without surrounding spaces"
            )
        if self.token is None and not is_local_address(self.address):
            raise ValueError(
                f"ServerConfig.address (--address) {self.address} can be reached from other "
                f"machines but no token is set: anyone could command the hand; give a token "
                f"(--token-file FILE or ${TOKEN_ENV}) or bind tcp://127.0.0.1"
            )

    def limits(self) -> dict:
        return {
            "max_grasp_force": self.max_grasp_force,
            "max_finger_force": self.max_finger_force,
            "max_linear_velocity": self.max_linear_velocity,
            "max_angular_velocity": self.max_angular_velocity,
            "force_tolerance": self.force_tolerance,
        }


# --- backends ---
class SimBackend:
    """The simulated Shadow Hand grasp (``envs.shadow_hand``) behind the protocol.

    Reproduces :class:`envs.shadow_hand.ShadowHandGraspEnv` exactly: the same scene, task,
    controller and sensor model, seeded the same way, so a client that turns the reported
    fingertip-frame readings into world frame gets what the direct env emits.

    ``no_truth=True`` serves what a real hand measures and nothing more: no ``privileged`` map
    (an empty list in ``welcome``), and ``lost`` only when fewer than two fingertips touch for a
    whole control period (the tactile rule a real hand's driver can apply), not from the
    simulator's slip. A client's loop then runs exactly as it would on a real hand.

    ``taxels``: the fingertips are taxel arrays (``envs.shadow_hand.taxels``; true or a
    ``TaxelConfig``): the readings are theirs, and every observation carries ``slip`` (the slip
    velocity, fingertip frame; ``sensors = ["slip"]``, announced in ``welcome``).
    """

    def __init__(
        self,
        mass: float = 0.9,
        size: tuple[float, float, float] | None = None,
        friction: float | None = None,
        sensor: str = "ideal",
        control_rate: float = 10.0,
        sensor_rate: float = 100.0,
        no_truth: bool = False,
        shape: str | None = None,
        com_offset: tuple[float, float, float] | None = None,
        taxels=None,
    ):
        from envs.shadow_hand.env import make_env

        # the env builds (and validates) exactly what the direct sim uses; we drive it period by
        # period through its public simulation API (seed_physics, reset_task, command, ...)
        self.env = make_env(
            mass=mass, size=size, friction=friction, sensor=sensor,
            task=_task_config(control_rate, sensor_rate), shape=shape, com_offset=com_offset,
            taxels=taxels,
        )  # fmt: skip
        # optional observation fields this backend sends (protocol version 2)
        self.sensors = ["slip"] if self.env.has_taxels else []
        self.description: HandDescription = load_hand("shadow")
        names = self.env.physics.index.hand_joint_names
        if tuple(names) != self.description.joints:
            raise RuntimeError("the shadow hand description's joint order differs from the sim's")
        cfg = self.env.task_cfg
        self.timing = {
            "control_period": 1.0 / cfg.control_rate,
            "window": cfg.samples_per_step,
            "sensor_rate": cfg.sensor_rate,
        }
        self.no_truth = bool(no_truth)
        self.privileged = [] if self.no_truth else [
            "object_position", "object_orientation", "object_linear_velocity",
            "object_angular_velocity", "object_trajectory", "contact_position", "mass", "slip",
        ]  # fmt: skip
        self.mass = float(mass)
        self.max_finger_force = math.inf

    def seed(self, seed: int) -> None:
        self.env.seed_physics(seed)

    @property
    def force_shares(self) -> np.ndarray:
        """Each fingertip's target per N of F* (force closure: thumb 1.5, fingers 0.75)."""
        return self.env.finger_shares

    def reset(self, seed: int | None) -> dict:
        if seed is not None:
            self.seed(seed)
        return self._observation(self.env.reset_task())

    def step(self, velocity: np.ndarray, grasp_force, finger_forces) -> dict:
        applied = self.env.command(velocity, grasp_force, finger_forces, self.max_finger_force)
        out = self._observation(self.env.run_period())
        out["applied_finger_forces"] = applied
        return out

    def _observation(self, obs: dict) -> dict:
        from envs.shadow_hand.env import quat_rotate

        force, location, contact = self.env.read_sensors(obs)
        # the taxels' slip velocity, its noise drawn right after the other readings' (as the
        # direct env draws it)
        slip = {"slip": self.env.read_slip(obs, contact)} if self.sensors else {}
        if self.no_truth:
            # what the fingertips report, not the simulator's slip: the driver's own loss rule
            lost = bool((np.asarray(contact).sum(-1) < 2).all())
            return {
                "time": obs["tactile_time"], "force": force, "location": location,
                "contact": contact, "qpos": obs["joint_positions"],
                "qvel": obs["joint_velocities"], "base_position": obs["base_position"],
                "base_quaternion": obs["base_quaternion"], "lost": lost,
                "applied_finger_forces": self.env.finger_targets, "privileged": {}, **slip,
            }  # fmt: skip
        q = obs["object_quaternion"]
        vel = obs["object_velocity"]
        return {
            **slip,
            "time": obs["tactile_time"],
            "force": force,
            "location": location,
            "contact": contact,
            "qpos": obs["joint_positions"],
            "qvel": obs["joint_velocities"],
            "base_position": obs["base_position"],
            "base_quaternion": obs["base_quaternion"],
            "lost": bool(obs["lost"][0]),
            "applied_finger_forces": self.env.finger_targets,
            "privileged": {
                "object_position": obs["object_position"],
                "object_orientation": q,
                "object_linear_velocity": vel[:3],
                "object_angular_velocity": quat_rotate(q, vel[3:]),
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
    returns its next observation (the commands are recorded, not obeyed).

    A damaged recording is refused at construction with a :class:`RecordingError` (a
    ``ValueError``) naming the record. Replay cannot lower a force it did not measure: the server
    clips served fingertip forces to its own ``max_finger_force`` (see :class:`HandServer`).
    """

    obeys_commands = False  # the server clips what it serves instead of limiting targets

    def __init__(self, path: str | Path, loop: bool = False):
        header, records = read_recording(path)
        self.path = Path(path)
        try:
            self.description = load_hand(str(header["hand"]["name"]))
            digest = header["hand"].get("digest")
            timing = header["timing"]
            self.timing = {
                "control_period": float(timing["control_period"]),
                "window": int(timing["window"]),
                "sensor_rate": float(timing["sensor_rate"]),
            }
        except (KeyError, TypeError, ValueError) as e:
            raise RecordingError(f"{path}: record 0: header incomplete ({type(e).__name__}: "
                                 f"{str(e)[:80]})") from None  # fmt: skip
        if self.description.digest() != digest:
            raise RecordingError(f"{path}: recorded with another version of hand description "
                                 f"{header['hand']['name']!r}")  # fmt: skip
        privileged = header.get("privileged", [])
        self.privileged = [str(k) for k in privileged] if isinstance(privileged, list) else []
        self.episodes = [ep for ep in episodes(records) if ep]
        if not self.episodes:
            raise RecordingError(f"{path}: the recording holds no episode")
        # the slip velocity is served when every recorded observation has it (a session of a
        # taxel hand in protocol version 2); a recording without it plays back without it
        every = all(msg.get("slip") is not None for ep in self.episodes for msg in ep)
        self.sensors = ["slip"] if every else []
        self._check_episodes(path)
        self.loop = loop
        self._next_episode = 0
        self._episode: list[dict] = []
        self._k = 0

    def _check_episodes(self, path) -> None:
        """Every observation has this hand's window shapes (a recording that decodes can still
        hold another hand's or another rate's arrays)."""
        w, f, j = self.timing["window"], self.description.num_fingers, self.description.num_joints
        for e, episode in enumerate(self.episodes):
            for k, msg in enumerate(episode):
                applied = msg["applied"].get("finger_forces")
                ok = (
                    msg["force"].shape == (w, f, 3)
                    and msg["location"].shape == (w, f, 3)
                    and msg["contact"].shape == (w, f)
                    and msg["qpos"].shape == (w, j) == msg["qvel"].shape
                    and msg["time"].shape == (w,)
                    and msg["base_position"].shape[0] == w == msg["base_quaternion"].shape[0]
                    and isinstance(applied, np.ndarray) and applied.shape == (f,)
                    and (not self.sensors or msg["slip"].shape == (w, f, 3))
                )  # fmt: skip
                if not ok:
                    raise RecordingError(
                        f"{path}: episode {e}, observation {k} does not hold a {w}-sample window "
                        f"of {f} fingertips and {j} joints"
                    )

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
        if self._k + 1 >= len(self._episode):
            raise ProtocolError(ErrorCode.END_OF_RECORDING,
                                f"recorded episode has {len(self._episode) - 1} steps")  # fmt: skip
        self._k += 1
        return self._replayed(self._episode[self._k])

    def _replayed(self, msg: dict) -> dict:
        keys = ("time", "force", "location", "contact", "qpos", "qvel", "base_position",
                "base_quaternion", *self.sensors)  # fmt: skip
        out = {k: np.array(msg[k]) for k in keys}  # copies: the server may clip them
        out["lost"] = bool(msg["status"].get("lost"))
        out["applied_finger_forces"] = np.asarray(msg["applied"]["finger_forces"], dtype=float)
        privileged = msg.get("privileged")
        out["privileged"] = privileged if isinstance(privileged, dict) else {}
        return out


# --- measured fingertip force ---
def pad_normals(backend) -> np.ndarray | None:
    """[F, 3] unit pad normals in each fingertip's frame, or ``None`` when unknown.

    A backend may give its own (``backend.pad_normals``); the Shadow Hand's come from its grasp
    pose (``envs.shadow_hand.grasp_pose.PAD_NORMAL_LOCAL``: thumb -x, fingers -y of the distal
    body), the frame the sensors report forces in. Unknown normals make the limiter use the
    force's magnitude, an upper bound of its normal component.
    """
    given = getattr(backend, "pad_normals", None)
    desc = backend.description
    if given is not None:
        n = np.asarray(given, dtype=float).reshape(desc.num_fingers, 3)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)
    if desc.name == "shadow":
        from envs.shadow_hand.grasp_pose import PAD_NORMAL_LOCAL

        keys = [tip.split(":")[-1].removesuffix("distal") for tip in desc.fingertips]
        if all(k in PAD_NORMAL_LOCAL for k in keys):
            return np.array([PAD_NORMAL_LOCAL[k] for k in keys], dtype=float)
    return None


def measured_normal(force: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
    """Normal force [..., F] (N) each fingertip presses with, from fingertip-frame forces
    [..., F, 3] (the force the fingertip applies on the object: positive along the outward pad
    normal); the magnitude where ``normals`` is ``None``. A dropped-out sensor stays NaN."""
    force = np.asarray(force, dtype=float)
    if normals is None:
        return np.linalg.norm(force, axis=-1)
    return np.einsum("...fi,fi->...f", force, normals)


class OverLimitWatch:
    """Counts runs of measured fingertip normal force above ``threshold`` (N) that last longer
    than ``max_samples`` consecutive sensor samples (one control period), per fingertip, across
    the windows fed to :meth:`update` in order."""

    def __init__(self, n_fingers: int, threshold: float, max_samples: int):
        self.threshold = float(threshold)
        self.max_samples = int(max_samples)
        self.run = np.zeros(n_fingers, dtype=int)
        self.violations = 0  # runs that outlasted max_samples
        self.samples_over = 0
        self.peak = 0.0  # N, the largest normal force seen

    def reset(self) -> None:
        self.run[:] = 0

    def update(self, normal: np.ndarray) -> int:
        """Feed one window [W, F] (NaN: no reading, ends a run); returns the fingertips above
        the threshold in it."""
        normal = np.asarray(normal, dtype=float)
        over = np.nan_to_num(normal, nan=-np.inf) > self.threshold
        if np.isfinite(normal).any():
            self.peak = max(self.peak, float(np.nanmax(normal)))
        self.samples_over += int(over.sum())
        for row in over:
            before = self.run > self.max_samples
            self.run = np.where(row, self.run + 1, 0)
            self.violations += int(((self.run > self.max_samples) & ~before).sum())
        return int(over.any(axis=0).sum())


def _squeeze_peak(targets: np.ndarray) -> float:
    """The largest fingertip force (N) a squeeze with these targets produces in equilibrium:
    the fingertip that balances all others carries their sum, so max(largest, sum - largest)
    (exact for force closure's thumb = sum of the fingers; an upper bound for unbalanced
    targets, where the fingertip with the lower target is pushed back to carry the others)."""
    t = np.clip(np.nan_to_num(np.asarray(targets, float)), 0.0, None)
    if t.size == 0:
        return 0.0
    top = float(t.max())
    return max(top, float(t.sum()) - top)


# --- the server ---
class HandServer:
    """Serves one hand to one client at a time (see PROTOCOL.md, "Sessions").

    The first ``hello`` (with the token, when one is configured) makes its peer the owner; other
    peers get ``busy`` until the owner says ``bye``, stays silent for ``session_timeout`` s (or,
    on a real-time server, for ``grace`` s mid-episode, when the watchdog put the hand in its
    safe state), or a ``hello`` with ``takeover`` replaces it. A ``hello`` or ``bye`` during an
    episode first drives the hand into its safe state. Only the owner's traffic is recorded.

    Force limiting: targets are clamped to ``max_grasp_force`` / ``max_finger_force``, then
    scaled down, all fingertips together (so force closure keeps its balance), so that the
    measured normal force each fingertip reported per N of target in the last period,
    times its new target, stays within ``max_finger_force``. A period that ends with a
    fingertip above ``max_finger_force + force_tolerance`` anyway (a force the targets do not
    cause: a loose object pressed onto one fingertip by the hand's motion) is followed by a
    force release (zero targets, no acceleration); if that does not bring it down, the episode
    ends with the hand open (PROTOCOL.md, "Force release"). A backend that cannot obey
    (``obeys_commands = False``: replay) has the forces it serves clipped to the limit instead.
    """

    def __init__(self, backend, cfg: ServerConfig | None = None, context=None):
        self.backend = backend
        self.cfg = cfg or ServerConfig()
        backend.max_finger_force = self.cfg.max_finger_force  # the backend's own backstop
        nf = backend.description.num_fingers
        self._normals = pad_normals(backend)
        shares = getattr(backend, "force_shares", None)
        # each fingertip's target per N of F*: known from the backend, else learned from the
        # applied targets (1 each until then: conservative, the squeeze peak is then (F-1) F*)
        self._shares_known = shares is not None
        self._shares = np.asarray(shares, float) if shares is not None else np.ones(nf)
        self._gain = 1.0  # measured peak normal force per N of the squeeze's predicted peak
        # a period that ended with a fingertip above max_finger_force + force_tolerance: the
        # targets did not explain the force (a loose object shoved or pressed by the hand's own
        # motion, a wedge), so the next period opens the hand instead of scaling the targets
        self._release = False
        self._last_velocity = np.zeros(6)  # the last period's applied velocity command
        self.force_watch = OverLimitWatch(
            nf, self.cfg.max_finger_force + self.cfg.force_tolerance, backend.timing["window"]
        )
        self._ctx = context or zmq.Context.instance()
        self.socket = self._ctx.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.ROUTER_HANDOVER, 1)  # a reconnecting client keeps its id
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.MAXMSGSIZE, 16 << 20)  # hard cap; the protocol's is lower
        self.socket.bind(self.cfg.address)
        self.endpoint = self.socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self._envelope: list[bytes] = []
        # optional observation fields the backend sends (version 2; a real hand's driver may
        # give ``sensors``): sent to version-2 sessions, announced in their welcome
        self.sensors = [str(k) for k in getattr(backend, "sensors", None) or []]
        self._version = PROTOCOL_VERSION  # of the request being answered
        self._session_version = PROTOCOL_VERSION  # of the owner's hello
        self.recorder = None
        if self.cfg.record_dir:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            path = Path(self.cfg.record_dir) / f"session-{stamp}-{os.getpid()}.msgpack"
            self.recorder = SessionRecorder(path, {
                "server": SERVER_NAME, "hand": backend.description.summary(),
                "timing": backend.timing, "privileged": backend.privileged,
                "limits": self.cfg.limits(), "sensors": list(self.sensors),
            })  # fmt: skip
        self.owner: bytes | None = None
        self.session = ""
        self.state = "idle"  # idle | running | safe | ended
        self.step_index = 0
        self._last_seq = -1
        self._last_reply: bytes | None = None
        self._last_force = np.zeros(nf)
        self._last_command_at = 0.0
        self._owner_seen = 0.0  # the owner's last request, server clock
        self._timed_out = False  # the watchdog went safe: the owner was silent for grace s
        self._period_end = 0.0  # when the last period (commanded or held) ended, server clock
        self._next_hold_at = math.inf
        self.missed_periods = 0
        self._safe_run = 0  # periods run in the current safe state
        self.stats = {"requests": 0, "errors": 0, "steps": 0, "holds": 0, "safe_periods": 0,
                      "safe_entries": 0, "busy": 0, "unauthorized": 0, "foreign": 0,
                      "dropped_periods": 0, "force_limited": 0, "over_limit_periods": 0,
                      "served_clipped": 0, "force_releases": 0,
                      "force_limit_ends": 0}  # fmt: skip

    @property
    def period(self) -> float:
        return self.backend.timing["control_period"] / self.cfg.speed

    @property
    def measured_force_violations(self) -> int:
        """Runs of a measured fingertip normal force above max_finger_force + force_tolerance
        longer than one control period, since the server started."""
        return self.force_watch.violations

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
                    # at most one period per pass: the socket is polled between any two steps,
                    # however long a step takes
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
        self.socket.send_multipart([peer, *self._envelope, raw])

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close(
                {
                    "stats": dict(self.stats),
                    "measured_force_violations": self.measured_force_violations,
                }
            )
        self.socket.close(0)

    # --- one request ---
    def handle(self, peer: bytes, raw: bytes) -> bytes:
        """The reply to one request from ``peer`` (never raises; always decodable)."""
        self.stats["requests"] += 1
        owned = self.owner is not None and peer == self.owner
        try:
            msg = decode(raw, expect=REQUESTS)
        except ProtocolError as e:
            # answered in the request's version if this side speaks it, else version 1
            self._version = peek_version(raw)
            reply = self._error(e.code, e.message, None)
            if owned and self.recorder is not None:
                self.recorder.rejected(peer, e.code, len(raw))
                self.recorder.outgoing(peer, reply)
            elif not owned:
                self._foreign(peer, e.code, raw)
            return reply
        self._version = msg["v"]
        if owned and self.recorder is not None:
            self.recorder.incoming(peer, self._redacted(msg, raw))
        try:
            reply = self._dispatch(peer, msg)
        except ProtocolError as e:
            reply = self._error(e.code, e.message, msg.get("seq"))
        except Exception as e:  # noqa: BLE001 - a backend failure must not kill the server
            self.state = "ended" if self.state == "running" else self.state
            reply = self._error(ErrorCode.INTERNAL, f"{type(e).__name__}: {e}", msg.get("seq"))
        if not owned and self.owner == peer:  # a hello that opened this peer's session
            owned = True
            if self.recorder is not None:
                self.recorder.incoming(peer, self._redacted(msg, raw))
        if not owned:
            self._foreign(peer, decode(reply).get("code", "?"), raw)
        elif self.recorder is not None:
            self.recorder.outgoing(peer, reply)
        return reply

    def _foreign(self, peer: bytes, code: str, raw: bytes) -> None:
        """A message from a peer that holds no session: counted, never kept."""
        self.stats["foreign"] += 1
        if self.recorder is not None:
            self.recorder.foreign_rejected(peer, code, len(raw))

    @staticmethod
    def _redacted(msg: dict, raw: bytes) -> bytes:
        """What the recording keeps of a request: the raw bytes, except a hello's token."""
        if msg["type"] == "hello" and msg.get("token") is not None:
            return encode({**msg, "token": "<redacted>"}, msg["v"])
        return raw

    def _error(self, code, message, ref) -> bytes:
        self.stats["errors"] += 1
        # bounded: never echoes unbounded input
        return encode(error_message(code, message, ref), self._version)

    def _dispatch(self, peer: bytes, msg: dict) -> bytes:
        mtype = msg["type"]
        if mtype == "hello":
            return self._hello(peer, msg)
        if peer != self.owner:
            raise ProtocolError(
                ErrorCode.NO_SESSION,
                "no session for this client (never said hello, or another client took the hand "
                "over, or the server restarted): send hello, then reset",
            )
        self._owner_seen = time.monotonic()
        self._timed_out = False
        if mtype == "bye":
            self._go_safe("bye")  # an episode left running ends in the safe state
            self.owner = None
            return encode({"type": "goodbye"}, self._version)
        seq = msg["seq"]
        if seq == self._last_seq and self._last_reply is not None:
            return self._last_reply  # a retried request: the same reply, not a second action
        if seq <= self._last_seq:
            raise ProtocolError(
                ErrorCode.OUT_OF_ORDER, f"seq {seq} is not above the last one ({self._last_seq})"
            )
        reply = self._reset(msg) if mtype == "reset" else self._command(msg)
        # only a request that was carried out moves the sequence on: a refused one (raised
        # above) can be retried as it is and is processed anew
        self._last_seq, self._last_reply = seq, reply
        return reply

    def _hello(self, peer: bytes, msg: dict) -> bytes:
        cfg = self.cfg
        if cfg.token is not None:
            given = msg.get("token")
            if given is None or not hmac.compare_digest(given.encode(), cfg.token.encode()):
                self.stats["unauthorized"] += 1
                raise ProtocolError(
                    ErrorCode.UNAUTHORIZED,
                    "this hand server needs its owner token in hello: pass token=... "
                    f"(HardwareHandEnv / env.kwargs.token, or ${TOKEN_ENV})",
                )
        if self.owner is not None and peer != self.owner:
            silent = time.monotonic() - self._owner_seen
            expired = silent > cfg.session_timeout or self._timed_out
            if not (expired or msg.get("takeover")):
                self.stats["busy"] += 1
                raise ProtocolError(
                    ErrorCode.BUSY,
                    f"another client owns the hand (state {self.state}, its last request "
                    f"{silent:.1f} s ago): wait for its bye or {cfg.session_timeout:g} s of its "
                    "silence, or send hello with takeover=true (the hand goes to its safe "
                    "state first)",
                )
        self._go_safe("hello")  # a new session never inherits a running episode
        self.owner = peer
        self._owner_seen = time.monotonic()
        self._timed_out = False
        self.session = uuid.uuid4().hex[:12]
        self._session_version = msg["v"]  # the session speaks its hello's version
        self._last_seq, self._last_reply = -1, None
        return encode({
            "type": "welcome", "session": self.session, "server": SERVER_NAME,
            "hand": self.backend.description.summary(), "timing": self.backend.timing,
            "limits": cfg.limits(), "privileged": list(self.backend.privileged),
            "mode": {"realtime": cfg.realtime, "speed": cfg.speed, "grace": cfg.grace,
                     "safe_state": cfg.safe_state, "backend": type(self.backend).__name__,
                     "auth": "token" if cfg.token is not None else "none",
                     "session_timeout": cfg.session_timeout},
            "sensors": list(self.sensors),
        }, self._session_version)  # fmt: skip

    def _go_safe(self, reason: str) -> None:
        """End a running episode through the safe state: one period at zero motion with the
        safe command, then ``safe`` (a real-time server's watchdog keeps holding it)."""
        if self.state != "running":
            return
        self.stats["safe_entries"] += 1
        self.state = "safe"
        self._safe_run = 0
        try:
            obs, limited, scale = self._drive(np.zeros(6), *self._safe_command())
        except Exception:  # noqa: BLE001 - the hand failed on its own: the episode is over
            self.state = "ended"
            return
        self._after_internal_period(obs, "safe_state", limited, scale, reason=reason)

    def _reset(self, msg: dict) -> bytes:
        obs = self.backend.reset(msg["seed"])
        self._serve_clipped(obs)
        self.state = "ended" if obs["lost"] else "running"
        self.step_index = 0
        self.missed_periods = 0
        self._safe_run = 0
        self.force_watch.reset()
        self._release = False
        self._last_velocity = np.zeros(6)
        self._learn(obs, None, 1.0)
        self._last_force = np.minimum(np.asarray(obs["applied_finger_forces"], dtype=float),
                                      self.cfg.max_finger_force)  # fmt: skip
        now = time.monotonic()
        self._last_command_at = self._period_end = now
        self._next_hold_at = now + self.period
        return self._observation(msg["seq"], obs, None, reset=True)

    def _command(self, msg: dict) -> bytes:
        if self.state == "safe":
            raise ProtocolError(
                ErrorCode.SAFE_STATE,
                f"the hand is in its safe state ({self.cfg.safe_state}: no commands within "
                f"{self.cfg.grace} s, or a hello/bye ended the episode): send reset to start a "
                "new episode",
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
                f"command: 'finger_forces' needs {nf} values, got {list(fingers.shape)}",
            )
        clamped = bool((velocity != msg["velocity"]).any())
        if grasp is not None:
            clamped |= not 0 <= grasp <= cfg.max_grasp_force
            grasp = float(np.clip(grasp, 0.0, cfg.max_grasp_force))
        else:
            clamped |= bool(((fingers < 0) | (fingers > cfg.max_finger_force)).any())
            fingers = np.clip(fingers, 0.0, cfg.max_finger_force)
        obs, limited, scale = self._drive(velocity, grasp, fingers)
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
        self._next_hold_at = max(end + self.period, time.monotonic())
        if obs["lost"]:
            self.state = "ended"
        missed, self.missed_periods = self.missed_periods, 0
        applied = {"velocity": velocity, "grasp_force": None if grasp is None else grasp * scale,
                   "clamped": clamped, "limited": limited, "force_scale": scale}  # fmt: skip
        return self._observation(msg["seq"], obs, applied, missed=missed, received=arrival)

    # --- force limiting ---
    def _drive(self, velocity, grasp, fingers) -> tuple[dict, bool, float]:
        """One backend period with the force targets scaled (all together) so that the
        predicted measured normal force of every fingertip stays within max_finger_force;
        returns (observation, whether the targets were lowered, the scale).

        After a period that ended with a fingertip above ``max_finger_force + force_tolerance``
        (the targets, already limited, did not explain the force) this period is a **force
        release** instead: zero targets (the hand opens) and the last velocity kept (no
        acceleration, which is what pressed a loose object onto one fingertip); if a fingertip
        is still above the limit at the end of the release, the episode ends (``lost``)."""
        limit = self.cfg.max_finger_force
        release = self._release and getattr(self.backend, "obeys_commands", True)
        if release:
            scale = 0.0
            velocity = self._last_velocity.copy()
            self.stats["force_releases"] += 1
        else:
            targets = self._shares * grasp if grasp is not None else np.asarray(fingers, float)
            predicted = self._gain * _squeeze_peak(targets)  # N: the largest expected force
            scale = min(1.0, limit / predicted) if predicted > limit else 1.0
        if grasp is not None:
            grasp = grasp * scale
        else:
            fingers = fingers * scale
        obs = self.backend.step(velocity, grasp, fingers)
        self._last_velocity = np.asarray(velocity, dtype=float).copy()
        self._serve_clipped(obs)
        over_at_end = self._learn(obs, grasp, scale)
        self._release = over_at_end and not release
        if over_at_end and release:
            # the open hand still presses above its limit: nothing the server commands lowers
            # it (a wedged object); the episode ends with the hand open
            obs["lost"] = True
            obs["force_limit_end"] = True
            self.stats["force_limit_ends"] += 1
        obs["force_release"] = release
        limited = scale < 1.0
        self.stats["force_limited"] += int(limited)
        self._last_force = np.minimum(np.asarray(obs["applied_finger_forces"], dtype=float),
                                      limit)  # fmt: skip
        return obs, limited, scale

    def _learn(self, obs: dict, grasp: float | None, scale: float) -> bool:
        """Update the limiter's model from the period just run: the measured peak normal force
        per N of the squeeze's predicted peak (at least 1: never trust a fingertip to press less
        than its target), and each fingertip's share of F*; feed the violation watch. Returns
        whether a fingertip ended the period above ``max_finger_force + force_tolerance``."""
        normal = measured_normal(obs["force"], self._normals)
        over = self.force_watch.update(normal)
        self.stats["over_limit_periods"] += int(over > 0)
        obs["over_limit"] = over
        if not getattr(self.backend, "obeys_commands", True):
            return False  # replayed forces do not answer our targets
        last = np.nan_to_num(np.asarray(normal, dtype=float)[-1], nan=-np.inf)
        over_at_end = bool((last > self.force_watch.threshold).any())
        applied = np.asarray(obs["applied_finger_forces"], dtype=float)
        peak = _squeeze_peak(applied)
        if peak > 0.5 and np.isfinite(normal).any():  # N: below it the ratio is noise
            self._gain = max(1.0, float(np.nanmax(normal)) / peak)
        if grasp is not None and grasp > 0.5 and not self._shares_known:
            self._shares = np.maximum(self._shares, applied / grasp)
        return over_at_end

    def _serve_clipped(self, obs: dict) -> None:
        """A backend that cannot obey (replay) never serves a fingertip force above the
        limit: such samples are scaled down to it (direction kept) and counted."""
        if getattr(self.backend, "obeys_commands", True):
            return
        limit = self.cfg.max_finger_force
        force = np.asarray(obs["force"], dtype=float)
        normal = measured_normal(force, self._normals)
        over = np.nan_to_num(normal, nan=0.0) > limit
        if over.any():
            factor = np.where(over, limit / np.where(over, normal, 1.0), 1.0)
            obs["force"] = force * factor[..., None]
            self.stats["served_clipped"] += int(over.sum())

    def _observation(
        self, seq, obs, applied, reset=False, missed=0, internal=None, received=None, version=None
    ) -> bytes:
        forces = np.minimum(np.asarray(obs["applied_finger_forces"], dtype=float),
                            self.cfg.max_finger_force)  # fmt: skip
        applied = dict(applied or {"velocity": np.zeros(6), "grasp_force": None, "clamped": False,
                                   "limited": False, "force_scale": 1.0})  # fmt: skip
        applied["finger_forces"] = forces
        return encode({
            "type": "observation", "seq": seq, "step": self.step_index,
            "stamp": time.monotonic(), "time": obs["time"], "force": obs["force"],
            "location": obs["location"], "contact": obs["contact"], "qpos": obs["qpos"],
            "qvel": obs["qvel"], "base_position": obs["base_position"],
            "base_quaternion": obs["base_quaternion"], "applied": applied,
            "status": {"lost": bool(obs["lost"]), "reset": reset, "state": self.state,
                       "missed_periods": missed, "internal": internal,
                       "received": received, "over_limit": int(obs.get("over_limit", 0)),
                       "force_violations": self.measured_force_violations,
                       "force_release": bool(obs.get("force_release", False)),
                       "force_limit_end": bool(obs.get("force_limit_end", False))},
            "privileged": obs.get("privileged") or None,
            "slip": obs.get("slip") if "slip" in self.sensors else None,
        }, self._version if version is None else version)  # fmt: skip

    # --- watchdog (real-time servers) ---
    def _safe_command(self) -> tuple[float | None, np.ndarray | None]:
        """(F*, per-finger targets) of the safe state."""
        if self.cfg.safe_state == "release":
            return 0.0, None
        if self.cfg.safe_force is not None:
            return float(np.clip(self.cfg.safe_force, 0.0, self.cfg.max_grasp_force)), None
        return None, self._last_force

    def _watchdog(self) -> None:
        """Run the period that is due, if one is (hold, or the safe state after ``grace``).
        One period per call: when a step takes longer than the period, the periods missed
        beyond one are dropped and counted (``dropped_periods``) instead of caught up, so the
        server returns to its socket between any two steps."""
        now = time.monotonic()
        if self.state not in ("running", "safe") or now < self._next_hold_at:
            return
        if self.state == "running" and now - self._last_command_at > self.cfg.grace:
            self.state = "safe"
            self._safe_run = 0
            self._timed_out = True
            self.stats["safe_entries"] += 1
        kind = "safe_state" if self.state == "safe" else "hold"
        command = self._safe_command() if kind == "safe_state" else (None, self._last_force)
        try:
            obs, limited, scale = self._drive(np.zeros(6), *command)
        except Exception:  # noqa: BLE001 - the hand failed on its own: end the episode
            self.state = "ended"
            return
        self._after_internal_period(obs, kind, limited, scale)
        self._period_end = self._next_hold_at
        self._next_hold_at += self.period
        behind = time.monotonic() - self._next_hold_at
        if behind > self.period:  # more than one period late: drop, do not catch up
            dropped = int(behind // self.period)
            self.stats["dropped_periods"] += dropped
            self._next_hold_at += dropped * self.period

    def _after_internal_period(self, obs, kind: str, limited: bool, scale: float,
                               reason: str | None = None) -> None:  # fmt: skip
        """Book-keeping of a period the server ran itself (hold, safe state)."""
        if kind == "safe_state":
            self.stats["safe_periods"] += 1
            self._safe_run += 1
        else:
            self.stats["holds"] += 1
            self.missed_periods += 1
        self.step_index += 1
        if obs["lost"]:
            self.state = "ended"
        applied = {"velocity": np.zeros(6), "grasp_force": None, "clamped": False,
                   "limited": limited, "force_scale": scale}  # fmt: skip
        raw = self._observation(-1, obs, applied, internal=reason or kind,
                                version=self._session_version)  # fmt: skip
        # a hand left in its safe state keeps running; its first periods are recorded, not
        # hours of them
        if self.recorder is not None and self._safe_run <= MAX_RECORDED_SAFE_PERIODS:
            self.recorder.internal(raw)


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
    p.add_argument("--shape", default=None, choices=("box", "prism", "hammer"), help="sim: object")
    p.add_argument("--size", type=float, nargs="+", default=None, help="sim: object extents, m")
    p.add_argument("--com-offset", type=float, nargs=3, default=None,
                   help="sim: object centre of mass from the grasp centre, m")  # fmt: skip
    p.add_argument("--sensor", default="ideal", choices=("ideal", "realistic"))
    p.add_argument(
        "--taxels",
        action="store_true",
        help="sim: the fingertips are taxel arrays; observations carry their slip velocity "
        "(protocol version 2)",
    )
    p.add_argument(
        "--no-truth",
        action="store_true",
        help="sim: serve no ground truth (no privileged map; lost only when fingertips lose "
        "contact), as a real hand would",
    )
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
    p.add_argument("--max-linear-velocity", type=float, default=0.5, help="m/s per axis")
    p.add_argument("--max-angular-velocity", type=float, default=3.0, help="rad/s per axis")
    p.add_argument(
        "--force-tolerance",
        type=float,
        default=1.0,
        help="N a measured fingertip force may exceed --max-finger-force by",
    )
    p.add_argument(
        "--token-file",
        default=None,
        metavar="FILE",
        help=f"owner token every hello must present (default: ${TOKEN_ENV}); "
        "required to bind anything but loopback",
    )
    p.add_argument(
        "--session-timeout",
        type=float,
        default=30.0,
        help="s of the owner's silence before another client may take the hand",
    )
    p.add_argument("--record", default=None, metavar="DIR", help="write session recordings here")
    p.add_argument("--loop", action="store_true", help="replay: start over after the last episode")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    return p  # fmt: skip


def _token(path: str | None) -> str | None:
    """The owner token: the first line of ``path`` (kept out of argv, which other users of the
    machine can read), else ``$TORCHRL_ENERGY_HAND_TOKEN``, else none."""
    if path is not None:
        try:
            lines = Path(path).read_text().splitlines()
        except OSError as e:
            raise ValueError(f"--token-file {path}: cannot read ({e.strerror})") from None
        return lines[0].strip() if lines else ""
    return os.environ.get(TOKEN_ENV) or None


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        cfg = ServerConfig(
            address=args.address, realtime=args.realtime, speed=args.speed, grace=args.grace,
            safe_state=args.safe_state, safe_force=args.safe_force,
            max_grasp_force=args.max_grasp_force, max_finger_force=args.max_finger_force,
            max_linear_velocity=args.max_linear_velocity,
            max_angular_velocity=args.max_angular_velocity, force_tolerance=args.force_tolerance,
            session_timeout=args.session_timeout, token=_token(args.token_file),
            record_dir=args.record,
        )  # fmt: skip
        if args.backend == "sim":
            backend = SimBackend(
                mass=args.mass,
                friction=args.friction,
                shape=args.shape,
                size=None if args.size is None else tuple(args.size),
                com_offset=None if args.com_offset is None else tuple(args.com_offset),
                sensor=args.sensor,
                control_rate=args.control_rate,
                sensor_rate=args.sensor_rate,
                no_truth=args.no_truth,
                taxels=args.taxels or None,
            )
        else:
            if not args.recording:
                raise ValueError("replay needs the recording to play: serve replay FILE")
            backend = ReplayBackend(args.recording, loop=args.loop)
        server = HandServer(backend, cfg)
    except (ValueError, OSError, zmq.ZMQError) as e:
        # one line, never a traceback: what is wrong and which option or record it is
        print("error: " + " ".join(str(e).split()), file=sys.stderr)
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
