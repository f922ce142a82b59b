"""A torchrl ``ModelBasedEnvBase`` over the Fourier model, so torchrl's own planners run on it.

The imagined env plans the grasp force only, like our pMPC: its action is a normalised force
a in [-1, 1] (F* = F_min + (a + 1) / 2 (F_max - F_min); torchrl's ``CEMPlanner`` samples from
N(0, 1) whatever the bounds, so a unit-scaled action is the fair interface), the velocity part
of u comes from the nominal motion at the imagined time, and the state propagates the model's
predicted mean. The reward is minus the expected mass-fluctuation cost of the predicted Gaussian
(mean and diagonal variance) against the planning step's mass reference.

State keys: ``("energy", "state")`` [D] (the model's ``state_dim``: 10, or 11 with the
dissipated work), ``("energy", "mass_reference")`` [1], ``"time"`` [1] (seconds, the end of the
last control period).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_energy.models.fourier import FourierGaussianModel
from torchrl_energy.motion import NominalMotion
from torchrl_energy.transforms import MassFluctuationCost

__all__ = ["EnergyModelEnv"]


class _ImaginedStep(nn.Module):
    def __init__(self, model, motion, cost, period, f_min, f_max):
        super().__init__()
        self.model, self.motion, self.cost = model, motion, cost
        self.period, self.f_min, self.f_max = period, f_min, f_max

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        x = td.get(("energy", "state"))
        ref = td.get(("energy", "mass_reference"))
        t = td.get("time")
        a = td.get("action").clamp(-1.0, 1.0)
        force = self.f_min + 0.5 * (a + 1.0) * (self.f_max - self.f_min)
        t_next = t + self.period
        u = torch.cat([self.motion.command(t_next.squeeze(-1)).to(x.dtype), force.to(x.dtype)], -1)
        mean, epi, ale = self.model.predict(x, u)
        var = epi + ale
        cov = torch.diag_embed(var)
        reward = -self.cost.expected_cost(mean, cov, ref.to(mean.dtype), force.to(mean.dtype))
        dt = x.dtype
        td.set(("energy", "state"), mean.to(dt))
        td.set(("energy", "mass_reference"), ref)
        td.set("time", t_next)
        td.set("reward", reward.to(dt))
        return td


class EnergyModelEnv(ModelBasedEnvBase):
    """Imagined grasp-force env over a :class:`FourierGaussianModel` (see the module docstring).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.models import FourierGaussianModel
        >>> from torchrl_energy.models.model_env import EnergyModelEnv
        >>> from torchrl_energy.motion import NominalMotion
        >>> from torchrl_energy.transforms import MassFluctuationCost
        >>> g = torch.Generator().manual_seed(0)
        >>> x = torch.rand(64, 10, generator=g, dtype=torch.float64)
        >>> u = torch.rand(64, 7, generator=g, dtype=torch.float64)
        >>> data = TensorDict(
        ...     energy={"state": x}, action=u, next={"energy": {"state": x + 0.1 * u[:, 6:]}},
        ...     batch_size=[64],
        ... )
        >>> model = FourierGaussianModel(num_features=32, seed=0)
        >>> _ = model.fit(data, optimize=False)
        >>> cost = MassFluctuationCost(energy_scale=0.5)
        >>> env = EnergyModelEnv(model, NominalMotion("z_lift"), cost, force_bounds=(0.0, 15.0))
        >>> env.action_spec.shape  # a normalised force in [-1, 1]
        torch.Size([1])
        >>> env.force_from_action(torch.tensor([-1.0, 0.0, 1.0]))  # N
        tensor([ 0.0000,  7.5000, 15.0000])
        >>> start = env.reset(TensorDict(energy={"mass_reference": torch.ones(1)}))  # kg
        >>> traj = env.rollout(
        ...     4, policy=lambda td: td.set("action", torch.zeros(1)), auto_reset=False,
        ...     tensordict=start,
        ... )
        >>> traj["next", "energy", "state"].shape, traj["next", "reward"].shape
        (torch.Size([4, 10]), torch.Size([4, 1]))
        >>> traj["next", "time"].squeeze(-1)  # s: imagined control periods of 0.1 s
        tensor([0.1000, 0.2000, 0.3000, 0.4000])
        >>> bool((traj["next", "reward"] <= 0).all())  # minus the expected cost
        True
    """

    def __init__(
        self,
        model: FourierGaussianModel,
        motion: NominalMotion,
        cost: MassFluctuationCost,
        control_period: float = 0.1,
        force_bounds: tuple[float, float] = (0.0, 15.0),
        dtype: torch.dtype = torch.float32,
    ):
        f_min, f_max = force_bounds
        if not f_max > f_min >= 0:
            raise ValueError(f"force_bounds must satisfy 0 <= min < max, got {force_bounds}")
        step = _ImaginedStep(model, motion, cost, control_period, f_min, f_max)
        super().__init__(step, device="cpu", batch_size=torch.Size([]))
        self.force_bounds = force_bounds
        self.state_dim = model.state_dim
        self.dtype_ = dtype
        self.observation_spec = Composite(
            energy=Composite(
                state=Unbounded((model.state_dim,), dtype=dtype),
                mass_reference=Unbounded((1,), dtype=dtype),
            ),
            time=Unbounded((1,), dtype=dtype),
        )
        self.state_spec = self.observation_spec.clone()
        self.action_spec = Bounded(-1.0, 1.0, (1,), dtype=dtype)
        self.reward_spec = Unbounded((1,), dtype=dtype)

    def force_from_action(self, action: torch.Tensor) -> torch.Tensor:
        f_min, f_max = self.force_bounds
        return f_min + 0.5 * (action.clamp(-1, 1) + 1.0) * (f_max - f_min)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        batch = tensordict.batch_size if tensordict is not None else torch.Size([])
        out = TensorDict(
            {
                "energy": {
                    "state": torch.zeros(*batch, self.state_dim, dtype=self.dtype_),
                    "mass_reference": torch.zeros(*batch, 1, dtype=self.dtype_),
                },
                "time": torch.zeros(*batch, 1, dtype=self.dtype_),
            },
            batch_size=batch,
        )
        if tensordict is not None:
            out.update(tensordict.select(*out.keys(True, True), strict=False))
        return out
