"""Force-only control of a grasp env, for standard TorchRL algorithms and distilled policies.

The learning loop composes the 7-d action u = [nominal motion (6), F*] in a policy
(``MotionPolicy`` then the planner). A model-free agent samples its action from a distribution,
and its loss needs the log-probability of exactly what it sampled, so here the composition moves
into the env, as transforms stacked after the method's (``loop.make_env``):

* :class:`GraspForceControl`: the policy's action is one number a in [-1, 1], the requested
  grasp force (a = -1: ``force_min``, a = 1: ``force_max``). The transform applies the planner's
  rate limits around the force applied last (at most ``max_force_change`` N up and
  ``max_force_decrease`` N down per control step, never outside the force bounds; the first step
  of an episode starts from ``initial_force``), then hands the env u = [nominal command at the end
  of the step, F*], as ``MotionPolicy`` would. It writes the observation entries a force-only
  policy needs: ``("grasp", "force")`` [1] (the F* applied last, N), ``("grasp", "command")`` [12]
  (the nominal [v, omega] at the end of the next step and its time derivative, m/s, rad/s, m/s^2,
  rad/s^2) and ``("grasp", "energy_rate")`` [D] (the energy state per second of the step: W, W/kg,
  with the orientation entries as they are, rad; the same numbers at any control rate).
* :class:`LossPenalty`: losing the object ends the episode, and so the stream of costs: with a
  reward that is a negative cost, an agent would learn to drop the object. A loss therefore costs
  ``per_step`` for every step the trial still had (by default the effort of the largest force:
  losing is never cheaper than squeezing as hard as allowed for the rest of the trial).
* ``CatFrames`` (torchrl) keeps the last ``history`` energy rates and ``CatTensors`` (torchrl)
  writes ``"observation"``: [energy-rate history (history x D), m_ref (1), command (12), F* (1)],
  all tactile or commanded (never ``"privileged"``; ground truth only enters the metrics).

The reward is the method's ``MassFluctuationCost`` (reward = -cost) plus the loss penalty.
"""

from __future__ import annotations

import functools
import math

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import CatFrames, CatTensors, EnvBase, SerialEnv, TransformedEnv
from torchrl.envs.transforms import Transform

from torchrl_energy.config import TrainConfig
from torchrl_energy.motion import NominalMotion

__all__ = [
    "COMMAND_KEY",
    "FORCE_KEY",
    "HISTORY_KEY",
    "OBSERVATION_KEY",
    "RATE_KEY",
    "GraspForceControl",
    "LossPenalty",
    "applied_action",
    "command_features",
    "energy_rate",
    "episode_rows",
    "make_rl_env",
    "rl_transforms",
]

FORCE_KEY = ("grasp", "force")
COMMAND_KEY = ("grasp", "command")
RATE_KEY = ("grasp", "energy_rate")
HISTORY_KEY = ("grasp", "energy_history")
OBSERVATION_KEY = "observation"
REFERENCE_KEY = ("energy", "mass_reference")
# the nominal command's time derivative is a central difference over this span, s
DERIVATIVE_SPAN = 0.02
# entries of the energy state that are not an energy per step (Theta, rad): kept as they are
ORIENTATION = slice(7, 10)


def command_features(motion: NominalMotion, t_last: torch.Tensor, period: float) -> torch.Tensor:
    """The nominal [v, omega] at the end of the next control step and its time derivative:
    ``[*B, 12]`` (float64) from the last tactile sample times ``t_last`` ``[*B]`` (s). With the
    velocity and the acceleration the phase of a periodic motion is known, whatever the rate."""
    t = t_last.to(torch.float64) + period
    h = 0.5 * DERIVATIVE_SPAN
    u = motion.command(torch.stack([t, t + h, t - h], -1))  # one call: [*B, 3, 6]
    return torch.cat([u[..., 0, :], (u[..., 1, :] - u[..., 2, :]) / DERIVATIVE_SPAN], -1)


def energy_rate(state: torch.Tensor, period: float) -> torch.Tensor:
    """The energy state per second of the step: every entry but the orientation (entries 7-9)
    divided by ``period`` (J -> W, J/kg -> W/kg). ``[*B, D]``, D = 10 (11 with P^D)."""
    scale = torch.full((state.shape[-1],), 1.0 / period, dtype=state.dtype, device=state.device)
    scale[ORIENTATION] = 1.0
    return state * scale


class GraspForceControl(Transform):
    """The policy chooses F* alone; the env receives u = [nominal motion, F*] (module docstring).

    Args:
        motion: the nominal motion (the velocity part of u, and the command feature).
        control_period: s per step.
        force_bounds: (force_min, force_max), N: a in [-1, 1] maps linearly onto them.
        max_force_change, max_force_decrease: N per step up / down from the force applied last.
        initial_force: the force "applied last" at the first step of an episode, N.
        force_floor: a lower bound above ``force_min`` for the applied force (a learning run's
            loss floor), N; None: ``force_min``. The requested-force scale stays the bounds'.

    Examples:
        >>> import torch
        >>> from torchrl_energy.motion import NominalMotion
        >>> from torchrl_energy.rl import GraspForceControl
        >>> ctrl = GraspForceControl(NominalMotion("z_lift"), 0.1, force_bounds=(0.5, 15.0),
        ...                          max_force_change=2.0, max_force_decrease=0.5)
        >>> requested = ctrl.requested_force(torch.tensor([-1.0, 0.0, 1.0]))  # N
        >>> requested
        tensor([ 0.5000,  7.7500, 15.0000])
        >>> ctrl.project(requested, last=torch.tensor([7.0, 7.0, 7.0]))  # -0.5 / +2 N per step
        tensor([6.5000, 7.7500, 9.0000])
    """

    def __init__(
        self,
        motion: NominalMotion,
        control_period: float,
        force_bounds: tuple[float, float] = (0.5, 15.0),
        max_force_change: float = 2.0,
        max_force_decrease: float = 0.5,
        initial_force: float = 7.0,
        force_floor: float | None = None,
        time_key: NestedKey = ("tactile", "time"),
        state_key: NestedKey = ("energy", "state"),
        action_key: NestedKey = "action",
        force_index: int = 6,
    ):
        f_min, f_max = (float(f) for f in force_bounds)
        if not (math.isfinite(f_min) and math.isfinite(f_max) and 0 <= f_min < f_max):
            raise ValueError(f"force_bounds must be finite with 0 <= min < max, got {force_bounds}")
        for name, v in (("max_force_change", max_force_change),
                        ("max_force_decrease", max_force_decrease)):  # fmt: skip
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number of N > 0, got {v}")
        if not control_period > 0:
            raise ValueError(f"control_period must be > 0 s, got {control_period}")
        super().__init__(
            in_keys=[time_key, state_key],
            out_keys=[FORCE_KEY, COMMAND_KEY, RATE_KEY],
            in_keys_inv=[action_key],
            out_keys_inv=[action_key],
        )
        self.motion, self.control_period = motion, float(control_period)
        self.f_min, self.f_max = f_min, f_max
        self.max_force_change, self.max_force_decrease = (
            float(max_force_change),
            float(max_force_decrease),
        )
        self.floor = f_min if force_floor is None else min(max(float(force_floor), f_min), f_max)
        self.initial_force = min(max(float(initial_force), self.floor), f_max)
        self.time_key, self.state_key = time_key, state_key
        self.action_key, self.force_index = action_key, force_index

    # --- the force ---
    def requested_force(self, a: torch.Tensor) -> torch.Tensor:
        """a in [-1, 1] (clipped) -> F* in [force_min, force_max], N."""
        return self.f_min + 0.5 * (a.clamp(-1.0, 1.0) + 1.0) * (self.f_max - self.f_min)

    def normalized(self, force: torch.Tensor) -> torch.Tensor:
        """The inverse of :meth:`requested_force`."""
        return 2.0 * (force - self.f_min) / (self.f_max - self.f_min) - 1.0

    def bounds(self, last: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The interval the next F* may take after ``last``: the planner's rate limits within the
        force bounds (``PMPC``'s first-step bounds: where they cross, the upper one wins)."""
        lo = torch.clamp(last - self.max_force_decrease, min=self.floor)
        hi = torch.clamp(last + self.max_force_change, max=self.f_max)
        return lo, hi

    def project(self, requested: torch.Tensor, last: torch.Tensor) -> torch.Tensor:
        """The F* applied for a requested one after ``last`` (torch.clamp's rule, as PMPC)."""
        lo, hi = self.bounds(last)
        return torch.minimum(torch.maximum(requested, lo), hi)

    # --- env integration ---
    def _observations(self, td: TensorDictBase) -> TensorDictBase:
        t_last = td.get(self.time_key)[..., -1]
        state = td.get(self.state_key)
        command = command_features(self.motion, t_last, self.control_period)
        td.set(COMMAND_KEY, command.to(state.dtype))
        td.set(RATE_KEY, energy_rate(state, self.control_period))
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._observations(next_tensordict)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        # tensordict is the step's input after the inverse: its action is the env's u
        next_tensordict = self._observations(next_tensordict)
        u = tensordict.get(self.action_key)
        next_tensordict.set(FORCE_KEY, u[..., self.force_index : self.force_index + 1].clone())
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        tensordict_reset = self._observations(tensordict_reset)
        state = tensordict_reset.get(self.state_key)
        tensordict_reset.set(
            FORCE_KEY, torch.full((*state.shape[:-1], 1), self.initial_force, dtype=state.dtype)
        )
        return tensordict_reset

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = tensordict.get(self.action_key)
        last = tensordict.get(FORCE_KEY)
        force = self.project(self.requested_force(a.to(torch.float64)), last.to(torch.float64))
        t_last = tensordict.get(self.time_key)[..., -1]
        u = self.motion.command(t_last.to(torch.float64) + self.control_period)
        tensordict.set(self.action_key, torch.cat([u, force], -1).to(last.dtype))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        state = observation_spec[self.state_key]
        lead, dtype, device = observation_spec.shape, state.dtype, observation_spec.device
        observation_spec[FORCE_KEY] = Bounded(self.f_min, self.f_max, (*lead, 1), device, dtype)
        observation_spec[COMMAND_KEY] = Unbounded((*lead, 12), device, dtype)
        observation_spec[RATE_KEY] = Unbounded((*lead, state.shape[-1]), device, dtype)
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        action = input_spec["full_action_spec", self.action_key]
        lead = action.shape[:-1]
        input_spec["full_action_spec", self.action_key] = Bounded(
            -1.0, 1.0, (*lead, 1), action.device, action.dtype
        )
        return input_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(bounds=({self.f_min:g}, {self.f_max:g}) N, "
            f"floor {self.floor:g} N, "
            f"+{self.max_force_change:g}/-{self.max_force_decrease:g} N per step, "
            f"initial {self.initial_force:g} N)"
        )


class LossPenalty(Transform):
    """reward -= ``per_step`` x the steps the trial still had, at the step that loses the object.

    The trial lasts ``duration`` s of ``control_period`` steps; the steps done are read from the
    last tactile sample time (s since the grasp was acquired).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.rl import LossPenalty
        >>> penalty = LossPenalty(per_step=2.0, duration=1.0, control_period=0.1)
        >>> td = TensorDict(
        ...     next={"reward": torch.full((2, 1), -0.5),
        ...           "terminated": torch.tensor([[True], [False]]),
        ...           "tactile": {"time": torch.tensor([[0.3], [0.3]])}},
        ...     batch_size=[2],
        ... )
        >>> penalty(td)["next", "reward"]  # lost after 3 of 10 steps: 7 steps x 2 more
        tensor([[-14.5000],
                [ -0.5000]])
    """

    def __init__(
        self,
        per_step: float,
        duration: float,
        control_period: float,
        time_key: NestedKey = ("tactile", "time"),
        terminated_key: NestedKey = "terminated",
        reward_key: NestedKey = "reward",
    ):
        if not (math.isfinite(per_step) and per_step >= 0):
            raise ValueError(f"per_step must be finite and >= 0, got {per_step}")
        super().__init__(in_keys=[time_key, terminated_key, reward_key], out_keys=[reward_key])
        self.per_step, self.duration, self.control_period = per_step, duration, control_period
        self.time_key, self.terminated_key, self.reward_key = time_key, terminated_key, reward_key

    def _penalised(self, nxt: TensorDictBase) -> TensorDictBase:
        reward = nxt.get(self.reward_key)
        t = nxt.get(self.time_key)[..., -1:].to(torch.float64)
        left = torch.round((self.duration - t) / self.control_period).clamp_min(0.0)
        lost = nxt.get(self.terminated_key).reshape(reward.shape)
        penalty = torch.where(lost, self.per_step * left, torch.zeros_like(left))
        nxt.set(self.reward_key, reward - penalty.to(reward.dtype))
        return nxt

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._penalised(next_tensordict)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Offline: the penalty on every step of ``tensordict`` (its ``"next"`` entries)."""
        tensordict.set("next", self._penalised(tensordict.get("next")))
        return tensordict


def rl_transforms(
    cfg: TrainConfig,
    history: int | None = None,
    force_floor: float | None = None,
    initial_force: float | None = None,
    rate_scale: float = 1.0,
) -> list[Transform]:
    """The transforms that make a run's env (``loop.make_env``) a force-only RL env: force
    control under the planner's bounds (``planner.force_min/max``) and rate limits, the loss
    penalty, the energy history and ``"observation"`` (module docstring). ``history`` and
    ``initial_force``: the recipe's (``algo.history``, the loop's first force) unless given;
    ``force_floor``: a lower force bound above ``force_min`` (a run's loss floor); ``rate_scale``
    multiplies the per-step rate limits (a policy run at another control rate keeps its N per
    second)."""
    p, a = cfg.planner, cfg.algo
    history = a.history if history is None else history
    bounds = (p.force_min, p.force_max)
    if initial_force is None:
        initial_force = 0.5 * (cfg.loop.random_force_min + cfg.loop.random_force_max)
    period = cfg.task.control_period
    control = GraspForceControl(
        cfg.task.motion.build(), period, force_bounds=bounds,
        max_force_change=p.max_force_change * rate_scale,
        max_force_decrease=p.max_force_decrease * rate_scale, initial_force=initial_force,
        force_floor=force_floor,
    )  # fmt: skip
    penalty = a.loss_penalty
    if penalty is None:  # the effort of the largest force, per step left
        m = cfg.method
        penalty = m.effort_weight * (bounds[1] / m.force_scale) ** 2
    transforms: list[Transform] = [control, LossPenalty(penalty, cfg.task.duration, period)]
    rates = RATE_KEY
    if history > 1:
        transforms.append(CatFrames(N=history, dim=-1, in_keys=[RATE_KEY], out_keys=[HISTORY_KEY]))
        rates = HISTORY_KEY
    transforms.append(
        CatTensors(
            [rates, REFERENCE_KEY, COMMAND_KEY, FORCE_KEY],
            OBSERVATION_KEY,
            del_keys=False,
            sort=False,
        )  # fmt: skip
    )
    return transforms


def _worker(cfg: TrainConfig, seed: int) -> EnvBase:
    from torchrl_energy.loop import make_env

    return make_env(cfg, seed)


def make_rl_env(cfg: TrainConfig, seed: int | None = None, num_envs: int | None = None,
                parallel: bool | None = None, **transform_kwargs) -> EnvBase:  # fmt: skip
    """The run's env (``env.factory``'s env with the method's transforms and its cost, built by
    ``loop.make_env`` as the learning loop builds it) turned into a force-only RL env
    (:func:`rl_transforms`; ``transform_kwargs`` go there). ``num_envs`` > 1 (default
    ``algo.num_envs``) batches that many copies in a ``SerialEnv`` or, with ``parallel``, a
    ``SleepingParallelEnv`` (one process each), the RL transforms on the batch."""
    from torchrl_energy.loop import make_env

    seed = cfg.seed if seed is None else seed
    num_envs = cfg.algo.num_envs if num_envs is None else num_envs
    parallel = cfg.algo.parallel if parallel is None else parallel
    transforms = rl_transforms(cfg, **transform_kwargs)
    if num_envs == 1:
        return make_env(cfg, seed, extra=transforms)
    fns = [functools.partial(_worker, cfg, seed + i) for i in range(num_envs)]
    if parallel:
        from torchrl_energy.parallel import SleepingParallelEnv

        batched = SleepingParallelEnv(num_envs, fns, mp_start_method="spawn")
    else:
        batched = SerialEnv(num_envs, fns)
    from torchrl.envs import Compose

    return TransformedEnv(batched, Compose(*transforms))


def applied_action(traj: TensorDictBase) -> torch.Tensor:
    """The u [*T, 7] each step of a force-control trajectory handed the env: the nominal command
    the step was taken with (its root ``("grasp", "command")`` velocity part) and the F* applied
    (its ``("next", "grasp", "force")``)."""
    return torch.cat([traj.get(COMMAND_KEY)[..., :6], traj.get(("next", *FORCE_KEY))], -1)


def episode_rows(data: TensorDictBase, period: float) -> list[tuple[int, int, dict]]:
    """The finished episodes of a force-control batch ``[T]`` or ``[N, T]`` (time last), each as
    (env index, index of its last step, row); an episode still running at the batch's end has
    no row. A row has the learning loop's per-trial keys that apply without a model or planner
    (``grasp_duration``, ``held``, ``duration``, the mass estimates, the ground-truth figures
    where the env measures them, ``mean_force``)."""
    from torchrl_energy.loop import grasp_duration, truth_metrics

    data = data if data.batch_dims == 2 else data.unsqueeze(0)
    out = []
    for i in range(data.shape[0]):
        env = data[i]
        done = env.get(("next", "done")).reshape(-1)
        start = 0
        for end in done.nonzero().reshape(-1).tolist():
            traj = env[start : end + 1]
            start = end + 1
            nxt = traj["next"]
            valid = nxt["energy", "valid"].reshape(-1)
            masses = nxt["energy", "mass"].reshape(-1)[valid]
            ref = float(nxt["energy", "mass_reference"][-1])
            forces = nxt.get(FORCE_KEY).reshape(-1)
            steps = traj.shape[0]
            row = {
                "grasp_duration": round(grasp_duration(traj, period), 3),
                "held": not bool(nxt["terminated"].any()),
                "duration": round(steps * period, 3),
                "mass_estimate_mean": round(float(masses.mean()), 4) if len(masses) else None,
                "mass_estimate_final": round(ref, 4),
                **truth_metrics(nxt, ref),
                "mean_force": round(float(forces.double().mean()), 3),
                "episode_return": round(float(nxt["reward"].double().sum()), 3),
            }
            out.append((i, end, row))
    return out


def evaluate(env: EnvBase, policy, trials: int, steps: int, period: float, seed: int = 10_000):
    """``trials`` deterministic episodes of ``policy`` on a force-control env (one env), each
    seeded ``seed + k``: their rows (:func:`episode_rows`), with the policy's forward latency."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    rows = []
    for k in range(trials):
        env.set_seed(seed + k)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            traj = env.rollout(steps, policy, break_when_any_done=True)
        (_, _, row), *_ = episode_rows(_ended(traj), period)
        rows.append({"eval_trial": k, **row})
    return rows


def _ended(traj: TensorDictBase) -> TensorDictBase:
    """A rollout stopped at its step budget ends its episode there (marked done)."""
    done = traj.get(("next", "done")).clone()
    done[..., -1, :] = True
    traj.set(("next", "done"), done)
    return traj
