"""Typed run configuration, composed from the ``recipes/`` tree with Hydra and validated.

``load_config(["task=zlift_900g", "method=energy_tactile", "seed=3", "planner.horizon=12"])``
composes ``recipes/train.yaml`` with the chosen group files (``env``, ``task``, ``method``,
``model``, ``planner``) and the overrides, then merges the result into the ``TrainConfig`` schema:
an unknown field, an ill-typed value or an out-of-range setting fails at start with a message that
names the field.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from torchrl_energy.errors import ConfigError

__all__ = [
    "AlgoConfig",
    "ConfigError",
    "EnvConfig",
    "LoopConfig",
    "MethodConfig",
    "ModelConfig",
    "MotionConfig",
    "MotionSegmentConfig",
    "ObjectConfig",
    "PlannerConfig",
    "TaskConfig",
    "TrainConfig",
    "default_run_name",
    "load_config",
    "load_eval_config",
    "load_saved_config",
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


@dataclasses.dataclass
class EnvConfig:
    name: str = "sim"
    factory: str = "envs.shadow_hand.env:make_env"  # module:function returning a TorchRL env
    sensor: str = "ideal"  # ideal | realistic
    kwargs: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class MotionSegmentConfig:
    """One segment of a ``mixed`` motion (``torchrl_energy.motion.MotionSegment``)."""

    kind: str = "z_lift"  # z_lift | xz_circle | y_rotate
    period: float | None = None  # s; null: the kind's default
    amplitude: float | None = None  # m (z_lift, xz_circle) or rad (y_rotate); null: default
    cycles: int = 4  # whole periods; the segment lasts cycles x period + ramp s


@dataclasses.dataclass
class MotionConfig:
    """The nominal motion of the grasp centroid (``torchrl_energy.motion.NominalMotion``)."""

    kind: str = "z_lift"  # z_lift | xz_circle | y_rotate | mixed
    period: float | None = None  # s; null: the kind's default (0.8, 0.7, 1.2 s); mixed: null
    amplitude: float | None = None  # m (z_lift, xz_circle) or rad (y_rotate); null: 4 cm / 25 deg
    ramp: float = 0.8  # s over which the phase rate rises from rest (mixed: and falls, per segment)
    # mixed only: the segments in order; empty: z_lift, xz_circle, y_rotate in turn, ~segment s
    # each, at DEFAULT_PERIOD / v with v uniform in speed_range, drawn with seed
    schedule: list[MotionSegmentConfig] = dataclasses.field(default_factory=list)
    segment: float = 4.0  # s
    speed_range: list[float] = dataclasses.field(default_factory=lambda: [1.0, 1.5])
    seed: int = 0

    def build(self):
        """The ``NominalMotion`` these fields describe."""
        from torchrl_energy.motion import NominalMotion

        if self.kind != "mixed":
            return NominalMotion(self.kind, amplitude=self.amplitude, period=self.period,
                                 ramp=self.ramp)  # fmt: skip
        schedule = [dataclasses.asdict(s) if dataclasses.is_dataclass(s) else dict(s)
                    for s in self.schedule] or None  # fmt: skip
        return NominalMotion(
            "mixed", amplitude=self.amplitude, period=self.period, ramp=self.ramp,
            schedule=schedule, seed=self.seed, segment=self.segment,
            speed_range=tuple(self.speed_range),
        )  # fmt: skip


@dataclasses.dataclass
class ObjectConfig:
    """The simulated object (``envs.shadow_hand.scene.SceneConfig``; a real hand's object is what
    it is: ``mass`` is then the weighed object's, for evaluation only, and the rest is ignored).
    The object frame is the world frame at reset with its origin at the grasp centre (between the
    thumb and finger pads); x is the squeeze axis, y the finger row, z up."""

    shape: str = "box"  # box | prism | hammer
    # m, per shape; null: the shape's default. box [x, y, z] full extents (4 x 7 x 2.5 cm);
    # prism [bottom width x, length y, height z, top width x] (4.8 / 3.2 x 7 x 3 cm, gripped on
    # its sloped faces); hammer [handle x, handle y, handle length z, head length y, head side]
    size: list[float] | None = None
    mass: float = 0.9  # kg (the method never sees it)
    friction: float = 1.0  # sliding friction, set on the object and the fingertip geoms
    # m, the centre of mass in the object frame; null: the shape's own (box and prism: their
    # centroid, hammer: 7.8 cm below the grasp, in its head)
    com_offset: list[float] | None = None


@dataclasses.dataclass
class TaskConfig:
    name: str = "zlift_900g"
    motion: MotionConfig = dataclasses.field(default_factory=MotionConfig)
    object: ObjectConfig = dataclasses.field(default_factory=ObjectConfig)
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
    # append the dissipated work P^D (J, from a taxel sensor's fingertip slip velocity) to the
    # energy state (11 entries instead of 10): the model and the planner then run on it; needs
    # an env that emits ("tactile", "slip_velocity"); energy_tactile / energy_observed only
    dissipation: bool = False
    dissipation_weight: float = 0.0  # cost of (P^D / energy_scale)^2 per step (> 0: dissipation)


@dataclasses.dataclass
class ModelConfig:
    num_features: int = 128
    iterations: int = 60  # Adam steps of marginal-likelihood optimisation per refit
    learning_rate: float = 0.05
    max_points: int = 2000  # hyperparameters are fitted on at most this many transitions
    clip_quantile: float = 0.01  # energy states are clipped to [q, 1 - q] of the data to fit
    spectral: str = "iid"  # spectral points: iid Gaussian, "orthogonal" or "sobol" (same kernel)
    learn_frequencies: bool = False  # fit the spectral points too (SSGP, with their prior)
    calibration_folds: int = 0  # >= 2: widen the predictive spread by blocked cross-validation
    # inducing points that return the predictive variance to the prior away from the data (0: off)
    residual_points: int = 128


@dataclasses.dataclass
class PlannerConfig:
    method: str = "cem"
    uncertainty: str = "particles"
    horizon: int = 10
    particles: int = 8
    candidates: int = 32
    elites: int = 6
    iterations: int = 3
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


ALGOS = ("mbrl", "ppo", "sac")
# the methods whose cost is the energy reward (a model-free agent learns on the reward alone)
ENERGY_METHODS = ("energy_tactile", "energy_observed")


@dataclasses.dataclass
class AlgoConfig:
    """How a run learns. ``mbrl``: the learning loop (world model and pMPC, refit after every
    trial; budget ``loop.*``). ``ppo``: torchrl's ``ClipPPOLoss`` and ``GAE`` on the method's
    cost as the reward, the policy choosing F* alone (``torchrl_energy.rl``); ``sac``: torchrl's
    ``SACLoss`` (twin Q, learned temperature) from a replay buffer, same env and reward; the
    fields below (those marked sac are SAC's alone; SAC ignores PPO's)."""

    name: str = "mbrl"  # mbrl | ppo | sac
    budget_s: float = 2500.0  # s of simulated interaction, all envs together
    budget_frames: int | None = None  # control steps instead of budget_s (wins when set)
    num_envs: int = 1  # envs stepped together (SerialEnv, or one process each with parallel)
    parallel: bool = False
    frames_per_env: int | None = None  # steps per env per iteration; null: one trial's
    history: int = 4  # energy states in the observation (CatFrames)
    hidden: list[int] = dataclasses.field(default_factory=lambda: [64, 64])
    lr: float = 3e-4
    epochs: int = 10  # passes over each batch
    minibatch: int = 64
    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coeff: float = 1e-3
    critic_coeff: float = 1.0
    max_grad_norm: float = 0.5
    init_std: float = 0.5  # the policy's initial spread (pre-tanh), requested force in [-1, 1]
    reward_scale: float = 0.1  # the loss sees reward x this (the reward logged is the cost's)
    # cost per step the trial still had when the object is lost; null: the effort of
    # planner.force_max (a loss is never cheaper than squeezing hardest to the end)
    loss_penalty: float | None = None
    tau: float = 0.005  # sac: target-network soft update per gradient step
    updates_per_step: float = 1.0  # sac: gradient steps per collected step
    buffer_size: int = 100_000  # sac: replay buffer capacity, steps
    alpha_init: float = 0.1  # sac: initial entropy temperature (the scaled reward is O(0.1))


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
    algo: AlgoConfig = dataclasses.field(default_factory=AlgoConfig)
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
    for o in overrides:
        key = _override_key(o)
        if key in _MOVED:
            raise ConfigError(f"config field '{key}': {_MOVED[key]}")
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(recipes_dir()), version_base=None):
            raw = compose(config_name=config_name, overrides=overrides)
    except HydraException as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ConfigError(f"bad recipe selection or override ({overrides}): {first}") from None
    try:
        schema = OmegaConf.structured(TrainConfig)
        merged = OmegaConf.merge(schema, raw)
        cfg: TrainConfig = OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        err = _schema_error(e)
        key = getattr(e, "full_key", None) or "?"
        hint = f" ({_MOVED[key]})" if key in _MOVED else ""
        raise ConfigError(f"{err}{hint}") from None
    validate(cfg)
    if cfg.run_name is None:
        cfg.run_name = default_run_name(cfg, overrides)
    return cfg


# fields of earlier versions, and where they went
_MOVED = {
    "task.mass": "moved to task.object.mass (kg), e.g. task.object.mass=0.5",
    "task.motion": "is a group of fields now: task.motion.kind=z_lift|xz_circle|y_rotate|mixed, "
    "task.motion.period (s), task.motion.amplitude (m or rad)",
}

# the run name's suffix for each overridden task field, in this order
_NAME_FIELDS = (
    ("motion.kind", lambda v: v.replace("_", "")),
    ("motion.period", lambda v: f"T{v:g}s"),
    ("motion.amplitude", lambda v: f"A{v:g}"),
    ("motion.ramp", lambda v: f"ramp{v:g}s"),
    ("motion.schedule", lambda v: f"sched{_digest(v)}"),
    ("motion.segment", lambda v: f"seg{v:g}s"),
    ("motion.speed_range", lambda v: "v" + "-".join(f"{x:g}" for x in v)),
    ("motion.seed", lambda v: f"ms{v}"),
    ("object.shape", lambda v: v),
    ("object.size", lambda v: "s" + "x".join(f"{x * 1000:g}" for x in v) + "mm"),
    ("object.mass", lambda v: f"{v * 1000:g}g"),
    ("object.friction", lambda v: f"mu{v:g}"),
    ("object.com_offset", lambda v: "com" + "x".join(f"{x * 1000:g}" for x in v) + "mm"),
)


def upgrade_legacy_task(raw):
    """A saved configuration (``config.yaml`` or a checkpoint's, a dict or DictConfig) of an
    earlier version, with ``task.mass`` (float) and ``task.motion`` (a kind's name) moved to
    ``task.object.mass`` and ``task.motion.kind``; any other configuration is returned as is."""
    container = OmegaConf.to_container(raw) if OmegaConf.is_config(raw) else raw
    task = container.get("task") if isinstance(container, dict) else None
    if not isinstance(task, dict) or not ("mass" in task or isinstance(task.get("motion"), str)):
        return raw
    task = dict(task)
    if isinstance(task.get("motion"), str):
        task["motion"] = {"kind": task["motion"]}
    if "mass" in task:
        task["object"] = {**task.get("object", {}), "mass": task.pop("mass")}
    return {**container, "task": task}


EVAL_OVERRIDES = ("task.", "env.")


def load_eval_config(run_dir: str | Path, overrides: list[str] | None = None) -> TrainConfig:
    """A run directory's saved configuration with ``task.*`` / ``env.*`` overrides applied (the
    condition the learned controller is tried on; its method, model and planner stay the run's),
    validated. Raises ``ConfigError`` naming a field it will not take."""
    saved = Path(run_dir) / "config.yaml"
    if not saved.exists():
        raise ConfigError(f"{saved} not found: not a run directory")
    dotlist = []
    for o in overrides or []:
        key = _override_key(o)
        if "=" not in o or not key.startswith(EVAL_OVERRIDES):
            raise ConfigError(
                f"config field '{key}': eval takes task.* and env.* overrides only (FIELD=VALUE, "
                "e.g. task.object.mass=0.5); the method, model and planner are the run's"
            )
        if key in _MOVED:
            raise ConfigError(f"config field '{key}': {_MOVED[key]}")
        dotlist.append(o.lstrip("+~"))
    try:
        merged = OmegaConf.merge(
            OmegaConf.structured(TrainConfig),
            upgrade_legacy_task(OmegaConf.load(saved)),
            OmegaConf.from_dotlist(dotlist),
        )
        cfg: TrainConfig = OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        raise _schema_error(e) from None
    validate(cfg)
    return cfg


def _override_key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def _digest(value) -> str:
    import hashlib
    import json

    data = [dataclasses.asdict(x) if dataclasses.is_dataclass(x) else x for x in value]
    return hashlib.sha1(json.dumps(data, sort_keys=True).encode()).hexdigest()[:6]


def default_run_name(cfg: TrainConfig, overrides: list[str] | tuple[str, ...] = ()) -> str:
    """``<task>[_<overridden task fields>]_<method>_seed<seed>``.

    A task field set on the command line (``task.motion.period=0.44``, ``task.object.friction=0.5``,
    or a whole ``task.motion`` / ``task.object``) adds its actual value, in a fixed order
    (``zlift_900g_T0.44s_mu0.5_energy_tactile_seed0``), so runs of different conditions never
    share a directory; without such overrides the name is the recipe's. ``task.duration`` and
    ``task.control_period`` are trial settings, not the condition, and add nothing.
    """
    keys = set()
    for o in overrides:
        key = _override_key(o)
        if key.startswith("task."):
            keys.add(key[len("task.") :])
    parts = [cfg.task.name]
    for field, fmt in _NAME_FIELDS:
        group, name = field.split(".")
        if field in keys or group in keys or any(k.startswith(f"{field}[") for k in keys):
            value = getattr(getattr(cfg.task, group), name)
            if value is not None and value != []:
                parts.append(fmt(value))
    method = cfg.method.label or cfg.method.name
    algo = "" if cfg.algo.name == "mbrl" else f"_{cfg.algo.name}"
    return f"{'_'.join(parts)}_{method}{algo}_seed{cfg.seed}"


# the fields a resumed run may take from the command line: a larger budget extends the run;
# logging does not change what the run computes
RESUME_OVERRIDES = ("loop.trials", "algo.budget_s", "algo.budget_frames", "log.")


def load_saved_config(
    run_dir: str | Path, overrides: list[str] | None = None, echo=print
) -> TrainConfig:
    """The configuration a run directory was started with (its ``config.yaml``, merged into the
    schema and validated), with the overrides a resume accepts (``loop.trials``, ``log.*``)
    applied; any other override is reported through ``echo`` and ignored, because the
    checkpoint belongs to the saved configuration."""
    run_dir = Path(run_dir)
    saved = run_dir / "config.yaml"
    if not saved.exists():
        raise ConfigError(f"resume={run_dir}: no config.yaml there, not a run directory")
    accepted, ignored = [], []
    for o in overrides or []:
        key = o.split("=", 1)[0].lstrip("+")
        if key == "resume":
            continue
        ok = "=" in o and any(key == f or (f.endswith(".") and key.startswith(f))
                              for f in RESUME_OVERRIDES)  # fmt: skip
        (accepted if ok else ignored).append(o.lstrip("+"))
    if ignored:
        echo(f"resume: ignored {' '.join(ignored)} (a resumed run keeps its saved configuration; "
             "only loop.trials, algo.budget_s, algo.budget_frames and log.* may "
             "change)")  # fmt: skip
    try:
        merged = OmegaConf.merge(
            OmegaConf.structured(TrainConfig), upgrade_legacy_task(OmegaConf.load(saved)),
            OmegaConf.from_dotlist(accepted),
        )  # fmt: skip
        cfg: TrainConfig = OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        raise _schema_error(e) from None
    cfg.resume = str(run_dir)
    validate(cfg)
    return cfg


def _schema_error(e: OmegaConfBaseException) -> ConfigError:
    """OmegaConf's multi-line message as one line naming the field."""
    key = getattr(e, "full_key", None) or "?"
    msg = str(getattr(e, "msg", None) or e).strip().splitlines()[0]
    return ConfigError(f"config field '{key}': {msg}")


def _pos(x: float) -> bool:
    return math.isfinite(x) and x > 0


def _check(cond: bool, field: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f"config field '{field}': {msg}")


# task.object.size: how many numbers each shape takes, and what they are
OBJECT_SIZES = {
    "box": "[x, y, z] full extents",
    "prism": "[bottom width x, length y, height z, top width x]",
    "hammer": "[handle x, handle y, handle length z, head length y, head side]",
}
OBJECT_SIZE_LENGTHS = {"box": 3, "prism": 4, "hammer": 5}


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def _validate_motion(mo: MotionConfig) -> None:
    """task.motion.*: kinds, ranges and the fields each kind uses."""
    from torchrl_energy.motion import DEFAULT_PERIOD, KINDS, MOTIONS

    f = "task.motion"
    _check(mo.kind in KINDS, f"{f}.kind", f"must be one of {KINDS}, got {mo.kind!r}")
    _check(_finite(mo.ramp) and mo.ramp >= 0, f"{f}.ramp", f"must be >= 0 s, got {mo.ramp}")
    if mo.kind == "mixed":
        for name in ("period", "amplitude"):
            v = getattr(mo, name)
            _check(v is None, f"{f}.{name}",
                   f"is not used by kind 'mixed' (each segment has its own), got {v}: set it to "
                   f"null and use {f}.schedule or {f}.speed_range")  # fmt: skip
        _check(mo.ramp > 0, f"{f}.ramp",
               f"must be > 0 s for kind 'mixed' (segments blend through rest over it), "
               f"got {mo.ramp}")  # fmt: skip
        rng = mo.speed_range
        _check(len(rng) == 2 and all(_finite(v) for v in rng) and 0 < rng[0] <= rng[1],
               f"{f}.speed_range",
               f"must be [low, high] with 0 < low <= high (nominal-rate multipliers: 1 is the "
               f"default speed), got {list(rng)}")  # fmt: skip
        _check(_finite(mo.segment) and mo.segment > 0, f"{f}.segment",
               f"must be > 0 s, got {mo.segment}")  # fmt: skip
        for i, seg in enumerate(mo.schedule):
            g = f"{f}.schedule[{i}]"
            _check(seg.kind in MOTIONS, f"{g}.kind", f"must be one of {MOTIONS}, got {seg.kind!r}")
            _check(seg.period is None or (_finite(seg.period) and seg.period > 0), f"{g}.period",
                   f"must be > 0 s (null: the kind's default), got {seg.period}")  # fmt: skip
            _check_amplitude(seg.kind, seg.amplitude, f"{g}.amplitude")
            _check(seg.cycles >= 1, f"{g}.cycles", f"must be >= 1 whole period, got {seg.cycles}")
            period = seg.period if seg.period is not None else DEFAULT_PERIOD[seg.kind]
            _check(seg.cycles * period >= mo.ramp, f"{g}.cycles",
                   f"cycles x period = {seg.cycles * period:g} s is shorter than {f}.ramp = "
                   f"{mo.ramp:g} s (the rate could not rise and fall back): raise the cycles "
                   f"or lower {f}.ramp")  # fmt: skip
    else:
        _check(mo.period is None or (_finite(mo.period) and mo.period > 0), f"{f}.period",
               f"must be > 0 s (null: the kind's default), got {mo.period}")  # fmt: skip
        _check_amplitude(mo.kind, mo.amplitude, f"{f}.amplitude")
        _check(not mo.schedule, f"{f}.schedule",
               f"is for kind 'mixed' only, got kind {mo.kind!r}: drop it or set "
               f"{f}.kind=mixed")  # fmt: skip
    try:
        mo.build()
    except ValueError as e:  # what only the motion itself can check (cycles vs ramp)
        field = str(e).split(" ", 1)[0].rstrip(":")  # NominalMotion names it: motion.<field>
        raise ConfigError(f"config field 'task.{field}': task.{e}") from None


def _check_amplitude(kind: str, value: float | None, field: str) -> None:
    if value is None:
        return
    if kind == "y_rotate":
        _check(_finite(value) and 0 <= value <= math.pi / 2, field,
               f"must be in [0, pi/2] rad for y_rotate (radians, not degrees: 25 deg = 0.436), "
               f"got {value}")  # fmt: skip
    else:
        _check(_finite(value) and 0 <= value <= 0.2, field,
               f"must be in [0, 0.2] m for {kind} (metres: 4 cm = 0.04), got {value}")  # fmt: skip


def _validate_object(ob: ObjectConfig) -> None:
    """task.object.*: shape, size per shape, mass, friction, centre of mass."""
    f = "task.object"
    _check(ob.shape in OBJECT_SIZES, f"{f}.shape",
           f"must be one of {tuple(OBJECT_SIZES)}, got {ob.shape!r}")  # fmt: skip
    _check(_finite(ob.mass) and 0 < ob.mass <= 5, f"{f}.mass",
           f"must be in (0, 5] kg, got {ob.mass}")  # fmt: skip
    _check(_finite(ob.friction) and 0 < ob.friction <= 5, f"{f}.friction",
           f"must be a sliding friction coefficient in (0, 5], got {ob.friction}")  # fmt: skip
    if ob.size is not None:
        n = OBJECT_SIZE_LENGTHS[ob.shape]
        _check(len(ob.size) == n and all(_finite(v) and 0 < v <= 0.3 for v in ob.size),
               f"{f}.size",
               f"a {ob.shape} takes {n} extents in m, each in (0, 0.3]: "
               f"{OBJECT_SIZES[ob.shape]} (null: the shape's default), "
               f"got {list(ob.size)}")  # fmt: skip
        if ob.shape == "hammer":
            _check(ob.size[3] >= ob.size[1] and ob.size[4] < ob.size[2], f"{f}.size",
                   f"a hammer's head must be at least as long as its handle is wide (head "
                   f"length y >= handle y) and its side shorter than the handle, "
                   f"got {list(ob.size)}")  # fmt: skip
    if ob.com_offset is not None:
        _check(len(ob.com_offset) == 3 and all(_finite(v) for v in ob.com_offset)
               and math.dist(ob.com_offset, (0, 0, 0)) <= 0.3, f"{f}.com_offset",
               f"must be [x, y, z] in m within 0.3 m of the grasp centre (null: the shape's own "
               f"centre of mass), got {list(ob.com_offset)}")  # fmt: skip


def validate(cfg: TrainConfig) -> None:
    """Range checks the schema's types cannot express."""
    _validate_motion(cfg.task.motion)
    _validate_object(cfg.task.object)
    _check(_pos(cfg.task.duration), "task.duration", "must be a finite number of s > 0")
    _check(_pos(cfg.task.control_period) and cfg.task.control_period <= cfg.task.duration,
           "task.control_period",
           f"must be in (0, task.duration] s, got {cfg.task.control_period}")  # fmt: skip
    _check(cfg.method.name in METHODS, "method.name", f"must be one of {METHODS}")
    _check(cfg.env.sensor in ("ideal", "realistic"), "env.sensor", "must be ideal or realistic")
    _check(":" in cfg.env.factory, "env.factory", "must be 'module:function'")
    p = cfg.planner
    _check(p.method in ("cem", "gradient"), "planner.method", "must be cem or gradient")
    _check(p.uncertainty in ("particles", "moments"), "planner.uncertainty", "particles or moments")
    _check(0 <= p.force_min < p.force_max, "planner.force_min", "need 0 <= force_min < force_max")
    _check(math.isfinite(p.force_max), "planner.force_max", f"must be finite, got {p.force_max}")
    _check(p.horizon >= 1, "planner.horizon", f"must be >= 1 control step, got {p.horizon}")
    # force closure puts 1.5 F* on the thumb and 0.75 F* on each of two fingers: 3 F* of
    # normal force in all, so friction carries at most 3 mu F*; beyond that no force can hold
    ob, g = cfg.task.object, 9.81
    _check(ob.mass * g < 3 * ob.friction * p.force_max, "task.object.mass",
           f"{ob.mass:g} kg weighs {ob.mass * g:.1f} N, more than the "
           f"{3 * ob.friction * p.force_max:.1f} N of friction the grasp can give at "
           f"planner.force_max={p.force_max:g} N and friction {ob.friction:g} (3 mu F*): the "
           "hand cannot lift it; lower the mass or raise planner.force_max")  # fmt: skip
    _check(1 <= p.knots <= p.horizon, "planner.knots", "must be in [1, horizon]")
    for name in ("particles", "candidates", "iterations"):
        v = getattr(p, name)
        _check(v >= 1, f"planner.{name}", f"must be >= 1, got {v}")
    _check(1 <= p.elites <= p.candidates, "planner.elites",
           f"must be in [1, candidates={p.candidates}], got {p.elites}")  # fmt: skip
    _check(p.gradient_steps >= 1, "planner.gradient_steps", f"must be >= 1, got {p.gradient_steps}")
    _check(_pos(p.learning_rate), "planner.learning_rate", "must be a finite number > 0")
    _check(math.isfinite(p.risk) and p.risk >= 0, "planner.risk",
           f"must be >= 0 (0: expected cost; > 0: risk-averse), got {p.risk}")  # fmt: skip
    for name in ("max_force_change", "max_force_decrease"):
        _check(_pos(getattr(p, name)), f"planner.{name}", "must be a finite number of N > 0")
    me = cfg.method
    for name in ("energy_scale", "force_scale", "state_scale"):
        _check(_pos(getattr(me, name)), f"method.{name}",
               f"must be a finite number > 0, got {getattr(me, name)}")  # fmt: skip
    for name in ("effort_weight", "fixed_force", "base_force"):
        v = getattr(me, name)
        _check(math.isfinite(v) and v >= 0, f"method.{name}", f"must be finite and >= 0, got {v}")
    _check(math.isfinite(me.gain), "method.gain", f"must be finite, got {me.gain}")
    _check(math.isfinite(me.height_goal) and me.height_goal > 0, "method.height_goal",
           f"must be a finite height > 0 m, got {me.height_goal}")  # fmt: skip
    _check(math.isfinite(me.dissipation_weight) and me.dissipation_weight >= 0,
           "method.dissipation_weight",
           f"must be finite and >= 0, got {me.dissipation_weight}")  # fmt: skip
    _check(me.dissipation_weight == 0 or me.dissipation, "method.dissipation_weight",
           f"{me.dissipation_weight:g} weighs the dissipated work, which is in the energy state "
           "only with method.dissipation=true: set it, or the weight to 0")  # fmt: skip
    _check(not me.dissipation or me.name not in OBSERVED_METHODS, "method.dissipation",
           f"extends the energy state, on which {me.name} does not plan (its state is the "
           "observed object motion): use it with energy_tactile or energy_observed")  # fmt: skip
    mo = cfg.model
    _check(mo.iterations >= 0, "model.iterations", f"must be >= 0, got {mo.iterations}")
    _check(_pos(mo.learning_rate), "model.learning_rate", "must be a finite number > 0")
    _check(mo.max_points >= 1, "model.max_points", f"must be >= 1, got {mo.max_points}")
    _check(0 <= mo.clip_quantile < 0.5, "model.clip_quantile",
           f"must be in [0, 0.5), got {mo.clip_quantile}")  # fmt: skip
    _check(mo.spectral in ("iid", "orthogonal", "sobol"), "model.spectral",
           f"must be 'iid', 'orthogonal' or 'sobol', got {mo.spectral!r}")  # fmt: skip
    _check(mo.calibration_folds == 0 or mo.calibration_folds >= 2, "model.calibration_folds",
           f"must be 0 (off) or >= 2, got {mo.calibration_folds}")  # fmt: skip
    _check(mo.residual_points >= 0, "model.residual_points",
           f"must be >= 0 (0: off), got {mo.residual_points}")  # fmt: skip
    _check(cfg.model.num_features >= 2 and cfg.model.num_features % 2 == 0,
           "model.num_features", "must be even and >= 2")  # fmt: skip
    _validate_algo(cfg)
    lp = cfg.loop
    _check(lp.trials >= 1, "loop.trials", "must be >= 1")
    _check(_pos(lp.random_hold), "loop.random_hold", "must be a finite number of s > 0")
    _check(math.isfinite(lp.random_force_max), "loop.random_force_max", "must be finite")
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


def _validate_algo(cfg: TrainConfig) -> None:
    """algo.*: the name, and for ppo its budget, batch and optimiser settings."""
    a = cfg.algo
    _check(a.name in ALGOS, "algo.name", f"must be one of {ALGOS}, got {a.name!r}")
    if a.name == "mbrl":
        return
    _check(cfg.method.name in ENERGY_METHODS, "method.name",
           f"algo={a.name} learns on the energy reward (the method's MassFluctuationCost): use "
           f"one of {ENERGY_METHODS}, got {cfg.method.name!r}")  # fmt: skip
    if a.budget_frames is None:
        _check(
            _pos(a.budget_s), "algo.budget_s", f"must be a finite number of s > 0, got {a.budget_s}"
        )
    else:
        _check(a.budget_frames >= 1, "algo.budget_frames", f"must be >= 1, got {a.budget_frames}")
    _check(1 <= a.num_envs <= 64, "algo.num_envs", f"must be in [1, 64], got {a.num_envs}")
    _check(a.frames_per_env is None or a.frames_per_env >= 2, "algo.frames_per_env",
           f"must be >= 2 steps (null: one trial's), got {a.frames_per_env}")  # fmt: skip
    _check(a.history >= 1, "algo.history", f"must be >= 1 energy state, got {a.history}")
    _check(len(a.hidden) >= 1 and all(h >= 1 for h in a.hidden), "algo.hidden",
           f"must list >= 1 layer widths >= 1, got {list(a.hidden)}")  # fmt: skip
    for name in ("lr", "clip_epsilon", "init_std", "reward_scale", "max_grad_norm"):
        _check(_pos(getattr(a, name)), f"algo.{name}",
               f"must be a finite number > 0, got {getattr(a, name)}")  # fmt: skip
    for name in ("gamma", "lmbda"):
        v = getattr(a, name)
        _check(0 <= v <= 1, f"algo.{name}", f"must be in [0, 1], got {v}")
    _check(a.epochs >= 1, "algo.epochs", f"must be >= 1, got {a.epochs}")
    _check(a.minibatch >= 1, "algo.minibatch", f"must be >= 1, got {a.minibatch}")
    for name in ("entropy_coeff", "critic_coeff"):
        v = getattr(a, name)
        _check(math.isfinite(v) and v >= 0, f"algo.{name}", f"must be finite and >= 0, got {v}")
    if a.name == "sac":
        _check(0 < a.tau <= 1, "algo.tau", f"must be in (0, 1], got {a.tau}")
        _check(_pos(a.updates_per_step), "algo.updates_per_step",
               f"must be a finite number > 0 of gradient steps per step, "
               f"got {a.updates_per_step}")  # fmt: skip
        _check(
            a.buffer_size >= a.minibatch,
            "algo.buffer_size",
            f"must hold at least one minibatch ({a.minibatch} steps), got {a.buffer_size}",
        )
        _check(_pos(a.alpha_init), "algo.alpha_init",
               f"must be a finite number > 0, got {a.alpha_init}")  # fmt: skip
    _check(a.loss_penalty is None or (math.isfinite(a.loss_penalty) and a.loss_penalty >= 0),
           "algo.loss_penalty",
           f"must be finite and >= 0 (null: the effort of planner.force_max), "
           f"got {a.loss_penalty}")  # fmt: skip
