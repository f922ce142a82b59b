"""TorchRL transforms of the energy abstraction and its cost.

``EnergyAbstraction`` reads the tactile window of each observation and writes the
``("energy", ...)`` keys of ``shared/DESIGN.md``; ``MassFluctuationCost`` turns them into
``reward``. Both work online (inside a ``TransformedEnv``, on single, batched and parallel envs,
with partial resets) and offline (``transform(td)`` on a stored trajectory or on replay-buffer
content, in time order), with the same results: what a step needs from the previous one is
carried *in the tensordict* under ``("energy", "carry", ...)`` (the ``RewardSum`` pattern), never
on the transform object.

Online, an observation's energy uses the previous observation's window end; at a reset there is
none, so the powers are 0 and the step is invalid. Offline, ``forward`` takes a tensordict with a
time dimension (``time_dim``, default the last batch dim; dim names are lost in replay-buffer
storage, so it is an argument) whose first entry starts an episode, finds the episode starts from
``is_init`` when present and otherwise from the previous step's ``("next", "done")``, and writes the
same keys into the root and ``"next"`` entries.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.utils import _get_reset

from torchrl_energy.energy import (
    EnergyConfig,
    WindowSummary,
    combine,
    energy_state,
    quaternion_to_rotation_vector,
    summarize_window,
)

__all__ = [
    "ENERGY_KEYS",
    "EnergyAbstraction",
    "EnergyObserved",
    "InteractionObservedState",
    "ObjectObservedState",
    "episode_starts",
    "height_cost_terms",
    "slip_cost_terms",
    "MassFluctuationCost",
    "residual_vector",
]

# output names under the prefix, with their trailing shapes
ENERGY_KEYS = {
    "applied_power": (3,),
    "retained_power": (4,),
    "orientation": (3,),
    "mass": (1,),
    "valid": (1,),
    "fault": (1,),
    "state": (10,),
    "mass_reference": (1,),
}
_BOOL_KEYS = ("valid", "fault")


def _key(prefix: NestedKey, *names: str) -> tuple[str, ...]:
    prefix = (prefix,) if isinstance(prefix, str) else tuple(prefix)
    return prefix + names


class EnergyAbstraction(Transform):
    """Tactile window -> energy state, mass estimate and validity (paper eqs. 1-6).

    Args:
        config: :class:`~torchrl_energy.energy.EnergyConfig` (fit, gate, contacts, opposing finger).
        force_key, position_key, contact_key, time_key: the tactile inputs (DESIGN.md defaults).
        prefix: where the outputs go (``("energy", name)`` by default).
        time_dim: the time dimension of offline input (``forward``).
        done_key: the done flag used offline to find episode starts.

    Writes ``applied_power`` [3], ``retained_power`` [4], ``orientation`` [3], ``mass`` [1] (m~,
    0 where invalid), ``valid`` [1], ``fault`` [1] (a non-finite sample was masked), ``state`` [10]
    and ``mass_reference`` [1] (the running least-squares mass of the episode over its valid steps,
    sum(1^T P^A 1^T P~^R) / sum((1^T P~^R)^2); 0 until the first valid step).
    """

    def __init__(
        self,
        config: EnergyConfig | None = None,
        force_key: NestedKey = ("tactile", "force"),
        position_key: NestedKey = ("tactile", "position"),
        contact_key: NestedKey = ("tactile", "contact"),
        time_key: NestedKey = ("tactile", "time"),
        prefix: NestedKey = "energy",
        time_dim: int = -1,
        done_key: NestedKey = "done",
    ):
        self.cfg = config or EnergyConfig()
        self.force_key, self.position_key = force_key, position_key
        self.contact_key, self.time_key = contact_key, time_key
        self.prefix = prefix
        self.time_dim = time_dim
        self.done_key = done_key
        in_keys = self._input_keys()
        out_keys = [_key(prefix, k) for k in ENERGY_KEYS]
        super().__init__(in_keys=in_keys, out_keys=out_keys)

    # --- inputs (overridden by the observed-state variant) ---
    def _input_keys(self) -> list[NestedKey]:
        return [self.force_key, self.position_key, self.contact_key, self.time_key]

    def _summarize(self, td: TensorDictBase) -> WindowSummary:
        return summarize_window(
            td.get(self.force_key).double(),
            td.get(self.position_key).double(),
            td.get(self.contact_key),
            td.get(self.time_key).double(),
            self.cfg,
        )

    def _n_fingers(self, spec: Composite) -> int:
        return spec[self.force_key].shape[-2]

    # --- carried state ---
    def _carry_key(self, name: str) -> tuple[str, ...]:
        return _key(self.prefix, "carry", name)

    def _carry_names(self) -> tuple[str, ...]:
        return ("force", "position", "contact", "retained", "steady", "has", "num", "den")

    def _read_carry(self, td: TensorDictBase, cur: WindowSummary) -> dict[str, torch.Tensor]:
        if td.get(self._carry_key("has"), None) is None:  # no previous step known
            carry = self._new_carry(cur)
            carry["has"] = torch.zeros_like(carry["has"])
            return carry
        return {n: td.get(self._carry_key(n)) for n in self._carry_names()}

    @staticmethod
    def _new_carry(cur: WindowSummary) -> dict[str, torch.Tensor]:
        zeros = torch.zeros_like(cur.retained[..., :1])
        return {
            "force": cur.last_force,
            "position": cur.last_position,
            "contact": cur.last_contact,
            "retained": cur.retained,
            "steady": cur.steady.unsqueeze(-1),
            "has": torch.ones_like(cur.steady).unsqueeze(-1),
            "num": zeros,
            "den": zeros,
        }

    # --- the computation shared by the online and offline paths ---
    def _evaluate(
        self, cur: WindowSummary, prev: dict[str, torch.Tensor]
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """Outputs of a step and the carry it leaves."""
        has = prev["has"].squeeze(-1)
        pa, pr, mass, valid = combine(
            cur,
            prev["force"],
            prev["position"],
            prev["contact"],
            prev["retained"],
            prev["steady"].squeeze(-1),
            has,
            self.cfg,
        )
        a, r = pa.sum(-1, keepdim=True), pr.sum(-1, keepdim=True)
        zero = torch.zeros_like(a)
        num = torch.where(has.unsqueeze(-1), prev["num"], zero) + torch.where(valid, a * r, zero)
        den = torch.where(has.unsqueeze(-1), prev["den"], zero) + torch.where(valid, r * r, zero)
        reference = torch.where(den > 0, num / torch.where(den > 0, den, 1.0), zero)
        out = {
            "applied_power": pa,
            "retained_power": pr,
            "orientation": cur.orientation,
            "mass": mass,
            "valid": valid,
            "fault": cur.fault.unsqueeze(-1),
            "state": energy_state(pa, pr, cur.orientation),
            "mass_reference": reference,
        }
        carry = self._new_carry(cur)
        carry["num"], carry["den"] = num, den
        return out, carry

    def _write(self, td: TensorDictBase, out: dict, carry: dict | None) -> TensorDictBase:
        # computed in float64 (reproducible to the last bit of the float32 observations);
        # stored in the observations' dtype, the carry in float64
        dtype = td.get(self.time_key).dtype
        for name, value in out.items():
            td.set(_key(self.prefix, name), value if value.dtype == torch.bool else value.to(dtype))
        if carry is not None:
            for name, value in carry.items():
                td.set(self._carry_key(name), value)
        return td

    # --- online ---
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        cur = self._summarize(next_tensordict)
        out, carry = self._evaluate(cur, self._read_carry(tensordict, cur))
        return self._write(next_tensordict, out, carry)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        cur = self._summarize(tensordict_reset)
        fresh = self._new_carry(cur)
        fresh["has"] = torch.zeros_like(fresh["has"])
        out, carry = self._evaluate(cur, fresh)
        carry["has"] = torch.ones_like(carry["has"])
        reset = _get_reset(self.parent.reset_keys[0], tensordict) if self.parent else None
        known = tensordict.get(self._carry_key("has"), None) is not None
        if reset is not None and known and not reset.all():
            # partial reset: the envs that were not reset keep their energy and carry
            for group, names in ((out, ENERGY_KEYS), (carry, self._carry_names())):
                for name in names:
                    key = _key(self.prefix, name) if group is out else self._carry_key(name)
                    old = tensordict.get(key, None)
                    if old is None:
                        continue
                    mask = reset.reshape(reset.shape + (1,) * (old.ndim - reset.ndim))
                    group[name] = torch.where(mask, group[name], old)
        return self._write(tensordict_reset, out, carry)

    # --- offline ---
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        dim = self.time_dim % tensordict.batch_dims
        td = tensordict.transpose(dim, -1) if dim != tensordict.batch_dims - 1 else tensordict
        nxt = td.get("next")
        s_root, s_next = self._summarize(td), self._summarize(nxt)
        t_len = td.batch_size[-1]
        starts = episode_starts(td, self.done_key)  # [*B, T]
        # the reset observations (no previous window)
        fresh = self._new_carry(s_root)
        fresh["has"] = torch.zeros_like(fresh["has"])
        out_reset, _ = self._evaluate(s_root, fresh)
        # next[t] follows root[t]; sums of the mass reference run over each episode
        prev = self._new_carry(s_root)
        out_next, _ = self._evaluate(s_next, prev)
        a = out_next["applied_power"].sum(-1, keepdim=True)
        r = out_next["retained_power"].sum(-1, keepdim=True)
        v = out_next["valid"]
        zero = torch.zeros_like(a)
        num = _segment_cumsum(torch.where(v, a * r, zero), starts)
        den = _segment_cumsum(torch.where(v, r * r, zero), starts)
        out_next["mass_reference"] = torch.where(
            den > 0, num / torch.where(den > 0, den, 1.0), zero
        )
        # root[t] is next[t-1] unless an episode starts at t
        out_root = {}
        for name, value in out_next.items():
            shifted = torch.cat([value[..., :1, :], value[..., : t_len - 1, :]], -2)
            mask = starts.unsqueeze(-1)
            out_root[name] = torch.where(mask, out_reset[name], shifted)
        self._write(td, out_root, None)
        self._write(nxt, out_next, None)
        td.set("next", nxt)
        if td is not tensordict:
            tensordict.update(td.transpose(dim, -1))
        return tensordict

    # --- specs ---
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        f = self._n_fingers(observation_spec)
        dtype = observation_spec[self.force_key].dtype
        shape = observation_spec.shape
        for name, tail in ENERGY_KEYS.items():
            observation_spec[_key(self.prefix, name)] = (
                Binary(n=1, shape=shape + tail, dtype=torch.bool)
                if name in _BOOL_KEYS
                else Unbounded(shape=shape + tail, dtype=dtype)
            )
        for name, spec in self._carry_specs(shape, f, dtype).items():
            observation_spec[self._carry_key(name)] = spec
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        obs = self.parent.output_spec["full_observation_spec"] if self.parent else None
        if obs is None:
            return input_spec
        f = self._n_fingers(obs)
        dtype = obs[self.force_key].dtype
        state = input_spec["full_state_spec"]
        if state is None:
            state = Composite(shape=input_spec.shape, device=input_spec.device)
        for name, spec in self._carry_specs(input_spec.shape, f, dtype).items():
            state[self._carry_key(name)] = spec
        input_spec["full_state_spec"] = state
        return input_spec

    def _carry_specs(self, shape, f: int, dtype) -> dict:
        def real(*tail):
            return Unbounded(shape=shape + tail, dtype=torch.float64)

        def flag(*tail):
            return Binary(n=tail[-1], shape=shape + tail, dtype=torch.bool)

        return {
            "force": real(f, 3),
            "position": real(f, 3),
            "contact": flag(f),
            "retained": real(4),
            "steady": flag(1),
            "has": flag(1),
            "num": real(1),
            "den": real(1),
        }


def episode_starts(td: TensorDictBase, done_key: NestedKey = "done") -> torch.Tensor:
    """[*B, T] True where an episode starts in a time-ordered tensordict (time last): from
    ``is_init`` when present, else after each ``("next", done_key)``; the first entry always."""
    init = td.get("is_init", None)
    if init is not None:
        starts = init.squeeze(-1).clone()
    else:
        done = td.get(("next", done_key)).squeeze(-1)
        starts = torch.zeros_like(done)
        starts[..., 1:] = done[..., :-1]
    starts[..., 0] = True
    return starts


def _start_index(starts: torch.Tensor) -> torch.Tensor:
    """Index of the start of each entry's episode: [*B, T]."""
    t = torch.arange(starts.shape[-1], device=starts.device).expand_as(starts)
    return torch.where(starts, t, torch.zeros_like(t)).cummax(-1).values


def _segment_cumsum(x: torch.Tensor, starts: torch.Tensor) -> torch.Tensor:
    """Cumulative sum along dim -2 of ``x`` [*B, T, 1], restarting where ``starts`` [*B, T]."""
    c = x.cumsum(-2)
    before = torch.cat([torch.zeros_like(c[..., :1, :]), c[..., :-1, :]], -2)
    return c - before.gather(-2, _start_index(starts).unsqueeze(-1).expand_as(c))


class EnergyObserved(EnergyAbstraction):
    """The paper's Energy-Observed baseline: the abstraction from the *privileged* object motion.

    The grasp centroid is the true object centre at each sample (``object_trajectory_key``,
    ``[*B, W, 3]``), the applied force is the sum of the fingertip forces on the object, and Theta
    is the object's orientation. Reads ``("privileged", ...)``, as its name says.
    """

    def __init__(
        self,
        config: EnergyConfig | None = None,
        object_trajectory_key: NestedKey = ("privileged", "object_trajectory"),
        object_orientation_key: NestedKey = ("privileged", "object_orientation"),
        **kwargs,
    ):
        self.object_trajectory_key = object_trajectory_key
        self.object_orientation_key = object_orientation_key
        cfg = config or EnergyConfig(min_contacts=1)
        super().__init__(cfg, **kwargs)

    def _input_keys(self) -> list[NestedKey]:
        return [
            self.force_key,
            self.contact_key,
            self.time_key,
            self.object_trajectory_key,
            self.object_orientation_key,
        ]

    def _summarize(self, td: TensorDictBase) -> WindowSummary:
        force = td.get(self.force_key).double().sum(-2, keepdim=True)
        contact = td.get(self.contact_key).any(-1, keepdim=True)
        position = td.get(self.object_trajectory_key).double().unsqueeze(-2)
        orientation = quaternion_to_rotation_vector(td.get(self.object_orientation_key).double())
        return summarize_window(
            force, position, contact, td.get(self.time_key).double(), self.cfg,
            orientation=orientation,
        )  # fmt: skip

    def _n_fingers(self, spec: Composite) -> int:
        return 1


def residual_vector(mass_reference: torch.Tensor) -> torch.Tensor:
    """c with e = c^T x = 1^T P^A - m_ref 1^T P~^R for x = [P^A, P~^R, Theta]: ``[*, 10]``."""
    m = mass_reference
    lead = m.shape[:-1]
    ones = torch.ones_like(m)
    return torch.cat([ones.expand(*lead, 3), -m.expand(*lead, 4), 0 * ones.expand(*lead, 3)], -1)


class MassFluctuationCost(Transform):
    """``reward`` = -cost of a step's energy residual against the running mass reference.

    cost = (e / energy_scale)^2 + effort_weight * (F* / force_scale)^2, with
    e = 1^T P^A - m_ref 1^T P~^R (linear in the energy state x, DESIGN.md) and m_ref the episode's
    running mass estimate *before* the step (the root entry's ``("energy", "mass_reference")``,
    the value a planner had when it chose F*). Until the episode has a reference (m_ref = 0) the
    residual term is 0. ``expected_cost`` gives the exact expectation under a Gaussian state.

    Args:
        energy_scale: J; a residual of this size costs 1.
        effort_weight, force_scale: the force-effort term (N); 0 turns it off.
        state_key, reference_key, action_key, reward_key: key names.
        force_index: index of F* in the action.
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
    ):
        if not energy_scale > 0:
            raise ValueError(f"cost.energy_scale must be > 0 J, got {energy_scale}")
        if not (effort_weight >= 0 and force_scale > 0):
            raise ValueError(
                f"cost.effort_weight must be >= 0 and cost.force_scale > 0, got "
                f"{effort_weight}, {force_scale}"
            )
        super().__init__(in_keys=[state_key, reference_key, action_key], out_keys=[reward_key])
        self.energy_scale, self.effort_weight, self.force_scale = (
            energy_scale,
            effort_weight,
            force_scale,
        )
        self.state_key, self.reference_key = state_key, reference_key
        self.action_key, self.reward_key = action_key, reward_key
        self.force_index = force_index
        self.time_dim = time_dim

    def cost(
        self, state: torch.Tensor, mass_reference: torch.Tensor, force: torch.Tensor
    ) -> torch.Tensor:
        """Cost of states ``[*, 10]`` with references ``[*, 1]`` and forces ``[*, 1]``."""
        e = (residual_vector(mass_reference) * state).sum(-1, keepdim=True)
        return (e / self.energy_scale) ** 2 + self.effort_weight * (force / self.force_scale) ** 2

    def expected_cost(
        self,
        mean: torch.Tensor,
        covariance: torch.Tensor,
        mass_reference: torch.Tensor,
        force: torch.Tensor,
    ) -> torch.Tensor:
        """E[cost] for x ~ N(mean ``[*, 10]``, covariance ``[*, 10, 10]``): exact,
        ((c^T mu)^2 + c^T Sigma c) / s^2 + effort."""
        c = residual_vector(mass_reference)
        mu_e = (c * mean).sum(-1, keepdim=True)
        var_e = torch.einsum("...i,...ij,...j->...", c, covariance, c).unsqueeze(-1)
        effort = self.effort_weight * (force / self.force_scale) ** 2
        return (mu_e**2 + var_e) / self.energy_scale**2 + effort

    def _reward(self, root: TensorDictBase, nxt: TensorDictBase) -> torch.Tensor:
        state = nxt.get(self.state_key)
        reference = root.get(self.reference_key, None)
        if reference is None:
            reference = torch.zeros_like(state[..., :1])
        action = root.get(self.action_key)
        force = action[..., self.force_index : self.force_index + 1].to(state.dtype)
        return -self.cost(state, reference, force)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.reward_key, self._reward(tensordict, next_tensordict))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        nxt = tensordict.get("next")
        nxt.set(self.reward_key, self._reward(tensordict, nxt))
        tensordict.set("next", nxt)
        return tensordict

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        return reward_spec


class _ObservedState(Transform):
    """Base of the observed-state baselines' observations (they read ``("privileged", ...)``).

    Writes ``("observed", "state")`` [6] = [q - q_0 (3), object linear velocity (3)], q a
    per-observation 3-vector and q_0 its value at the episode start, carried in the tensordict
    under ``("observed", "carry", "start")`` (reset with the episode; offline, found from the
    episode starts like ``EnergyAbstraction``).
    """

    prefix = "observed"

    def __init__(self, time_dim: int = -1, done_key: NestedKey = "done"):
        super().__init__(
            in_keys=[("privileged", "object_position")], out_keys=[("observed", "state")]
        )
        self.time_dim, self.done_key = time_dim, done_key

    def _quantity(self, td: TensorDictBase) -> torch.Tensor:
        raise NotImplementedError

    def _state(self, td: TensorDictBase, start: torch.Tensor) -> torch.Tensor:
        q = self._quantity(td)
        vel = td.get(("privileged", "object_linear_velocity")).to(q.dtype)
        return torch.cat([q - start, vel], -1)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        start = tensordict.get(("observed", "carry", "start"), None)
        if start is None:
            start = self._quantity(next_tensordict)
        next_tensordict.set(("observed", "state"), self._state(next_tensordict, start))
        next_tensordict.set(("observed", "carry", "start"), start)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        start = self._quantity(tensordict_reset)
        reset = _get_reset(self.parent.reset_keys[0], tensordict) if self.parent else None
        old = tensordict.get(("observed", "carry", "start"), None)
        if reset is not None and old is not None and not reset.all():
            start = torch.where(
                reset.reshape(*reset.shape, *(1,) * (old.ndim - reset.ndim)), start, old
            )
        tensordict_reset.set(("observed", "state"), self._state(tensordict_reset, start))
        tensordict_reset.set(("observed", "carry", "start"), start)
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        dim = self.time_dim % tensordict.batch_dims
        td = tensordict.transpose(dim, -1) if dim != tensordict.batch_dims - 1 else tensordict
        nxt = td.get("next")
        idx = _start_index(episode_starts(td, self.done_key))
        q = self._quantity(td)  # root observations: the first of each episode is its start
        start = q.gather(-2, idx.unsqueeze(-1).expand_as(q))
        td.set(("observed", "state"), self._state(td, start))
        nxt.set(("observed", "state"), self._state(nxt, start))
        td.set("next", nxt)
        if td is not tensordict:
            tensordict.update(td.transpose(dim, -1))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec.shape
        dtype = observation_spec[("privileged", "object_position")].dtype
        observation_spec[("observed", "state")] = Unbounded(shape=shape + (6,), dtype=dtype)
        observation_spec[("observed", "carry", "start")] = Unbounded(
            shape=shape + (3,), dtype=dtype
        )
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        obs = self.parent.output_spec["full_observation_spec"] if self.parent else None
        if obs is None:
            return input_spec
        dtype = obs[("privileged", "object_position")].dtype
        state = input_spec["full_state_spec"]
        if state is None:
            state = Composite(shape=input_spec.shape, device=input_spec.device)
        state[("observed", "carry", "start")] = Unbounded(
            shape=input_spec.shape + (3,), dtype=dtype
        )
        input_spec["full_state_spec"] = state
        return input_spec


class ObjectObservedState(_ObservedState):
    """Object-Observed baseline's state: [object position - its start (3), object velocity (3)]."""

    def _quantity(self, td: TensorDictBase) -> torch.Tensor:
        return td.get(("privileged", "object_position"))


class InteractionObservedState(_ObservedState):
    """Interaction-Observed baseline's state: [(object centre - grasp centroid) - its start (3),
    object velocity (3)]: the first part is the object's slip in the hand, the grasp centroid the
    mean tactile contact point of the window's last sample (all fingers when none touches)."""

    def _quantity(self, td: TensorDictBase) -> torch.Tensor:
        pos = td.get(("tactile", "position"))[..., -1, :, :]
        contact = td.get(("tactile", "contact"))[..., -1, :]
        w = contact.to(pos.dtype).unsqueeze(-1)
        any_contact = contact.any(-1, keepdim=True)
        centroid = torch.where(
            any_contact, (pos * w).sum(-2) / w.sum(-2).clamp_min(1.0), pos.mean(-2)
        )
        return td.get(("privileged", "object_position")).to(pos.dtype) - centroid


def height_cost_terms(goal: float, scale_index: int = 2):
    """Object-Observed's naive heuristic as planner cost terms: (z - goal)^2 with a goal above any
    reachable height, i.e. 'maximise the object's height'."""

    def terms(reference: torch.Tensor):
        lead = reference.shape[:-1]
        c = torch.zeros(*lead, 1, 6, dtype=reference.dtype)
        c[..., 0, scale_index] = 1.0
        return c, torch.full((*lead, 1), goal, dtype=reference.dtype)

    return terms


def slip_cost_terms():
    """Interaction-Observed's objective as planner cost terms: |object - centroid - start|^2."""

    def terms(reference: torch.Tensor):
        lead = reference.shape[:-1]
        c = torch.zeros(*lead, 3, 6, dtype=reference.dtype)
        c[..., 0, 0] = c[..., 1, 1] = c[..., 2, 2] = 1.0
        return c, torch.zeros(*lead, 3, dtype=reference.dtype)

    return terms
