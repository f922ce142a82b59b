"""A policy distilled from the pMPC: ``torchrl-energy distill RUN_DIR``.

The planner costs milliseconds per decision (``docs/RESULTS.md``: 15-18 ms at p50-p99 on this
machine), more than a 100 Hz control period allows. Here its decisions are cloned into a small
tanh MLP (a ``tensordict.nn.TensorDictModule``) that reads the force-control observation of
:mod:`torchrl_energy.rl.control` without history: the energy state per second, the mass
reference, the nominal command (velocity and its derivative) and the force applied last. It
writes the action of ``GraspForceControl`` (the requested F* in [-1, 1]), which applies the
planner's bounds, the run's loss floor and the rate limits, as the planner itself does.

Data: a finished learning run's checkpoint holds every step of its trials in order (energy state,
action, next state, next validity) and ``metrics.jsonl`` their lengths, so the observation of
every step of every learned trial is recomputed offline: the mass reference from the states (the
running least-squares mass of ``EnergyAbstraction``), the command from the motion at the step's
time, the force applied last from the previous action. Labels: the F* the planner chose
(``labels="recorded"``), or what the run's final planner (its last model, prior and floor)
chooses on those states (``"planner"``). DAgger (``dagger`` rounds): the distilled policy drives
trials, the final planner labels the states it visits, and the policy is refit on everything.

The loss is the projected one: where the label sits on a bound of its step's interval (the rate
limit or the force bounds), any request beyond that bound gives the same F*, so only requests on
the wrong side are penalised.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn

from torchrl_energy.config import LEARNING_METHODS, TrainConfig
from torchrl_energy.errors import CheckpointError, ConfigError
from torchrl_energy.rl.control import (
    FORCE_KEY,
    OBSERVATION_KEY,
    GraspForceControl,
    command_features,
    energy_rate,
    episode_rows,
    make_rl_env,
)
from torchrl_energy.rl.ppo import Standardize

__all__ = [
    "DistilledNet",
    "PlannerData",
    "PlannerForcePolicy",
    "distill",
    "latency",
    "load_distilled",
    "make_distilled_env",
    "planner_data",
    "planner_forces",
    "restore_run",
]

VERSION = 1
DISTILLED = "distilled.pt"


def restore_run(run_dir: str | Path, overrides: list[str] | None = None):
    """A finished learning run's ``LearningRun`` with its last model, planner prior, floor and
    data restored, its env built for ``overrides`` (``task.*`` / ``env.*``, as ``eval``)."""
    from torchrl_energy.config import load_eval_config
    from torchrl_energy.loop import LearningRun

    saved = load_eval_config(run_dir)
    cfg = load_eval_config(run_dir, overrides)
    saved.resume = cfg.resume = str(run_dir)
    run = LearningRun(cfg, echo=lambda *a: None)
    run.cfg = saved  # the checkpoint is checked against the configuration that wrote it
    if not run.restore():
        raise CheckpointError(f"no checkpoint in {run_dir}")
    run.cfg = cfg
    return run


def mass_reference(next_state: torch.Tensor, next_valid: torch.Tensor) -> torch.Tensor:
    """The root mass reference of every step of one episode, from its next states and validity
    (``[T, D]``, ``[T, 1]``): the least-squares mass over the valid steps before, in float64,
    0 before the first (``EnergyAbstraction``'s m_ref). ``[T, 1]``."""
    x = next_state.double()
    a, r = x[:, :3].sum(-1), x[:, 3:7].sum(-1)
    v = next_valid.reshape(-1)
    num = torch.where(v, a * r, torch.zeros_like(a)).cumsum(0)
    den = torch.where(v, r * r, torch.zeros_like(r)).cumsum(0)
    ref = torch.where(den > 0, num / torch.where(den > 0, den, torch.ones_like(den)), 0 * num)
    return torch.cat([torch.zeros(1, dtype=ref.dtype), ref[:-1]]).unsqueeze(-1)


@dataclasses.dataclass
class PlannerData:
    """Steps of learned trials, each with its observation, the planner's inputs and a label
    (:func:`planner_data` builds it from a run).

    Examples:
        >>> import torch
        >>> from torchrl_energy.rl.distill import PlannerData
        >>> def steps(n, force):
        ...     f = torch.full((n,), force, dtype=torch.float64)
        ...     return PlannerData(torch.zeros(n, 24), f, f - 0.5, f + 2.0, torch.zeros(n, 10),
        ...                        torch.full((n, 1), 0.9), 0.1 * torch.arange(n), f,
        ...                        torch.zeros(n))
        >>> data = steps(3, 7.0).cat(steps(2, 6.0))
        >>> len(data), data.force.tolist()
        (5, [7.0, 7.0, 7.0, 6.0, 6.0])
    """

    observation: torch.Tensor  # [N, O], the force-control observation (history 1)
    force: torch.Tensor  # [N], the label F*, N
    lo: torch.Tensor  # [N], the step's interval for F* (rate limits, bounds, floor), N
    hi: torch.Tensor  # [N]
    state: torch.Tensor  # [N, D], the energy state (the planner's input)
    reference: torch.Tensor  # [N, 1], m_ref
    time: torch.Tensor  # [N], last tactile sample time, s
    last: torch.Tensor  # [N], the force applied last, N
    trial: torch.Tensor  # [N], the trial (or DAgger rollout) it came from

    def cat(self, other: PlannerData) -> PlannerData:
        return PlannerData(*(torch.cat([getattr(self, f.name), getattr(other, f.name)])
                             for f in dataclasses.fields(self)))  # fmt: skip

    def __len__(self) -> int:
        return self.force.shape[0]


def observation(control: GraspForceControl, state, reference, time_last, last) -> torch.Tensor:
    """The force-control observation without history (``rl_transforms(history=1)``'s order):
    [energy rate (D), m_ref (1), command (12), F* applied last (1)], float32."""
    command = command_features(control.motion, time_last, control.control_period)
    rate = energy_rate(state.double(), control.control_period)
    return torch.cat([rate, reference.double(), command, last.double().unsqueeze(-1)], -1).float()


def planner_data(run) -> PlannerData:
    """Every step of the run's learned trials but their first (whose force applied last is the
    trial's starting force, not a planned one): observation, planner inputs, the F* chosen."""
    cfg: TrainConfig = run.cfg
    if cfg.method.name not in LEARNING_METHODS:
        raise ConfigError(
            f"config field 'method.name': {cfg.method.name} plans nothing; distill a run of "
            f"one of {LEARNING_METHODS}"
        )
    data = run.buffer[:]
    period = cfg.task.control_period
    control = _control(cfg)
    p = cfg.planner
    parts, start, floor = [], 0, p.force_min
    for row in run.metrics:
        steps = int(round(row["duration"] / period))
        trial = data[start : start + steps]
        start += steps
        if row["policy"] == "learned" and steps > 1:
            ref = mass_reference(trial["next", *run.state_key], trial["next", "energy", "valid"])
            force = trial["action"][:, 6].double()
            t = period * torch.arange(steps, dtype=torch.float64)
            last = force[:-1]
            lo = torch.clamp(last - p.max_force_decrease, min=floor)
            hi = torch.clamp(last + p.max_force_change, max=p.force_max)
            state = trial[run.state_key][1:]
            parts.append(PlannerData(
                observation(control, state, ref[1:], t[1:], last), force[1:], lo, hi,
                state.double(), ref[1:], t[1:], last, torch.full((steps - 1,), row["trial"]),
            ))  # fmt: skip
        floor = row.get("force_floor", floor)  # the floor after this trial holds for the next
    if start != len(data):
        raise CheckpointError(
            f"{run.dir}: the trials of metrics.jsonl cover {start} steps, the checkpoint stores "
            f"{len(data)}: not a finished run of this version"
        )
    if not parts:
        raise CheckpointError(f"{run.dir} has no learned trial to distill")
    out = parts[0]
    for part in parts[1:]:
        out = out.cat(part)
    return out


class PlannerForcePolicy(TensorDictModuleBase):
    """A learning run's planner as a force-control policy: it reads the force-control env's
    keys (energy state, mass reference, tactile time, the force applied last), plans from a
    constant plan at that force (with one knot, the recipes', exactly the warm start the
    learning loop carries) and writes ``GraspForceControl``'s action for the F* it chose, so the
    planner and a distilled policy run in the same env, under the same limits.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.models import FourierGaussianModel
        >>> from torchrl_energy.motion import NominalMotion
        >>> from torchrl_energy.planners import PMPC
        >>> from torchrl_energy.rl import GraspForceControl
        >>> from torchrl_energy.rl.distill import PlannerForcePolicy
        >>> from torchrl_energy.transforms import MassFluctuationCost
        >>> g = torch.Generator().manual_seed(0)
        >>> x = torch.rand(64, 10, generator=g, dtype=torch.float64)
        >>> u = torch.rand(64, 7, generator=g, dtype=torch.float64) * 15
        >>> model = FourierGaussianModel(num_features=32, seed=0)
        >>> _ = model.fit(TensorDict(energy={"state": x}, action=u,
        ...                          next={"energy": {"state": x + 0.01 * u[:, 6:]}},
        ...                          batch_size=[64]), optimize=False)
        >>> motion = NominalMotion("z_lift")
        >>> planner = PMPC(model, MassFluctuationCost(effort_weight=1.0), motion, horizon=5,
        ...                force_bounds=(0.5, 15.0), max_force_change=2.0, max_force_decrease=0.5)
        >>> control = GraspForceControl(motion, 0.1, (0.5, 15.0), 2.0, 0.5)
        >>> td = TensorDict(energy={"state": x[:2].float(), "mass_reference": torch.ones(2, 1)},
        ...                 tactile={"time": torch.zeros(2, 1)},
        ...                 grasp={"force": torch.tensor([[7.0], [3.0]])}, batch_size=[2])
        >>> a = PlannerForcePolicy(planner, control)(td)["action"]
        >>> force = control.project(control.requested_force(a), td["grasp", "force"])
        >>> lo, hi = control.bounds(td["grasp", "force"])  # -0.5 / +2 N from the last force
        >>> bool(((force >= lo - 1e-5) & (force <= hi + 1e-5)).all())
        True
    """

    def __init__(self, planner, control: GraspForceControl):
        super().__init__()
        self.planner, self.control = planner, control
        self.in_keys = [planner.state_key, planner.reference_key, planner.time_key, FORCE_KEY]
        self.out_keys = ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        last = tensordict.get(FORCE_KEY).float()
        batch = last.shape[:-1]
        plan = last.expand(*batch, self.planner.horizon).clone()
        td = TensorDict(
            {
                "energy": {"state": tensordict.get(self.planner.state_key).float(),
                           "mass_reference": tensordict.get(self.planner.reference_key).float()},
                "tactile": {"time": tensordict.get(self.planner.time_key)[..., -1:].float()},
                "action": torch.zeros(*batch, 7),
                "planner": {"plan": plan, "has_plan": torch.ones(*batch, 1, dtype=torch.bool)},
            },
            batch_size=batch,
        )  # fmt: skip
        force = self.planner(td)["action"][..., 6:7].double()
        tensordict.set("action", self.control.normalized(force).clamp(-1.0, 1.0).to(last.dtype))
        return tensordict


def planner_forces(planner, data: PlannerData, chunk: int = 128, seed: int = 0) -> torch.Tensor:
    """What ``planner`` (a ``PMPC``) chooses on each of ``data``'s steps, warm-started from a
    constant plan at the force applied last (so its rate limits are the step's): [N] N."""
    if planner.state_key != ("energy", "state"):
        raise ConfigError("config field 'method.name': distill plans on the energy state")
    planner.generator.manual_seed(seed)
    out = []
    with torch.no_grad():
        for i in range(0, len(data), chunk):
            s = slice(i, i + chunk)
            n = data.force[s].shape[0]
            last = data.last[s].float()
            td = TensorDict(
                {
                    "energy": {"state": data.state[s].float(),
                               "mass_reference": data.reference[s].float()},
                    "tactile": {"time": data.time[s].float().unsqueeze(-1)},
                    "action": torch.zeros(n, 7),
                    "planner": {"plan": last.unsqueeze(-1).expand(n, planner.horizon).clone(),
                                "has_plan": torch.ones(n, 1, dtype=torch.bool)},
                },
                batch_size=[n],
            )  # fmt: skip
            out.append(planner(td)["action"][:, 6].double())
    return torch.cat(out)


def _control(cfg: TrainConfig, floor: float | None = None, initial: float | None = None,
             rate_scale: float = 1.0) -> GraspForceControl:  # fmt: skip
    p = cfg.planner
    init = (
        0.5 * (cfg.loop.random_force_min + cfg.loop.random_force_max)
        if initial is None
        else initial
    )
    return GraspForceControl(
        cfg.task.motion.build(), cfg.task.control_period, (p.force_min, p.force_max),
        p.max_force_change * rate_scale, p.max_force_decrease * rate_scale, init, floor,
    )  # fmt: skip


class DistilledNet(nn.Module):
    """The distilled policy: a change of the force applied last (the observation's last entry,
    N) of at most ``step`` N, from a tanh MLP of the standardised observation, as
    ``GraspForceControl``'s action a in [-1, 1] (the requested F* over ``force_bounds``). A
    decision of the planner is a small change of the force applied last (the rate limits bound
    it), so the net learns that change, not the force itself; it holds the force at first.

    Examples:
        >>> import torch
        >>> from torchrl_energy.rl.distill import DistilledNet, fused
        >>> net = DistilledNet(obs_dim=24, hidden=(16, 16), force_bounds=(0.5, 15.0), step=4.0)
        >>> x = torch.randn(5, 24)
        >>> x[:, -1] = 7.75  # the force applied last, N: the middle of the bounds
        >>> a = net(x)
        >>> a.shape, bool((a.abs() <= 4.0 / 7.25 + 1e-6).all())  # within +-step of it
        (torch.Size([5, 1]), True)
        >>> torch.allclose(fused(net)(x), a)  # the deployed form: standardisation folded in
        True
    """

    def __init__(self, obs_dim: int, hidden=(64, 64), force_bounds=(0.5, 15.0), step: float = 4.0):
        super().__init__()
        self.std = Standardize(obs_dim)
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        layers.append(nn.Linear(width, 1))
        self.mlp = nn.Sequential(*layers)
        with torch.no_grad():  # hold the force applied last until trained
            layers[-1].weight.mul_(0.01)
            layers[-1].bias.zero_()
        f_min, f_max = (float(f) for f in force_bounds)
        # a = alpha F + gamma maps [f_min, f_max] onto [-1, 1]
        self.register_buffer("alpha", torch.tensor(2.0 / (f_max - f_min)))
        self.register_buffer("gamma", torch.tensor(-2.0 * f_min / (f_max - f_min) - 1.0))
        self.register_buffer("step", torch.tensor(float(step)))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        change = torch.tanh(self.mlp(self.std(observation))) * self.step
        requested = observation[..., -1:] + change
        return torch.clamp(requested * self.alpha + self.gamma, -1.0, 1.0)


def _projected_loss(y, label, lo, hi, tol: float = 1e-4):
    """(y - label)^2 where the label is inside its interval; on a bound, only the part of the
    request beyond the other side counts (any request past the bound gives the same F*)."""
    at_lo = label <= lo + tol
    at_hi = label >= hi - tol
    inside = (y - label) ** 2
    below = torch.relu(y - lo) ** 2  # the label is the lower bound: any y <= lo is right
    above = torch.relu(hi - y) ** 2
    loss = torch.where(at_lo & ~at_hi, below, torch.where(at_hi & ~at_lo, above, inside))
    return torch.where(at_lo & at_hi, torch.zeros_like(loss), loss).mean()


def fit(net: DistilledNet, control: GraspForceControl, data: PlannerData, steps: int = 2000,
        lr: float = 1e-2, batch: int = 256, seed: int = 0) -> dict:  # fmt: skip
    """Behaviour cloning with the projected loss (module docstring): ``steps`` Adam steps on
    minibatches of ``batch`` steps (every step of ``data`` once per pass); returns the fit's
    figures on ``data``: the mean and 95th-percentile |F* - label| (N) of the projected
    prediction, and the same for holding the force applied last (the rate limits' trivial
    policy)."""
    g = torch.Generator().manual_seed(seed)
    if not bool(net.std.fitted):
        net.std.fit_into(data.observation, net.mlp[0])
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(1, steps))
    n = len(data)
    label, lo, hi = data.force, data.lo, data.hi
    done = 0
    while done < steps:
        perm = torch.randperm(n, generator=g)
        for i in range(0, n, batch):
            idx = perm[i : i + batch]
            y = control.requested_force(net(data.observation[idx]).squeeze(-1).double())
            loss = _projected_loss(y, label[idx], lo[idx], hi[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            done += 1
            if done >= steps:
                break
    return accuracy(net, control, data)


@torch.no_grad()
def accuracy(net: DistilledNet, control: GraspForceControl, data: PlannerData) -> dict:
    y = control.requested_force(net(data.observation).squeeze(-1).double())
    pred = torch.minimum(torch.maximum(y, data.lo), data.hi)
    err = (pred - data.force).abs()
    hold = (torch.minimum(torch.maximum(data.last, data.lo), data.hi) - data.force).abs()
    return {
        "steps": len(data),
        "mae_N": round(float(err.mean()), 4),
        "p95_abs_err_N": round(float(err.quantile(0.95)), 4),
        "hold_last_mae_N": round(float(hold.mean()), 4),
        "label_std_N": round(float(data.force.std()), 4),
    }


def module_of(net: DistilledNet) -> TensorDictModule:
    """The policy: ``"observation"`` -> ``"action"`` (``GraspForceControl``'s requested F*)."""
    return TensorDictModule(net, in_keys=[OBSERVATION_KEY], out_keys=["action"])


@torch.no_grad()
def fused(net: DistilledNet) -> DistilledNet:
    """The same function with the standardisation folded into the first linear layer (two ops
    fewer per call)."""
    out = copy.deepcopy(net)
    first, std = out.mlp[0], out.std
    first.bias.sub_((first.weight / std.scale) @ std.loc)
    first.weight.div_(std.scale)
    out.std = nn.Identity()
    return out


def make_distilled_env(cfg: TrainConfig, meta: dict, seed: int | None = None):
    """The force-control env a distilled policy runs in: the run's env (``cfg``: eval's task and
    env overrides apply) without history, the run's floor and starting force, its rate limits in
    N per second of the control rate it was distilled at."""
    scale = cfg.task.control_period / meta["control_period"]
    return make_rl_env(cfg, seed=seed, num_envs=1, parallel=False, history=1,
                       force_floor=meta["force_floor"], initial_force=meta["initial_force"],
                       rate_scale=scale)  # fmt: skip


def _rollout_data(run, net, control, trials: int, seed: int, cfg=None) -> tuple[PlannerData, list]:
    """DAgger: ``trials`` trials of the distilled policy, their steps as PlannerData (labels to be
    filled by the planner) and their rows."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    cfg = run.cfg if cfg is None else cfg
    meta = {"control_period": cfg.task.control_period, "force_floor": control.floor,
            "initial_force": control.initial_force}  # fmt: skip
    env = make_distilled_env(cfg, meta, seed=seed)
    steps = int(round(cfg.task.duration / cfg.task.control_period))
    policy = module_of(net)
    parts, rows = [], []
    for k in range(trials):
        env.set_seed(seed + k)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            traj = env.rollout(steps, policy, break_when_any_done=True)
        last = traj.get(FORCE_KEY).reshape(-1).double()
        lo, hi = control.bounds(last)
        n = traj.shape[0]
        parts.append(PlannerData(
            traj[OBSERVATION_KEY].float(), torch.zeros(n, dtype=torch.float64), lo, hi,
            traj[run.state_key].double(), traj["energy", "mass_reference"].double(),
            traj["tactile", "time"][:, -1].double(), last, torch.full((n,), -1 - k),
        ))  # fmt: skip
        done = traj.get(("next", "done")).clone()
        done[-1] = True
        traj.set(("next", "done"), done)
        rows.append(episode_rows(traj, cfg.task.control_period)[0][2])
    env.close()
    out = parts[0]
    for part in parts[1:]:
        out = out.cat(part)
    return out, rows


def distill(run_dir: str | Path, out: str | Path | None = None, hidden=(64, 64), steps: int = 2000,
            labels: str = "planner", dagger: int = 0, dagger_trials: int = 1, seed: int = 0,
            echo=print) -> tuple[Path, dict]:  # fmt: skip
    """Distill a finished learning run's planner (module docstring) into ``out`` (default
    ``RUN_DIR/distilled.pt``); returns the path and the fit's figures."""
    if labels not in ("recorded", "planner"):
        raise ValueError(f"labels must be 'recorded' or 'planner', got {labels!r}")
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    t0 = time.perf_counter()
    run = restore_run(run_dir)
    cfg = run.cfg
    data = planner_data(run)
    echo(f"{run_dir}: {len(data)} planned steps of {len(set(data.trial.tolist()))} learned trials")
    if labels == "planner" or dagger > 0:
        data.force = planner_forces(run.planner, data, seed=seed)
        labels = "planner"
    floor = run.planner.f_min
    control = _control(cfg, floor=floor, initial=run.planner.initial_force)
    p = cfg.planner
    step = 2 * max(p.max_force_change, p.max_force_decrease)
    net = DistilledNet(data.observation.shape[-1], hidden, (p.force_min, p.force_max), step)
    stats = {"bc": fit(net, control, data, steps=steps, seed=seed)}
    echo(f"behaviour cloning: {json.dumps(stats['bc'])}")
    for r in range(dagger):
        visited, rows = _rollout_data(run, net, control, dagger_trials, seed=50_000 + 100 * r)
        visited.force = planner_forces(run.planner, visited, seed=seed + r + 1)
        data = data.cat(visited)
        stats[f"dagger_{r + 1}"] = {
            "rollouts": rows,
            **fit(net, control, data, steps=max(1, steps // 2), seed=seed + r),
        }
        echo(f"DAgger round {r + 1}: the policy held {[x['grasp_duration'] for x in rows]} s; "
             f"refit on {len(data)} steps: mae {stats[f'dagger_{r + 1}']['mae_N']} N")  # fmt: skip
    run.env.close()
    out = Path(run_dir) / DISTILLED if out is None else Path(out)
    meta = {
        "version": VERSION,
        "run_dir": str(run_dir),
        "config": dataclasses.asdict(cfg),
        "obs_dim": data.observation.shape[-1],
        "hidden": list(hidden),
        "force_bounds": [p.force_min, p.force_max],
        "step": step,
        "labels": labels,
        "dagger": dagger,
        "control_period": cfg.task.control_period,
        "force_floor": floor,
        "initial_force": control.initial_force,
        "stats": stats,
        "distill_s": round(time.perf_counter() - t0, 2),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    torch.save({**meta, "state_dict": net.state_dict()}, tmp)
    tmp.replace(out)
    from torchrl_energy.rl.deploy import export_policy

    meta["deployed"] = str(export_policy(out, out.with_suffix(".npz")))
    echo(f"wrote {out} and its numpy form {meta['deployed']}")
    return out, meta


def load_distilled(path: str | Path) -> tuple[TensorDictModule, dict]:
    """A distilled policy file: (the ``TensorDictModule``, its metadata)."""
    path = Path(path)
    if path.is_dir():
        path = path / DISTILLED
    if not path.exists():
        raise CheckpointError(f"{path} not found: run `torchrl-energy distill RUN_DIR` first")
    state = torch.load(path, weights_only=False)
    if not isinstance(state, dict) or state.get("version") != VERSION:
        raise CheckpointError(f"{path} is not a distilled policy of this version")
    net = DistilledNet(state["obs_dim"], state["hidden"], state["force_bounds"], state["step"])
    net.load_state_dict(state.pop("state_dict"))
    module = TensorDictModule(fused(net), in_keys=[OBSERVATION_KEY], out_keys=["action"])
    return module.eval().requires_grad_(False), state


def latency(fn, td: TensorDictBase, calls: int = 1000, warmup: int = 20) -> dict:
    """p50 / p99 wall time of ``fn(td.clone())`` over ``calls`` single-sample calls, ms (one
    thread, no grad; the clone is outside the timed span)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        times = []
        with torch.no_grad():
            for i in range(warmup + calls):
                x = td.clone()
                t = time.perf_counter()
                fn(x)
                if i >= warmup:
                    times.append(time.perf_counter() - t)
    finally:
        torch.set_num_threads(threads)
    times = torch.tensor(times, dtype=torch.float64) * 1e3
    return {"p50_ms": round(float(times.quantile(0.5)), 4),
            "p99_ms": round(float(times.quantile(0.99)), 4), "calls": calls}  # fmt: skip


def latency_deployed(policy, observation, calls: int = 1000, warmup: int = 20) -> dict:
    """p50 / p99 wall time of ``policy.force(observation)`` (a ``DeployedPolicy``: the decision
    including the rate-limit projection), ms, over ``calls`` calls."""
    import numpy as np

    x = np.asarray(observation, dtype=np.float64)
    times = []
    for i in range(warmup + calls):
        t = time.perf_counter()
        policy.force(x)
        if i >= warmup:
            times.append(time.perf_counter() - t)
    ms = np.asarray(times) * 1e3
    return {"p50_ms": round(float(np.quantile(ms, 0.5)), 4),
            "p99_ms": round(float(np.quantile(ms, 0.99)), 4), "calls": calls}  # fmt: skip


def policy_inputs(data: PlannerData, i: int, horizon: int) -> tuple[TensorDict, TensorDict]:
    """One step of ``data`` as the distilled policy's input and as the planner's (batch [])."""
    obs = TensorDict({OBSERVATION_KEY: data.observation[i]}, batch_size=[])
    last = data.last[i].float()
    planner = TensorDict(
        {
            "energy": {"state": data.state[i].float(), "mass_reference": data.reference[i].float()},
            "tactile": {"time": data.time[i].float().reshape(1)},
            "action": torch.zeros(7),
            "planner": {"plan": last.expand(horizon).clone(),
                        "has_plan": torch.ones(1, dtype=torch.bool)},
        },
        batch_size=[],
    )  # fmt: skip
    return obs, planner


def compare_latency(run_dir: str | Path, path: str | Path | None = None, calls: int = 1000,
                    planner_calls: int = 100) -> dict:  # fmt: skip
    """The distilled policy's and its planner's single-sample latency on one core, on the run's
    own states: ``{"deployed": {p50_ms, p99_ms}, "distilled": {...}, "planner": {...},
    "ratio_p50": ...}``: ``deployed`` the numpy form (``distilled.npz``, the decision with its
    rate-limit projection), ``distilled`` the ``TensorDictModule`` (the requested action only);
    ``ratio_p50`` the planner's p50 over the module's, ``deployed_ratio_p50`` over the deployed
    form's."""
    from torchrl_energy.rl.deploy import DeployedPolicy, export_policy

    path = Path(path or Path(run_dir) / DISTILLED)
    module, _ = load_distilled(path)
    npz = path.with_suffix(".npz")
    deployed = DeployedPolicy(npz if npz.exists() else export_policy(path, npz))
    run = restore_run(run_dir)
    data = planner_data(run)
    obs, plan_in = policy_inputs(data, len(data) // 2, run.planner.horizon)
    out = {
        "deployed": latency_deployed(deployed, obs[OBSERVATION_KEY].numpy(), calls=calls),
        "distilled": latency(module, obs, calls=calls),
        "planner": latency(run.planner, plan_in, calls=planner_calls, warmup=5),
    }
    run.env.close()
    out["ratio_p50"] = round(out["planner"]["p50_ms"] / max(out["distilled"]["p50_ms"], 1e-9), 1)
    out["deployed_ratio_p50"] = round(
        out["planner"]["p50_ms"] / max(out["deployed"]["p50_ms"], 1e-9), 1
    )
    return out
