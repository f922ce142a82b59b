"""Energy transforms in TorchRL pipelines: online == offline, batched, parallel, partial resets."""

from __future__ import annotations

import functools

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from envs.shadow_hand.env import make_env
from torchrl_energy.motion import MotionPolicy, NominalMotion
from torchrl_energy.parallel import SleepingParallelEnv
from torchrl_energy.transforms import (
    ENERGY_KEYS,
    EnergyAbstraction,
    EnergyObserved,
    InteractionObservedState,
    MassFluctuationCost,
    ObjectObservedState,
)

OUT = [("energy", k) for k in ENERGY_KEYS]


def energy_env(mass=0.9, motion="z_lift", duration=1.5, seed=0, observed=False):
    t = EnergyObserved() if observed else EnergyAbstraction()
    return TransformedEnv(
        make_env(mass=mass, motion=motion, duration=duration, seed=seed),
        Compose(t, MassFluctuationCost(effort_weight=0.1)),
    )


def policy(force=8.0, kind="z_lift"):
    return MotionPolicy(NominalMotion(kind), 0.1, grasp_force=force)


def strip(td):
    return td.exclude("energy", ("next", "energy"), ("next", "reward"))


def assert_same_energy(online, offline):
    for key in OUT:
        for where in ((), ("next",)):
            a, b = online[where + key], offline[where + key]
            if a.dtype == torch.bool:
                assert torch.equal(a, b), where + key
            else:
                torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=str(where + key))
    torch.testing.assert_close(online["next", "reward"], offline["next", "reward"])


def offline(td):
    return MassFluctuationCost(effort_weight=0.1)(EnergyAbstraction()(strip(td).clone()))


def test_specs_with_the_energy_transforms():
    check_env_specs(energy_env())
    check_env_specs(energy_env(observed=True))


def test_tactile_mass_estimate_in_simulation_when_nothing_slips():
    env = energy_env(mass=0.5, motion="xz_circle", duration=6.0)
    r = env.rollout(60, policy(6.0, "xz_circle"))
    valid = r["next", "energy", "valid"].squeeze(-1)
    assert valid.sum() > 30
    m = r["next", "energy", "mass"].squeeze(-1)[valid]
    assert m.median().item() == pytest.approx(0.5, rel=0.05)
    assert r["next", "energy", "mass_reference"][-1].item() == pytest.approx(0.5, rel=0.05)
    for key in OUT:
        assert torch.isfinite(r["next", key].float()).all()


def test_online_equals_offline_on_a_multi_episode_collector_batch_and_replay_buffer():
    env = energy_env(duration=1.5)
    collector = Collector(
        env, policy(), frames_per_batch=15, total_frames=-1, trajs_per_batch=1, traj_format="cat"
    )
    batches = []
    try:
        for i, b in enumerate(collector):
            batches.append(b)
            if i == 1:
                break
    finally:
        collector.shutdown()
    online = torch.cat(batches, 0)  # two episodes back to back
    assert online.shape[0] == 30 and online["next", "done"].sum() == 2
    assert_same_energy(online, offline(online))

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    rb.extend(strip(online))
    stored = rb[:]  # the storage content, in insertion order
    assert_same_energy(online, offline(stored))


def test_online_equals_offline_on_a_batch_with_time_in_dim_0():
    env = energy_env(duration=1.0)
    r = env.rollout(10, policy())
    both = torch.stack([r, r], 1)  # [T, B]
    out = EnergyAbstraction(time_dim=0)(strip(both).clone())
    torch.testing.assert_close(out["next", "energy", "state"][:, 1], r["next", "energy", "state"])


def test_parallel_env_with_partial_reset_matches_single_env_trajectories():
    def make(seed):
        return functools.partial(make_env, mass=0.5, duration=3.0, seed=seed)

    penv = TransformedEnv(SleepingParallelEnv(2, [make(1), make(2)]), EnergyAbstraction())
    try:
        first = penv.rollout(4, policy(6.0))
        td = first[:, -1]["next"].clone()
        td.set("_reset", torch.tensor([[True], [False]]))
        td = penv.reset(td)
        # env 0 restarted: no previous window; env 1 kept its carry
        assert not td["energy", "valid"][0].item()
        assert td["energy", "carry", "has"].all()
        torch.testing.assert_close(
            td["energy", "state"][1], first[1, -1]["next", "energy", "state"]
        )
        second = penv.rollout(3, policy(6.0), auto_reset=False, tensordict=td)
    finally:
        penv.close()
    # env 1 ran 7 steps without a reset: the same energies as offline on its whole trajectory
    traj = torch.cat([first[1], second[1]], 0)
    out = EnergyAbstraction()(strip(traj).clone())
    torch.testing.assert_close(out["next", "energy", "state"], traj["next", "energy", "state"])
    # env 0's second part is a fresh episode
    out0 = EnergyAbstraction()(strip(second[0]).clone())
    fresh = second[0]["next", "energy", "state"]
    torch.testing.assert_close(out0["next", "energy", "state"], fresh)


def test_energy_observed_recovers_the_mass_from_the_object_motion():
    env = energy_env(mass=0.9, duration=4.0, observed=True)
    r = env.rollout(40, policy(8.0))
    valid = r["next", "energy", "valid"].squeeze(-1)
    assert valid.sum() > 20
    m = r["next", "energy", "mass"].squeeze(-1)[valid]
    assert m.median().item() == pytest.approx(0.9, rel=0.03)


def test_expected_cost_is_exact_for_a_gaussian_state():
    torch.manual_seed(0)
    cost = MassFluctuationCost(energy_scale=0.01, effort_weight=0.2)
    mean = torch.randn(10, dtype=torch.float64) * 0.01
    a = torch.randn(10, 10, dtype=torch.float64) * 0.003
    cov = a @ a.T
    m_ref = torch.tensor([0.9], dtype=torch.float64)
    force = torch.tensor([5.0], dtype=torch.float64)
    exact = cost.expected_cost(mean, cov, m_ref, force)
    samples = torch.distributions.MultivariateNormal(mean, cov).sample((400000,))
    mc = cost.cost(samples, m_ref.expand(400000, 1), force.expand(400000, 1)).mean()
    assert exact.item() == pytest.approx(mc.item(), rel=0.01)
    # zero covariance: the deterministic cost
    det = cost.cost(mean, m_ref, force)
    zero = torch.zeros(10, 10, dtype=torch.float64)
    torch.testing.assert_close(cost.expected_cost(mean, zero, m_ref, force), det)


def test_reward_is_minus_the_residual_cost_against_the_previous_reference():
    cost = MassFluctuationCost(energy_scale=0.5, effort_weight=0.0)
    state = torch.tensor([[0.1, 0.2, 0.3, 0.05, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0]])
    td = TensorDict(
        {
            "energy": {"mass_reference": torch.tensor([[2.0]])},
            "action": torch.zeros(1, 7),
            "next": {"energy": {"state": state}},
        },
        batch_size=[1],
    )
    out = cost(td)
    e = 0.6 - 2.0 * 0.06
    assert out["next", "reward"].item() == pytest.approx(-((e / 0.5) ** 2))


@pytest.mark.parametrize("cls", [ObjectObservedState, InteractionObservedState])
def test_observed_states_start_at_zero_and_match_offline(cls):
    env = TransformedEnv(make_env(mass=0.5, duration=1.0, seed=0), cls())
    check_env_specs(env)
    r = env.rollout(10, policy(6.0))
    assert r["observed", "state"][0, :3].abs().max() == 0
    torch.testing.assert_close(
        r["next", "observed", "state"][:, 3:], r["next", "privileged", "object_linear_velocity"]
    )
    out = cls()(r.exclude("observed", ("next", "observed")).clone())
    torch.testing.assert_close(out["next", "observed", "state"], r["next", "observed", "state"])
    if cls is ObjectObservedState:  # the Z-lift moves the object up by up to 8 cm
        assert r["next", "observed", "state"][:, 2].max() > 0.01
    else:  # held at 6 N the object barely moves in the hand
        assert r["next", "observed", "state"][:, :3].norm(dim=-1).max() < 0.003


def test_observed_states_partial_reset_restarts_only_the_reset_envs_carry():
    """A batched env where env 0 resets mid-episode: env 0's episode start becomes its object's
    position at the reset (its state restarts at 0), env 1 keeps the start it had (its state goes
    on as if nothing happened: online equals offline over its whole 7 steps)."""

    def make(seed):
        return functools.partial(make_env, mass=0.5, duration=3.0, seed=seed)

    both = Compose(
        ObjectObservedState(),
        InteractionObservedState(prefix="interaction"),
    )
    env = TransformedEnv(SerialEnv(2, [make(1), make(2)]), both)
    try:
        first = env.rollout(4, policy(6.0))
        td = first[:, -1]["next"].clone()
        moved = td["observed", "state"][:, 2]  # the Z-lift has moved both objects up
        assert (moved > 0.002).all(), moved
        td.set("_reset", torch.tensor([[True], [False]]))
        td = env.reset(td)
        for prefix in ("observed", "interaction"):
            start, state = td[prefix, "carry", "start"], td[prefix, "state"]
            # env 0: a new episode starts here, from where its object is now
            assert torch.equal(state[0, :3], torch.zeros(3))
            # env 1: the same start and state as before the reset
            assert torch.equal(start[1], first[1, -1]["next", prefix, "carry", "start"])
            torch.testing.assert_close(state[1], first[1, -1]["next", prefix, "state"])
        torch.testing.assert_close(
            td["observed", "carry", "start"][0], td["privileged", "object_position"][0]
        )
        second = env.rollout(3, policy(6.0), auto_reset=False, tensordict=td)
    finally:
        env.close()
    drop = ("observed", "interaction", ("next", "observed"), ("next", "interaction"))
    for cls, prefix in (
        (ObjectObservedState, "observed"),
        (InteractionObservedState, "interaction"),
    ):
        # env 1 ran 7 steps in one episode; env 0's last 3 steps are an episode of their own
        traj = torch.cat([first[1], second[1]], 0)
        out = cls(prefix=prefix)(traj.exclude(*drop).clone())
        torch.testing.assert_close(out["next", prefix, "state"], traj["next", prefix, "state"])
        out0 = cls(prefix=prefix)(second[0].exclude(*drop).clone())
        torch.testing.assert_close(
            out0["next", prefix, "state"], second[0]["next", prefix, "state"]
        )
