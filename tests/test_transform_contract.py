"""TorchRL's transform contract, as tests of our own, on the real sim env.

Modelled on the abstract methods of ``TransformBase`` in torchrl's test suite
(``test/transforms/_transforms_common.py``): single / serial / parallel env checks with the
transform inside and outside the batched env, no env, compose, env (reset and step separately),
model, replay buffer, inverse. One class per transform family; episodes are 0.5 s (5 steps) so
rollouts cross resets. The two ParallelEnv checks run every transform at once (different prefixes:
the keys are constructor arguments), because starting worker processes costs more than the rest
of the file on two slow cores. ``EnergyAbstraction(dissipation=True)`` runs every case as well, on
the sim env with taxel fingertips (the env that emits the slip velocity it integrates).
"""

from __future__ import annotations

import functools
import re

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import Compose, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from envs.shadow_hand.env import make_env
from torchrl_energy.motion import MotionPolicy, NominalMotion
from torchrl_energy.transforms import (
    DISSIPATION_KEYS,
    ENERGY_KEYS,
    OBSERVED_KEYS,
    EnergyAbstraction,
    EnergyObserved,
    InteractionObservedState,
    MassFluctuationCost,
    ObjectObservedState,
)

STEPS = 5  # 0.5 s episodes at 10 Hz
base_env = functools.partial(make_env, mass=0.9, motion="z_lift", duration=0.5, seed=0)


def policy(force: float = 8.0) -> MotionPolicy:
    return MotionPolicy(NominalMotion("z_lift"), 0.1, grasp_force=force)


def lift_trajectory(
    t_len: int = 4, mass: float = 0.5, fingers: int = 3, slip: bool = False
) -> TensorDict:
    """A stored trajectory without an env: ``fingers`` fingertips lift ``mass`` kg at 0.1 m/s,
    10 samples per step at 100 Hz; privileged keys as the sim env's. ``[t_len]``. ``slip``: the
    object slides down past the pads at 1 cm/s as well (``("tactile", "slip_velocity")``)."""
    w = 10
    time = torch.arange((t_len + 1) * w).reshape(t_len + 1, w) / 100.0
    z = (0.1 * time).unsqueeze(-1)
    centre = torch.cat([0 * z, 0 * z, z], -1)  # [T+1, W, 3]
    pads = torch.tensor([[-0.02, 0.0, 0.0], [0.02, 0.0125, 0.0], [0.02, -0.0125, 0.0]])
    position = pads[:fingers] + centre.unsqueeze(-2)
    force = torch.zeros_like(position)
    force[..., 2] = mass * 9.81 / fingers
    obs = TensorDict(
        tactile={
            "force": force,
            "position": position,
            "contact": torch.ones(t_len + 1, w, fingers, dtype=torch.bool),
            "time": time,
            **({"slip_velocity": torch.tensor([0.0, 0.0, -0.01]).expand_as(force)} if slip else {}),
        },
        privileged={
            "object_position": centre[:, -1],
            "object_linear_velocity": torch.tensor([0.0, 0.0, 0.1]).expand(t_len + 1, 3),
            "object_trajectory": centre,
            "object_orientation": torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(t_len + 1, 4),
        },
        batch_size=[t_len + 1],
    )
    traj = obs[:-1].clone()
    traj["next"] = obs[1:].clone()
    traj["next", "done"] = torch.zeros(t_len, 1, dtype=torch.bool)
    traj["action"] = torch.zeros(t_len, 7)
    traj["action"][:, 6] = 8.0
    return traj


def assert_same(a: TensorDict, b: TensorDict, keys) -> None:
    for k in keys:
        for where in ((), ("next",)):
            x, y = a.get(where + k, None), b.get(where + k, None)
            if x is None and y is None and where == ():  # e.g. reward: only under "next"
                continue
            assert x is not None and y is not None, where + k
            if x.dtype == torch.bool:
                assert torch.equal(x, y), where + k
            else:
                torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6, msg=str(where + k))


class _Contract:
    """The ``TransformBase`` methods, for one transform family (subclasses say which)."""

    def transform(self, **kwargs):
        raise NotImplementedError

    def base_env(self, **kwargs):
        """The env the transform runs on."""
        return base_env(**kwargs)

    def trajectory(self, **kwargs) -> TensorDict:
        """A stored trajectory with what the transform reads."""
        return lift_trajectory(**kwargs)

    def env_transform(self):
        """What the env needs before the transform under test, plus that transform."""
        return Compose(self.transform())

    def out_keys(self) -> list[tuple[str, ...]]:
        raise NotImplementedError

    def strip(self, td: TensorDict) -> TensorDict:
        """``td`` without the transform's outputs (what it reads)."""
        return td.exclude(*[w + k[:1] for k in self.out_keys() for w in ((), ("next",))])

    def offline(self, td: TensorDict) -> TensorDict:
        return self.transform()(td)

    def missing_input(self) -> tuple[str, ...]:
        raise NotImplementedError

    def rollout(self, steps: int = 2 * STEPS) -> TensorDict:
        env = TransformedEnv(self.base_env(), self.env_transform())
        return env.rollout(steps, policy(), break_when_any_done=False)

    # --- env checks ---
    def test_single_trans_env_check(self):
        env = TransformedEnv(self.base_env(), self.env_transform())
        check_env_specs(env)
        r = env.rollout(3, policy())
        for k in self.out_keys():
            assert torch.isfinite(r["next", k].float()).all(), k

    def test_serial_trans_env_check(self):
        env = SerialEnv(2, functools.partial(_transformed, self.env_transform, self.base_env))
        try:
            check_env_specs(env)
        finally:
            env.close()

    def test_trans_serial_env_check(self):
        env = TransformedEnv(SerialEnv(2, self.base_env), self.env_transform())
        try:
            check_env_specs(env)
            r = env.rollout(3, policy())
            assert r.batch_size == (2, 3)
        finally:
            env.close()

    # --- no env ---
    def test_transform_no_env(self):
        traj = self.trajectory()
        out = self.transform()(traj.clone())
        for k in self.out_keys():
            assert torch.isfinite(out["next", k].float()).all(), k
        with pytest.raises(KeyError, match=re.escape(str(self.missing_input()))):
            self.transform()(traj.exclude(self.missing_input(), ("next", *self.missing_input())))

    def test_transform_compose(self):
        traj = self.trajectory()
        alone = self.transform()(traj.clone())
        composed = Compose(self.transform())(traj.clone())
        assert_same(alone, composed, self.out_keys())

    # --- real env: reset and step, and a rollout across a reset ---
    def test_transform_env(self):
        env = TransformedEnv(self.base_env(), self.env_transform())
        td = env.reset()
        for k in self.out_keys():
            if k[-1] != "reward":
                assert k in td.keys(True, True), k
        td = env.step(policy()(td))
        for k in self.out_keys():
            assert torch.isfinite(td["next", k].float()).all(), k
        r = env.rollout(2 * STEPS, policy(), break_when_any_done=False)
        assert r["next", "done"].sum() == 2  # two whole episodes, one reset between them
        assert_same(r, self.offline(self.strip(r).clone()), self.out_keys())

    def test_transform_model(self):
        r = self.rollout()
        key = next(k for k in self.out_keys() if k[-1] in ("state", "reward"))
        width = r["next", key].shape[-1]
        head = TensorDictModule(nn.Linear(width, 1), in_keys=[("next", key)], out_keys=["value"])
        model = nn.Sequential(self.transform(), head)
        out = model(self.strip(r).clone())
        assert_same(r, out, self.out_keys())
        assert out["value"].shape == (2 * STEPS, 1)

    def test_transform_rb(self):
        r = self.rollout()
        # slices of one whole episode each: the offline transforms need time-ordered episodes
        rb = TensorDictReplayBuffer(
            storage=LazyTensorStorage(100),
            sampler=SliceSampler(slice_len=STEPS, end_key=("next", "done"), strict_length=True),
            batch_size=2 * STEPS,
        )
        rb.append_transform(self.transform())
        rb.extend(self.strip(r))
        sample, info = rb.sample(return_info=True)
        index = info["index"]
        index = index[0] if isinstance(index, tuple) else index
        assert_same(r[index], sample, self.out_keys())

    def test_transform_inverse(self):
        # none of these transforms has an inverse: an action passes through unchanged
        t = self.transform()
        assert not t.in_keys_inv
        td = TensorDict(action=torch.arange(7.0), batch_size=[])
        assert torch.equal(t.inv(td.clone())["action"], td["action"])


def _transformed(make_transform, make_env=base_env) -> TransformedEnv:
    return TransformedEnv(make_env(), make_transform())


class TestEnergyAbstraction(_Contract):
    @pytest.fixture(autouse=True, params=[False, True], ids=["plain", "dissipation"])
    def _dissipation(self, request):
        self.dissipation = request.param

    def transform(self, **kwargs):
        return EnergyAbstraction(dissipation=self.dissipation, **kwargs)

    def base_env(self, **kwargs):
        return base_env(taxels=True, **kwargs) if self.dissipation else base_env(**kwargs)

    def trajectory(self, **kwargs):
        return lift_trajectory(slip=self.dissipation, **kwargs)

    def out_keys(self):
        keys = {**ENERGY_KEYS, **DISSIPATION_KEYS} if self.dissipation else ENERGY_KEYS
        return [("energy", k) for k in keys]

    def missing_input(self):
        return ("tactile", "slip_velocity") if self.dissipation else ("tactile", "time")

    def test_transform_no_env_without_a_time_dim(self):
        step = self.trajectory()[0]  # batch_size []: one step, no time dim
        with pytest.raises(ValueError, match=r"batch_size \[\*B, T\]"):
            self.transform()(step)

    @pytest.mark.parametrize("bad", ["nan_time", "one_fingertip"])
    def test_bad_input_is_a_flagged_invalid_step_with_a_finite_state(self, bad):
        traj = self.trajectory(fingers=1 if bad == "one_fingertip" else 3)
        if bad == "nan_time":
            traj["next", "tactile", "time"][1, 3] = float("nan")
        out = self.transform()(traj)
        fault = out["next", "energy", "fault"].squeeze(-1)
        valid = out["next", "energy", "valid"].squeeze(-1)
        expected = torch.tensor([False, True, False, False])
        if bad == "one_fingertip":
            expected = torch.ones(4, dtype=torch.bool)
        assert torch.equal(fault, expected)
        assert not valid[fault].any()
        for k in self.out_keys():
            assert torch.isfinite(out["next", k].float()).all(), k


class TestEnergyObserved(_Contract):
    def transform(self, **kwargs):
        return EnergyObserved(**kwargs)

    def out_keys(self):
        return [("energy", k) for k in ENERGY_KEYS]

    def missing_input(self):
        return ("privileged", "object_trajectory")


class TestMassFluctuationCost(_Contract):
    reward_key = ("energy", "reward")  # not the env's own: must be declared in the reward spec

    def transform(self, **kwargs):
        return MassFluctuationCost(effort_weight=0.1, reward_key=self.reward_key, **kwargs)

    def env_transform(self):
        return Compose(EnergyAbstraction(), self.transform())

    def out_keys(self):
        return [self.reward_key]

    def strip(self, td):
        return td.exclude(("next", *self.reward_key))

    def offline(self, td):
        return self.transform()(td)

    def missing_input(self):
        return ("energy", "mass_reference")

    def lift(self):
        return EnergyAbstraction()(lift_trajectory())

    def test_transform_no_env(self):
        traj = self.lift()
        out = self.transform()(traj.clone())
        assert torch.isfinite(out["next", *self.reward_key]).all()
        for name in (("energy", "mass_reference"), "action"):
            with pytest.raises(KeyError, match=str(name)):
                self.transform()(traj.exclude(name))
        with pytest.raises(KeyError, match="state"):
            self.transform()(traj.exclude(("next", "energy", "state")))
        # per step, so a single step (no time dim) is fine offline too
        one = self.transform()(traj[1].clone())
        assert one["next", *self.reward_key].shape == (1,)

    def test_transform_compose(self):
        traj = self.lift()
        alone = self.transform()(traj.clone())
        composed = Compose(self.transform())(traj.clone())
        assert_same(alone, composed, self.out_keys())

    def test_default_reward_key_keeps_the_envs_reward_spec(self):
        env = TransformedEnv(base_env(), Compose(EnergyAbstraction(), MassFluctuationCost()))
        check_env_specs(env)
        assert list(env.full_reward_spec.keys(True, True)) == ["reward"]

    def test_no_residual_penalty_before_the_episode_has_a_mass_reference(self):
        # before: -0.5 on the first step and -30.6 on the first valid one (the whole applied
        # power 1^T P^A as residual); now only the effort term until m_ref exists
        cost = MassFluctuationCost(effort_weight=0.1)
        env = TransformedEnv(base_env(duration=1.0), Compose(EnergyAbstraction(), cost))
        r = env.rollout(10, policy(8.0))
        reward = r["next", "reward"].squeeze(-1)
        ref = r["energy", "mass_reference"].squeeze(-1)  # the reference before each step
        effort = -0.1 * (r["action"][:, 6] / 10.0) ** 2
        none = ref <= 0
        assert none[:2].all() and (~none).any()
        first_valid = r["next", "energy", "valid"].squeeze(-1).nonzero()[0, 0]
        assert none[first_valid]  # the first valid step still has no reference before it
        torch.testing.assert_close(reward[none], effort[none])
        # with a reference, the residual against it, as before
        state, m = r["next", "energy", "state"][~none], ref[~none].unsqueeze(-1)
        e = state[:, :3].sum(-1) - m.squeeze(-1) * state[:, 3:7].sum(-1)
        torch.testing.assert_close(reward[~none], effort[~none] - (e / 0.01) ** 2)
        # the expectation obeys the same rule
        zero = torch.zeros(1, 1)
        mean, cov, force = state[:1], torch.eye(10).unsqueeze(0), torch.full((1, 1), 8.0)
        torch.testing.assert_close(cost.expected_cost(mean, cov, zero, force), -effort[:1, None])


class TestObservedStates(_Contract):
    @pytest.fixture(autouse=True, params=[ObjectObservedState, InteractionObservedState])
    def _cls(self, request):
        self.cls = request.param

    def transform(self, **kwargs):
        return self.cls(**kwargs)

    def out_keys(self):
        return [("observed", k) for k in OBSERVED_KEYS]

    def missing_input(self):
        return ("privileged", "object_linear_velocity")

    def test_keys_are_constructor_arguments(self):
        traj = lift_trajectory()
        traj["truth"] = traj.pop("privileged")
        traj["next", "truth"] = traj["next"].pop("privileged")
        t = self.cls(
            object_position_key=("truth", "object_position"),
            object_velocity_key=("truth", "object_linear_velocity"),
            prefix=("baseline", "obs"),
        )
        out = t(traj)
        assert out["next", "baseline", "obs", "state"].shape == (4, 6)
        assert ("observed", "state") not in out.keys(True, True)


# --- the batched envs with every transform at once (see the module docstring) ---
def all_transforms(taxels: bool = False) -> Compose:
    """Every transform; on an env with taxels, the energy with the dissipated work too."""
    more = [EnergyAbstraction(dissipation=True, prefix="energy_dissipation")] if taxels else []
    return Compose(
        EnergyAbstraction(),
        MassFluctuationCost(effort_weight=0.1, reward_key=("energy", "reward")),
        EnergyObserved(prefix="energy_observed"),
        ObjectObservedState(),
        InteractionObservedState(prefix="interaction"),
        *more,
    )


ALL_KEYS = [("energy", "state"), ("energy", "reward"), ("energy_observed", "state")] + [
    ("observed", "state"),
    ("interaction", "state"),
]
DISSIPATION_OUT = [("energy_dissipation", "state"), ("energy_dissipation", "dissipated_power")]


def _check_batched(env, taxels: bool) -> None:
    try:
        check_env_specs(env)
        r = env.rollout(3, policy(), break_when_any_done=False)
        assert r.batch_size == (2, 3)
        for k in ALL_KEYS + (DISSIPATION_OUT if taxels else []):
            assert torch.isfinite(r["next", k]).all(), k
        if taxels:
            assert r["next", "energy_dissipation", "state"].shape[-1] == 11
        # two identical workers (same seed): identical energies, so no worker mixed up state
        torch.testing.assert_close(r[0]["next", "energy", "state"], r[1]["next", "energy", "state"])
    finally:
        env.close()


# fork: the workers need not import torch, MuJoCo and dm_control again (~25 s each on a loaded
# 2-core machine with spawn); the parent has started no threads that the workers would need
@pytest.mark.parametrize("taxels", [False, True], ids=["plain", "taxels"])
def test_parallel_trans_env_check(taxels):
    make_env = functools.partial(base_env, taxels=taxels)
    make = functools.partial(_transformed, functools.partial(all_transforms, taxels), make_env)
    _check_batched(ParallelEnv(2, make, mp_start_method="fork"), taxels)


@pytest.mark.parametrize("taxels", [False, True], ids=["plain", "taxels"])
def test_trans_parallel_env_check(taxels):
    env = ParallelEnv(2, functools.partial(base_env, taxels=taxels), mp_start_method="fork")
    _check_batched(TransformedEnv(env, all_transforms(taxels)), taxels)
