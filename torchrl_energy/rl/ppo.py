"""Model-free RL on the energy reward: ``torchrl-energy train algo=ppo``.

torchrl's own pieces throughout: the run's env (``loop.make_env``, the learning loop's env and
transforms) made force-only (:mod:`torchrl_energy.rl.control`), batched in a ``SerialEnv`` or a
``SleepingParallelEnv`` for ``algo.num_envs`` > 1; a ``ProbabilisticActor`` (``TanhNormal`` over
the requested force in [-1, 1]) and a ``ValueOperator`` (tanh MLPs); a ``Collector``; ``GAE``;
``ClipPPOLoss``; a ``ReplayBuffer`` sampling each batch's steps without replacement for the
minibatches. The reward is the method's ``MassFluctuationCost`` (reward = -cost, the recipe's
weights), plus the loss penalty of ``LossPenalty``.

One iteration collects ``algo.frames_per_env`` steps (default: one trial's) from each env, reset
at the iteration's start, then runs ``algo.epochs`` passes of minibatch updates. An episode that
ends within the iteration is a trial: one line of ``metrics.jsonl`` with the learning loop's keys
where they apply (``grasp_duration``, ``held``, ``duration``, ``interaction_time``, the mass
estimates, ``max_slip_mm`` and the other ground-truth figures, for evaluation only,
``mean_force``, ``force_floor``, ``collect_s``, ``fit_s``), and ``iteration``, ``episode_return``
and the iteration's losses. An episode still running when the iteration's steps are spent is
learned from (the critic bootstraps its end) and counted in ``interaction_time``, but is no
trial. Everything an iteration does is a function of (seed, iteration, parameters): env seeds
and sampling noise are reseeded per iteration, so a run resumed from its checkpoint (written after
every iteration, atomically) continues exactly as one that was never interrupted.

The actor's and critic's inputs are standardised by a layer fitted to the first batch, folded
into the next linear layer's weights so that the functions do not change (the first batch's
log-probabilities stay those it was sampled with).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import warnings
from collections import defaultdict
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_energy.config import TrainConfig
from torchrl_energy.errors import CheckpointError
from torchrl_energy.loop import claim_run_dir, load_checkpoint, save_checkpoint
from torchrl_energy.rl.control import (
    OBSERVATION_KEY,
    GraspForceControl,
    applied_action,
    episode_rows,
    make_rl_env,
)

__all__ = ["PPORun", "Standardize", "make_actor_critic", "train_ppo"]

CHECKPOINT_VERSION = 1
# what the update needs of a batch (the rest of a step, tactile windows and all, is for metrics)
UPDATE_KEYS = (
    OBSERVATION_KEY, "action", "action_log_prob", "loc", "scale",
    ("next", OBSERVATION_KEY), ("next", "reward"), ("next", "done"), ("next", "terminated"),
    ("next", "truncated"),
)  # fmt: skip


class Standardize(nn.Module):
    """(x - loc) / scale with buffers, fitted to data by :meth:`fit_into` (identity before).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from torchrl_energy.rl.ppo import Standardize
        >>> torch.manual_seed(0)
        <torch._C.Generator object at ...>
        >>> std, layer = Standardize(2), nn.Linear(2, 1)
        >>> x = torch.tensor([[1.0, 100.0], [3.0, 300.0], [5.0, 500.0]])
        >>> before = layer(std(x))
        >>> std.fit_into(x, layer)  # the layer absorbs the change: the function is the same
        >>> torch.allclose(layer(std(x)), before), std(x)[:, 1]
        (True, tensor([-1.,  0.,  1.]))
    """

    def __init__(self, features: int):
        super().__init__()
        self.register_buffer("loc", torch.zeros(features))
        self.register_buffer("scale", torch.ones(features))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.loc) / self.scale

    @torch.no_grad()
    def fit_into(self, x: torch.Tensor, layer: nn.Linear) -> None:
        """Fit loc and scale to ``x`` [N, features] (a feature that does not vary keeps scale 1)
        and change ``layer`` (the next linear layer) so that ``layer(self(x))`` is unchanged."""
        x = x.reshape(-1, x.shape[-1]).to(self.loc.dtype)
        loc = x.mean(0)
        std = x.std(0) if x.shape[0] > 1 else torch.zeros_like(loc)
        scale = torch.where(std > 1e-8, std, torch.ones_like(std))
        # W (x - l0) / s0 + b == W' (x - l) / s + b'  for W' = W s / s0, b' = b + W (l - l0) / s0
        layer.bias.add_(layer.weight @ ((loc - self.loc) / self.scale))
        layer.weight.mul_((scale / self.scale)[None, :])
        self.loc.copy_(loc)
        self.scale.copy_(scale)
        self.fitted.fill_(True)


def _first_linear(module: nn.Module) -> nn.Linear:
    return next(m for m in module.modules() if isinstance(m, nn.Linear))


def make_actor_critic(obs_dim: int, hidden, action_spec, init_std: float = 0.5,
                      init_action: float = 0.0):  # fmt: skip
    """The actor (``ProbabilisticActor``, ``TanhNormal`` on [-1, 1], its mean starting at
    ``init_action`` with pre-tanh spread ``init_std``) and the critic (``ValueOperator``), each a
    tanh MLP behind its own :class:`Standardize` layer, reading ``"observation"``."""
    cells = list(hidden)
    actor_mlp = MLP(in_features=obs_dim, out_features=2, num_cells=cells, activation_class=nn.Tanh)
    last = [m for m in actor_mlp.modules() if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():  # start near the initial force, with the chosen spread
        last.weight.mul_(0.01)
        last.bias.copy_(torch.tensor([math.atanh(max(-0.95, min(0.95, init_action))), 0.0]))
    actor_net = nn.Sequential(
        Standardize(obs_dim), actor_mlp, NormalParamExtractor(f"biased_softplus_{init_std:g}")
    )
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[OBSERVATION_KEY], out_keys=["loc", "scale"]),
        spec=action_spec, in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0}, return_log_prob=True,
    )  # fmt: skip
    critic_net = nn.Sequential(
        Standardize(obs_dim),
        MLP(in_features=obs_dim, out_features=1, num_cells=cells, activation_class=nn.Tanh),
    )
    critic = ValueOperator(critic_net, in_keys=[OBSERVATION_KEY])
    return actor, critic


def _control(env) -> GraspForceControl:
    return next(t for t in env.transform if isinstance(t, GraspForceControl))


def identity(cfg: TrainConfig) -> dict:
    """The parts of the configuration a PPO checkpoint must match to be resumed (the budget may
    grow: a run is extended by raising it)."""
    d = dataclasses.asdict(cfg)
    out = {k: d[k] for k in ("env", "task", "method", "planner", "algo", "loop", "seed")}
    out["algo"] = {k: v for k, v in out["algo"].items() if k not in ("budget_s", "budget_frames")}
    return out


def comparable(ident: dict) -> dict:
    """A PPO checkpoint's identity with the fields added since it was written at their defaults
    (the learning loop's rule, ``loop._comparable``, and the same for ``algo``)."""
    from torchrl_energy.config import AlgoConfig
    from torchrl_energy.loop import _comparable

    out = _comparable(ident)
    if isinstance(out.get("algo"), dict):
        algo = {**dataclasses.asdict(AlgoConfig()), **out["algo"]}
        out["algo"] = {k: v for k, v in algo.items() if k not in ("budget_s", "budget_frames")}
    return out


class PPORun:
    """One PPO run: build, iterate, checkpoint, resume (see the module docstring).

    The run's frame (env, collection, trial rows, checkpoint and resume, logging) is shared by
    the model-free algorithms; a subclass (``SACRun``) replaces :meth:`_build_learner`,
    :meth:`update`, :meth:`_learner_state` and :meth:`_load_learner`.
    """

    ALGO = "ppo"

    def __init__(self, cfg: TrainConfig, echo=print, env=None):
        torch.set_num_threads(1)  # repeatable reductions; parallel sweep jobs share the cores
        torch.manual_seed(cfg.seed)
        self.cfg, self.echo = cfg, echo
        self.dir = Path(cfg.resume) if cfg.resume else Path(cfg.out_dir) / cfg.run_name
        a = cfg.algo
        self.period = cfg.task.control_period
        self.trial_steps = int(round(cfg.task.duration / self.period))
        self.steps = a.frames_per_env or self.trial_steps
        # a force-control env (make_rl_env's keys and action) may be given: a test's stand-in
        self.env = make_rl_env(cfg) if env is None else env
        self.control = _control(self.env)
        self.frames_per_batch = self.steps * a.num_envs
        self.budget = a.budget_frames or max(1, int(round(a.budget_s / self.period)))
        obs_dim = self.env.observation_spec[OBSERVATION_KEY].shape[-1]
        init = float(self.control.normalized(torch.tensor(self.control.initial_force)))
        self._build_learner(obs_dim, init)
        self.metrics: list[dict] = []
        self.iteration = 0
        self.frames = 0
        self.recorder = None
        claim_run_dir(self.dir, bool(cfg.resume), echo)

    def _build_learner(self, obs_dim: int, init_action: float) -> None:
        """The actor, the critic, ClipPPOLoss, GAE, the optimiser and the minibatch buffer."""
        a = self.cfg.algo
        self.actor, self.critic = make_actor_critic(
            obs_dim, a.hidden, self.env.full_action_spec["action"], a.init_std, init_action
        )
        self.loss = ClipPPOLoss(
            self.actor, self.critic, clip_epsilon=a.clip_epsilon,
            entropy_bonus=a.entropy_coeff > 0, entropy_coeff=a.entropy_coeff,
            critic_coeff=a.critic_coeff, loss_critic_type="smooth_l1", normalize_advantage=True,
        )  # fmt: skip
        self.gae = GAE(gamma=a.gamma, lmbda=a.lmbda, value_network=self.critic, average_gae=False)
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=a.lr)
        self.buffer = ReplayBuffer(
            storage=LazyTensorStorage(self.frames_per_batch),
            sampler=SamplerWithoutReplacement(),
            batch_size=min(a.minibatch, self.frames_per_batch),
        )

    def _learner_state(self) -> dict:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "optim": self.optim.state_dict()}  # fmt: skip

    def _load_learner(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.optim.load_state_dict(state["optim"])

    @property
    def iterations(self) -> int:
        """Iterations the budget buys (the last may overshoot it by less than one batch)."""
        return math.ceil(self.budget / self.frames_per_batch)

    @property
    def interaction(self) -> float:
        return self.frames * self.period

    def done(self) -> bool:
        return self.frames >= self.budget

    # --- one iteration ---
    def collect(self) -> TensorDictBase:
        """One batch from freshly reset envs, seeded by (seed, iteration)."""
        cfg, it = self.cfg, self.iteration
        torch.manual_seed(cfg.seed * 7_919 + it)
        self.env.set_seed(cfg.seed * 1_000_003 + it * cfg.algo.num_envs)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Nested TransformedEnvs")
            collector = Collector(
                self.env, self.actor, frames_per_batch=self.frames_per_batch,
                total_frames=self.frames_per_batch, auto_register_policy_transforms=False,
            )  # fmt: skip
        try:
            return next(iter(collector))
        finally:
            collector.shutdown(close_env=False)  # the env lives on for the next iteration

    def update(self, data: TensorDictBase) -> dict:
        """``algo.epochs`` passes of ClipPPOLoss minibatch steps over the batch (GAE recomputed
        before each pass); returns the mean losses."""
        a = self.cfg.algo
        batch = data.select(*UPDATE_KEYS, strict=False).clone()
        batch.set(("next", "reward"), batch.get(("next", "reward")) * a.reward_scale)
        if not bool(self.actor.module[0].module[0].fitted):
            obs = batch.get(OBSERVATION_KEY)
            for net in (self.actor.module[0].module, self.critic.module):
                net[0].fit_into(obs, _first_linear(net[1]))
        sums: dict[str, float] = defaultdict(float)
        steps = 0
        n = batch.numel()
        for _ in range(a.epochs):
            with torch.no_grad():
                self.gae(batch)
            self.buffer.empty()
            self.buffer.extend(batch.reshape(-1))
            for _ in range(max(1, n // self.buffer.batch_size)):
                sub = self.buffer.sample()
                losses = self.loss(sub)
                loss = losses["loss_objective"] + losses["loss_critic"]
                if "loss_entropy" in losses.keys():
                    loss = loss + losses["loss_entropy"]
                self.optim.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.loss.parameters(), a.max_grad_norm)
                self.optim.step()
                for k in ("loss_objective", "loss_critic", "entropy"):
                    if k in losses.keys():
                        sums[k] += float(losses[k].detach().mean())
                steps += 1
        return {f"ppo_{k}": round(v / steps, 5) for k, v in sums.items()}

    def run_iteration(self) -> list[dict]:
        t0 = time.perf_counter()
        data = self.collect()
        collect_s = time.perf_counter() - t0
        before = self.frames
        self.frames += data.numel()
        t1 = time.perf_counter()
        stats = self.update(data)
        fit_s = time.perf_counter() - t1
        rows = []
        n_envs = data.shape[0] if data.batch_dims == 2 else 1
        ended = sorted(episode_rows(data, self.period), key=lambda e: (e[1], e[0]))
        for env_index, end, row in ended:
            interaction = (before + (end + 1) * n_envs) * self.period
            rows.append({
                "trial": len(self.metrics) + len(rows), "policy": self.ALGO,
                **{k: row[k] for k in ("grasp_duration", "held", "duration")},
                "interaction_time": round(interaction, 3),
                **{k: v for k, v in row.items() if k not in ("grasp_duration", "held", "duration")},
                "force_floor": round(self.control.floor, 3), "iteration": self.iteration,
                "env": env_index, **stats,
                "collect_s": round(collect_s, 3), "fit_s": round(fit_s, 3),
            })  # fmt: skip
            if self.recorder is not None:
                traj = data[env_index] if data.batch_dims == 2 else data
                start = _episode_start(traj, end)
                view = traj[start : end + 1]
                view = view.exclude("action").set("action", applied_action(view))
                t0 = rows[-1]["interaction_time"] - row["duration"]
                self.recorder.log_trial(view, rows[-1], t0)
        self.metrics.extend(rows)
        self.iteration += 1
        return rows

    # --- checkpoint, resume, run ---
    def checkpoint(self) -> None:
        state = {
            "version": CHECKPOINT_VERSION,
            "algo": self.ALGO,
            "config": identity(self.cfg),
            "iteration": self.iteration,
            "frames": self.frames,
            "metrics": self.metrics,
            **self._learner_state(),
            "torch_rng": torch.get_rng_state(),
        }
        save_checkpoint(state, self.dir)

    def restore(self) -> bool:
        path = self.dir / "checkpoint.pt"
        state = load_checkpoint(path)
        if state is None:
            return False
        if not isinstance(state, dict) or state.get("algo") != self.ALGO:
            raise CheckpointError(
                f"checkpoint {path} is not a {self.ALGO.upper()} run's (algo={self.ALGO})"
            )
        if state.get("version") != CHECKPOINT_VERSION:
            raise CheckpointError(
                f"checkpoint {path} has version {state.get('version')}, this code reads version "
                f"{CHECKPOINT_VERSION}: resume it with the release that wrote it, or start over"
            )
        now, saved = comparable(identity(self.cfg)), comparable(state["config"])
        if saved != now:
            diff = {k: (saved.get(k), v) for k, v in now.items() if saved.get(k) != v}
            raise CheckpointError(
                f"checkpoint {path} was written by another configuration (saved, now): {diff}"
            )
        self.iteration, self.frames = state["iteration"], state["frames"]
        self.metrics = state["metrics"]
        self._load_learner(state)
        torch.set_rng_state(state["torch_rng"])
        return True

    def run(self) -> list[dict]:
        from torchrl_energy.logging import RunRecorder, summary_text
        from torchrl_energy.loop import _write_config
        from torchrl_energy.plots import plot_learning

        cfg = self.cfg
        resumed = self.restore() if cfg.resume else False
        _write_config(cfg, self.dir)
        if cfg.log.rerun:
            # a sim env draws its object (a batch of envs: no object drawn)
            single = cfg.algo.num_envs == 1
            boxes = getattr(self.env.base_env, "object_boxes", None) if single else None
            self.recorder = RunRecorder(self.dir / "recording.rrd", resume=resumed,
                                        object_boxes=boxes() if boxes else None)  # fmt: skip
        if resumed:
            self.echo(f"resumed {self.dir} at iteration {self.iteration} "
                      f"({self.interaction:.1f} s of interaction)")  # fmt: skip
            if self.done():
                self.echo(f"the run has used its budget ({self.interaction:.1f} s): raise "
                          "algo.budget_s (or algo.budget_frames) to extend it")  # fmt: skip
        with open(self.dir / "metrics.jsonl", "w") as fh:
            for row in self.metrics:
                fh.write(json.dumps(row) + "\n")
        start = time.perf_counter()
        last_plot = -math.inf
        while not self.done():
            rows = self.run_iteration()
            with open(self.dir / "metrics.jsonl", "a") as fh:
                for row in rows:
                    fh.write(json.dumps(row) + "\n")
            self.checkpoint()
            if cfg.log.progress:
                self.echo(self.progress_line(rows))
            if (
                cfg.log.plots
                and self.metrics
                and (self.done() or time.perf_counter() - last_plot >= cfg.log.plot_every_s)
            ):
                plot_learning([self.metrics], self.dir / "learning.png", cfg.task.duration,
                              title=cfg.run_name)  # fmt: skip
                last_plot = time.perf_counter()
        if self.recorder is not None:
            self.recorder.close()
        self.env.close(raise_if_closed=False)
        wall = time.perf_counter() - start
        self.echo(f"{self.iteration} iterations, {len(self.metrics)} trials, "
                  f"{self.interaction:.1f} s of interaction, {wall:.1f} s wall")  # fmt: skip
        outputs = ["metrics.jsonl", "checkpoint.pt"]
        outputs += ["learning.png"] if cfg.log.plots and self.metrics else []
        outputs += ["recording.rrd"] if cfg.log.rerun else []
        self.echo(f"outputs in {self.dir}/: {', '.join(outputs)}")
        if cfg.log.progress:
            self.echo(summary_text(self.metrics, cfg.task.duration))
        return self.metrics

    def progress_line(self, rows: list[dict]) -> str:
        head = f"{self.ALGO} iteration {self.iteration:>3}/{self.iterations}"
        tail = f"interaction {self.interaction:7.1f} s"
        if not rows:
            return f"{head}  no trial ended  {tail}"
        bar_len, target = 20, self.cfg.task.duration
        held = max(r["grasp_duration"] for r in rows)
        n = int(round(min(1.0, held / target) * bar_len))
        force = sum(r["mean_force"] for r in rows) / len(rows)
        slip = [r["max_slip_mm"] for r in rows if r.get("max_slip_mm") is not None]
        slip_s = f"  slip {max(slip):5.1f} mm" if slip else ""
        r = rows[-1]
        return (f"{head} [{'#' * n}{'.' * (bar_len - n)}] held {held:5.1f} s  F* {force:5.2f} N"
                f"  m~ {r['mass_estimate_final']:5.3f} kg{slip_s}  {tail}  ({len(rows)} trial(s),"
                f" {r['collect_s'] + r['fit_s']:.1f} s wall)")  # fmt: skip


def _episode_start(traj: TensorDictBase, end: int) -> int:
    done = traj.get(("next", "done")).reshape(-1)[:end]
    ends = done.nonzero().reshape(-1)
    return int(ends[-1]) + 1 if len(ends) else 0


def train_ppo(cfg: TrainConfig, echo=print) -> list[dict]:
    """Run (or resume) a PPO run; returns the per-trial metrics."""
    return PPORun(cfg, echo=echo).run()


def load_actor(run_dir: str | Path, env) -> ProbabilisticActor:
    """A PPO or SAC run's actor from its checkpoint, for ``env`` (the run's force-control env)."""
    path = Path(run_dir) / "checkpoint.pt"
    if not path.exists():
        raise CheckpointError(f"no checkpoint in {run_dir}")
    state = torch.load(path, weights_only=False)
    if not isinstance(state, dict) or state.get("algo") not in ("ppo", "sac"):
        raise CheckpointError(f"checkpoint {path} is not a PPO or SAC run's (algo=ppo, sac)")
    a = state["config"]["algo"]
    obs_dim = env.observation_spec[OBSERVATION_KEY].shape[-1]
    actor, _ = make_actor_critic(obs_dim, a["hidden"], env.full_action_spec["action"])
    actor.load_state_dict(state["actor"])
    return actor
