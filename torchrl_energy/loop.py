"""Iterative model-based RL for grasp force (the paper's online learning pipeline).

A trial is one episode (up to the task's 25 s at 10 Hz), an ``env.rollout`` that ends at the
env's done flags (``LearningRun.collect``). The first ``loop.random_trials`` explore with
piecewise-constant random forces; afterwards the policy is the nominal motion plus pMPC on the
learned model. After every trial the transitions join a ``TensorDictReplayBuffer``, the model
is refit on all of them (hyperparameters by marginal likelihood, energy states
clipped to their 1-99% quantiles), the planner's mass prior becomes the trial's final mass
estimate, its starting force the mean force of the last trial that held, and a checkpoint is
written. A learned trial that loses the object raises the planner's lower force bound for good
to the mean force of its last second x (1 + ``loop.loss_floor_margin``). The loop stops at the
trial budget or once ``loop.success_trials`` consecutive trials hold for the target duration
(``loop.success_trials=0``: always the whole budget).

Everything a trial does is a function of (seed, trial index, data so far): env seed, exploration
seed and planner noise are reseeded per trial, so a run resumed from its last checkpoint produces
the same next trials as one that was never interrupted.

Outputs in ``<out_dir>/<run_name>/``: ``config.yaml``, ``metrics.jsonl`` (one line per trial),
``checkpoint.pt``, ``recording.rrd`` (rerun) and ``learning.png``.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import os
import statistics
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, EnvBase, TransformedEnv

from torchrl_energy.baselines import FeedbackCtrl, FixedForce, RandomForce
from torchrl_energy.config import LEARNING_METHODS, OBSERVED_METHODS, TrainConfig
from torchrl_energy.errors import CheckpointError, ConfigError, EnvFault
from torchrl_energy.models import FourierGaussianModel
from torchrl_energy.motion import MotionPolicy
from torchrl_energy.planners import PMPC
from torchrl_energy.transforms import (
    EnergyAbstraction,
    EnergyObserved,
    InteractionObservedState,
    MassFluctuationCost,
    ObjectObservedState,
    height_cost_terms,
    slip_cost_terms,
)

__all__ = [
    "CheckpointError",
    "EnvFault",
    "LearningRun",
    "make_base_env",
    "make_env",
    "method_cost",
    "method_energy",
    "train",
]

CHECKPOINT_VERSION = 2


# the object fields every env factory takes (``task.object``), besides mass
OBJECT_KWARGS = ("shape", "size", "friction", "com_offset")


def make_base_env(cfg: TrainConfig, seed: int) -> EnvBase:
    """Build the env from ``env.factory`` ('module:function'), by name: this package never
    imports an env implementation.

    The factory is called as ``factory(mass=, motion=, duration=, seed=, shape=, size=,
    friction=, com_offset=, **env.kwargs)``: the task's object (``task.object.*``; ``size`` and
    ``com_offset`` None for the shape's own) and its ``NominalMotion`` (``task.motion.*``).
    """
    module, _, func = cfg.env.factory.partition(":")
    try:
        factory = getattr(importlib.import_module(module), func)
    except (ImportError, AttributeError) as e:
        raise ConfigError(
            f"config field 'env.factory': cannot load {cfg.env.factory!r}: {e}"
        ) from None
    kwargs = dict(cfg.env.kwargs)
    kwargs.setdefault("sensor", cfg.env.sensor)  # a preset name the env resolves
    obj = cfg.task.object
    for name in ("mass", *OBJECT_KWARGS):
        if name in kwargs:  # the undocumented way of earlier versions
            raise ConfigError(
                f"config field 'env.kwargs.{name}': the object is the task's now; set "
                f"task.object.{name} instead"
            )
    try:
        return factory(
            mass=obj.mass,
            motion=cfg.task.motion.build(),
            duration=cfg.task.duration,
            seed=seed,
            shape=obj.shape,
            size=None if obj.size is None else tuple(obj.size),
            friction=obj.friction,
            com_offset=None if obj.com_offset is None else tuple(obj.com_offset),
            **kwargs,
        )
    except (TypeError, ValueError) as e:
        # a misspelt or ill-typed env.kwargs entry, or a value the env refuses: name it
        raise ConfigError(
            f"config field 'env.kwargs' ({cfg.env.factory}, kwargs {sorted(kwargs)}): {e}"
        ) from None


def method_energy(cfg: TrainConfig) -> EnergyAbstraction:
    """The method's energy transform: ``EnergyObserved`` (energy_observed) or
    ``EnergyAbstraction`` (every other method: the tactile energy state)."""
    m = cfg.method
    return (EnergyObserved if m.name == "energy_observed" else EnergyAbstraction)(
        dissipation=m.dissipation
    )


def method_cost(cfg: TrainConfig) -> MassFluctuationCost:
    """The method's cost as a reward transform (``method.energy_scale``, ``effort_weight``,
    ``force_scale``): reward = -cost."""
    m = cfg.method
    return MassFluctuationCost(
        energy_scale=m.energy_scale,
        effort_weight=m.effort_weight,
        force_scale=m.force_scale,
        dissipation_weight=m.dissipation_weight,
    )


def make_env(cfg: TrainConfig, seed: int, extra=(), energy=None, cost=None) -> TransformedEnv:
    """A run's env: ``env.factory``'s env (seeded with ``seed``) with the method's transforms
    (its energy transform, the observed state of the observed-state baselines), its cost, then
    ``extra`` (the learning loop: the planner's primer; ``torchrl_energy.rl``: force control).
    ``energy`` and ``cost`` default to :func:`method_energy` and :func:`method_cost`. Fails with
    a ``ConfigError`` naming the field when the env cannot serve the method."""
    m = cfg.method
    energy = method_energy(cfg) if energy is None else energy
    cost = method_cost(cfg) if cost is None else cost
    transforms = [energy]
    if m.name == "object_observed":
        transforms.append(ObjectObservedState())
    elif m.name == "interaction_observed":
        transforms.append(InteractionObservedState())
    base = make_base_env(cfg, seed=seed)
    _check_truth_available(base, m.name, cfg.env.name)
    _check_slip_available(base, energy, cfg.env.name)
    _check_control_period(base, cfg.task.control_period, cfg.env.name)
    return TransformedEnv(base, Compose(*transforms, cost, *extra))


class LearningRun:
    """One learning run: build, run trials, checkpoint, resume (see the module docstring)."""

    def __init__(self, cfg: TrainConfig, echo=print):
        # one thread: reductions run in a fixed order, so runs (and resumed runs) are repeatable,
        # and parallel runs of a sweep do not oversubscribe the cores
        torch.set_num_threads(1)
        torch.manual_seed(cfg.seed)
        self.cfg = cfg
        self.echo = echo
        self.dir = Path(cfg.resume) if cfg.resume else Path(cfg.out_dir) / cfg.run_name
        self.motion = cfg.task.motion.build()
        self.learning = cfg.method.name in LEARNING_METHODS
        m = cfg.method
        self.cost = method_cost(cfg)
        observed = m.name in OBSERVED_METHODS
        self.state_key = ("observed", "state") if observed else ("energy", "state")
        energy = method_energy(cfg)
        self.model = FourierGaussianModel(
            # the observed state [q - q_0, velocity], or the energy state (10, 11 with P^D)
            state_dim=6 if observed else energy.state_size,
            num_features=cfg.model.num_features,
            seed=cfg.seed,
            spectral=cfg.model.spectral,
            learn_frequencies=cfg.model.learn_frequencies,
            calibration_folds=cfg.model.calibration_folds,
            residual_points=cfg.model.residual_points,
            state_key=self.state_key,
            next_state_key=("next", *self.state_key),
        )
        cost_terms, planner_cost = None, self.cost
        if observed:
            cost_terms = (
                height_cost_terms(m.height_goal)
                if m.name == "object_observed"
                else slip_cost_terms()
            )
            planner_cost = MassFluctuationCost(
                energy_scale=m.state_scale, effort_weight=m.effort_weight, force_scale=m.force_scale
            )
        p = cfg.planner
        self.planner = PMPC(
            self.model, planner_cost, self.motion, method=p.method, uncertainty=p.uncertainty,
            horizon=p.horizon, control_period=cfg.task.control_period,
            force_bounds=(p.force_min, p.force_max), particles=p.particles,
            candidates=p.candidates, elites=p.elites, iterations=p.iterations, knots=p.knots,
            gradient_steps=p.gradient_steps, learning_rate=p.learning_rate, risk=p.risk,
            max_force_change=p.max_force_change, max_force_decrease=p.max_force_decrease,
            initial_force=0.5 * (cfg.loop.random_force_min + cfg.loop.random_force_max),
            seed=cfg.seed, state_key=self.state_key, cost_terms=cost_terms,
        )  # fmt: skip
        self.env = make_env(cfg, cfg.seed, extra=[self.planner.primer()], energy=energy,
                            cost=self.cost)  # fmt: skip
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(1_000_000))
        self.metrics: list[dict] = []
        self.trial = 0
        self.interaction = 0.0
        self.recorder = None
        # only now, with the config checked and the env built, is anything on disk touched
        claim_run_dir(self.dir, bool(cfg.resume), echo)

    # --- policies ---
    def _policy(self, trial: int):
        cfg = self.cfg
        base = MotionPolicy(self.motion, cfg.task.control_period)
        name = cfg.method.name
        if name == "fixed_force":
            return TensorDictSequential(base, FixedForce(cfg.method.fixed_force))
        if name == "feedback_ctrl":
            return TensorDictSequential(
                base,
                FeedbackCtrl(
                    cfg.method.base_force,
                    cfg.method.gain,
                    min_force=cfg.planner.force_min,
                    max_force=cfg.planner.force_max,
                ),
            )
        if trial < cfg.loop.random_trials or len(self.buffer) == 0:
            lp = cfg.loop
            return TensorDictSequential(
                base,
                RandomForce(
                    lp.random_force_min,
                    lp.random_force_max,
                    lp.random_hold,
                    seed=cfg.seed * 10_007 + trial,
                ),  # fmt: skip
            )
        self.planner.generator.manual_seed(cfg.seed * 7_919 + trial)
        return TensorDictSequential(base, self.planner)

    # --- one trial ---
    def run_trial(self) -> dict:
        cfg, k = self.cfg, self.trial
        self.env.set_seed(cfg.seed * 1_000_003 + k)
        steps = int(round(cfg.task.duration / cfg.task.control_period))
        policy = self._policy(k)
        t0 = time.perf_counter()
        traj = self.collect(policy, steps)
        collect_s = time.perf_counter() - t0
        fit_stats = {}
        if self.learning:
            keep = [
                self.state_key,
                "action",
                ("next", *self.state_key),
                ("next", "energy", "valid"),
            ]
            self.buffer.extend(traj.select(*keep).clone())
            t1 = time.perf_counter()
            fit_stats = self.model.fit(
                _clip_states(self.buffer[:], cfg.model.clip_quantile, self.state_key),
                iterations=cfg.model.iterations, lr=cfg.model.learning_rate,
                max_points=cfg.model.max_points,
            )  # fmt: skip
            fit_stats["fit_s"] = time.perf_counter() - t1
            ref = float(traj["next", "energy", "mass_reference"][-1])
            if ref > 0:
                self.planner.reference_prior = ref
            lost = bool(traj["next", "terminated"].any())
            if not lost:
                # the next trial starts from the force that held this one, not from scratch
                self.planner.initial_force = float(traj["action"][:, 6].mean())
            elif cfg.loop.loss_floor and k >= cfg.loop.random_trials:
                self._raise_floor(traj)
        row = self._metrics(traj, k, collect_s, fit_stats)
        self.metrics.append(row)
        if self.recorder is not None:
            self.recorder.log_trial(traj, row, self.interaction - row["duration"])
        self.trial += 1
        return row

    def collect(self, policy, steps: int) -> TensorDictBase:
        """One episode of at most ``steps`` control steps under ``policy``, ended by the env's
        own done flags: no step after them and no reset.

        A torchrl ``Collector`` batch goes on stepping and resets the env at an episode's end
        (on a real hand another grasp, on a replayed recording the next episode, in simulation
        up to a whole discarded trial after an early loss). The policy is first called once on
        a copy of the reset state, as the Collector does to learn its output keys: that call
        draws from the planner's generator, and keeping it keeps every trial the same as the
        Collector-collected trials of earlier versions (tested)."""
        with torch.no_grad():
            start = self.env.reset()
            policy(start.copy())
            return self.env.rollout(
                steps, policy, auto_reset=False, tensordict=start, break_when_any_done=True
            )

    def _raise_floor(self, traj: TensorDictBase) -> None:
        """A learned trial lost the object: its last second's mean force, plus the margin,
        becomes the planner's lower bound for every later trial (never lowered again)."""
        steps = max(1, int(round(1.0 / self.cfg.task.control_period)))
        at_loss = float(traj["action"][-steps:, 6].mean())
        floor = min(at_loss * (1 + self.cfg.loop.loss_floor_margin), self.planner.f_max)
        if floor > self.planner.f_min:
            self.planner.f_min = floor
            self.planner.initial_force = max(self.planner.initial_force, floor)

    def _metrics(self, traj: TensorDictBase, k: int, collect_s: float, fit: dict) -> dict:
        nxt = traj["next"]
        period = self.cfg.task.control_period
        duration = grasp_duration(traj, period)
        steps = traj.shape[0]
        self.interaction += steps * period
        valid = nxt["energy", "valid"].squeeze(-1)
        masses = nxt["energy", "mass"].squeeze(-1)[valid]
        ref = float(nxt["energy", "mass_reference"][-1])
        latency = traj.get(("planner", "latency"), None)
        row = {
            "trial": k,
            "policy": "random" if self.learning and k < self.cfg.loop.random_trials else "learned",
            "grasp_duration": round(duration, 3),
            "held": not bool(nxt["terminated"].any()),
            "duration": round(steps * period, 3),
            "interaction_time": round(self.interaction, 3),
            "mass_estimate_mean": round(float(masses.mean()), 4) if len(masses) else None,
            "mass_estimate_final": round(ref, 4),
            **truth_metrics(nxt, ref),
            "mean_force": round(float(traj["action"][:, 6].mean()), 3),
            "force_floor": round(self.planner.f_min, 3),  # after this trial
            "model_nll": round(fit["nll_per_point"], 4) if "nll_per_point" in fit else None,
            "model_points": fit.get("points"),
            "planner_latency_ms_p50": (
                round(float(latency.median()) * 1000, 3) if latency is not None else None
            ),
            "collect_s": round(collect_s, 3),
            "fit_s": round(fit.get("fit_s", 0.0), 3),
        }
        dissipated = nxt.get(("energy", "dissipated_power"), None)
        if dissipated is not None:  # method.dissipation: the trial's friction work, J
            row["dissipated_energy"] = round(float(dissipated.double().sum()), 6)
        return row

    # --- run, checkpoint, resume ---
    def done(self) -> bool:
        lp = self.cfg.loop
        if self.trial >= lp.trials:
            return True
        if lp.success_trials == 0:  # a fixed budget: every method compared at the same point
            return False
        tail = self.metrics[-lp.success_trials :]
        target = self.cfg.task.duration - 1e-6
        return len(tail) == lp.success_trials and all(r["grasp_duration"] >= target for r in tail)

    def checkpoint(self) -> None:
        state = {
            "version": CHECKPOINT_VERSION,
            "config": _identity(self.cfg),
            "trial": self.trial,
            "interaction": self.interaction,
            "metrics": self.metrics,
            "model": self.model.state_dict(),
            "reference_prior": self.planner.reference_prior,
            "initial_force": self.planner.initial_force,
            "force_floor": self.planner.f_min,
            # a clone: the slice is a view of the whole preallocated storage (1e6 rows), which
            # torch.save would write out in full (measured: 117 MB for 2282 stored steps)
            "data": self.buffer[:].clone() if len(self.buffer) else None,
            "torch_rng": torch.get_rng_state(),
        }
        save_checkpoint(state, self.dir)

    def restore(self) -> bool:
        path = self.dir / "checkpoint.pt"
        state = load_checkpoint(path)
        if state is None:
            return False
        version = state.get("version") if isinstance(state, dict) else None
        if version != CHECKPOINT_VERSION:
            raise CheckpointError(
                f"checkpoint {path} has version {version}, this code reads version "
                f"{CHECKPOINT_VERSION}: resume it with the release that wrote it, or start over"
            )
        saved, now = _comparable(state["config"]), _comparable(_identity(self.cfg))
        if saved != now:
            diff = {k: (saved.get(k), v) for k, v in now.items() if saved.get(k) != v}
            raise CheckpointError(
                f"checkpoint {path} was written by another configuration (saved, now): {diff}; "
                "resume with the same task, method, model, planner, loop and seed"
            )
        self.trial, self.interaction = state["trial"], state["interaction"]
        self.metrics = state["metrics"]
        self.model.load_state_dict(state["model"])
        self.planner.reference_prior = state["reference_prior"]
        self.planner.initial_force = state["initial_force"]
        self.planner.f_min = state["force_floor"]
        if state["data"] is not None:
            self.buffer.extend(state["data"])
        torch.set_rng_state(state["torch_rng"])
        return True

    def run(self) -> list[dict]:
        from torchrl_energy.logging import RunRecorder, progress_line, summary_text
        from torchrl_energy.plots import plot_learning

        resumed = self.restore() if self.cfg.resume else False
        _write_config(self.cfg, self.dir)
        if self.cfg.log.rerun:
            boxes = getattr(self.env.base_env, "object_boxes", None)  # a sim env draws its object
            self.recorder = RunRecorder(
                self.dir / "recording.rrd", resume=resumed, object_boxes=boxes() if boxes else None
            )
        if resumed:
            self.echo(f"resumed {self.dir} at trial {self.trial}")
            if self.trial >= self.cfg.loop.trials:
                self.echo(f"the run already has {self.trial} trials (loop.trials="
                          f"{self.cfg.loop.trials}): raise loop.trials to extend it")  # fmt: skip
            if self.recorder is not None and self.recorder.earlier is not None:
                self.echo(f"the earlier recording is kept as {self.recorder.earlier}")
        # metrics.jsonl always matches the checkpoint (a killed trial left no line)
        with open(self.dir / "metrics.jsonl", "w") as fh:
            for row in self.metrics:
                fh.write(json.dumps(row) + "\n")
        start = time.perf_counter()
        last_plot = -math.inf
        while not self.done():
            row = self.run_trial()
            with open(self.dir / "metrics.jsonl", "a") as fh:
                fh.write(json.dumps(row) + "\n")
            self.checkpoint()
            if self.cfg.log.progress:
                self.echo(progress_line(row, self.cfg))
            # the PNG is redrawn at most every log.plot_every_s (a redraw costs ~0.7 s of CPU)
            # and always after the last trial
            if self.cfg.log.plots and (
                self.done() or time.perf_counter() - last_plot >= self.cfg.log.plot_every_s
            ):
                plot_learning([self.metrics], self.dir / "learning.png", self.cfg.task.duration,
                              title=self.cfg.run_name)  # fmt: skip
                last_plot = time.perf_counter()
        if self.recorder is not None:
            self.recorder.close()
        self.env.close()  # a hardware env says goodbye and stops a server it started
        wall = time.perf_counter() - start
        self.echo(
            f"{self.trial} trials, {self.interaction:.1f} s of interaction, {wall:.1f} s wall"
        )
        outputs = ["metrics.jsonl", "checkpoint.pt"]
        outputs += ["learning.png"] if self.cfg.log.plots else []
        outputs += ["recording.rrd"] if self.cfg.log.rerun else []
        self.echo(f"outputs in {self.dir}/: {', '.join(outputs)}")
        if self.cfg.log.progress:
            self.echo(summary_text(self.metrics, self.cfg.task.duration))
        return self.metrics


# the ground truth each baseline's state is built from (energy_tactile needs none)
METHOD_TRUTH = {
    "energy_observed": ("object_trajectory", "object_orientation"),
    "object_observed": ("object_position", "object_linear_velocity"),
    "interaction_observed": ("object_position",),
}


def claim_run_dir(run_dir: Path, resume: bool, echo=print) -> None:
    """Create ``run_dir`` for a run; a new run under a used name (a checkpoint there, not a
    resume) moves the old one aside to ``<name>.<timestamp>``, never overwriting it."""
    if not resume and (run_dir / "checkpoint.pt").exists():
        old = run_dir.with_name(f"{run_dir.name}.{time.strftime('%Y%m%d-%H%M%S')}")
        run_dir.rename(old)
        echo(f"moved the previous run {run_dir} to {old}")
    run_dir.mkdir(parents=True, exist_ok=True)


def save_checkpoint(state: dict, run_dir: Path) -> None:
    """``run_dir/checkpoint.pt``, written atomically: a kill never leaves half a file."""
    tmp = run_dir / "checkpoint.pt.tmp"
    torch.save(state, tmp)
    os.replace(tmp, run_dir / "checkpoint.pt")


def load_checkpoint(path: Path) -> dict | None:
    """The checkpoint at ``path`` (None when there is none); an unreadable one is a
    ``CheckpointError`` that says what to do."""
    if not path.exists():
        return None
    try:
        return torch.load(path, weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a corrupt file
        raise CheckpointError(
            f"checkpoint {path} is unreadable ({type(e).__name__}: {e}); delete it to start "
            "the run over, or resume another run directory"
        ) from None


def _check_truth_available(env: EnvBase, method: str, env_name: str) -> None:
    have = set(env.observation_spec.keys(True, True))
    missing = [k for k in METHOD_TRUTH.get(method, ()) if ("privileged", k) not in have]
    if missing:
        env.close()
        raise ConfigError(
            f"config field 'method.name': {method} builds its state from ground truth "
            f"('privileged', {missing[0]!r}) that env {env_name!r} does not supply (a real hand "
            "measures no object pose); use method=energy_tactile, which needs touch alone"
        )


def _check_slip_available(env: EnvBase, energy: EnergyAbstraction, env_name: str) -> None:
    """method.dissipation integrates the fingertips' slip velocity, which a taxel sensor gives."""
    if energy.dissipation and energy.slip_key not in env.observation_spec.keys(True, True):
        env.close()
        raise ConfigError(
            f"config field 'method.dissipation': the dissipated work needs {energy.slip_key!r} "
            f"(the fingertips' slip velocity, m/s), which env {env_name!r} does not emit: use an "
            "env with a taxel sensor (env=sim_taxels; on hardware, a hand that sends the "
            "protocol's slip field), or method.dissipation=false"
        )


def _check_control_period(env: EnvBase, period: float, env_name: str) -> None:
    """The loop counts time in ``task.control_period``; the env steps in its own period."""
    actual = getattr(env, "control_period", None)
    if actual is not None and abs(float(actual) - period) > 1e-9:
        env.close()
        raise ConfigError(
            f"config field 'task.control_period': {period:g} s, but env {env_name!r} steps every "
            f"{float(actual):g} s (its control rate); set task.control_period={float(actual):g}"
        )


def grasp_duration(traj: TensorDictBase, control_period: float) -> float:
    """How long a trial held the object, s, from the env's own done flags (no ground truth).

    A trial ends at its first ``terminated`` step (the env's loss rule: the simulator's slip
    limit, or the fingertips losing contact on a real hand); the steps before it held. A trial
    that never terminates held for all its steps."""
    steps = traj.shape[0]
    lost = bool(traj["next", "terminated"].any())
    return (steps - 1 if lost else steps) * control_period


TRUTH_METRICS = ("true_mass", "mass_rel_err", "max_slip_mm")


def truth_metrics(nxt: TensorDictBase, mass_reference: float) -> dict:
    """The figures only ground truth gives (the true mass, the mass error, the slip), for the
    ``("privileged", ...)`` keys the env emits; absent (not None, not NaN) for the rest.
    ``ground_truth`` lists the ones measured, so a reader knows what a run could measure."""
    row: dict = {}
    true = _privileged(nxt, "mass")
    if true is not None and math.isfinite(float(true[0])) and float(true[0]) > 0:
        m = float(true[0])
        row["true_mass"] = round(m, 6)
        if mass_reference > 0:
            row["mass_rel_err"] = round(abs(mass_reference - m) / m, 4)
    slip = _privileged(nxt, "slip")
    if slip is not None and torch.isfinite(slip).any():
        row["max_slip_mm"] = round(float(slip[torch.isfinite(slip)].max()), 3)
    row["ground_truth"] = [k for k in ("true_mass", "max_slip_mm") if k in row]
    return row


def _privileged(td: TensorDictBase, name: str) -> torch.Tensor | None:
    truth = td.get("privileged", None)
    return None if truth is None else truth.get(name, None)


def _clip_states(data: TensorDictBase, q: float, key=("energy", "state")) -> TensorDictBase:
    """Winsorise the energy states (and next states) per dimension to the [q, 1 - q] quantiles.

    A lost grasp produces a few transitions whose powers are 10-100x the usual ones; left as they
    are they dominate the standardisation and the Gaussian likelihood, and the model fits neither
    them nor the rest. Clipped, they stay the largest values (the planner still sees that the
    force before a drop was costly) without wrecking the fit."""
    if q <= 0:
        return data
    data = data.clone()
    both = torch.cat([data[key], data[("next", *key)]])
    lo = torch.quantile(both.double(), q, dim=0).to(both.dtype)
    hi = torch.quantile(both.double(), 1 - q, dim=0).to(both.dtype)
    for k in (key, ("next", *key)):
        data[k] = torch.maximum(torch.minimum(data[k], hi), lo)
    return data


def _identity(cfg: TrainConfig) -> dict:
    """The parts of the configuration a checkpoint must match to be resumed."""
    d = dataclasses.asdict(cfg)
    return {k: d[k] for k in ("env", "task", "method", "model", "planner", "loop", "seed")}


# model fields a checkpoint may lack (written before they existed) and what its run used then:
# fixed iid spectral points without calibration or residual variance, whatever today's defaults are
MODEL_BEFORE_FIELDS = {
    "spectral": "iid", "learn_frequencies": False, "calibration_folds": 0, "residual_points": 0,
}  # fmt: skip
# what a resume may change: the budget (a run is extended by raising it)
RESUMABLE = ("loop.trials",)


def _upgraded_identity(identity: dict) -> dict:
    """An identity of an earlier version (``task.mass``, ``task.motion`` a kind's name) in
    today's task layout, every task field filled in, so that its runs still resume."""
    from omegaconf import OmegaConf

    from torchrl_energy.config import TaskConfig, upgrade_legacy_task

    upgraded = upgrade_legacy_task(identity)
    if upgraded is identity:
        return identity
    task = OmegaConf.merge(OmegaConf.structured(TaskConfig), upgraded["task"])
    return {**upgraded, "task": dataclasses.asdict(OmegaConf.to_object(task))}


def _comparable(identity: dict) -> dict:
    """A checkpoint's identity without the fields a resume may change."""
    from torchrl_energy.config import MethodConfig, ModelConfig

    identity = _upgraded_identity(identity)
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in identity.items()}
    if isinstance(out.get("model"), dict):  # model fields added since: the values they stood for
        out["model"] = {**dataclasses.asdict(ModelConfig()), **MODEL_BEFORE_FIELDS, **out["model"]}
    if isinstance(out.get("method"), dict):  # method fields added since (dissipation): the same
        out["method"] = {**dataclasses.asdict(MethodConfig()), **out["method"]}
    env = out.get("env")
    if isinstance(env, dict) and isinstance(env.get("kwargs") or {}, dict):
        # env.kwargs.taxels joined the env recipes (false on the hardware ones): absent is false
        out["env"] = {**env, "kwargs": {"taxels": False, **(env.get("kwargs") or {})}}
    for name in RESUMABLE:
        group, field = name.split(".")
        out.get(group, {}).pop(field, None)
    planner = out.get("planner")
    if isinstance(planner, dict) and planner.get("uncertainty", "particles") == "particles":
        # the particle planner never reads the residual variance (weight samples carry the
        # basis alone): its plans, and so the run, are the same whatever residual_points is
        out.get("model", {}).pop("residual_points", None)
    return out


def _write_config(cfg: TrainConfig, path: Path) -> None:
    from omegaconf import OmegaConf

    OmegaConf.save(OmegaConf.structured(cfg), path / "config.yaml")


def train(cfg: TrainConfig, echo=print) -> list[dict]:
    """Run (or resume) a learning run; returns the per-trial metrics. ``algo=mbrl`` is this
    module's loop; ``algo=ppo`` is torchrl's PPO on the method's cost (``torchrl_energy.rl``)."""
    if cfg.algo.name != "mbrl":
        from torchrl_energy.rl import train as train_rl

        return train_rl(cfg, echo=echo)
    return LearningRun(cfg, echo=echo).run()


def summarize(metrics: list[dict], target: float) -> dict:
    """Headline numbers of a run: time to the first full-length grasp, final mass error, force."""
    first = next(
        (r["interaction_time"] for r in metrics if r["grasp_duration"] >= target - 1e-6), None
    )
    last = metrics[-1] if metrics else {}
    return {
        "trials": len(metrics),
        "time_to_target_s": first,
        "final_grasp_duration": last.get("grasp_duration"),
        "final_mass_rel_err": last.get("mass_rel_err"),
        "final_force": last.get("mean_force"),
        "median_force_learned": (
            statistics.median(r["mean_force"] for r in metrics if r["policy"] != "random")
            if any(r["policy"] != "random" for r in metrics)
            else None
        ),
    }
