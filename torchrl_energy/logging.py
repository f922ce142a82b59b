"""Run logging with rerun: a torchrl ``Logger`` and the per-trial recording of a learning run.

``RunRecorder`` writes one ``.rrd`` per run. Timeline ``interaction`` (s of simulated or real
interaction across trials): per control step the grasp force F*, the mass estimate m~ (valid steps)
and the running reference, the step's mean applied power (W) and retained power (W/kg); in 3D the
fingertip contact points (labelled) with force arrows. Where the env supplies ground truth (a
simulator), also the slip and the object pose (a transform with its axes, and the object's shape
when the env describes it with ``object_boxes()``); a real hand's recording has neither. Timeline
``trial``: the per-trial metrics. Open it with ``rerun recording.rrd``.

``RerunLogger`` is the same backend behind torchrl's ``Logger`` interface (scalars, histograms,
hyperparameters; videos as image sequences), for users who plug it into their own trainers.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.record.loggers import Logger

__all__ = ["RerunLogger", "RunRecorder", "progress_line", "summary_text"]


def _rr():
    import rerun as rr

    return rr


class RunRecorder:
    """Streams the trials of a learning run into a rerun recording (see the module docstring).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.logging import RunRecorder
        >>> T, W, F = 3, 4, 2  # control steps, samples per window, fingertips
        >>> times = 0.1 * torch.arange(1.0, T + 1)[:, None] + torch.linspace(-0.075, 0.0, W)  # s
        >>> traj = TensorDict(  # the keys a trial's trajectory carries (no ground truth here)
        ...     action=torch.full((T, 7), 5.0),  # F* = 5 N
        ...     next={
        ...         "energy": {
        ...             "mass": torch.full((T, 1), 0.5),  # kg
        ...             "mass_reference": torch.full((T, 1), 0.5),
        ...             "valid": torch.ones(T, 1, dtype=torch.bool),
        ...             "applied_power": torch.zeros(T, 3),  # J per step
        ...             "retained_power": torch.zeros(T, 4),  # J/kg per step
        ...         },
        ...         "tactile": {
        ...             "time": times,
        ...             "position": torch.zeros(T, W, F, 3),  # m
        ...             "force": torch.zeros(T, W, F, 3),  # N
        ...         },
        ...     },
        ...     batch_size=[T],
        ... )
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     rec = RunRecorder(Path(tmp) / "recording.rrd")
        ...     rec.log_trial(traj, {"trial": 0, "grasp_duration": 0.3, "mean_force": 5.0}, t0=0.0)
        ...     rec.close()
        ...     rec = RunRecorder(Path(tmp) / "recording.rrd", resume=True)  # keeps the first file
        ...     rec.close()
        ...     sorted(f.name for f in Path(tmp).iterdir())
        ['recording.1.rrd', 'recording.rrd']
    """

    def __init__(self, path: str | Path, resume: bool = False, object_boxes: dict | None = None):
        rr = _rr()
        self.path = Path(path)
        self.earlier: Path | None = None
        if resume and self.path.exists():
            # rerun appends nothing to a finished file: keep each earlier one, numbered in the
            # order written (recording.1.rrd is the original run, .2 its first resume, ...)
            n = 1
            while (old := self.path.with_suffix(f".{n}{self.path.suffix}")).exists():
                n += 1
            self.path.rename(old)
            self.earlier = old
        self.rec = rr.RecordingStream("torchrl-energy")
        self._trial: int | None = None  # the trial timeline's value, once a trial set it
        self.rec.save(str(self.path))
        if object_boxes is not None and len(object_boxes["centers"]):
            # the object's shape, drawn in its own frame: it moves with scene/object's pose
            q = np.asarray(object_boxes["quaternions"], dtype=float)  # (w, x, y, z)
            self.rec.log(
                "scene/object/shape",
                rr.Boxes3D(
                    centers=object_boxes["centers"], half_sizes=object_boxes["half_sizes"],
                    quaternions=[rr.Quaternion(xyzw=[x, y, z, w]) for w, x, y, z in q],
                    colors=[[200, 160, 90]],
                ),
                static=True,
            )  # fmt: skip

    def log_trial(self, traj: TensorDictBase, row: dict, t0: float) -> None:
        rr, rec = _rr(), self.rec
        nxt = traj["next"]
        force = traj["action"][:, 6].numpy()
        mass = nxt["energy", "mass"].squeeze(-1).numpy()
        valid = nxt["energy", "valid"].squeeze(-1).numpy()
        ref = nxt["energy", "mass_reference"].squeeze(-1).numpy()
        # the energy state holds each control step's energy (J, J/kg); the recording shows the
        # step's mean power, W and W/kg, on the time axis it is plotted against
        times_w = nxt["tactile", "time"].double()
        dt = (times_w[:, -1] - times_w[:, 0]) * times_w.shape[-1] / max(times_w.shape[-1] - 1, 1)
        dt = torch.where(dt > 0, dt, torch.ones_like(dt)).numpy()
        pa = nxt["energy", "applied_power"].sum(-1).double().numpy() / dt
        pr = nxt["energy", "retained_power"].sum(-1).double().numpy() / dt
        contacts = nxt["tactile", "position"][:, -1].numpy()
        forces = nxt["tactile", "force"][:, -1].numpy()
        # ground truth only where the env supplies it (a real hand: none of it)
        truth = nxt.get("privileged", None)
        keys = set(truth.keys()) if truth is not None else set()
        slip = truth["slip"].squeeze(-1).numpy() if "slip" in keys else None
        pose = {"object_position", "object_orientation"} <= keys
        obj = truth["object_position"].numpy() if pose else None
        quat = truth["object_orientation"].numpy() if pose else None  # (w, x, y, z)
        times = t0 + nxt["tactile", "time"][:, -1].numpy()
        n_steps, n_tips = contacts.shape[0], contacts.shape[-2]
        names = [f"fingertip {k}" for k in range(n_tips)]
        if n_steps:
            # one send_columns call per entity for the whole trial (a log call per step and
            # entity cost ~0.4 ms each, 8 s of a 10-trial run); the rows are those the log
            # calls wrote: the same times (set_time's round(1e9 s) ns), components and timelines
            # ("trial" from the previous trial's rows on, "log_time" the wall clock)
            nanos = np.rint(1e9 * times.astype(np.float64)).astype(np.int64)
            now = np.int64(time.time_ns())
            every = np.ones(n_steps, dtype=bool)

            def send(entity: str, rows: np.ndarray, columns) -> None:
                if not rows.any():
                    return
                n = int(rows.sum())
                index = [
                    rr.TimeColumn("interaction", duration=nanos[rows].astype("timedelta64[ns]")),
                    rr.TimeColumn("log_time", timestamp=np.full(n, now, "datetime64[ns]")),
                ]
                if self._trial is not None:
                    index.append(rr.TimeColumn("trial", sequence=np.full(n, self._trial)))
                rec.send_columns(entity, indexes=index, columns=columns)

            def scalars(entity: str, values: np.ndarray, rows: np.ndarray = every) -> None:
                send(entity, rows, rr.Scalars.columns(scalars=values[rows].astype(np.float64)))

            scalars("control/grasp_force_N", force)
            scalars("energy/mass_estimate_kg", mass, valid.astype(bool))
            scalars("energy/mass_reference_kg", ref)
            scalars("energy/applied_power_W", pa)
            scalars("energy/retained_power_W_per_kg", pr)
            if slip is not None:
                scalars("truth/slip_mm", slip, np.isfinite(slip))
            per_step = [n_tips] * n_steps
            points = rr.Points3D.columns(
                positions=contacts.reshape(-1, 3), labels=names * n_steps
            ).partition(per_step)
            send("scene/contacts", every, [*points, *rr.Points3D.columns(radii=[0.003] * n_steps)])
            arrows = rr.Arrows3D.columns(
                origins=contacts.reshape(-1, 3), vectors=(0.005 * forces).reshape(-1, 3)
            )
            send("scene/forces", every, arrows.partition(per_step))
            if pose:
                at = np.isfinite(obj).all(-1)
                pose_at = rr.Transform3D.columns(
                    translation=obj[at],
                    quaternion=quat[at][:, [1, 2, 3, 0]],  # xyzw
                )
                send("scene/object", at, pose_at)
                first = np.zeros(n_steps, dtype=bool)
                first[0] = at[0]
                rgb = [[255, 0, 0], [0, 255, 0], [0, 0, 255]]
                axes = rr.Arrows3D.columns(
                    origins=np.zeros((3, 3)), vectors=0.03 * np.eye(3), colors=rgb
                ).partition([3])
                send("scene/object/axes", first, axes)
            rec.set_time("interaction", duration=float(times[-1]))
        rec.set_time("trial", sequence=int(row["trial"]))
        self._trial = int(row["trial"])
        for key in ("grasp_duration", "mean_force", "max_slip_mm", "mass_estimate_final"):
            if row.get(key) is not None:
                rec.log(f"trials/{key}", rr.Scalars([float(row[key])]))

    def close(self) -> None:
        """Finish the file (rerun writes its footer when the stream disconnects)."""
        self.rec.flush()
        self.rec.disconnect()


def progress_line(row: dict, cfg) -> str:
    """One line per trial: what a user watches while the run learns."""
    bar_len = 20
    frac = min(1.0, row["grasp_duration"] / cfg.task.duration)
    bar = "#" * int(round(frac * bar_len)) + "." * (bar_len - int(round(frac * bar_len)))
    mass = row["mass_estimate_final"]
    # truth-only figures appear when the env measured them (a real hand: never)
    true = f" (true {row['true_mass']:g})" if row.get("true_mass") is not None else ""
    slip = f"  slip {row['max_slip_mm']:5.1f} mm" if row.get("max_slip_mm") is not None else ""
    return (
        f"trial {row['trial'] + 1:>3}/{cfg.loop.trials} [{bar}] held {row['grasp_duration']:5.1f}"
        f" s  F* {row['mean_force']:5.2f} N  m~ {mass:5.3f} kg{true}{slip}  interaction "
        f"{row['interaction_time']:6.1f} s  ({row['policy']}, "
        f"{row['collect_s'] + row['fit_s']:.1f} s wall)"
    )


def summary_text(metrics: list[dict], target: float) -> str:
    """The paragraph a run ends with: how long it took to hold the object for the target time,
    where the force settled against the random trial's, and the mass estimate."""
    if not metrics:
        return "no trial ran"
    held = [r for r in metrics if r["grasp_duration"] >= target - 1e-6]
    if held:
        first = (f"the first {target:g} s grasp came after {held[0]['interaction_time']:.1f} s "
                 f"of interaction (trial {held[0]['trial'] + 1})")  # fmt: skip
    else:
        longest = max(r["grasp_duration"] for r in metrics)
        first = f"no trial held for {target:g} s yet (longest {longest:.1f} s)"
    random = [r for r in metrics if r["policy"] == "random"]
    last = metrics[-1]
    parts = [f"{len(metrics)} trials, {last['interaction_time']:.1f} s of interaction: {first}."]
    force = (f"The last trial held {last['grasp_duration']:.1f} s at a mean F* of "
             f"{last['mean_force']:.2f} N")  # fmt: skip
    if random:
        r0 = random[0]
        force += f" (the random trial: {r0['grasp_duration']:.1f} s at {r0['mean_force']:.2f} N)"
    if held and held[0] is not last:
        force += f"; at the first full grasp it was {held[0]['mean_force']:.2f} N"
    parts.append(force + ".")
    mass = f"Tactile mass estimate m~ {last['mass_estimate_final']:.3f} kg"
    if last.get("true_mass") is not None:
        err = last.get("mass_rel_err")
        mass += f" (true {last['true_mass']:g} kg" + (
            f", {err:.1%} off)" if err is not None else ")"
        )
    parts.append(mass + ".")
    return " ".join(parts)


class RerunLogger(Logger):
    """torchrl ``Logger`` writing to a rerun recording (``<log_dir>/<exp_name>.rrd``).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> import torch
        >>> from torchrl_energy.logging import RerunLogger
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     logger = RerunLogger("demo", log_dir=tmp)
        ...     for step in range(3):
        ...         logger.log_scalar("train/loss", 1.0 / (step + 1), step=step)
        ...     logger.log_hparams({"lr": 0.05, "num_features": 256})
        ...     logger.log_histogram("grasp_force_N", torch.linspace(0.0, 15.0, 100))
        ...     logger.close()  # writes the file's footer
        ...     path = Path(tmp) / "demo.rrd"
        ...     path.exists(), path.stat().st_size > 0
        (True, True)
    """

    def __init__(self, exp_name: str, log_dir: str = "runs", **kwargs):
        self._path = Path(log_dir) / f"{exp_name}.rrd"
        self._path.parent.mkdir(parents=True, exist_ok=True)
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    def _create_experiment(self):
        # rerun application ids allow letters, digits, '-' and '_' only (it renames others, with
        # a warning): the experiment's name goes into the id with everything else made '_'
        safe = re.sub(r"[^A-Za-z0-9_-]", "_", self.exp_name)
        rec = _rr().RecordingStream(f"torchrl-energy-{safe}")
        rec.save(str(self._path))
        return rec

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        if step is not None:
            self.experiment.set_time("step", sequence=int(step))
        self.experiment.log(name, _rr().Scalars([float(value)]))

    def log_video(self, name: str, video: torch.Tensor, step: int | None = None, **kwargs):
        """``video`` [T, C, H, W] uint8 frames, logged as an image per frame."""
        frames = video.detach().cpu().numpy()
        for i, frame in enumerate(frames):
            self.experiment.set_time("frame", sequence=(step or 0) * len(frames) + i)
            self.experiment.log(name, _rr().Image(np.moveaxis(frame, 0, -1)))

    def log_hparams(self, cfg) -> None:
        items = cfg.items() if hasattr(cfg, "items") else vars(cfg).items()
        text = "\n".join(f"{k}: {v}" for k, v in items)
        self.experiment.log("hparams", _rr().TextDocument(text), static=True)

    def log_histogram(self, name: str, data, **kwargs) -> None:
        values = np.asarray(torch.as_tensor(data).detach().cpu()).ravel()
        counts, _ = np.histogram(values, bins=kwargs.get("bins", 30))
        self.experiment.log(name, _rr().BarChart(counts))

    def close(self) -> None:
        """Finish the recording file."""
        self.experiment.flush()
        self.experiment.disconnect()

    def __repr__(self) -> str:
        return f"RerunLogger(exp_name={self.exp_name}, path={self._path})"
