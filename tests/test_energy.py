"""Energy abstraction (torchrl_energy.energy): analytic cases with exact answers."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_energy.energy import (
    EnergyConfig,
    combine,
    fit_centroid,
    frame_orientation,
    lstsq_few_columns,
    quaternion_to_rotation_vector,
    rotation_matrix_to_vector,
    summarize_window,
)

G = 9.81
OFFSETS = torch.tensor(
    [[-0.02, 0.0, 0.0], [0.02, 0.0125, 0.0], [0.02, -0.0125, 0.0]], dtype=torch.float64
)


def rigid_grasp(centre, accel, mass, squeeze=5.0):
    """Fingertips fixed on a rigid object: contact points C(t) + r_f, forces on the object
    summing to m (a + g_up) plus internal squeeze forces that cancel."""
    f = OFFSETS.shape[0]
    pos = centre[:, None, :] + OFFSETS.to(centre)
    g_up = torch.tensor([0.0, 0.0, G], dtype=centre.dtype)
    share = mass * (accel + g_up) / f
    inward = -OFFSETS / OFFSETS.norm(dim=-1, keepdim=True)
    internal = squeeze * inward - (squeeze * inward).mean(0)  # sums to zero
    force = share[:, None, :] + internal.to(centre)
    return force, pos


def step(cur, prev, cfg):
    """Powers, m~ and validity of window ``cur`` following window ``prev``."""
    return combine(
        cur,
        prev.last_force,
        prev.last_position,
        prev.last_contact,
        prev.retained,
        prev.steady,
        torch.tensor(True),
        cfg,
    )


def run_windows(times, centre_fn, accel_fn, mass, window, cfg):
    """Split a trajectory into windows; return per-step (m~, valid)."""
    masses, valids = [], []
    prev = None
    for k in range(0, len(times) - window + 1, window):
        t = times[k : k + window]
        force, pos = rigid_grasp(centre_fn(t), accel_fn(t), mass)
        contact = torch.ones(window, OFFSETS.shape[0], dtype=torch.bool)
        cur = summarize_window(force, pos, contact, t, cfg)
        if prev is not None:
            _, _, m, v = step(cur, prev, cfg)
            masses.append(m.item())
            valids.append(v.item())
        prev = cur
    return torch.tensor(masses, dtype=torch.float64), torch.tensor(valids)


def test_constant_velocity_lift_gives_the_exact_mass():
    times = torch.arange(0, 1.0, 0.01, dtype=torch.float64)
    v = 0.3

    def centre(t):
        return torch.stack([0 * t, 0 * t, v * t], -1)

    def accel(t):
        return torch.zeros(len(t), 3, dtype=torch.float64)

    m, valid = run_windows(times, centre, accel, 0.7, 10, EnergyConfig())
    assert valid.all()
    torch.testing.assert_close(m, torch.full_like(m, 0.7), rtol=1e-9, atol=0)


def test_constant_acceleration_gives_the_exact_mass():
    times = torch.arange(0, 1.0, 0.01, dtype=torch.float64)
    a = torch.tensor([1.0, 0.0, 2.0], dtype=torch.float64)

    def centre(t):
        return (
            0.5 * a * t[:, None] ** 2
            + torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64) * t[:, None]
        )

    def accel(t):
        return a.expand(len(t), 3)

    m, valid = run_windows(times, centre, accel, 0.5, 10, EnergyConfig())
    assert valid.all()
    torch.testing.assert_close(m, torch.full_like(m, 0.5), rtol=1e-9, atol=0)


def test_sinusoidal_lift_converges_to_the_exact_mass_at_second_order():
    amp, omega, mass = 0.04, 2 * math.pi / 0.8, 0.9

    def centre(t):
        return torch.stack([0 * t, 0 * t, amp * (1 - torch.cos(omega * t))], -1)

    def accel(t):
        return torch.stack([0 * t, 0 * t, amp * omega**2 * torch.cos(omega * t)], -1)

    errors = {}
    for rate in (1000, 20000):
        times = torch.arange(0, 1.6, 1.0 / rate, dtype=torch.float64)
        window = rate // 10
        cfg = EnergyConfig(velocity_samples=3)
        m, valid = run_windows(times, centre, accel, mass, window, cfg)
        assert valid.sum() >= 0.6 * len(valid)
        errors[rate] = ((m[valid] - mass).abs() / mass).max().item()
    assert errors[20000] < 1e-6
    assert errors[1000] / errors[20000] > 100  # (20x the rate)^2 = 400 at second order


def test_slipping_grasp_gives_a_biased_fluctuating_estimate():
    """Fingers lift on a sinusoid, but friction caps the vertical force: the object lags."""
    amp, omega, mass, cap = 0.04, 2 * math.pi / 0.8, 0.9, 0.8 * 0.9 * G
    times = torch.arange(0, 2.4, 0.01, dtype=torch.float64)
    window = 10
    cfg = EnergyConfig()
    masses, prev = [], None
    for k in range(0, len(times) - window + 1, window):
        t = times[k : k + window]
        hand = torch.stack([0 * t, 0 * t, amp * (1 - torch.cos(omega * t))], -1)
        need = mass * (G + amp * omega**2 * torch.cos(omega * t))
        fz = torch.minimum(need, torch.full_like(need, cap))  # sliding friction at the cap
        force = torch.zeros(window, 3, 3, dtype=torch.float64)
        force[..., 2] = fz[:, None] / 3
        pos = hand[:, None, :] + OFFSETS.double()
        contact = torch.ones(window, 3, dtype=torch.bool)
        cur = summarize_window(force, pos, contact, t, cfg)
        if prev is not None:
            _, _, m, v = step(cur, prev, cfg)
            if v.item():
                masses.append(m.item())
        prev = cur
    m = torch.tensor(masses)
    assert len(m) > 5
    assert (m - mass).abs().median() > 0.1 * mass  # biased
    assert m.std() > 0.1 * mass  # fluctuating


def test_nan_sample_is_masked_flagged_and_never_reaches_the_state():
    times = torch.arange(0, 0.1, 0.01, dtype=torch.float64)
    centre = torch.stack([0 * times, 0 * times, 0.3 * times], -1)
    force, pos = rigid_grasp(centre, torch.zeros(10, 3, dtype=torch.float64), 0.5)
    force[3, 1, 2] = float("nan")
    pos[5, 0, 0] = float("inf")
    s = summarize_window(force, pos, torch.ones(10, 3, dtype=torch.bool), times, EnergyConfig())
    assert s.fault.item() and not s.steady.item()
    for value in (s.inner_work, s.retained, s.orientation, s.last_force):
        assert torch.isfinite(value).all()


def test_no_contact_and_still_object_are_invalid_not_nan():
    cfg = EnergyConfig()
    times = torch.arange(0, 0.1, 0.01, dtype=torch.float64)
    still = torch.zeros(10, 3, dtype=torch.float64)
    force, pos = rigid_grasp(still, torch.zeros(10, 3, dtype=torch.float64), 0.5)
    for contact in (torch.ones(10, 3, dtype=torch.bool), torch.zeros(10, 3, dtype=torch.bool)):
        s = summarize_window(force, pos, contact, times, cfg)
        pa, pr, m, v = step(s, s, cfg)
        assert not v.item() and m.item() == 0.0
        assert torch.isfinite(pa).all() and torch.isfinite(pr).all()


def test_frame_orientation_follows_a_rotated_grasp():
    angle = 0.3
    c, s = math.cos(angle), math.sin(angle)
    ry = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)
    base = frame_orientation(OFFSETS.double())
    turned = frame_orientation(OFFSETS.double() @ ry.T)
    torch.testing.assert_close(base, torch.zeros(3, dtype=torch.float64), atol=1e-12, rtol=0)
    torch.testing.assert_close(turned, torch.tensor([0, angle, 0], dtype=torch.float64))
    torch.testing.assert_close(rotation_matrix_to_vector(ry), turned)
    q = torch.tensor([math.cos(angle / 2), 0, math.sin(angle / 2), 0], dtype=torch.float64)
    torch.testing.assert_close(quaternion_to_rotation_vector(q), turned)


def test_config_rejects_bad_values_by_name():
    with pytest.raises(ValueError, match="EnergyConfig.velocity_order"):
        EnergyConfig(velocity_order=3)
    with pytest.raises(ValueError, match="EnergyConfig.velocity_samples"):
        EnergyConfig(velocity_samples=2)
    with pytest.raises(ValueError, match="EnergyConfig.gate"):
        EnergyConfig(gate=-1)


def _at_offset(x: torch.Tensor, offset: int) -> torch.Tensor:
    """A copy of ``x`` that starts ``offset`` elements into a fresh buffer (another alignment)."""
    buf = torch.zeros(offset + x.numel(), dtype=x.dtype)
    out = buf[offset:].view(x.shape)
    out.copy_(x)
    return out


def test_centroid_fit_is_bitwise_independent_of_where_its_inputs_lie_in_memory():
    # torch.linalg.lstsq (LAPACK) changed the last bits with the operands' alignment, which made
    # learning runs (and resumed runs) diverge; the fit must give the same bits at every offset
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0.0, 0.09, 10, dtype=torch.float64).expand(2, 10).clone()
    c = torch.randn(2, 10, 3, generator=g, dtype=torch.float64)
    ref = fit_centroid(t, c)
    for offset in range(1, 40):
        got = fit_centroid(_at_offset(t, offset), _at_offset(c, offset))
        assert torch.equal(got[0], ref[0]) and torch.equal(got[1], ref[1]), offset
    # and it is the least-squares solution: exact on a quadratic, equal to LAPACK's elsewhere
    quad = 0.3 + 2.0 * t[..., None] - 5.0 * t[..., None] ** 2
    value, rate = fit_centroid(t, quad.expand(2, 10, 3))
    assert torch.allclose(value, quad[:, -1].expand(2, 3), atol=1e-13)
    assert torch.allclose(rate, (2.0 - 10.0 * t[:, -1:]).expand(2, 3), atol=1e-12)
    v = torch.randn(30, 12, 4, generator=g, dtype=torch.float64)
    y = torch.randn(30, 12, 3, generator=g, dtype=torch.float64)
    assert torch.allclose(lstsq_few_columns(v, y), torch.linalg.lstsq(v, y).solution, atol=1e-12)
    v[..., 3] = 2.0 * v[..., 0] + v[..., 1]  # rank deficient: a minimum-residual solution
    best = torch.linalg.lstsq(v, y, driver="gelsd").solution
    residual = (v @ lstsq_few_columns(v, y) - y).norm(dim=(-2, -1))
    assert torch.allclose(residual, (v @ best - y).norm(dim=(-2, -1)), atol=1e-12)


def _lift_window(times, fingers=3):
    centre = torch.stack([0 * times, 0 * times, 0.3 * times], -1)
    force, pos = rigid_grasp(centre, torch.zeros(len(times), 3, dtype=torch.float64), 0.5)
    contact = torch.ones(len(times), 3, dtype=torch.bool)
    return force[:, :fingers], pos[:, :fingers], contact[:, :fingers]


def _assert_flagged_and_finite(prev, cur, nxt, cfg):
    assert cur.fault.item() and not cur.steady.item()
    for value in (cur.inner_work, cur.retained, cur.orientation, cur.last_force):
        assert torch.isfinite(value).all()
    for a, b in ((prev, cur), (cur, nxt)):  # the faulty step, and the one after it
        pa, pr, m, v = step(b, a, cfg)
        assert not v.item() and m.item() == 0.0
        assert torch.isfinite(pa).all() and torch.isfinite(pr).all()


@pytest.mark.parametrize("where", [0, 4, 9])
def test_nan_sample_time_is_flagged_invalid_and_never_reaches_the_state(where):
    # a NaN time made the centroid fit, hence E~^R and the energy state, NaN with fault=False
    cfg = EnergyConfig()
    times = torch.arange(0, 0.3, 0.01, dtype=torch.float64).reshape(3, 10)
    windows = [_lift_window(t) for t in times]
    bad = times[1].clone()
    bad[where] = float("nan")
    prev, cur, nxt = (
        summarize_window(*windows[0], times[0], cfg),
        summarize_window(*windows[1], bad, cfg),
        summarize_window(*windows[2], times[2], cfg),
    )
    _assert_flagged_and_finite(prev, cur, nxt, cfg)
    # the same windows with a good time are valid: the flag is the time's, nothing else
    good = summarize_window(*windows[1], times[1], cfg)
    assert not good.fault.item() and step(good, prev, cfg)[3].item()


def test_single_fingertip_is_flagged_invalid_with_a_finite_state():
    # one fingertip has no grasp frame: Theta was the mean of no fingertips (NaN), fault=False
    cfg = EnergyConfig(min_contacts=1)  # even where one contact would be enough for validity
    times = torch.arange(0, 0.3, 0.01, dtype=torch.float64).reshape(3, 10)
    prev, cur, nxt = (summarize_window(*_lift_window(t, fingers=1), t, cfg) for t in times)
    _assert_flagged_and_finite(prev, cur, nxt, cfg)
    assert torch.equal(cur.orientation, torch.zeros(3, dtype=torch.float64))
    # with Theta given (the Energy-Observed path: one summed "fingertip") nothing is flagged
    given = summarize_window(
        *_lift_window(times[1], fingers=1), times[1], cfg, orientation=torch.zeros(3).double()
    )
    assert not given.fault.item() and given.steady.item()


def test_non_finite_given_orientation_is_flagged_and_zeroed():
    cfg = EnergyConfig()
    t = torch.arange(0, 0.1, 0.01, dtype=torch.float64)
    theta = torch.tensor([0.1, float("nan"), 0.0], dtype=torch.float64)
    s = summarize_window(*_lift_window(t), t, cfg, orientation=theta)
    assert s.fault.item() and not s.steady.item()
    assert torch.equal(s.orientation, torch.zeros(3, dtype=torch.float64))


def _reference_fit(time, c, order=2, samples=None):
    """fit_centroid as it was: lstsq_few_columns on the stacked powers [1, s, s^2]."""
    n = time.shape[-1] if samples is None else min(samples, time.shape[-1])
    t = time[..., -n:]
    scale = (t[..., -1:] - t[..., :1]).clamp_min(1e-9)
    s = (t - t[..., -1:]) / scale
    coef = lstsq_few_columns(torch.stack([s**i for i in range(order + 1)], -1), c[..., -n:, :])
    return coef[..., 0, :], coef[..., 1, :] / scale


def _reference_frame(position, opposing=0):
    """frame_orientation as it was: a gather of the other fingertips, the skew entry by entry."""
    others = [i for i in range(position.shape[-2]) if i != opposing]
    x = position[..., others, :].mean(-2) - position[..., opposing, :]
    x = x / x.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    if len(others) >= 2:
        row = position[..., others[0], :] - position[..., others[-1], :]
    else:
        up = torch.zeros_like(x)
        up[..., 2] = 1.0
        row = torch.linalg.cross(up, x)
    y = row - (row * x).sum(-1, keepdim=True) * x
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    r = torch.stack([x, y, torch.linalg.cross(x, y)], -1)
    skew = torch.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1
    )
    sin2 = skew.norm(dim=-1, keepdim=True)
    cos = ((r.diagonal(dim1=-2, dim2=-1).sum(-1, keepdim=True) - 1) / 2).clamp(-1.0, 1.0)
    angle = torch.atan2(sin2 / 2, cos)
    factor = torch.where(sin2 > 1e-8, angle / sin2.clamp_min(1e-12), torch.full_like(angle, 0.5))
    return skew * factor


def _reference_summary(force, position, contact, time, cfg, orientation=None):
    """summarize_window as it was: every window through the masks, the fit and frame above."""
    from torchrl_energy.energy import applied_work, centroid, sanitize, sanitize_time

    force, position, contact, fault = sanitize(force, position, contact)
    time, time_fault = sanitize_time(time)
    fault = fault | time_fault
    if orientation is None and position.shape[-2] < 2:
        orientation = torch.zeros_like(position[..., -1, 0, :])
        fault = fault | torch.ones_like(fault)
    elif orientation is None:
        orientation = _reference_frame(position[..., -1, :, :], cfg.opposing)
    else:
        finite = torch.isfinite(orientation).all(-1)
        orientation = torch.where(finite.unsqueeze(-1), orientation, torch.zeros_like(orientation))
        fault = fault | ~finite
    c_end, c_dot = _reference_fit(
        time, centroid(position, contact), cfg.velocity_order, cfg.velocity_samples
    )
    same = (contact == contact[..., :1, :]).all(-1).all(-1)
    steady = same & (contact[..., 0, :].sum(-1) >= cfg.min_contacts) & ~fault
    return dict(
        inner_work=applied_work(force, position, contact),
        first_force=force[..., 0, :, :], first_position=position[..., 0, :, :],
        first_contact=contact[..., 0, :], last_force=force[..., -1, :, :],
        last_position=position[..., -1, :, :], last_contact=contact[..., -1, :],
        retained=torch.cat([cfg.gravity * c_end[..., 2:3], 0.5 * c_dot * c_dot], -1),
        steady=steady, fault=fault, orientation=orientation,
    )  # fmt: skip


def _assert_bitwise(summary, reference, what):
    for name, want in reference.items():
        got = getattr(summary, name)
        assert got.dtype == want.dtype and got.shape == want.shape, (what, name)
        if want.dtype == torch.float64:  # the bits, signed zeros included
            got, want = got.contiguous().view(torch.int64), want.contiguous().view(torch.int64)
        assert torch.equal(got, want), (what, name)


def test_summarize_window_gives_the_bits_of_the_reference_on_random_windows():
    # the fit without the column of ones, the frame without the gather, and the masks skipped
    # for a clean window change no bit: batched or not, faulty or not, any fit and finger count
    g = torch.Generator().manual_seed(0)
    for k in range(240):
        batch = [(), (5,), (2, 3)][k % 3]
        w, f, order = [3, 5, 10, 17][k % 4], [1, 2, 3, 4, 5][k % 5], 1 + k % 2
        cfg = EnergyConfig(
            velocity_order=order, velocity_samples=[None, order + 1, w][k % 3],
            opposing=[0, f - 1, min(1, f - 1)][(k // 5) % 3], min_contacts=1 + k % 2,
        )  # fmt: skip
        force = 5 * torch.randn(*batch, w, f, 3, generator=g, dtype=torch.float64)
        pos = 0.03 * torch.randn(*batch, w, f, 3, generator=g, dtype=torch.float64)
        contact = torch.rand(*batch, w, f, generator=g) > 0.2
        time = 0.1 * torch.rand(*batch, w, generator=g, dtype=torch.float64).sort(-1).values + k
        if k % 7 == 0:
            time[...] = 1.0  # no time span: a rank-deficient fit
        if k % 13 == 0:
            force.view(-1)[k % force.numel()] = float("nan")
        if k % 17 == 0:
            time.view(-1)[0] = float("inf")
        theta = torch.randn(*batch, 3, generator=g, dtype=torch.float64) if k % 4 == 3 else None
        if theta is not None and k % 8 == 7:
            theta.view(-1)[0] = float("nan")
        _assert_bitwise(
            summarize_window(force, pos, contact, time, cfg, theta),
            _reference_summary(force, pos, contact, time, cfg, theta),
            k,
        )


def test_summarize_window_gives_the_bits_of_the_reference_on_simulated_windows():
    from envs.shadow_hand.env import make_env
    from torchrl_energy.motion import MotionPolicy, NominalMotion

    env = make_env(mass=0.9, motion="z_lift", duration=1.5, seed=0)
    traj = env.rollout(15, MotionPolicy(NominalMotion("z_lift"), 0.1, grasp_force=8.0))
    tactile = traj["next", "tactile"]
    windows = [tactile[k] for k in ("force", "position", "contact", "time")]
    windows = [x if x.dtype == torch.bool else x.double() for x in windows]
    for cfg in (EnergyConfig(), EnergyConfig(velocity_order=1), EnergyConfig(velocity_samples=3)):
        _assert_bitwise(summarize_window(*windows, cfg), _reference_summary(*windows, cfg), cfg)
        for t in range(traj.shape[0]):  # one step at a time, as online
            one = [x[t] for x in windows]
            _assert_bitwise(summarize_window(*one, cfg), _reference_summary(*one, cfg), (cfg, t))
