"""The energy abstraction as TorchRL transforms: ``EnergyAbstraction`` and ``EnergyObserved``.

``EnergyAbstraction`` reads the tactile window of each observation and writes the ``("energy",
...)`` keys of :data:`ENERGY_KEYS` (table in ``docs/ARCHITECTURE.md``). It works online (inside a
``TransformedEnv``, on single, batched and parallel envs, with partial resets) and offline
(``transform(td)`` on a stored trajectory or on replay-buffer content, in time order), with the
same results: what a step needs from the previous one is carried *in the tensordict* under
``("energy", "carry", ...)`` (the ``RewardSum`` pattern), never on the transform object.

``dissipation=True`` adds the dissipated work P^D (``DISSIPATION_KEYS``) from a taxel sensor's
``("tactile", "slip_velocity")`` and appends it to the energy state (11 entries instead of 10);
off, every output and spec is what it is without the option, to the bit.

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
    DissipationSummary,
    EnergyConfig,
    WindowSummary,
    combine,
    combine_dissipation,
    energy_state,
    quaternion_to_rotation_vector,
    state_size,
    summarize_dissipation,
    summarize_window,
)
from torchrl_energy.transforms._common import (
    MissingKeyError,
    episode_starts,
    key,
    require,
    segment_cumsum,
    time_last,
)

__all__ = [
    "DISSIPATION_CARRY_KEYS",
    "DISSIPATION_KEYS",
    "ENERGY_CARRY_KEYS",
    "ENERGY_KEYS",
    "EnergyAbstraction",
    "EnergyObserved",
]

# outputs under the prefix, with their trailing shapes (units: docs/ARCHITECTURE.md)
ENERGY_KEYS = {
    "applied_power": (3,),  # P^A, J per step, per axis
    "retained_power": (4,),  # P~^R, J/kg per step: [g dz, 1/2 d(C_dot^2) per axis]
    "orientation": (3,),  # Theta, rad (rotation vector)
    "mass": (1,),  # m~, kg (0 where invalid)
    "valid": (1,),  # bool
    "fault": (1,),  # bool
    "state": (10,),  # x = [P^A, P~^R, Theta]
    "mass_reference": (1,),  # m_ref, kg (0 until the episode's first valid step)
}
# what a step leaves for the next one, under (prefix, "carry"): trailing shapes, F = fingertips
ENERGY_CARRY_KEYS = {
    "force": ("F", 3),
    "position": ("F", 3),
    "contact": ("F",),
    "retained": (4,),
    "steady": (1,),
    "has": (1,),
    "num": (1,),
    "den": (1,),
}
# with dissipation=True: these outputs as well (and "state" gets 11 entries), and this carry
DISSIPATION_KEYS = {
    "dissipated_power": (1,),  # P^D, J per step: friction work at the contacts
}
DISSIPATION_CARRY_KEYS = {
    "dissipation": (1,),  # W, the last sample's dissipated power (signed, as sampled)
    "dissipation_time": (1,),  # s, the last sample's time (0 where not finite)
    "dissipation_timed": (1,),  # bool, that time is finite
}
_BOOL_KEYS = ("valid", "fault")
_BOOL_CARRY_KEYS = ("contact", "steady", "has", "dissipation_timed")
SLIP_HINT = (
    "[*B, W, F, 3] m/s (the fingertips' slip velocity, which dissipation=True integrates: "
    "use an env with a taxel sensor that emits it, or dissipation=False)"
)


def _float64(x: torch.Tensor) -> torch.Tensor:
    return x.to(torch.float64, copy=True)


class EnergyAbstraction(Transform):
    """Tactile window -> energy state, mass estimate and validity (paper eqs. 1-6).

    Args:
        config: :class:`~torchrl_energy.energy.EnergyConfig` (fit, gate, contacts, opposing finger).
        force_key, position_key, contact_key, time_key: the tactile inputs, ``[*B, W, F, 3]`` N,
            ``[*B, W, F, 3]`` m, ``[*B, W, F]`` bool, ``[*B, W]`` s (``docs/ARCHITECTURE.md``).
        prefix: where the outputs go (``("energy", name)`` by default).
        time_dim: the time dimension of offline input (``forward``).
        done_key: the done flag used offline to find episode starts.
        dissipation: also write ``dissipated_power`` [1] (P^D, J: the energy friction dissipated
            at the contacts during the step, integrated at the sensor rate like P^A: the
            trapezoid rule on -sum_i F_i . v_slip,i over the fingertips in contact, the first
            sample pair joining the previous window's last sample, the step's sum clamped at
            0; :func:`~torchrl_energy.energy.dissipation_rate`) and append it to the state,
            ``state`` [11] (x = [P^A, P~^R, Theta, P^D]). Needs ``slip_key``. Off (the default),
            nothing differs from a transform without the option.
        slip_key: the fingertips' slip velocity, ``[*B, W, F, 3]`` m/s, world frame: the
            velocity of the object's surface relative to each pad (force-weighted over the pad;
            a taxel sensor's), with ``force_key`` the force on the object, so that friction
            makes -F . v_slip >= 0. Read only with ``dissipation=True``.

    Writes ``applied_power`` [3] (P^A, J), ``retained_power`` [4] (P~^R, J/kg), ``orientation``
    [3] (Theta, rad), ``mass`` [1] (m~, kg, 0 where invalid), ``valid`` [1], ``fault`` [1] (the
    window could not be used as given: a non-finite force, position or time was masked, or there
    is no frame for Theta; such a step is invalid and its state finite), ``state`` [10] (x =
    [P^A, P~^R, Theta]) and ``mass_reference`` [1] (m_ref, kg: the running least-squares mass of
    the episode over its valid steps, sum(1^T P^A 1^T P~^R) / sum((1^T P~^R)^2); 0 until the first
    valid step).

    A missing input key raises a ``KeyError`` naming it (the slip velocity with
    ``dissipation=True``: and the fix, a taxel sensor); offline input without a time dimension
    raises a ``ValueError`` naming the expected batch shape ``[*B, T]``. A non-finite slip
    velocity is masked like a non-finite force: 0 W there, ``fault`` set, the step invalid.

    Examples:
        A 0.5 kg object lifted at 0.1 m/s by three fingertips that carry its weight, as a stored
        trajectory of 5 control steps of 10 samples at 100 Hz (window k is samples 10k..10k+9):

        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.transforms import EnergyAbstraction
        >>> T, W = 5, 10
        >>> time = torch.arange((T + 1) * W).reshape(T + 1, W) / 100.0  # s
        >>> z = (0.1 * time).unsqueeze(-1)  # m
        >>> pads = torch.tensor([[-0.02, 0.0, 0.0], [0.02, 0.0125, 0.0], [0.02, -0.0125, 0.0]])
        >>> position = pads + torch.cat([0 * z, 0 * z, z], -1).unsqueeze(-2)  # [T+1, W, F, 3]
        >>> force = torch.zeros_like(position)
        >>> force[..., 2] = 0.5 * 9.81 / 3  # N, each fingertip a third of the weight
        >>> contact = torch.ones(T + 1, W, 3, dtype=torch.bool)
        >>> win = {"force": force, "position": position, "contact": contact, "time": time}
        >>> traj = TensorDict(
        ...     tactile={k: v[:-1] for k, v in win.items()},
        ...     next={
        ...         "tactile": {k: v[1:] for k, v in win.items()},
        ...         "done": torch.zeros(T, 1, dtype=torch.bool),
        ...     },
        ...     batch_size=[T],
        ... )
        >>> out = EnergyAbstraction()(traj)
        >>> out["next", "energy", "mass"].squeeze(-1)  # m~ = 1^T P^A / 1^T P~^R, kg
        tensor([0.5000, 0.5000, 0.5000, 0.5000, 0.5000])
        >>> out["energy", "valid"].squeeze(-1)  # the first observation has no previous window
        tensor([False,  True,  True,  True,  True])
        >>> out["next", "energy", "state"].shape  # x = [P^A, P~^R, Theta]
        torch.Size([5, 10])

        With a taxel sensor's slip velocity: the object slides down at 1 cm/s past pads that
        press with 4 N each against friction mu = 0.5 (friction 2 N, up, on each pad), so each
        control step of 0.1 s dissipates 3 x 2 N x 0.01 m/s x 0.1 s = 6 mJ:

        >>> slip = torch.zeros_like(position)
        >>> slip[..., 2] = -0.01  # m/s, the object surface relative to each pad
        >>> force[..., 2] = 2.0  # N, mu x 4 N (the normal part does no work on the slip)
        >>> win["slip_velocity"], win["force"] = slip, force
        >>> traj["tactile"] = {k: v[:-1] for k, v in win.items()}
        >>> traj["next", "tactile"] = {k: v[1:] for k, v in win.items()}
        >>> out = EnergyAbstraction(dissipation=True)(traj)
        >>> out["next", "energy", "dissipated_power"].squeeze(-1)  # P^D, J per step
        tensor([0.0060, 0.0060, 0.0060, 0.0060, 0.0060])
        >>> out["next", "energy", "state"].shape  # x = [P^A, P~^R, Theta, P^D]
        torch.Size([5, 11])

        Online: ``TransformedEnv(env, EnergyAbstraction())`` on any env emitting the tactile keys.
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
        dissipation: bool = False,
        slip_key: NestedKey = ("tactile", "slip_velocity"),
    ):
        self.cfg = config or EnergyConfig()
        self.force_key, self.position_key = force_key, position_key
        self.contact_key, self.time_key = contact_key, time_key
        self.prefix = prefix
        self.time_dim = time_dim
        self.done_key = done_key
        self.dissipation = bool(dissipation)
        self.slip_key = slip_key
        self.state_size = state_size(self.dissipation)
        self.energy_keys = dict(ENERGY_KEYS)  # this transform's outputs and trailing shapes
        if self.dissipation:
            self.energy_keys["state"] = (self.state_size,)
            self.energy_keys.update(DISSIPATION_KEYS)
        in_keys = self._input_keys() + ([slip_key] if self.dissipation else [])
        out_keys = [key(prefix, k) for k in self.energy_keys]
        super().__init__(in_keys=in_keys, out_keys=out_keys)

    # --- inputs (overridden by the observed-state variant) ---
    def _input_keys(self) -> list[NestedKey]:
        return [self.force_key, self.position_key, self.contact_key, self.time_key]

    def _get(self, td: TensorDictBase, name: NestedKey, shape: str) -> torch.Tensor:
        return require(td, name, type(self).__name__, shape)

    def _summarize(self, td: TensorDictBase) -> WindowSummary:
        # copies (one op, as .double() of float32 is): the summary, hence the carry, may hold
        # views of what summarize_window is given, which must not be the tensordict's own
        return summarize_window(
            _float64(self._get(td, self.force_key, "[*B, W, F, 3]")),
            _float64(self._get(td, self.position_key, "[*B, W, F, 3]")),
            self._get(td, self.contact_key, "[*B, W, F]"),
            self._get(td, self.time_key, "[*B, W]").double(),
            self.cfg,
        )

    def _window(self, td: TensorDictBase) -> tuple[WindowSummary, DissipationSummary | None]:
        """The window's summary and, with ``dissipation``, its dissipation summary (whose
        non-finite samples flag the step as the summary's own do)."""
        cur = self._summarize(td)
        if not self.dissipation:
            return cur, None
        slip = self._get(td, self.slip_key, SLIP_HINT)
        dis = summarize_dissipation(
            self._get(td, self.force_key, "[*B, W, F, 3]").double(),
            slip.double(),
            self._get(td, self.contact_key, "[*B, W, F]"),
            self._get(td, self.time_key, "[*B, W]").double(),
        )
        cur.fault = cur.fault | dis.fault
        cur.steady = cur.steady & ~dis.fault
        return cur, dis

    def _n_fingers(self, spec: Composite) -> int:
        return spec[self.force_key].shape[-2]

    # --- carried state ---
    def _carry_key(self, name: str) -> tuple[str, ...]:
        return key(self.prefix, "carry", name)

    def _carry_tails(self) -> dict[str, tuple]:
        if not self.dissipation:
            return ENERGY_CARRY_KEYS
        return {**ENERGY_CARRY_KEYS, **DISSIPATION_CARRY_KEYS}

    def _carry_names(self) -> tuple[str, ...]:
        return tuple(self._carry_tails())

    def _read_carry(
        self, td: TensorDictBase, cur: WindowSummary, dis: DissipationSummary | None = None
    ) -> dict[str, torch.Tensor]:
        if td.get(self._carry_key("has"), None) is None:  # no previous step known
            carry = self._new_carry(cur, dis)
            carry["has"] = torch.zeros_like(carry["has"])
            return carry
        return {n: td.get(self._carry_key(n)) for n in self._carry_names()}

    @staticmethod
    def _new_carry(
        cur: WindowSummary, dis: DissipationSummary | None = None
    ) -> dict[str, torch.Tensor]:
        zeros = torch.zeros_like(cur.retained[..., :1])
        carry = {
            "force": cur.last_force,
            "position": cur.last_position,
            "contact": cur.last_contact,
            "retained": cur.retained,
            "steady": cur.steady.unsqueeze(-1),
            "has": torch.ones_like(cur.steady).unsqueeze(-1),
            "num": zeros,
            "den": zeros,
        }
        if dis is not None:
            carry["dissipation"] = dis.last_rate
            carry["dissipation_time"] = dis.last_time
            carry["dissipation_timed"] = dis.last_timed
        return carry

    # --- the computation shared by the online and offline paths ---
    def _evaluate(
        self,
        cur: WindowSummary,
        prev: dict[str, torch.Tensor],
        dis: DissipationSummary | None = None,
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
        pd = None
        if dis is not None:
            pd = combine_dissipation(
                dis, prev["dissipation"], prev["dissipation_time"], prev["dissipation_timed"], has
            )
        out = {
            "applied_power": pa,
            "retained_power": pr,
            "orientation": cur.orientation,
            "mass": mass,
            "valid": valid,
            "fault": cur.fault.unsqueeze(-1),
            "state": energy_state(pa, pr, cur.orientation, pd),
            "mass_reference": reference,
        }
        if pd is not None:
            out["dissipated_power"] = pd
        carry = self._new_carry(cur, dis)
        carry["num"], carry["den"] = num, den
        return out, carry

    def _write(self, td: TensorDictBase, out: dict, carry: dict | None) -> TensorDictBase:
        # computed in float64 (reproducible to the last bit of the float32 observations);
        # stored in the observations' dtype, the carry in float64
        dtype = td.get(self.time_key).dtype
        for name, value in out.items():
            td.set(key(self.prefix, name), value if value.dtype == torch.bool else value.to(dtype))
        if carry is not None:
            for name, value in carry.items():
                td.set(self._carry_key(name), value)
        return td

    # --- online ---
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        cur, dis = self._window(next_tensordict)
        out, carry = self._evaluate(cur, self._read_carry(tensordict, cur, dis), dis)
        return self._write(next_tensordict, out, carry)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        cur, dis = self._window(tensordict_reset)
        fresh = self._new_carry(cur, dis)
        fresh["has"] = torch.zeros_like(fresh["has"])
        out, carry = self._evaluate(cur, fresh, dis)
        carry["has"] = torch.ones_like(carry["has"])
        reset = _get_reset(self.parent.reset_keys[0], tensordict) if self.parent else None
        known = tensordict.get(self._carry_key("has"), None) is not None
        if reset is not None and known and not reset.all():
            # partial reset: the envs that were not reset keep their energy and carry
            for group, names in ((out, self.energy_keys), (carry, self._carry_names())):
                for name in names:
                    k = key(self.prefix, name) if group is out else self._carry_key(name)
                    old = tensordict.get(k, None)
                    if old is None:
                        continue
                    mask = reset.reshape(reset.shape + (1,) * (old.ndim - reset.ndim))
                    group[name] = torch.where(mask, group[name], old)
        return self._write(tensordict_reset, out, carry)

    # --- offline ---
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td, dim = time_last(tensordict, self.time_dim, type(self).__name__)
        nxt = self._get(td, "next", "(the step's next entries)")
        (s_root, d_root), (s_next, d_next) = self._window(td), self._window(nxt)
        t_len = td.batch_size[-1]
        starts = episode_starts(td, self.done_key)  # [*B, T]
        # the reset observations (no previous window)
        fresh = self._new_carry(s_root, d_root)
        fresh["has"] = torch.zeros_like(fresh["has"])
        out_reset, _ = self._evaluate(s_root, fresh, d_root)
        # next[t] follows root[t]; sums of the mass reference run over each episode
        prev = self._new_carry(s_root, d_root)
        out_next, _ = self._evaluate(s_next, prev, d_next)
        a = out_next["applied_power"].sum(-1, keepdim=True)
        r = out_next["retained_power"].sum(-1, keepdim=True)
        v = out_next["valid"]
        zero = torch.zeros_like(a)
        num = segment_cumsum(torch.where(v, a * r, zero), starts)
        den = segment_cumsum(torch.where(v, r * r, zero), starts)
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
        if self.dissipation and self.slip_key not in observation_spec.keys(True, True):
            raise MissingKeyError(
                f"{type(self).__name__}(dissipation=True) needs the key {self.slip_key!r} "
                f"{SLIP_HINT}, which the env's observation spec lacks"
            )
        for name, tail in self.energy_keys.items():
            observation_spec[key(self.prefix, name)] = (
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
        tails = self._carry_tails()

        def tail(name: str) -> tuple[int, ...]:
            return tuple(f if d == "F" else d for d in tails[name])

        specs = {}
        for name in tails:
            t = tail(name)
            if name in _BOOL_CARRY_KEYS:
                specs[name] = Binary(n=t[-1], shape=shape + t, dtype=torch.bool)
            else:
                specs[name] = Unbounded(shape=shape + t, dtype=torch.float64)
        return specs


class EnergyObserved(EnergyAbstraction):
    """The paper's Energy-Observed baseline: the abstraction from the *privileged* object motion.

    The grasp centroid is the true object centre at each sample (``object_trajectory_key``,
    ``[*B, W, 3]`` m), the applied force is the sum of the fingertip forces on the object, and
    Theta is the object's orientation (``object_orientation_key``, ``[*B, 4]`` unit quaternion
    (w, x, y, z)). Reads ``("privileged", ...)``, as its name says; writes the keys of
    :class:`EnergyAbstraction` (carry with F = 1).

    Examples:
        The lift of :class:`EnergyAbstraction`'s example, seen from the object's own motion:

        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.transforms import EnergyObserved
        >>> T, W = 5, 10
        >>> time = torch.arange((T + 1) * W).reshape(T + 1, W) / 100.0  # s
        >>> z = (0.1 * time).unsqueeze(-1)
        >>> centre = torch.cat([0 * z, 0 * z, z], -1)  # [T+1, W, 3], m
        >>> force = torch.zeros(T + 1, W, 3, 3)
        >>> force[..., 2] = 0.5 * 9.81 / 3  # N
        >>> obs = {
        ...     "tactile": {
        ...         "force": force, "time": time,
        ...         "contact": torch.ones(T + 1, W, 3, dtype=torch.bool),
        ...     },
        ...     "privileged": {
        ...         "object_trajectory": centre,
        ...         "object_orientation": torch.tensor([1.0, 0, 0, 0]).expand(T + 1, 4),
        ...     },
        ... }
        >>> root = TensorDict(obs, batch_size=[T + 1])
        >>> traj = root[:-1].clone()
        >>> traj["next"] = root[1:].clone()
        >>> traj["next", "done"] = torch.zeros(T, 1, dtype=torch.bool)
        >>> EnergyObserved()(traj)["next", "energy", "mass"].squeeze(-1)
        tensor([0.5000, 0.5000, 0.5000, 0.5000, 0.5000])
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
        force = self._get(td, self.force_key, "[*B, W, F, 3]").double().sum(-2, keepdim=True)
        contact = self._get(td, self.contact_key, "[*B, W, F]").any(-1, keepdim=True)
        trajectory = self._get(td, self.object_trajectory_key, "[*B, W, 3]")
        position = _float64(trajectory).unsqueeze(-2)
        quaternion = self._get(td, self.object_orientation_key, "[*B, 4]").double()
        orientation = quaternion_to_rotation_vector(quaternion)
        time = self._get(td, self.time_key, "[*B, W]").double()
        return summarize_window(force, position, contact, time, self.cfg, orientation=orientation)

    def _n_fingers(self, spec: Composite) -> int:
        return 1
