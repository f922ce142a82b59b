"""A made-up grasp env for the tests of the force-control RL stack: fast, with a known optimum.

``SyntheticGrasp`` emits what ``torchrl_energy.rl.rl_transforms`` and the episode metrics read
(the tactile sample times, an energy state, validity, mass estimate and reference, done flags)
and takes the 7-d action u = [v (6), F*]. Its reward peaks at F* = ``best`` N:
-((F* - best) / 2)^2 per step; the energy state carries F* (its entry 0, J per step = F* x 1e-3)
so that the observation changes with the force. No physics: the tests check that a learner moves
F* towards ``best`` and that the force control's bounds and rate limits hold.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase


class SyntheticGrasp(EnvBase):
    batch_locked = True

    def __init__(self, duration: float = 2.0, control_period: float = 0.1, best: float = 4.0,
                 seed: int = 0):  # fmt: skip
        super().__init__(batch_size=torch.Size([]))
        self.duration, self.control_period, self.best = duration, control_period, best
        self._steps = 0
        self.received: list[torch.Tensor] = []  # every action the env was stepped with
        f32 = torch.float32
        self.observation_spec = Composite(
            tactile=Composite(time=Unbounded((1,), dtype=f32)),
            energy=Composite(
                state=Unbounded((10,), dtype=f32),
                mass=Unbounded((1,), dtype=f32),
                mass_reference=Unbounded((1,), dtype=f32),
                valid=Binary(n=1, shape=(1,), dtype=torch.bool),
            ),
        )
        self.action_spec = Bounded(-50.0, 50.0, (7,), dtype=f32)
        self.reward_spec = Unbounded((1,), dtype=f32)
        self.set_seed(seed)

    def _observation(self, force: float) -> TensorDict:
        state = torch.zeros(10)
        state[0] = 1e-3 * force
        return TensorDict(
            tactile={"time": torch.tensor([self._steps * self.control_period])},
            energy={
                "state": state,
                "mass": torch.tensor([0.9]),
                "mass_reference": torch.tensor([0.9 if self._steps else 0.0]),
                "valid": torch.tensor([self._steps > 0]),
            },
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._steps = 0
        out = self._observation(0.0)
        out.update(
            {k: torch.zeros(1, dtype=torch.bool) for k in ("done", "terminated", "truncated")}
        )
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.received.append(tensordict["action"].clone())
        force = float(tensordict["action"][6])
        self._steps += 1
        out = self._observation(force)
        truncated = self._steps * self.control_period >= self.duration - 1e-9
        out.set("reward", torch.tensor([-(((force - self.best) / 2.0) ** 2)]))
        out.set("terminated", torch.zeros(1, dtype=torch.bool))
        out.set("truncated", torch.tensor([truncated]))
        out.set("done", torch.tensor([truncated]))
        return out

    def _set_seed(self, seed: int | None) -> None:
        pass
