"""Model-free RL on the energy reward, off-policy: ``torchrl-energy train algo=sac``.

The same frame as :mod:`torchrl_energy.rl.ppo` (the run's force-control env, ``Collector``, one
iteration per ``algo.frames_per_env`` steps of each env, trial rows with the learning loop's
keys, a checkpoint after every iteration, SIGKILL-safe resume, the rerun recording and the
plots), with torchrl's ``SACLoss`` as the learner: the same ``TanhNormal`` actor as PPO's, twin
Q networks (``ValueOperator`` over the observation and the requested force) with target copies
updated by ``SoftUpdate`` (``algo.tau``), the entropy temperature learned towards torchrl's
automatic target (``algo.alpha_init`` to start), and a ``ReplayBuffer`` of every step collected
(``algo.buffer_size``). After each iteration's collection, ``algo.updates_per_step`` gradient
steps per collected step are taken on minibatches of ``algo.minibatch`` steps sampled from the
whole buffer, which makes SAC the sample-efficient model-free baseline to set against the model:
every step is learned from many times.

The replay buffer is part of the checkpoint, so a resumed run samples the same minibatches as one
that was never interrupted. The observation is standardised like PPO's (the actor's layer folded
into its next linear layer, the Q networks' fitted to the first batch before any update).
"""

from __future__ import annotations

import torch
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_energy.config import TrainConfig
from torchrl_energy.rl.control import OBSERVATION_KEY
from torchrl_energy.rl.ppo import PPORun, Standardize, _first_linear, make_actor_critic

__all__ = ["QNet", "SACRun", "train_sac"]

UPDATE_KEYS = (
    OBSERVATION_KEY, "action", ("next", OBSERVATION_KEY), ("next", "reward"), ("next", "done"),
    ("next", "terminated"), ("next", "truncated"),
)  # fmt: skip


class QNet(nn.Module):
    """Q(observation, action): a tanh MLP of the standardised observation and the action.

    Examples:
        >>> import torch
        >>> from torchrl_energy.rl.sac import QNet
        >>> q = QNet(obs_dim=24, hidden=(16, 16))
        >>> q(torch.randn(5, 24), torch.rand(5, 1) * 2 - 1).shape
        torch.Size([5, 1])
    """

    def __init__(self, obs_dim: int, hidden=(64, 64)):
        super().__init__()
        self.std = Standardize(obs_dim)
        self.mlp = MLP(in_features=obs_dim + 1, out_features=1, num_cells=list(hidden),
                       activation_class=nn.Tanh)  # fmt: skip

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([self.std(observation), action], -1))


class SACRun(PPORun):
    """One SAC run (module docstring): PPORun's frame, SACLoss's learner."""

    ALGO = "sac"

    def _build_learner(self, obs_dim: int, init_action: float) -> None:
        a = self.cfg.algo
        spec = self.env.full_action_spec["action"]
        self.actor, _ = make_actor_critic(obs_dim, a.hidden, spec, a.init_std, init_action)
        self.qnet = QNet(obs_dim, a.hidden)
        qvalue = ValueOperator(self.qnet, in_keys=[OBSERVATION_KEY, "action"])
        self.loss = SACLoss(
            self.actor, qvalue, num_qvalue_nets=2, loss_function="smooth_l1",
            alpha_init=a.alpha_init, action_spec=spec, target_entropy="auto",
        )  # fmt: skip
        self.loss.make_value_estimator(gamma=a.gamma)
        self.target = SoftUpdate(self.loss, tau=a.tau)
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=a.lr)
        self.buffer = ReplayBuffer(storage=LazyTensorStorage(a.buffer_size),
                                   batch_size=a.minibatch)  # fmt: skip

    def _learner_state(self) -> dict:
        return {"actor": self.actor.state_dict(), "loss": self.loss.state_dict(),
                "optim": self.optim.state_dict(), "buffer": self.buffer.state_dict()}  # fmt: skip

    def _load_learner(self, state: dict) -> None:
        # the observations the Q networks were standardised with, before the loss's copies load
        self.buffer.load_state_dict(state["buffer"])
        self.loss.load_state_dict(state["loss"])
        self.actor.load_state_dict(state["actor"])
        self.optim.load_state_dict(state["optim"])

    def update(self, data) -> dict:
        """Store the batch, then ``algo.updates_per_step`` x its steps SACLoss minibatch steps
        (once the buffer holds a minibatch); returns the mean losses."""
        a = self.cfg.algo
        batch = data.select(*UPDATE_KEYS, strict=False).reshape(-1).clone()
        batch.set(("next", "reward"), batch.get(("next", "reward")) * a.reward_scale)
        actor_std = self.actor.module[0].module[0]
        if not bool(actor_std.fitted):
            obs = batch.get(OBSERVATION_KEY)
            actor_std.fit_into(obs, _first_linear(self.actor.module[0].module[1]))
            self._fit_q_standardisation(obs)
        self.buffer.extend(batch)
        if len(self.buffer) < self.buffer.batch_size:
            if self.frames >= self.budget:  # the run ends without a single update
                self.echo(f"warning: the buffer holds {len(self.buffer)} steps, fewer than one "
                          f"minibatch (algo.minibatch={a.minibatch}): SAC never updated; "
                          "lower algo.minibatch or raise the budget")  # fmt: skip
            return {}
        n = max(1, int(round(a.updates_per_step * batch.numel())))
        sums = {"loss_actor": 0.0, "loss_qvalue": 0.0, "loss_alpha": 0.0, "alpha": 0.0,
                "entropy": 0.0}  # fmt: skip
        for _ in range(n):
            losses = self.loss(self.buffer.sample())
            loss = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
            self.optim.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.loss.parameters(), a.max_grad_norm)
            self.optim.step()
            self.target.step()
            for k in sums:
                sums[k] += float(losses[k].detach().mean())
        return {f"sac_{k}": round(v / n, 5) for k, v in sums.items()}

    @torch.no_grad()
    def _fit_q_standardisation(self, obs: torch.Tensor) -> None:
        """The Q networks' (and their targets') observation standardisation, from the first
        batch, set before their first update (untrained, there is no function to keep)."""
        x = obs.reshape(-1, obs.shape[-1]).float()
        loc = x.mean(0)
        std = x.std(0) if x.shape[0] > 1 else torch.zeros_like(loc)
        scale = torch.where(std > 1e-8, std, torch.ones_like(std))
        params = [self.loss.qvalue_network_params, self.loss.target_qvalue_network_params]
        for p in params:
            p.get(("module", "std", "loc")).copy_(loc)  # [num_qvalue_nets, obs_dim]
            p.get(("module", "std", "scale")).copy_(scale)
            p.get(("module", "std", "fitted")).fill_(True)


def train_sac(cfg: TrainConfig, echo=print) -> list[dict]:
    """Run (or resume) a SAC run; returns the per-trial metrics."""
    return SACRun(cfg, echo=echo).run()
