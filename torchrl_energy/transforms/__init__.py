"""TorchRL transforms of the energy abstraction, its cost and the observed-state baselines.

* :mod:`~torchrl_energy.transforms.energy`: ``EnergyAbstraction`` (tactile window -> energy state
  x = [P^A, P~^R, Theta], mass estimate m~, validity, mass reference; with ``dissipation=True``
  also the dissipated work P^D from the fingertips' slip velocity, x = [P^A, P~^R, Theta, P^D])
  and ``EnergyObserved`` (the same from the privileged object motion); their keys:
  :data:`ENERGY_KEYS` (and :data:`DISSIPATION_KEYS`).
* :mod:`~torchrl_energy.transforms.cost`: ``MassFluctuationCost`` (reward from the residual
  e = 1^T P^A - m_ref 1^T P~^R, optionally plus the dissipated work) and ``residual_vector``.
* :mod:`~torchrl_energy.transforms.observed`: ``ObjectObservedState`` and
  ``InteractionObservedState`` (the observed-state baselines, :data:`OBSERVED_KEYS`) and their
  planner cost terms ``height_cost_terms`` and ``slip_cost_terms``.

Every transform works online (in a ``TransformedEnv``: single, serial, parallel, partial resets)
and offline (``transform(td)`` on a time-ordered trajectory or replay-buffer content) with the same
results; what a step needs from the previous one is carried in the tensordict. Keys, shapes and
units: ``docs/ARCHITECTURE.md``.
"""

from __future__ import annotations

from torchrl_energy.transforms._common import episode_starts
from torchrl_energy.transforms.cost import MassFluctuationCost, residual_vector
from torchrl_energy.transforms.energy import (
    DISSIPATION_CARRY_KEYS,
    DISSIPATION_KEYS,
    ENERGY_CARRY_KEYS,
    ENERGY_KEYS,
    EnergyAbstraction,
    EnergyObserved,
)
from torchrl_energy.transforms.observed import (
    OBSERVED_CARRY_KEYS,
    OBSERVED_KEYS,
    InteractionObservedState,
    ObjectObservedState,
    height_cost_terms,
    slip_cost_terms,
)

__all__ = [
    "DISSIPATION_CARRY_KEYS",
    "DISSIPATION_KEYS",
    "ENERGY_CARRY_KEYS",
    "ENERGY_KEYS",
    "OBSERVED_CARRY_KEYS",
    "OBSERVED_KEYS",
    "EnergyAbstraction",
    "EnergyObserved",
    "InteractionObservedState",
    "MassFluctuationCost",
    "ObjectObservedState",
    "episode_starts",
    "height_cost_terms",
    "residual_vector",
    "slip_cost_terms",
]
