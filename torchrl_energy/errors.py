"""The errors a run can end with, importable without Hydra, collectors or the planner (a
hardware client raises :class:`EnvFault` subclasses; ``torchrl-energy`` maps each to an exit
status: 2 for :class:`ConfigError` and :class:`CheckpointError`, 3 for :class:`EnvFault`)."""

from __future__ import annotations

__all__ = ["CheckpointError", "ConfigError", "EnvFault"]


class ConfigError(ValueError):
    """A recipe or override is malformed; the message names the field and the fix."""


class CheckpointError(RuntimeError):
    """A checkpoint is unreadable or belongs to another configuration."""


class EnvFault(RuntimeError):
    """The env lost its hand mid-run (a hardware env's server died, stalled into its safe state,
    or refused a command). Envs raise subclasses; the run resumes from its last checkpoint."""
