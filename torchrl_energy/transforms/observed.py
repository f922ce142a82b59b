"""The observed-state baselines (Object-Observed, Interaction-Observed): states and cost terms.

These read ground truth (``("privileged", ...)`` by default: the object's pose and velocity), so
they run in simulation or on a hand with object tracking, and are the paper's comparison points
for the tactile energy state. Each writes ``(prefix, "state")`` [6] (:data:`OBSERVED_KEYS`) and
carries its episode start under ``(prefix, "carry", "start")`` [3], like ``EnergyAbstraction``;
``height_cost_terms`` and ``slip_cost_terms`` are their planner objectives (``PMPC(cost_terms=)``).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.utils import _get_reset

from torchrl_energy.transforms._common import (
    episode_starts,
    key,
    require,
    start_index,
    time_last,
)

__all__ = [
    "OBSERVED_CARRY_KEYS",
    "OBSERVED_KEYS",
    "InteractionObservedState",
    "ObjectObservedState",
    "height_cost_terms",
    "slip_cost_terms",
]

# outputs under the prefix, with their trailing shapes: [q - q_0 (m), object velocity (m/s)]
OBSERVED_KEYS = {"state": (6,)}
# under (prefix, "carry"): q_0, the episode's first q (m)
OBSERVED_CARRY_KEYS = {"start": (3,)}


class _ObservedState(Transform):
    """Base of the observed-state baselines' observations.

    Writes ``(prefix, "state")`` [6] = [q - q_0 (3, m), object linear velocity (3, m/s)], q a
    per-observation 3-vector (``_quantity``) and q_0 its value at the episode start, carried in
    the tensordict under ``(prefix, "carry", "start")`` (reset with the episode, partial resets
    included; offline, found from the episode starts like ``EnergyAbstraction``).

    Args:
        object_position_key: the object centre ``[*B, 3]``, m (world).
        object_velocity_key: the object's linear velocity ``[*B, 3]``, m/s (world).
        prefix: where the outputs go (``("observed", ...)`` by default).
        time_dim, done_key: the offline time dimension and the done flag (episode starts).
    """

    def __init__(
        self,
        object_position_key: NestedKey = ("privileged", "object_position"),
        object_velocity_key: NestedKey = ("privileged", "object_linear_velocity"),
        prefix: NestedKey = "observed",
        time_dim: int = -1,
        done_key: NestedKey = "done",
    ):
        self.object_position_key = object_position_key
        self.object_velocity_key = object_velocity_key
        self.prefix = prefix
        self.state_key = key(prefix, "state")
        self.start_key = key(prefix, "carry", "start")
        super().__init__(in_keys=self._input_keys(), out_keys=[self.state_key])
        self.time_dim, self.done_key = time_dim, done_key

    def _input_keys(self) -> list[NestedKey]:
        return [self.object_position_key, self.object_velocity_key]

    def _get(self, td: TensorDictBase, name: NestedKey, shape: str) -> torch.Tensor:
        return require(td, name, type(self).__name__, shape)

    def _quantity(self, td: TensorDictBase) -> torch.Tensor:
        """q of each observation: ``[*B, 3]``, m."""
        raise NotImplementedError

    def _state(self, td: TensorDictBase, start: torch.Tensor) -> torch.Tensor:
        q = self._quantity(td)
        vel = self._get(td, self.object_velocity_key, "[*B, 3]").to(q.dtype)
        return torch.cat([q - start, vel], -1)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        start = tensordict.get(self.start_key, None)
        if start is None:
            start = self._quantity(next_tensordict)
        next_tensordict.set(self.state_key, self._state(next_tensordict, start))
        next_tensordict.set(self.start_key, start)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        start = self._quantity(tensordict_reset)
        reset = _get_reset(self.parent.reset_keys[0], tensordict) if self.parent else None
        old = tensordict.get(self.start_key, None)
        if reset is not None and old is not None and not reset.all():
            # partial reset: the envs that were not reset keep their episode start
            start = torch.where(
                reset.reshape(*reset.shape, *(1,) * (old.ndim - reset.ndim)), start, old
            )
        tensordict_reset.set(self.state_key, self._state(tensordict_reset, start))
        tensordict_reset.set(self.start_key, start)
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td, dim = time_last(tensordict, self.time_dim, type(self).__name__)
        nxt = self._get(td, "next", "(the step's next entries)")
        idx = start_index(episode_starts(td, self.done_key))
        q = self._quantity(td)  # root observations: the first of each episode is its start
        start = q.gather(-2, idx.unsqueeze(-1).expand_as(q))
        td.set(self.state_key, self._state(td, start))
        nxt.set(self.state_key, self._state(nxt, start))
        td.set("next", nxt)
        if td is not tensordict:
            tensordict.update(td.transpose(dim, -1))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec.shape
        dtype = observation_spec[self.object_position_key].dtype
        observation_spec[self.state_key] = Unbounded(
            shape=shape + OBSERVED_KEYS["state"], dtype=dtype
        )
        observation_spec[self.start_key] = Unbounded(
            shape=shape + OBSERVED_CARRY_KEYS["start"], dtype=dtype
        )
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        obs = self.parent.output_spec["full_observation_spec"] if self.parent else None
        if obs is None:
            return input_spec
        dtype = obs[self.object_position_key].dtype
        state = input_spec["full_state_spec"]
        if state is None:
            state = Composite(shape=input_spec.shape, device=input_spec.device)
        state[self.start_key] = Unbounded(
            shape=input_spec.shape + OBSERVED_CARRY_KEYS["start"], dtype=dtype
        )
        input_spec["full_state_spec"] = state
        return input_spec


class ObjectObservedState(_ObservedState):
    """Object-Observed baseline's state: [object position - its start (3, m), object velocity
    (3, m/s)]. Args as ``_ObservedState``: ``object_position_key``, ``object_velocity_key``,
    ``prefix``, ``time_dim``, ``done_key``.

    Examples:
        An object rising 1 cm per step at 0.1 m/s, as a stored trajectory of 3 steps:

        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.transforms import ObjectObservedState
        >>> z = torch.tensor([0.10, 0.11, 0.12, 0.13])  # m, the reset observation first
        >>> obs = TensorDict(
        ...     privileged={
        ...         "object_position": torch.stack([0 * z, 0 * z, z], -1),
        ...         "object_linear_velocity": torch.tensor([0.0, 0.0, 0.1]).expand(4, 3),
        ...     },
        ...     batch_size=[4],
        ... )
        >>> traj = obs[:-1].clone()
        >>> traj["next"] = obs[1:].clone()
        >>> traj["next", "done"] = torch.zeros(3, 1, dtype=torch.bool)
        >>> ObjectObservedState()(traj)["next", "observed", "state"]
        tensor([[0.0000, 0.0000, 0.0100, 0.0000, 0.0000, 0.1000],
                [0.0000, 0.0000, 0.0200, 0.0000, 0.0000, 0.1000],
                [0.0000, 0.0000, 0.0300, 0.0000, 0.0000, 0.1000]])
    """

    def _quantity(self, td: TensorDictBase) -> torch.Tensor:
        return self._get(td, self.object_position_key, "[*B, 3]")


class InteractionObservedState(_ObservedState):
    """Interaction-Observed baseline's state: [(object centre - grasp centroid) - its start (3,
    m), object velocity (3, m/s)]: the first part is the object's slip in the hand, the grasp
    centroid the mean tactile contact point of the window's last sample (all fingers when none
    touches).

    Args:
        position_key, contact_key: the tactile contact points ``[*B, W, F, 3]`` (m) and flags
            ``[*B, W, F]``.
        object_position_key, object_velocity_key, prefix, time_dim, done_key: as
            :class:`ObjectObservedState`.

    Examples:
        Two fingertips hold an object whose centre slips 1 mm per step down between them:

        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.transforms import InteractionObservedState
        >>> pads = torch.tensor([[-0.02, 0.0, 0.0], [0.02, 0.0, 0.0]])  # m
        >>> z = torch.tensor([0.0, -0.001, -0.002])  # the object centre, m
        >>> obs = TensorDict(
        ...     tactile={
        ...         "position": pads.expand(3, 10, 2, 3),
        ...         "contact": torch.ones(3, 10, 2, dtype=torch.bool),
        ...     },
        ...     privileged={
        ...         "object_position": torch.stack([0 * z, 0 * z, z], -1),
        ...         "object_linear_velocity": torch.tensor([0.0, 0.0, -0.01]).expand(3, 3),
        ...     },
        ...     batch_size=[3],
        ... )
        >>> traj = obs[:-1].clone()
        >>> traj["next"] = obs[1:].clone()
        >>> traj["next", "done"] = torch.zeros(2, 1, dtype=torch.bool)
        >>> out = InteractionObservedState(prefix="interaction")(traj)
        >>> out["next", "interaction", "state"][:, 2]  # vertical slip in the hand so far, m
        tensor([-0.0010, -0.0020])
    """

    def __init__(
        self,
        position_key: NestedKey = ("tactile", "position"),
        contact_key: NestedKey = ("tactile", "contact"),
        **kwargs,
    ):
        self.position_key, self.contact_key = position_key, contact_key
        super().__init__(**kwargs)

    def _input_keys(self) -> list[NestedKey]:
        return super()._input_keys() + [self.position_key, self.contact_key]

    def _quantity(self, td: TensorDictBase) -> torch.Tensor:
        pos = self._get(td, self.position_key, "[*B, W, F, 3]")[..., -1, :, :]
        contact = self._get(td, self.contact_key, "[*B, W, F]")[..., -1, :]
        w = contact.to(pos.dtype).unsqueeze(-1)
        any_contact = contact.any(-1, keepdim=True)
        centroid = torch.where(
            any_contact, (pos * w).sum(-2) / w.sum(-2).clamp_min(1.0), pos.mean(-2)
        )
        return self._get(td, self.object_position_key, "[*B, 3]").to(pos.dtype) - centroid


def height_cost_terms(goal: float, scale_index: int = 2):
    """Object-Observed's naive heuristic as planner cost terms: (z - goal)^2 with a goal above any
    reachable height (m), i.e. 'maximise the object's height'. Returns a callable
    ``reference [*B, 1] -> (C [*B, 1, 6], b [*B, 1])`` for ``PMPC(cost_terms=...)``."""

    def terms(reference: torch.Tensor):
        lead = reference.shape[:-1]
        c = torch.zeros(*lead, 1, 6, dtype=reference.dtype)
        c[..., 0, scale_index] = 1.0
        return c, torch.full((*lead, 1), goal, dtype=reference.dtype)

    return terms


def slip_cost_terms():
    """Interaction-Observed's objective as planner cost terms: |object - centroid - start|^2
    (m^2). Returns ``reference [*B, 1] -> (C [*B, 3, 6], b [*B, 3])`` for ``PMPC``."""

    def terms(reference: torch.Tensor):
        lead = reference.shape[:-1]
        c = torch.zeros(*lead, 3, 6, dtype=reference.dtype)
        c[..., 0, 0] = c[..., 1, 1] = c[..., 2, 2] = 1.0
        return c, torch.zeros(*lead, 3, dtype=reference.dtype)

    return terms
