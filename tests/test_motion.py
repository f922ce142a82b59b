"""Nominal motions (torchrl_energy.motion): periodic, from rest, derivatives consistent."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_energy.motion import MOTIONS, NominalMotion


@pytest.mark.parametrize("kind", MOTIONS)
def test_motion_starts_at_rest_at_the_origin(kind):
    st = NominalMotion(kind).state(torch.tensor([0.0]))
    assert st.position.abs().max() < 1e-12
    assert st.velocity.abs().max() < 1e-12
    assert st.angular_velocity.abs().max() < 1e-12


@pytest.mark.parametrize("kind", MOTIONS)
def test_motion_is_periodic_and_returns_to_start(kind):
    mo = NominalMotion(kind, period=0.8, ramp=0.8)
    # after the ramp phi = omega (t - ramp / 2): phi = 2 pi k at t = ramp / 2 + k T
    t_start = torch.tensor([mo.ramp / 2 + k * mo.period for k in range(2, 30)], dtype=torch.float64)
    st = mo.state(t_start)
    assert st.position.abs().max() < 1e-9
    assert st.rotation.abs().max() < 1e-9
    t = torch.linspace(mo.ramp, 25.0, 500, dtype=torch.float64)
    a, b = mo.state(t), mo.state(t + mo.period)
    torch.testing.assert_close(a.position, b.position, atol=1e-9, rtol=0)
    torch.testing.assert_close(a.velocity, b.velocity, atol=1e-9, rtol=0)


@pytest.mark.parametrize("kind", MOTIONS)
def test_velocity_and_acceleration_are_the_derivatives(kind):
    mo = NominalMotion(kind)
    t = torch.linspace(0.01, 5.0, 400, dtype=torch.float64)
    h = 1e-5
    lo, mid, hi = mo.state(t - h), mo.state(t), mo.state(t + h)
    torch.testing.assert_close(
        (hi.position - lo.position) / (2 * h), mid.velocity, atol=1e-6, rtol=0
    )
    torch.testing.assert_close(
        (hi.velocity - lo.velocity) / (2 * h), mid.acceleration, atol=1e-4, rtol=0
    )
    torch.testing.assert_close(
        (hi.rotation - lo.rotation) / (2 * h), mid.angular_velocity, atol=1e-6, rtol=0
    )


@pytest.mark.parametrize("kind", MOTIONS)
def test_default_motions_peak_acceleration_is_a_omega_squared(kind):
    """After the ramp phi = omega t: |C''| peaks at A omega^2 (Z-lift, and constant on the XZ
    circle); Y-rotate's arc of lever r about the pivot peaks at r A omega^2 (theta'' = A omega^2
    where theta' = 0). The module docstring's 2.47, 3.22 and 1.35 m/s^2."""
    mo = NominalMotion(kind)
    peak = mo.amplitude * (2 * math.pi / mo.period) ** 2
    if kind == "y_rotate":
        peak *= math.hypot(mo.pivot[0], mo.pivot[2])
    assert mo.peak_acceleration() == pytest.approx(peak, rel=1e-5)


def test_y_rotate_moves_the_centroid_on_an_arc_about_the_pivot():
    mo = NominalMotion("y_rotate", pivot=(-0.06, 0.0, 0.09))
    t = torch.linspace(0, 10, 200, dtype=torch.float64)
    pos = mo.state(t).position
    lever = pos - torch.tensor([-0.06, 0.0, 0.09], dtype=torch.float64)
    radius = math.hypot(0.06, 0.09)
    torch.testing.assert_close(lever.norm(dim=-1), torch.full((200,), radius, dtype=torch.float64))


def test_phase_after_the_ramp_alone_equals_it_beside_ramp_times():
    """Times all past the ramp take a shorter path: bit for bit what they get in a batch that
    also holds times inside the ramp."""
    mo = NominalMotion("xz_circle")
    late = torch.linspace(mo.ramp, 30.0, 400, dtype=torch.float64)
    mixed = torch.cat([torch.linspace(0.0, 0.99 * mo.ramp, 50, dtype=torch.float64), late])
    for alone, beside in zip(mo.phase(late), mo.phase(mixed), strict=True):
        assert torch.equal(alone, beside[50:])


@pytest.mark.parametrize("kind", [*MOTIONS, "mixed"])
def test_command_is_velocity_then_angular_velocity(kind):
    """``command``'s velocity-only arithmetic is ``state``'s, bit for bit (in and after the ramp,
    at any batch shape)."""
    mo = NominalMotion(kind)
    t = torch.linspace(0.0, 12.0, 241, dtype=torch.float64).reshape(-1, 1, 1)
    st = mo.state(t)
    u = mo.command(t)
    assert u.shape == (241, 1, 1, 6)
    assert torch.equal(u, torch.cat([st.velocity, st.angular_velocity], -1))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"kind": "spin"}, "motion.kind"),
        ({"period": 0}, "motion.period"),
        ({"ramp": -1}, "motion.ramp"),
    ],
)
def test_bad_parameters_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        NominalMotion(**kwargs)
