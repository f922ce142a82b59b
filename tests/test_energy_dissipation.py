"""The dissipated work P^D (``EnergyAbstraction(dissipation=True)``): analytic cases with exact
answers, NaN handling, the option off changing nothing, specs, online == offline on the sim env
with taxel fingertips (``make_env(taxels=True)``, which emits ``("tactile", "slip_velocity")``),
and the 11-entry energy state through the cost, the world model, the planner and the loop."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from envs.shadow_hand.env import make_env
from torchrl_energy.energy import (
    DISSIPATION_INDEX,
    STATE_SIZE_DISSIPATION,
    combine_dissipation,
    dissipation_rate,
    energy_state,
    state_size,
    summarize_dissipation,
)
from torchrl_energy.models import FourierGaussianModel
from torchrl_energy.models.model_env import EnergyModelEnv
from torchrl_energy.motion import MotionPolicy, NominalMotion
from torchrl_energy.planners import PMPC
from torchrl_energy.transforms import (
    DISSIPATION_CARRY_KEYS,
    DISSIPATION_KEYS,
    ENERGY_KEYS,
    EnergyAbstraction,
    EnergyObserved,
    MassFluctuationCost,
    residual_vector,
)

W, PERIOD = 10, 0.1  # samples per control step at 100 Hz, s
SLIP = ("tactile", "slip_velocity")
OUT = [("energy", k) for k in {**ENERGY_KEYS, **DISSIPATION_KEYS}]


# --- synthetic windows: fingertips pressing on a box that slides past them ---
def drag_trajectory(
    normal,
    mu,
    speed,
    t_len=4,
    direction=(0.0, 0.3, -1.0),
    contact=None,
    slip_sign=None,
    dtype=torch.float64,
):
    """A stored trajectory of ``t_len`` control steps: fingertip i presses with normal force
    ``normal[i]`` (N, along its inward pad normal), and the box slides past every pad at
    ``speed(t)`` m/s along ``direction`` (tangential to the pads, whose normals are along x);
    friction on the box opposes its slip with mu_i F_n,i. ``slip_sign[i]`` flips the slip
    velocity a fingertip reports (the force stays), ``contact`` ``[F]`` masks fingertips."""
    f = len(normal)
    time = torch.arange((t_len + 1) * W, dtype=torch.float64).reshape(t_len + 1, W) / 100.0
    u = torch.tensor(direction, dtype=torch.float64)
    u = u / u.norm()
    assert u[0] == 0  # tangential to every pad (pad normals along x)
    inward = torch.tensor([[1.0 if i % 2 == 0 else -1.0, 0.0, 0.0] for i in range(f)])
    fn = torch.tensor(normal, dtype=torch.float64)[:, None]
    mus = torch.as_tensor(mu, dtype=torch.float64).expand(f)[:, None]
    force = fn * inward.double() - mus * fn * u  # [F, 3]: normal + friction against the slip
    v = speed(time)[..., None, None] * u  # [T+1, W, 1, 3]
    slip = v.expand(t_len + 1, W, f, 3).clone()
    if slip_sign is not None:
        slip = slip * torch.tensor(slip_sign, dtype=torch.float64)[:, None]
    pads = 0.02 * inward.double()
    position = (pads + 0.0 * time[..., None, None]).expand(t_len + 1, W, f, 3)
    touch = torch.ones(t_len + 1, W, f, dtype=torch.bool)
    if contact is not None:
        touch = touch & torch.tensor(contact)
    win = {
        "force": force.expand(t_len + 1, W, f, 3).to(dtype),
        "position": position.to(dtype),
        "contact": touch,
        "time": time.to(dtype),
        "slip_velocity": slip.to(dtype),
    }
    return TensorDict(
        tactile={k: v[:-1] for k, v in win.items()},
        next={
            "tactile": {k: v[1:] for k, v in win.items()},
            "done": torch.zeros(t_len, 1, dtype=torch.bool),
        },
        batch_size=[t_len],
    )


def dissipated(traj, **kwargs):
    return EnergyAbstraction(dissipation=True, **kwargs)(traj)["next", "energy", "dissipated_power"]


def constant(v):
    return lambda t: torch.full_like(t, v)


@pytest.mark.parametrize(
    "normal, mu, speed",
    [((4.0, 4.0), 0.5, 0.01), ((6.0, 3.0, 3.0), 1.0, 0.02), ((2.5, 5.0, 1.5, 7.0), 0.8, 0.003)],
)
def test_a_box_dragged_at_speed_v_dissipates_mu_fn_v_per_fingertip(normal, mu, speed):
    pd = dissipated(drag_trajectory(normal, mu, constant(speed))).squeeze(-1)
    power = sum(mu * fn * speed for fn in normal)  # W
    # every step of 0.1 s, the first one too (it joins the reset window's last sample)
    torch.testing.assert_close(pd, torch.full_like(pd, power * PERIOD), rtol=1e-13, atol=0)
    # and the rate per sample, from the pure function
    traj = drag_trajectory(normal, mu, constant(speed))
    tac = traj["tactile"]
    rate, fault = dissipation_rate(tac["force"], tac["slip_velocity"], tac["contact"])
    torch.testing.assert_close(rate, torch.full_like(rate, power), rtol=1e-14, atol=0)
    assert not fault.any()


def test_the_integral_runs_at_the_sensor_rate_across_windows():
    # v(t) = a t: the dissipated power is linear in time, so the trapezoid rule is exact, and
    # each step's P^D is mu F_n a (t_1^2 - t_0^2) / 2 over [t_0, t_1] = [previous window's last
    # sample, this window's last sample]
    a, normal, mu = 0.05, (3.0, 3.0, 2.0), 0.7
    traj = drag_trajectory(normal, mu, lambda t: a * t, t_len=5)
    pd = dissipated(traj).squeeze(-1)
    t0, t1 = traj["tactile", "time"][:, -1], traj["next", "tactile", "time"][:, -1]
    want = sum(mu * fn for fn in normal) * a * (t1**2 - t0**2) / 2
    torch.testing.assert_close(pd, want, rtol=1e-12, atol=0)


def test_zero_slip_dissipates_exactly_nothing():
    out = EnergyAbstraction(dissipation=True)(drag_trajectory((5.0, 5.0, 5.0), 1.0, constant(0.0)))
    for where in ((), ("next",)):
        pd = out[where + ("energy", "dissipated_power")]
        assert torch.equal(pd, torch.zeros_like(pd))
        assert torch.equal(out[where + ("energy", "state")][..., DISSIPATION_INDEX:], pd)


def test_the_reset_observation_has_no_previous_window_and_dissipates_nothing():
    out = EnergyAbstraction(dissipation=True)(drag_trajectory((4.0, 4.0), 0.5, constant(0.01)))
    root = out["energy", "dissipated_power"].squeeze(-1)
    assert root[0].item() == 0.0  # the first observation starts the episode
    torch.testing.assert_close(root[1:], out["next", "energy", "dissipated_power"][:-1, 0])


def test_the_power_is_signed_friction_work_and_only_the_step_is_clamped():
    normal, mu, v = (4.0, 6.0, 2.0), 0.6, 0.015
    want = dissipated(drag_trajectory(normal, mu, constant(v)))
    assert (want > 0).all()  # friction on the object opposes its slip: -F . v_slip > 0
    # a slip velocity of the other convention (the pad relative to the object) is friction
    # doing positive work on the object: no dissipation, clamped at 0 (not a negative P^D)
    flipped = dissipated(drag_trajectory(normal, mu, constant(v), slip_sign=(-1, -1, -1)))
    assert torch.equal(flipped, torch.zeros_like(flipped))
    # signed per fingertip: the third one's share (2 N of its 12) counts against the others
    mixed = dissipated(drag_trajectory(normal, mu, constant(v), slip_sign=(1, 1, -1)))
    torch.testing.assert_close(mixed, want * (4.0 + 6.0 - 2.0) / 12.0, rtol=1e-13, atol=0)


def test_zero_mean_slip_noise_averages_out_over_the_step():
    # the slip speed alternates v0 +- A sample by sample (A > v0: the sign flips): the trapezoid
    # on the signed power gives the mean speed's friction work exactly, where rectifying each
    # sample would give mu F_n A
    normal, mu, v0, amp = (4.0, 6.0, 2.0), 0.5, 0.002, 0.02

    def alternating(t):
        k = torch.round(t * 100.0)
        return v0 + amp * (1.0 - 2.0 * torch.remainder(k, 2.0))

    pd = dissipated(drag_trajectory(normal, mu, alternating)).squeeze(-1)
    exact = sum(mu * fn * v0 for fn in normal) * PERIOD
    torch.testing.assert_close(pd, torch.full_like(pd, exact), rtol=1e-9, atol=1e-15)
    # a mean slip the other way: no negative dissipation, 0
    neg = dissipated(drag_trajectory(normal, mu, lambda t: alternating(t) - 2 * v0))
    assert torch.equal(neg, torch.zeros_like(neg))


def test_only_the_tangential_force_does_work_on_the_slip():
    # the friction force fixed (mu F_n = 2 N), the normal force tripled: the same P^D
    low = dissipated(drag_trajectory((2.0, 2.0), 1.0, constant(0.01)))
    high = dissipated(drag_trajectory((6.0, 6.0), 1.0 / 3.0, constant(0.01)))
    torch.testing.assert_close(high, low, rtol=1e-14, atol=0)


def test_a_fingertip_out_of_contact_dissipates_nothing():
    normal, mu, v = (4.0, 6.0, 2.0), 0.5, 0.01
    pd = dissipated(drag_trajectory(normal, mu, constant(v), contact=[True, False, True]))
    want = (4.0 + 2.0) * mu * v * PERIOD
    torch.testing.assert_close(pd, torch.full_like(pd, want), rtol=1e-13, atol=0)


def test_float32_observations_give_float32_outputs_computed_in_float64():
    traj32 = drag_trajectory((4.0, 4.0), 0.5, constant(0.01), dtype=torch.float32)
    pd = dissipated(traj32)
    assert pd.dtype == torch.float32
    traj64 = traj32.apply(lambda x: x.double() if x.is_floating_point() else x)
    want = dissipated(traj64).float()
    assert torch.equal(pd, want)


def test_pure_functions_compose_to_the_transform():
    traj = drag_trajectory((4.0, 3.0), 0.5, lambda t: 0.01 + 0.1 * t)
    root, nxt = traj["tactile"], traj["next", "tactile"]

    def summary(tac):
        return summarize_dissipation(
            tac["force"], tac["slip_velocity"], tac["contact"], tac["time"]
        )

    prev, cur = summary(root), summary(nxt)
    pd = combine_dissipation(
        cur, prev.last_rate, prev.last_time, prev.last_timed, torch.ones(4, dtype=torch.bool)
    )
    assert torch.equal(pd, dissipated(traj))
    none = combine_dissipation(
        cur, prev.last_rate, prev.last_time, prev.last_timed, torch.zeros(4, dtype=torch.bool)
    )
    assert torch.equal(none, torch.zeros_like(none))
    x = energy_state(torch.ones(3), torch.ones(4), torch.ones(3), torch.full((1,), 7.0))
    assert x.shape == (STATE_SIZE_DISSIPATION,) and x[DISSIPATION_INDEX] == 7.0
    assert state_size() == 10 and state_size(True) == 11


# --- NaN, missing input, the option off ---
@pytest.mark.parametrize("bad", ["slip", "force", "time"])
def test_a_non_finite_sample_flags_the_step_invalid_with_a_finite_state(bad):
    traj = drag_trajectory((4.0, 4.0, 4.0), 0.5, constant(0.01), t_len=5)
    # make it a valid lift, so that invalidity is the fault's
    lift = EnergyAbstraction(dissipation=True)(_lifting(traj.clone()))
    assert lift["next", "energy", "valid"][1:].all()
    traj = _lifting(traj)
    # the observation after step 2 (next[2], the root entry of step 3), as a rollout stores it
    for where, t in ((("next",), 2), ((), 3)):
        tac = traj[where + ("tactile",)]
        if bad == "slip":
            tac["slip_velocity"][t, 4, 1, 2] = float("nan")
        elif bad == "force":
            tac["force"][t, 4, 1, 2] = float("inf")
        else:
            tac["time"][t, 4] = float("nan")
    out = EnergyAbstraction(dissipation=True)(traj)
    fault = out["next", "energy", "fault"].squeeze(-1)
    valid = out["next", "energy", "valid"].squeeze(-1)
    assert torch.equal(fault, torch.tensor([False, False, True, False, False]))
    assert not valid[2] and not valid[3]  # the faulty step, and the one after it
    assert valid[4]
    for k in OUT:
        for where in ((), ("next",)):
            assert torch.isfinite(out[where + k].float()).all(), where + k
    pd = out["next", "energy", "dissipated_power"].squeeze(-1)
    clean = lift["next", "energy", "dissipated_power"].squeeze(-1)
    assert torch.equal(pd[[0, 1, 4]], clean[[0, 1, 4]])  # the other steps are untouched
    if bad != "time":  # a masked fingertip sample dissipates nothing: less than the clean step
        assert 0 < pd[2] < clean[2]
    else:  # the pairs around the unknown time contribute nothing
        torch.testing.assert_close(pd[2], clean[2] * 8 / 10, rtol=1e-12, atol=0)


def _lifting(traj):
    """The drag trajectory with its contact points lifted at 0.1 m/s and the forces carrying
    0.5 kg, so that its mass estimate is valid (the gate needs a lift)."""
    for where in ((), ("next",)):
        tac = traj[where + ("tactile",)]
        tac["position"] = tac["position"].clone()
        tac["position"][..., 2] = tac["position"][..., 2] + 0.1 * tac["time"][..., None]
        tac["force"] = tac["force"].clone()
        tac["force"][..., 2] = tac["force"][..., 2] + 0.5 * 9.81 / tac["force"].shape[-2]
    return traj


def test_a_missing_slip_velocity_names_the_key_and_the_fix():
    traj = drag_trajectory((4.0, 4.0), 0.5, constant(0.01))
    bare = traj.exclude(SLIP, ("next", *SLIP))
    with pytest.raises(KeyError, match=r"\('tactile', 'slip_velocity'\).*taxel sensor"):
        EnergyAbstraction(dissipation=True)(bare)
    EnergyAbstraction()(bare)  # without the option it is not read
    env = TransformedEnv(make_env(duration=0.5), EnergyAbstraction(dissipation=True))
    with pytest.raises(KeyError, match=r"\('tactile', 'slip_velocity'\).*taxel sensor"):
        env.observation_spec  # noqa: B018 - the spec transform is what raises


def test_with_the_option_every_other_output_is_bit_for_bit_the_same():
    for traj in (
        _lifting(drag_trajectory((4.0, 6.0, 2.0), 0.5, lambda t: 0.01 + t)),
        drag_trajectory((4.0, 4.0), 0.5, constant(0.01), dtype=torch.float32),
    ):
        on = EnergyAbstraction(dissipation=True)(traj.clone())
        off = EnergyAbstraction()(traj.clone())
        for where in ((), ("next",)):
            for name in ENERGY_KEYS:
                a, b = on[where + ("energy", name)], off[where + ("energy", name)]
                if name == "state":
                    assert a.shape[-1] == 11 and b.shape[-1] == 10
                    a = a[..., :10]
                assert torch.equal(a, b), where + (name,)
            assert ("energy", "dissipated_power") not in off.keys(True, True)
            assert ("energy", "carry", "dissipation") not in off.keys(True, True)


def test_energy_observed_dissipates_what_the_fingertips_measure():
    traj = drag_trajectory((4.0, 6.0, 2.0), 0.5, lambda t: 0.01 + t)
    for where in ((), ("next",)):
        c = traj[where + ("tactile", "position")].mean(-2)
        traj[where + ("privileged",)] = {
            "object_trajectory": c,
            "object_orientation": torch.tensor([1.0, 0, 0, 0]).expand(*c.shape[:-2], 4),
        }
    observed = EnergyObserved(dissipation=True)(traj.clone())
    tactile = EnergyAbstraction(dissipation=True)(traj.clone())
    for where in ((), ("next",)):
        k = where + ("energy", "dissipated_power")
        assert torch.equal(observed[k], tactile[k])
        assert observed[where + ("energy", "state")].shape[-1] == 11


# --- in a TorchRL env: specs, online == offline, partial resets ---
def slip_env(duration=1.5, seed=0, dissipation_weight=0.0):
    cost = MassFluctuationCost(effort_weight=0.1, dissipation_weight=dissipation_weight)
    return TransformedEnv(
        make_env(mass=0.9, motion="z_lift", duration=duration, seed=seed, taxels=True),
        Compose(EnergyAbstraction(dissipation=True), cost),
    )


def policy(force=8.0):
    return MotionPolicy(NominalMotion("z_lift"), 0.1, grasp_force=force)


def strip(td):
    return td.exclude("energy", ("next", "energy"), ("next", "reward"))


def offline(td, dissipation_weight=0.0):
    cost = MassFluctuationCost(effort_weight=0.1, dissipation_weight=dissipation_weight)
    return cost(EnergyAbstraction(dissipation=True)(strip(td).clone()))


def assert_same(online, offline_):
    for k in OUT:
        for where in ((), ("next",)):
            a, b = online[where + k], offline_[where + k]
            if a.dtype == torch.bool:
                assert torch.equal(a, b), where + k
            else:
                torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=str(where + k))
    torch.testing.assert_close(online["next", "reward"], offline_["next", "reward"])


def test_specs_declare_the_dissipated_work_and_the_11_entry_state():
    env = slip_env(dissipation_weight=0.5)
    check_env_specs(env)
    spec = env.observation_spec
    assert spec["energy", "state"].shape == (11,)
    assert spec["energy", "dissipated_power"].shape == (1,)
    for name, tail in DISSIPATION_CARRY_KEYS.items():
        carry = spec["energy", "carry", name]
        assert carry.shape == tail
        assert carry.dtype == (torch.bool if name == "dissipation_timed" else torch.float64)
        assert ("energy", "carry", name) in env.full_state_spec.keys(True, True)
    plain = TransformedEnv(make_env(duration=0.5, taxels=True), EnergyAbstraction())
    assert plain.observation_spec["energy", "state"].shape == (10,)
    assert ("energy", "dissipated_power") not in plain.observation_spec.keys(True, True)


def test_online_equals_offline_on_a_multi_episode_collector_batch_and_replay_buffer():
    env = slip_env(duration=1.5, dissipation_weight=0.5)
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
    assert (online["next", "energy", "dissipated_power"][1:] > 0).any()
    assert_same(online, offline(online, dissipation_weight=0.5))

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    rb.extend(strip(online))
    assert_same(online, offline(rb[:], dissipation_weight=0.5))


def test_partial_reset_keeps_the_dissipation_carry_of_the_envs_not_reset():
    def make(seed):
        return lambda: make_env(mass=0.5, duration=3.0, seed=seed, taxels=True)

    env = TransformedEnv(SerialEnv(2, [make(1), make(2)]), EnergyAbstraction(dissipation=True))
    try:
        first = env.rollout(3, policy(6.0))
        td = first[:, -1]["next"].clone()
        td.set("_reset", torch.tensor([[True], [False]]))
        td = env.reset(td)
        assert td["energy", "dissipated_power"][0].item() == 0.0  # env 0: a fresh episode
        torch.testing.assert_close(
            td["energy", "state"][1], first[1, -1]["next", "energy", "state"]
        )
        second = env.rollout(3, policy(6.0), auto_reset=False, tensordict=td)
    finally:
        env.close()
    traj = torch.cat([first[1], second[1]], 0)  # env 1: one episode of 6 steps
    out = EnergyAbstraction(dissipation=True)(strip(traj).clone())
    for name in ("dissipated_power", "state"):
        torch.testing.assert_close(out["next", "energy", name], traj["next", "energy", name])


@pytest.mark.parametrize("force", [3.0, 4.0])
def test_a_sliding_grasp_dissipates_its_friction_times_the_slip_distance(force):
    # 0.9 kg at 3 N slides out of the hand in two steps, at 4 N it creeps 3 mm and holds: the
    # work of friction at its limit, mu x the 3 F* of normal force (force closure: 1.5 F* on the
    # thumb, 0.75 F* on each finger) x the distance slid, is what the taxels' slip velocity
    # integrates to (the pads roll a little as well, so not to the last percent)
    env = TransformedEnv(
        make_env(mass=0.9, motion="z_lift", duration=3.0, seed=0, taxels=True),
        EnergyAbstraction(dissipation=True),
    )
    r = env.rollout(30, policy(force))
    pd = r["next", "energy", "dissipated_power"].sum().item()
    slid = r["next", "privileged", "slip"].max().item() / 1000  # m
    assert slid > 2e-3
    assert pd == pytest.approx(1.0 * 3 * force * slid, rel=0.25)
    firm = TransformedEnv(
        make_env(mass=0.9, motion="z_lift", duration=3.0, seed=0, taxels=True),
        EnergyAbstraction(dissipation=True),
    ).rollout(30, policy(6.0))
    held = firm["next", "energy", "dissipated_power"].squeeze(-1)
    assert len(held) == 30 and pd / len(r) > 10 * held.mean().item()  # per step


def test_a_realistic_sensor_static_hold_dissipates_what_the_ideal_one_does():
    """The 0.9 kg box held still at F* = 8 N: the realistic sensor's slip noise (2 mm/s, in the
    pad's tangent plane) against the 6 N of normal force on each pad would be a friction work
    of ~4 mJ per step if it were rectified or had a normal component; it averages out."""

    def hold(sensor):
        env = TransformedEnv(
            make_env(mass=0.9, seed=0, taxels=True, sensor=sensor, duration=2.0),
            EnergyAbstraction(dissipation=True),
        )
        r = env.rollout(12, lambda td: td.set("action", torch.tensor([0.0] * 6 + [8.0])))
        return r["next", "energy", "dissipated_power"].squeeze(-1)[2:].double() * 1000  # mJ

    ideal, real = hold("ideal"), hold("realistic")
    assert ideal.max() < 0.3  # a static hold: (almost) nothing slides
    assert (real - ideal).mean().abs() < 0.1, (real, ideal)  # mJ per step
    assert (real - ideal).abs().max() < 0.5 and real.max() < 0.6, (real, ideal)


# --- the cost with a dissipation weight ---
def test_cost_with_a_dissipation_weight_adds_its_square_analytically():
    s, w = 0.5, 0.25
    cost = MassFluctuationCost(energy_scale=s, effort_weight=0.1, dissipation_weight=w)
    plain = MassFluctuationCost(energy_scale=s, effort_weight=0.1)
    x = torch.tensor([0.1, 0.2, 0.3, 0.05, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3], dtype=torch.float64)
    x = x.expand(2, 11)
    m = torch.tensor([[2.0], [0.0]], dtype=torch.float64)  # kg; no reference in row 1
    f = torch.full((2, 1), 5.0, dtype=torch.float64)
    got = cost.cost(x, m, f)
    e = 0.6 - 2.0 * 0.06  # J
    effort = 0.1 * 0.5**2
    friction = w * (0.3 / s) ** 2
    want = torch.tensor(
        [[(e / s) ** 2 + effort + friction], [effort + friction]], dtype=torch.float64
    )
    torch.testing.assert_close(got, want, rtol=1e-14, atol=1e-15)
    # weight 0: no dissipation term, on the 10- and the 11-entry state alike
    torch.testing.assert_close(plain.cost(x, m, f), plain.cost(x[:, :10], m, f))
    # P^D enters squared: 0 W costs nothing, and the sign does not matter
    zero = x.clone()
    zero[:, DISSIPATION_INDEX] = 0.0
    torch.testing.assert_close(cost.cost(zero, m, f), plain.cost(zero, m, f), rtol=0, atol=0)
    neg = x.clone()
    neg[:, DISSIPATION_INDEX] = -0.3
    torch.testing.assert_close(cost.cost(neg, m, f), got, rtol=0, atol=0)


def test_expected_cost_with_a_dissipation_weight_is_exact_for_a_gaussian_state():
    s, w = 0.1, 0.7
    cost = MassFluctuationCost(energy_scale=s, effort_weight=0.2, dissipation_weight=w)
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(3, 11, generator=g, dtype=torch.float64)
    a = torch.randn(3, 11, 11, generator=g, dtype=torch.float64)
    cov = a @ a.transpose(-1, -2) / 11
    m = torch.tensor([[0.9], [0.0], [0.4]], dtype=torch.float64)
    f = torch.tensor([[3.0], [6.0], [9.0]], dtype=torch.float64)
    got = cost.expected_cost(mean, cov, m, f)
    # from the sum of squares the planner minimises: sum_j (C_j mu)^2 + C_j Sigma C_j^T
    c, b = cost.terms(m, 11)
    assert c.shape == (3, 2, 11) and torch.equal(b, torch.zeros(3, 2, dtype=torch.float64))
    assert torch.equal(c[:, 0], residual_vector(m, 11))
    mu = (c * mean[:, None]).sum(-1)
    var = torch.einsum("bji,bik,bjk->bj", c, cov, c)
    has = (m > 0).double()
    want = (has * (mu[:, :1] ** 2 + var[:, :1]) + mu[:, 1:] ** 2 + var[:, 1:]) / s**2
    want = want + 0.2 * (f / 10.0) ** 2
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    # a Dirac state: the expectation is the cost
    torch.testing.assert_close(
        cost.expected_cost(mean, torch.zeros_like(cov), m, f), cost.cost(mean, m, f)
    )
    # no weight: the terms are the residual alone, as before
    c0, b0 = MassFluctuationCost().terms(m)
    assert torch.equal(c0, residual_vector(m).unsqueeze(-2)) and b0.shape == (3, 1)


def test_a_dissipation_weight_needs_the_11_entry_state():
    cost = MassFluctuationCost(dissipation_weight=1.0)
    x, m, f = torch.zeros(2, 10), torch.ones(2, 1), torch.ones(2, 1)
    with pytest.raises(ValueError, match="dissipation=True"):
        cost.cost(x, m, f)
    with pytest.raises(ValueError, match="dissipation_weight"):
        MassFluctuationCost(dissipation_weight=-1.0)
    with pytest.raises(ValueError, match="size=9"):
        residual_vector(m, 9)


# --- the 11-entry state through the world model and the planner ---
MOTION = NominalMotion("z_lift")
LOSS = 0.05  # J lost at zero force, decaying with F: both the residual and the friction work


def steady_state(force: torch.Tensor) -> torch.Tensor:
    """A synthetic grasp whose slip costs energy that friction dissipates: 1^T P^A = m P~^R +
    loss(F), P~^R = [0.1, 0, 0, 0], P^D = 2 loss(F), loss(F) = LOSS exp(-F / 2)."""
    x = torch.zeros(*force.shape, 11, dtype=torch.float64)
    loss = LOSS * torch.exp(-force / 2)
    x[..., :3] = ((0.9 * 0.1 + loss) / 3).unsqueeze(-1)
    x[..., 3] = 0.1
    x[..., DISSIPATION_INDEX] = 2 * loss
    return x


@pytest.fixture(scope="module")
def model():
    g = torch.Generator().manual_seed(0)
    n = 600
    x = steady_state(15 * torch.rand(n, generator=g, dtype=torch.float64))
    x = x + 1e-4 * torch.randn(n, 11, generator=g, dtype=torch.float64)
    u = torch.zeros(n, 7, dtype=torch.float64)
    u[:, :6] = MOTION.command(3 * torch.rand(n, generator=g, dtype=torch.float64))
    u[:, 6] = 15 * torch.rand(n, generator=g, dtype=torch.float64)
    xn = steady_state(u[:, 6]) + 1e-4 * torch.randn(n, 11, generator=g, dtype=torch.float64)
    data = TensorDict({"energy": {"state": x}, "action": u, "next": {"energy": {"state": xn}}}, [n])
    mdl = FourierGaussianModel(state_dim=11, num_features=64, seed=0)
    mdl.fit(data, iterations=40)
    with pytest.raises(ValueError, match="state_dim=10"):
        FourierGaussianModel(state_dim=10, num_features=8).fit(data, optimize=False)
    return mdl


def state_td(batch=()):
    x0 = steady_state(torch.full(batch, 8.0, dtype=torch.float64)).float()
    return TensorDict(
        {
            "energy": {"state": x0, "mass_reference": torch.full((*batch, 1), 0.9)},
            "tactile": {"time": torch.zeros(*batch, 10)},
            "action": torch.zeros(*batch, 7),
        },
        batch,
    )


def fixed_weights(model, monkeypatch):
    mean = model._posterior()["mean"]
    monkeypatch.setattr(
        model,
        "sample_weights",
        lambda num, generator=None, dtype=None: mean.expand(num, *mean.shape),
    )


def test_the_model_predicts_the_11_entry_state(model):
    x = state_td((4,))["energy", "state"]
    u = torch.zeros(4, 7)
    u[:, 6] = torch.tensor([1.0, 4.0, 8.0, 12.0])
    mean, epi, ale = model.predict(x, u)
    assert mean.shape == epi.shape == ale.shape == (4, 11)
    assert torch.isfinite(mean).all() and (epi >= 0).all() and (ale > 0).all()
    want = steady_state(u[:, 6].double())[:, DISSIPATION_INDEX]  # 61, 14, 2, 0.2 mJ
    pd = mean[:, DISSIPATION_INDEX]
    assert (pd - want).abs().max() < 0.02 and pd[0] > pd[1] > pd[2]  # falls with the force


def test_particle_rollouts_with_the_dissipation_row_equal_the_models_prediction_chained(model):
    cost = MassFluctuationCost(energy_scale=0.01, effort_weight=1.0, dissipation_weight=0.5)
    planner = PMPC(model, cost, MOTION, particles=5, dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    batch = (2,)
    td = state_td(batch)
    x0 = td["energy", "state"].double()
    m_ref = td["energy", "mass_reference"].double()
    velocity = planner._horizon_inputs(torch.full(batch, 0.3, dtype=torch.float64))
    forces = 15 * torch.rand(*batch, 7, planner.horizon, generator=g, dtype=torch.float64)
    weights = model.sample_weights(5, generator=g)
    got = planner._particle_cost(planner._prepare(x0, m_ref, velocity, weights), forces)
    c, b = planner._terms(m_ref)
    assert c.shape == (2, 2, 11)  # the residual and the dissipation
    x = x0.unsqueeze(-2).expand(*forces.shape[:-1], 11).expand(5, *forces.shape[:-1], 11)
    total = torch.zeros(5, *forces.shape[:-1], dtype=torch.float64)
    for h in range(planner.horizon):
        vel = velocity[..., h, :].unsqueeze(-2).expand(*forces.shape[:-1], 6)
        u = torch.cat([vel, forces[..., h : h + 1]], -1).expand(5, *forces.shape[:-1], 7)
        x = model.predict_with_weights(x, u, weights)
        x = torch.maximum(torch.minimum(x, model.state_max), model.state_min)
        e = (x.unsqueeze(-2) * c.unsqueeze(-3)).sum(-1) - b.unsqueeze(-2)
        total = total + (e * e).sum(-1)
    ale = torch.exp(2 * model.log_noise) * model.out_std**2
    total = total + planner.horizon * ((c**2) * ale).sum((-1, -2)).unsqueeze(-1)
    torch.testing.assert_close(got, total.mean(0) / 0.01**2, rtol=1e-9, atol=1e-9)


def test_the_planner_finds_the_optimum_on_the_11_entry_state(model, monkeypatch):
    fixed_weights(model, monkeypatch)
    best = {}
    for w in (0.0, 4.0):
        cost = MassFluctuationCost(energy_scale=0.01, effort_weight=1.0, dissipation_weight=w)
        planner = PMPC(
            model, cost, MOTION, knots=1, particles=4, iterations=8, candidates=128,
            initial_force=8.0, max_force_change=None,
        )  # fmt: skip
        # brute force over constant forces on the same objective
        grid = torch.linspace(0, 15, 601, dtype=torch.float64)
        td = state_td()
        velocity = planner._horizon_inputs(torch.zeros(()))
        costs = planner.sequence_cost(
            td["energy", "state"], td["energy", "mass_reference"], velocity,
            grid[:, None].expand(-1, planner.horizon), model.sample_weights(4),
        )  # fmt: skip
        best[w] = grid[costs.argmin()].item()
        assert 1.0 < best[w] < 14.0  # interior: friction work falls and effort rises with F
        out = planner(td)
        assert not out["planner", "fallback"].item()
        assert out["action"][6].item() == pytest.approx(best[w], abs=0.3)
    # weighing the friction work asks for more force
    assert best[4.0] > best[0.0] + 0.5


def test_gradient_and_moment_matching_plan_on_the_11_entry_state(model):
    cost = MassFluctuationCost(energy_scale=0.01, effort_weight=1.0, dissipation_weight=1.0)
    planner = PMPC(model, cost, MOTION, method="gradient", particles=4, force_bounds=(1.0, 14.0))
    out = planner(state_td((2,)))
    force = out["action"][:, 6]
    assert ((force >= 1.0) & (force <= 14.0)).all() and not out["planner", "fallback"].any()
    moments = PMPC(model, cost, MOTION, uncertainty="moments", horizon=3)
    td = state_td()
    velocity = moments._horizon_inputs(torch.zeros(()))
    forces = torch.tensor([2.0, 6.0, 10.0])[:, None].expand(3, 3)
    total = moments.sequence_cost(
        td["energy", "state"], td["energy", "mass_reference"], velocity, forces
    )
    assert total.shape == (3,) and torch.isfinite(total).all()


def test_the_imagined_env_rolls_the_11_entry_state(model):
    env = EnergyModelEnv(model, MOTION, MassFluctuationCost(energy_scale=0.5, dissipation_weight=1))
    assert env.observation_spec["energy", "state"].shape == (11,)
    start = env.reset(TensorDict(energy={"mass_reference": torch.ones(1)}))
    assert start["energy", "state"].shape == (11,)
    traj = env.rollout(
        3, policy=lambda td: td.set("action", torch.zeros(1)), auto_reset=False, tensordict=start
    )
    assert traj["next", "energy", "state"].shape == (3, 11)
    assert torch.isfinite(traj["next", "reward"]).all()


# --- the learning loop on the extended state ---
TINY = [
    "task.duration=2.0",
    "loop.trials=2",
    "loop.random_trials=1",
    "model.num_features=32",
    "model.iterations=10",
    "planner.candidates=16",
    "planner.iterations=2",
    "log.rerun=false",
    "log.plots=false",
]


def test_the_loop_learns_and_plans_on_the_11_entry_state(tmp_path):
    from torchrl_energy.config import load_config
    from torchrl_energy.loop import LearningRun

    cfg = load_config(
        TINY + [f"out_dir={tmp_path}", "env=sim_taxels",
                "method.dissipation=true", "method.dissipation_weight=0.5"]
    )  # fmt: skip
    run = LearningRun(cfg, echo=lambda *a: None)
    assert run.model.state_dim == 11
    assert run.env.observation_spec["energy", "state"].shape == (11,)
    metrics = run.run()
    assert [r["policy"] for r in metrics] == ["random", "learned"]
    assert metrics[1]["model_points"] > 0
    assert all(
        math.isfinite(r["dissipated_energy"]) and r["dissipated_energy"] > 0 for r in metrics
    )
    stored = run.buffer[:]
    assert stored["energy", "state"].shape[-1] == 11
    assert stored["next", "energy", "state"].shape[-1] == 11


def test_the_energy_tactile_slip_recipe_selects_the_taxel_env_and_the_11_entry_state(tmp_path):
    """``method=energy_tactile_slip``: Energy-Tactile with P^D in its state and cost, on the taxel
    env unless the command line names another env (which must then send the slip velocity)."""
    from torchrl_energy.config import ConfigError, default_run_name, load_config
    from torchrl_energy.loop import LearningRun

    base = load_config(["method=energy_tactile"])
    cfg = load_config(["method=energy_tactile_slip"])
    assert cfg.env.name == "sim_taxels" and cfg.env.kwargs["taxels"] is True
    assert cfg.method.name == "energy_tactile" and cfg.method.label == "energy_tactile_slip"
    assert cfg.method.dissipation and cfg.method.dissipation_weight == 1.0
    for field in ("energy_scale", "effort_weight", "force_scale"):  # Energy-Tactile's, inherited
        assert getattr(cfg.method, field) == getattr(base.method, field), field
    assert default_run_name(cfg, []) == "zlift_900g_energy_tactile_slip_seed0"
    run = LearningRun(load_config(TINY + [f"out_dir={tmp_path}", "method=energy_tactile_slip"]),
                      echo=lambda *a: None)  # fmt: skip
    assert run.model.state_dim == 11
    plain = load_config(["method=energy_tactile_slip", "env=sim"])  # the command line wins
    assert plain.env.name == "sim"
    with pytest.raises(ConfigError, match=r"method\.dissipation.*taxel sensor"):
        LearningRun(load_config(TINY + [f"out_dir={tmp_path}/b", "method=energy_tactile_slip",
                                        "env=sim"]))  # fmt: skip


def test_the_loop_refuses_dissipation_it_cannot_compute(tmp_path):
    from torchrl_energy.config import ConfigError, load_config
    from torchrl_energy.loop import LearningRun, _comparable, _identity

    with pytest.raises(ConfigError, match=r"method\.dissipation_weight"):
        load_config(["method.dissipation_weight=1.0"])
    with pytest.raises(ConfigError, match=r"method\.dissipation"):
        load_config(["method=object_observed", "method.dissipation=true"])
    with pytest.raises(ConfigError, match=r"method\.dissipation.*taxel sensor"):
        LearningRun(load_config(TINY + [f"out_dir={tmp_path}", "method.dissipation=true"]))
    assert not any(tmp_path.iterdir())  # nothing on disk touched
    # a checkpoint written before these fields existed still resumes under their defaults
    old = _identity(load_config(TINY))
    for name in ("dissipation", "dissipation_weight"):
        old["method"].pop(name)
    assert _comparable(old) == _comparable(_identity(load_config(TINY)))
