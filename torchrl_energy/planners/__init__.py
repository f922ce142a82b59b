"""Planners: probabilistic MPC over the grasp force."""

from torchrl_energy.planners.pmpc import PMPC

__all__ = ["PMPC"]
