"""A made-up fingertip slip velocity for the tests of the dissipated work.

``SyntheticSlip`` writes ``("tactile", "slip_velocity")`` ``[*B, W, F, 3]`` (m/s) as a smooth,
deterministic function of each sample's force and time, so that any env emitting the other
tactile keys can feed ``EnergyAbstraction(dissipation=True)`` online and offline (the same
numbers both ways, which is what these tests check; the values mean nothing physically).
``make_env`` is the sim env with it, usable as the loop's ``env.factory``
(``synthetic_slip:make_env``: this directory is on the path under pytest).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import TransformedEnv
from torchrl.envs.transforms import Transform

FORCE, TIME, SLIP = ("tactile", "force"), ("tactile", "time"), ("tactile", "slip_velocity")


def slip_of(force: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
    """1 mm/s per N of the force with its axes rolled, modulated at 1 Hz: [*B, W, F, 3]."""
    phase = torch.cos(2 * math.pi * time)[..., None, None]
    return 1e-3 * phase * torch.roll(force, 1, -1)


class SyntheticSlip(Transform):
    def __init__(self):
        super().__init__(in_keys=[FORCE, TIME], out_keys=[SLIP])

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(SLIP, slip_of(next_tensordict[FORCE], next_tensordict[TIME]))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        return self._call(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._call(tensordict)
        if tensordict.get("next", None) is not None:
            self._call(tensordict["next"])
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        force = observation_spec[FORCE]
        observation_spec[SLIP] = Unbounded(
            shape=force.shape, dtype=force.dtype, device=observation_spec.device
        )
        return observation_spec


def make_env(**kwargs) -> TransformedEnv:
    """``envs.shadow_hand.make_env(**kwargs)`` emitting the synthetic slip velocity as well."""
    from envs.shadow_hand.env import make_env as sim

    return TransformedEnv(sim(**kwargs), SyntheticSlip())
