"""The mass-fluctuation cost of the energy state, as a reward transform (paper eq. 7)."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_energy.energy import DISSIPATION_INDEX, STATE_SIZE, STATE_SIZE_DISSIPATION
from torchrl_energy.transforms._common import require

__all__ = ["MassFluctuationCost", "residual_vector"]


def residual_vector(mass_reference: torch.Tensor, size: int = STATE_SIZE) -> torch.Tensor:
    """c with e = c^T x = 1^T P^A - m_ref 1^T P~^R for x = [P^A, P~^R, Theta]: ``[*, 10]``;
    ``size=11`` for the state with the dissipated work appended (x = [P^A, P~^R, Theta, P^D]),
    whose entry in c is 0 (the residual does not contain it): ``[*, 11]``.

    ``mass_reference`` ``[*, 1]`` (m_ref, kg). The raw linear form, for any m_ref: the rule that
    there is no residual before a reference exists is :meth:`MassFluctuationCost.cost`'s, and the
    planner (``PMPC``) never plans on it without one (it falls back to its safe force, or uses
    its ``reference_prior``).
    """
    if size not in (STATE_SIZE, STATE_SIZE_DISSIPATION):
        raise ValueError(
            f"residual_vector: the energy state has {STATE_SIZE} entries, or "
            f"{STATE_SIZE_DISSIPATION} with the dissipated work; got size={size}"
        )
    m = mass_reference
    lead = m.shape[:-1]
    ones = torch.ones_like(m)
    return torch.cat(
        [ones.expand(*lead, 3), -m.expand(*lead, 4), 0 * ones.expand(*lead, size - 7)], -1
    )


class MassFluctuationCost(Transform):
    """``reward`` = -cost of a step's energy residual against the running mass reference.

    cost = (e / energy_scale)^2 + dissipation_weight * (P^D / energy_scale)^2
    + effort_weight * (F* / force_scale)^2, with e = 1^T P^A - m_ref 1^T P~^R (J; linear in the
    energy state x = [P^A, P~^R, Theta], see :func:`residual_vector`), m_ref the episode's running
    mass estimate (kg) *before* the step (the root entry's ``("energy", "mass_reference")``, the
    value a planner had when it chose F*) and P^D the dissipated work of the step (J, the last
    entry of the extended state x = [P^A, P~^R, Theta, P^D] that
    ``EnergyAbstraction(dissipation=True)`` writes; only with ``dissipation_weight`` > 0).

    Before a reference exists (m_ref <= 0: no valid step yet in the episode) the residual term is
    0 and the cost is the effort term alone: with m_ref = 0 the residual would be the whole
    applied power 1^T P^A, which measures the squeeze and the lift, not a fluctuation of the mass
    (it cost 30.6 on the first valid step of a plain Z-lift). The planner's rule is the same
    (``PMPC`` plans no force without a reference: it emits its safe force, or uses
    ``reference_prior``), and the learning loop stores no reward, so neither depends on it.
    :meth:`expected_cost` gives the exact expectation under a Gaussian state, with the same rule.
    The dissipation term needs no reference: friction work is measured, not inferred, and it
    counts from the first step. A square like the residual's, so that a planner's expected cost
    stays exact (P^D >= 0: the square grows with it).

    Args:
        energy_scale: J; a residual of this size costs 1.
        effort_weight, force_scale: the force-effort term (N); 0 turns it off.
        dissipation_weight: weight of the dissipated-work term (0, the default: no such term,
            and the state may have 10 or 11 entries; > 0 needs the 11-entry state).
        state_key, reference_key, action_key, reward_key: key names (x ``[*B, 10]`` or
            ``[*B, 11]``, m_ref ``[*B, 1]`` kg, u ``[*B, 7]``, reward ``[*B, 1]``); a missing
            one raises a KeyError naming it. A ``reward_key`` other than the env's is added to
            its reward spec.
        force_index: index of F* in the action.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.transforms import MassFluctuationCost
        >>> cost = MassFluctuationCost(energy_scale=0.5, effort_weight=0.1, force_scale=10.0)
        >>> x = torch.tensor([0.1, 0.2, 0.3, 0.05, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
        >>> action = torch.zeros(2, 7)
        >>> action[:, 6] = 5.0  # F*, N
        >>> td = TensorDict(
        ...     energy={"mass_reference": torch.tensor([[2.0], [0.0]])},  # kg; none yet in row 1
        ...     action=action,
        ...     next={"energy": {"state": x.expand(2, 10)}},
        ...     batch_size=[2],
        ... )
        >>> cost(td)["next", "reward"]  # e = 0.6 - 2.0 * 0.06 = 0.48 J; effort 0.1 * 0.5^2
        tensor([[-0.9466],
                [-0.0250]])

        With the dissipated work of the step (``EnergyAbstraction(dissipation=True)``) in the
        state, 0.2 J at weight 0.5 costs 0.5 (0.2 / 0.5)^2 = 0.08 more, reference or not:

        >>> cost = MassFluctuationCost(
        ...     energy_scale=0.5, effort_weight=0.1, force_scale=10.0, dissipation_weight=0.5
        ... )
        >>> td["next", "energy", "state"] = torch.cat([x, torch.tensor([0.2])]).expand(2, 11)
        >>> cost(td)["next", "reward"]
        tensor([[-1.0266],
                [-0.1050]])
    """

    def __init__(
        self,
        energy_scale: float = 0.01,
        effort_weight: float = 0.0,
        force_scale: float = 10.0,
        state_key: NestedKey = ("energy", "state"),
        reference_key: NestedKey = ("energy", "mass_reference"),
        action_key: NestedKey = "action",
        reward_key: NestedKey = "reward",
        force_index: int = 6,
        time_dim: int = -1,
        dissipation_weight: float = 0.0,
    ):
        if not energy_scale > 0:
            raise ValueError(
                f"MassFluctuationCost energy_scale must be > 0 J (recipe field "
                f"method.energy_scale), got {energy_scale}"
            )
        if not (effort_weight >= 0 and force_scale > 0):
            raise ValueError(
                f"MassFluctuationCost needs effort_weight >= 0 and force_scale > 0 N (recipe "
                f"fields method.effort_weight, method.force_scale), got {effort_weight}, "
                f"{force_scale}"
            )
        if not (math.isfinite(dissipation_weight) and dissipation_weight >= 0):
            raise ValueError(
                f"MassFluctuationCost dissipation_weight must be finite and >= 0 (recipe field "
                f"method.dissipation_weight), got {dissipation_weight}"
            )
        super().__init__(in_keys=[state_key, reference_key, action_key], out_keys=[reward_key])
        self.dissipation_weight = float(dissipation_weight)
        self.energy_scale, self.effort_weight, self.force_scale = (
            energy_scale,
            effort_weight,
            force_scale,
        )
        self.state_key, self.reference_key = state_key, reference_key
        self.action_key, self.reward_key = action_key, reward_key
        self.force_index = force_index
        self.time_dim = time_dim

    @staticmethod
    def has_reference(mass_reference: torch.Tensor) -> torch.Tensor:
        """Where the episode has a mass reference (m_ref > 0, as in ``PMPC``): ``[*, 1]`` bool."""
        return mass_reference > 0

    def _check_size(self, size: int) -> None:
        if self.dissipation_weight > 0 and size != STATE_SIZE_DISSIPATION:
            raise ValueError(
                f"MassFluctuationCost(dissipation_weight={self.dissipation_weight:g}) needs the "
                f"energy state with the dissipated work ({STATE_SIZE_DISSIPATION} entries, "
                f"EnergyAbstraction(dissipation=True); recipe field method.dissipation=true), "
                f"got {size} entries"
            )

    def terms(
        self, mass_reference: torch.Tensor, size: int = STATE_SIZE
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The cost's state part as a sum of squares sum_j (C_j x - b_j)^2 / energy_scale^2 (what
        a planner minimises, with a reference): ``(C [*, J, size], b [*, J])``; J = 1 (the
        residual, :func:`residual_vector`), 2 with ``dissipation_weight`` > 0 (and
        sqrt(dissipation_weight) P^D)."""
        c = residual_vector(mass_reference, size)
        if self.dissipation_weight == 0:
            return c.unsqueeze(-2), torch.zeros_like(c[..., :1])
        self._check_size(size)
        d = torch.zeros_like(c)
        d[..., DISSIPATION_INDEX] = math.sqrt(self.dissipation_weight)
        rows = torch.stack([c, d], -2)
        return rows, torch.zeros_like(rows[..., 0])

    def cost(
        self, state: torch.Tensor, mass_reference: torch.Tensor, force: torch.Tensor
    ) -> torch.Tensor:
        """Cost of states ``[*, 10]`` (or ``[*, 11]``) with references ``[*, 1]`` (kg) and forces
        ``[*, 1]`` (N)."""
        size = state.shape[-1]
        e = (residual_vector(mass_reference, size) * state).sum(-1, keepdim=True)
        e = torch.where(self.has_reference(mass_reference), e, torch.zeros_like(e))
        out = (e / self.energy_scale) ** 2 + self.effort_weight * (force / self.force_scale) ** 2
        if self.dissipation_weight > 0:
            self._check_size(size)
            pd = state[..., DISSIPATION_INDEX : DISSIPATION_INDEX + 1]
            out = out + self.dissipation_weight * (pd / self.energy_scale) ** 2
        return out

    def expected_cost(
        self,
        mean: torch.Tensor,
        covariance: torch.Tensor,
        mass_reference: torch.Tensor,
        force: torch.Tensor,
    ) -> torch.Tensor:
        """E[cost] for x ~ N(mean ``[*, D]``, covariance ``[*, D, D]``), D = 10 or 11: exact,
        ((c^T mu)^2 + c^T Sigma c) / s^2 + effort (the residual part 0 without a reference),
        plus dissipation_weight (mu_D^2 + Sigma_DD) / s^2 with a dissipation weight."""
        size = mean.shape[-1]
        c = residual_vector(mass_reference, size)
        mu_e = (c * mean).sum(-1, keepdim=True)
        var_e = torch.einsum("...i,...ij,...j->...", c, covariance, c).unsqueeze(-1)
        residual = (mu_e**2 + var_e) / self.energy_scale**2
        residual = torch.where(self.has_reference(mass_reference), residual, 0 * residual)
        out = residual + self.effort_weight * (force / self.force_scale) ** 2
        if self.dissipation_weight > 0:
            self._check_size(size)
            i = DISSIPATION_INDEX
            mu_d = mean[..., i : i + 1]
            var_d = covariance[..., i, i].unsqueeze(-1)
            out = out + self.dissipation_weight * (mu_d**2 + var_d) / self.energy_scale**2
        return out

    def _reward(self, root: TensorDictBase, nxt: TensorDictBase) -> torch.Tensor:
        owner = type(self).__name__
        state = require(nxt, self.state_key, owner, "[*B, 10] (or [*B, 11]) in the 'next' entry")
        reference = require(root, self.reference_key, owner, "[*B, 1] in the root entry")
        action = require(root, self.action_key, owner, "[*B, 7] in the root entry")
        force = action[..., self.force_index : self.force_index + 1].to(state.dtype)
        return -self.cost(state, reference.to(state.dtype), force)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.reward_key, self._reward(tensordict, next_tensordict))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Offline: the reward of every step of ``tensordict`` (any batch shape, one step too)."""
        nxt = require(tensordict, "next", type(self).__name__, "(the step's next entries)")
        nxt.set(self.reward_key, self._reward(tensordict, nxt))
        tensordict.set("next", nxt)
        return tensordict

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        if self.reward_key not in reward_spec.keys(True, True):
            # a reward under another key (e.g. ("energy", "reward")) is a new entry of every
            # step: undeclared, check_env_specs and rollouts refuse it
            dtypes = [s.dtype for s in reward_spec.values(True, True)]
            dtype = dtypes[0] if dtypes else torch.get_default_dtype()
            reward_spec[self.reward_key] = Unbounded(
                shape=reward_spec.shape + (1,), dtype=dtype, device=reward_spec.device
            )
        return reward_spec
