"""Typed run configuration, composed from the ``recipes/`` tree with Hydra and validated.

``load_config(["task=zlift_900g", "method=energy_tactile", "seed=3", "planner.horizon=12"])``
composes ``recipes/train.yaml`` with the chosen group files (``env``, ``task``, ``method``,
``model``, ``planner``) and the overrides, then merges the result into the ``TrainConfig`` schema:
an unknown field, an ill-typed value or an out-of-range setting fails at start with a message that
names the field.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

__all__ = [
    "ConfigError",
    "EnvConfig",
    "LoopConfig",
    "MethodConfig",
    "ModelConfig",
    "PlannerConfig",
    "TaskConfig",
    "TrainConfig",
    "load_config",
    "recipes_dir",
]

METHODS = (
    "energy_tactile",
    "energy_observed",
    "object_observed",
    "interaction_observed",
    "fixed_force",
    "feedback_ctrl",
)
LEARNING_METHODS = ("energy_tactile", "energy_observed", "object_observed", "interaction_observed")
OBSERVED_METHODS = ("object_observed", "interaction_observed")


class ConfigError(ValueError):
    """A recipe or override is malformed; the message names the field and the fix."""


@dataclasses.dataclass
class EnvConfig:
    name: str = "sim"
    factory: str = "envs.shadow_hand.env:make_env"  # module:function returning a TorchRL env
    sensor: str = "ideal"  # ideal | realistic
    kwargs: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class TaskConfig:
    name: str = "zlift_900g"
    mass: float = 0.9  # kg (the sim object; the method never sees it)
    motion: str = "z_lift"
    duration: float = 25.0  # s, the target grasp duration
    control_period: float = 0.1  # s


@dataclasses.dataclass
class MethodConfig:
    name: str = "energy_tactile"
    label: str | None = None  # names the run instead of ``name`` (e.g. feedback_ctrl_k10)
    fixed_force: float = 5.0  # N (fixed_force)
    base_force: float = 4.0  # N (feedback_ctrl F0)
    gain: float = 10.0  # N per unit relative mass deviation (feedback_ctrl)
    energy_scale: float = 0.01  # J (cost): an energy residual of this size costs 1 per step
    effort_weight: float = 1.0  # cost of (F*/force_scale)^2 per step
    force_scale: float = 10.0  # N
    state_scale: float = 0.001  # m: the observed-state costs' unit (object_/interaction_observed)
    height_goal: float = 0.2  # m above the start: object_observed maximises height towards it


@dataclasses.dataclass
class ModelConfig:
    num_features: int = 128
    iterations: int = 60  # Adam steps of marginal-likelihood optimisation per refit
    learning_rate: float = 0.05
    max_points: int = 2000  # hyperparameters are fitted on at most this many transitions
    clip_quantile: float = 0.01  # energy states are clipped to [q, 1 - q] of the data to fit


@dataclasses.dataclass
class PlannerConfig:
    method: str = "cem"
    uncertainty: str = "particles"
    horizon: int = 10
    particles: int = 8
    candidates: int = 64
    elites: int = 8
    iterations: int = 4
    knots: int = 1
    gradient_steps: int = 3
    learning_rate: float = 1.0
    risk: float = 0.0
    max_force_change: float = 2.0  # N per control step
    max_force_decrease: float = 0.5  # N per control step: release slowly, squeeze fast
    force_min: float = 0.5
    force_max: float = 15.0


@dataclasses.dataclass
class LoopConfig:
    trials: int = 10  # trial budget
    random_trials: int = 1  # exploration trials with random forces first
    random_force_min: float = 2.0
    random_force_max: float = 12.0
    random_hold: float = 1.0  # s between random force changes
    # stop once this many consecutive trials hold the target duration; 0: run the whole budget
    success_trials: int = 3
    # after a learned trial loses the object, the planner never again goes below the mean force
    # of its last second x (1 + margin): the effort term otherwise lowers F* trial after trial
    # until the grasp is lost, and the model learns a slip only once it has happened
    loss_floor: bool = True
    loss_floor_margin: float = 0.2


@dataclasses.dataclass
class LogConfig:
    rerun: bool = True
    plots: bool = True
    plot_every_s: float = 30.0  # s of wall time between redraws of learning.png (and at the end)
    progress: bool = True


@dataclasses.dataclass
class TrainConfig:
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    task: TaskConfig = dataclasses.field(default_factory=TaskConfig)
    method: MethodConfig = dataclasses.field(default_factory=MethodConfig)
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    planner: PlannerConfig = dataclasses.field(default_factory=PlannerConfig)
    loop: LoopConfig = dataclasses.field(default_factory=LoopConfig)
    log: LogConfig = dataclasses.field(default_factory=LogConfig)
    seed: int = 0
    out_dir: str = "runs"
    run_name: str | None = None  # default: <task>_<method>_seed<seed>
    resume: str | None = None  # a run directory to continue


def recipes_dir() -> Path:
    """The recipe tree: ``$TORCHRL_ENERGY_RECIPES`` or ``recipes/`` beside the package."""
    env = os.environ.get("TORCHRL_ENERGY_RECIPES")
    path = Path(env) if env else Path(__file__).resolve().parents[1] / "recipes"
    if not (path / "train.yaml").exists():
        raise ConfigError(
            f"recipe tree not found at {path} (no train.yaml); set TORCHRL_ENERGY_RECIPES to the "
            "recipes/ directory of the repository"
        )
    return path


def load_config(overrides: list[str] | None = None, config_name: str = "train") -> TrainConfig:
    """Compose, validate and return the run configuration."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException

    overrides = list(overrides or [])
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(recipes_dir()), version_base=None):
            raw = compose(config_name=config_name, overrides=overrides)
    except HydraException as e:
        raise ConfigError(f"bad recipe selection or override ({overrides}): {e}") from None
    try:
        schema = OmegaConf.structured(TrainConfig)
        merged = OmegaConf.merge(schema, raw)
        if merged.run_name is None:
            method = merged.method.label or merged.method.name
            merged.run_name = f"{merged.task.name}_{method}_seed{merged.seed}"
        cfg: TrainConfig = OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None) or "?"
        raise ConfigError(f"config field '{key}': {e.msg if hasattr(e, 'msg') else e}") from None
    validate(cfg)
    return cfg


def _check(cond: bool, field: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f"config field '{field}': {msg}")


def validate(cfg: TrainConfig) -> None:
    """Range checks the schema's types cannot express."""
    from torchrl_energy.motion import MOTIONS

    _check(cfg.task.mass > 0, "task.mass", f"must be > 0 kg, got {cfg.task.mass}")
    _check(cfg.task.motion in MOTIONS, "task.motion", f"must be one of {MOTIONS}")
    _check(cfg.task.duration > 0, "task.duration", "must be > 0 s")
    _check(cfg.method.name in METHODS, "method.name", f"must be one of {METHODS}")
    _check(cfg.env.sensor in ("ideal", "realistic"), "env.sensor", "must be ideal or realistic")
    _check(":" in cfg.env.factory, "env.factory", "must be 'module:function'")
    p = cfg.planner
    _check(p.method in ("cem", "gradient"), "planner.method", "must be cem or gradient")
    _check(p.uncertainty in ("particles", "moments"), "planner.uncertainty", "particles or moments")
    _check(0 <= p.force_min < p.force_max, "planner.force_min", "need 0 <= force_min < force_max")
    _check(1 <= p.knots <= p.horizon, "planner.knots", "must be in [1, horizon]")
    _check(cfg.model.num_features >= 2 and cfg.model.num_features % 2 == 0,
           "model.num_features", "must be even and >= 2")  # fmt: skip
    lp = cfg.loop
    _check(lp.trials >= 1, "loop.trials", "must be >= 1")
    _check(0 <= lp.random_trials <= lp.trials, "loop.random_trials", "must be in [0, trials]")
    _check(
        0 <= lp.random_force_min <= lp.random_force_max,
        "loop.random_force_min",
        "need 0 <= random_force_min <= random_force_max",
    )
    _check(
        0 <= lp.loss_floor_margin <= 2,
        "loop.loss_floor_margin",
        "must be in [0, 2] (a fraction of the force at the loss)",
    )
    _check(
        lp.success_trials >= 0,
        "loop.success_trials",
        "must be >= 0 (0 runs all loop.trials without stopping early)",
    )
    _check(
        cfg.log.plot_every_s >= 0,
        "log.plot_every_s",
        "must be >= 0 s (0 redraws learning.png after every trial)",
    )
