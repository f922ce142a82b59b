"""The energy reward for standard TorchRL algorithms, and policies distilled from the planner.

* :mod:`~torchrl_energy.rl.control`: force-only control of a run's env (``GraspForceControl``:
  the policy requests F*, the planner's bounds and rate limits apply, the motion stays nominal;
  ``LossPenalty``; the observation), ``make_rl_env``.
* :mod:`~torchrl_energy.rl.ppo`: ``torchrl-energy train algo=ppo`` (``ClipPPOLoss``, ``GAE``,
  ``Collector``, checkpoint and resume).
* :mod:`~torchrl_energy.rl.sac`: ``torchrl-energy train algo=sac`` (``SACLoss``, twin Q,
  ``SoftUpdate``, a replay buffer of every step; PPO's frame, checkpoint and resume).
* :mod:`~torchrl_energy.rl.distill`: behaviour cloning of the pMPC's decisions into a small
  ``TensorDictModule`` (``torchrl-energy distill``), with DAgger-style relabelling.
* :mod:`~torchrl_energy.rl.deploy`: the distilled policy as plain numpy (``distilled.npz``,
  ``DeployedPolicy``): the same decision in tens of microseconds, for a force loop at 1 kHz.
"""

from __future__ import annotations

from torchrl_energy.rl.control import (
    COMMAND_KEY,
    FORCE_KEY,
    OBSERVATION_KEY,
    RATE_KEY,
    GraspForceControl,
    LossPenalty,
    make_rl_env,
    rl_transforms,
)

__all__ = [
    "COMMAND_KEY",
    "FORCE_KEY",
    "OBSERVATION_KEY",
    "RATE_KEY",
    "GraspForceControl",
    "LossPenalty",
    "make_rl_env",
    "rl_transforms",
    "train",
]


def train(cfg, echo=print) -> list[dict]:
    """Run (or resume) a run of ``cfg.algo`` (``ppo``, ``sac``); returns the per-trial metrics."""
    if cfg.algo.name == "ppo":
        from torchrl_energy.rl.ppo import train_ppo

        return train_ppo(cfg, echo=echo)
    if cfg.algo.name == "sac":
        from torchrl_energy.rl.sac import train_sac

        return train_sac(cfg, echo=echo)
    raise ValueError(f"algo.name {cfg.algo.name!r} is not a torchrl_energy.rl algorithm")
