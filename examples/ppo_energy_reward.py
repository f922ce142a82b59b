"""The tactile energy reward in a TorchRL training script of your own: PPO on the simulated hand.

Everything below is plain torchrl (``ProbabilisticActor``, ``ValueOperator``, ``Collector``,
``GAE``, ``ClipPPOLoss``, ``ReplayBuffer``); torchrl-energy contributes the transforms:

* ``EnergyAbstraction``: the tactile energy state and mass estimate from the fingertip sensors;
* ``MassFluctuationCost``: reward = -cost of the step's energy residual and force effort;
* ``GraspForceControl``: the policy chooses the grasp force F* alone (the motion stays nominal),
  within the force bounds and per-step rate limits the planner uses;
* ``LossPenalty``: dropping the object costs the steps the trial had left (otherwise ending the
  episode early would be the cheapest way out of a negative reward).

    python examples/ppo_energy_reward.py --iterations 50        # 50 trials of 25 s
    python examples/ppo_energy_reward.py --iterations 2 --duration 1.0   # a quick look

``torchrl-energy train algo=ppo`` is the same algorithm with the recipes, metrics, plots,
recording, checkpoints and resume of a learning run.
"""

from __future__ import annotations

import argparse
import os

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import CatFrames, CatTensors, Compose, ObservationNorm, TransformedEnv
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_energy.motion import NominalMotion
from torchrl_energy.rl import FORCE_KEY, GraspForceControl, LossPenalty
from torchrl_energy.rl.control import COMMAND_KEY, RATE_KEY
from torchrl_energy.transforms import EnergyAbstraction, MassFluctuationCost


def build_env(duration: float, seed: int) -> TransformedEnv:
    from envs.shadow_hand.env import make_env  # the simulated Shadow Hand (MuJoCo)

    period = 0.1  # s: the sim env's 10 Hz control
    motion = NominalMotion("z_lift")
    cost = MassFluctuationCost(energy_scale=0.01, effort_weight=1.0, force_scale=10.0)
    control = GraspForceControl(motion, period, force_bounds=(0.5, 15.0), max_force_change=2.0,
                                max_force_decrease=0.5, initial_force=7.0)  # fmt: skip
    penalty = cost.effort_weight * (control.f_max / cost.force_scale) ** 2  # per step left
    return TransformedEnv(
        make_env(mass=0.9, motion=motion, duration=duration, seed=seed),
        Compose(
            EnergyAbstraction(),
            cost,
            control,
            LossPenalty(penalty, duration, period),
            CatFrames(N=4, dim=-1, in_keys=[RATE_KEY], out_keys=[("grasp", "history")]),
            CatTensors(
                [("grasp", "history"), ("energy", "mass_reference"), COMMAND_KEY, FORCE_KEY],
                "observation",
                del_keys=False,
                sort=False,
            ),  # fmt: skip
            # the energy rates span decades: standardised with statistics of a first rollout
            ObservationNorm(in_keys=["observation"], standard_normal=True),
        ),
    )


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument("--duration", type=float, default=25.0, help="s per trial")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "disable")
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    env = build_env(args.duration, args.seed)
    frames = int(round(args.duration / 0.1))  # one trial per iteration
    env.transform[-1].init_stats(num_iter=frames, reduce_dim=0, cat_dim=0)  # random forces
    obs_dim = env.observation_spec["observation"].shape[-1]

    actor_net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2, num_cells=[64, 64], activation_class=nn.Tanh),
        NormalParamExtractor("biased_softplus_0.5"),
    )
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
        spec=env.full_action_spec["action"], in_keys=["loc", "scale"],
        distribution_class=TanhNormal, return_log_prob=True,
    )  # fmt: skip
    critic = ValueOperator(MLP(in_features=obs_dim, out_features=1, num_cells=[64, 64]),
                           in_keys=["observation"])  # fmt: skip
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=1e-3,
                       loss_critic_type="smooth_l1", normalize_advantage=True)  # fmt: skip
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames), sampler=SamplerWithoutReplacement(),
                          batch_size=min(64, frames))  # fmt: skip
    collector = Collector(env, actor, frames_per_batch=frames,
                          total_frames=frames * args.iterations,
                          auto_register_policy_transforms=False)  # fmt: skip
    history = []
    for i, data in enumerate(collector):
        reward = data["next", "reward"]
        force = data["next", *FORCE_KEY]
        data["next", "reward"] = reward * 0.1  # the loss sees a smaller scale
        for _ in range(4):
            with torch.no_grad():
                gae(data)
            buffer.empty()
            buffer.extend(data.reshape(-1))
            for _ in range(frames // buffer.batch_size):
                terms = loss(buffer.sample())
                total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
                optim.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                optim.step()
        lost = bool(data["next", "terminated"].any())
        row = {"iteration": i, "mean_reward": round(float(reward.mean()), 3),
               "mean_force_N": round(float(force.mean()), 2), "lost": lost}  # fmt: skip
        history.append(row)
        print(row, flush=True)
    collector.shutdown()
    return history


if __name__ == "__main__":
    main()
