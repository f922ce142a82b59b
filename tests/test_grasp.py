"""Force closure (torchrl_energy.grasp): internal forces squeeze without a net wrench."""

from __future__ import annotations

import pytest
import torch

from torchrl_energy.grasp import (
    distribute_grasp_force,
    grasp_matrix,
    internal_forces,
    load_share,
    net_wrench,
)


def _random_grasp(batch: int, n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return 0.03 * torch.randn(batch, n, 3, generator=g, dtype=torch.float64)


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_internal_forces_have_zero_net_force_and_torque(n):
    pos = _random_grasp(16, n)
    f_star = torch.linspace(0.5, 10.0, 16, dtype=torch.float64)
    f = internal_forces(pos, f_star)
    centre = pos.mean(-2)
    wrench = net_wrench(pos, f, centre)
    assert wrench.abs().max() < 1e-9 * f_star.max()


@pytest.mark.parametrize("n", [2, 3, 4])
def test_mean_normal_force_equals_grasp_force(n):
    pos = _random_grasp(8, n, seed=1)
    f_star = torch.full((8,), 4.0, dtype=torch.float64)
    centre = pos.mean(-2, keepdim=True)
    d = torch.nn.functional.normalize(centre - pos, dim=-1)
    f = internal_forces(pos, f_star)
    mean_normal = (f * d).sum(-1).abs().mean(-1)
    torch.testing.assert_close(mean_normal, f_star)


def test_opposed_pinch_gives_thumb_the_sum_of_the_fingers():
    # thumb on the -x face pushing +x, two fingers on the +x face pushing -x
    pos = torch.tensor([[-0.02, 0.0, 0.0], [0.02, 0.0125, 0.0], [0.02, -0.0125, 0.0]])
    push = torch.tensor([[1.0, 0, 0], [-1.0, 0, 0], [-1.0, 0, 0]])
    f = internal_forces(pos.double(), torch.tensor(2.0).double(), directions=push.double())
    normal = (f * push.double()).sum(-1)
    torch.testing.assert_close(normal, torch.tensor([3.0, 1.5, 1.5]).double())
    torch.testing.assert_close(f.sum(0), torch.zeros(3).double())


def test_no_squeeze_with_fewer_than_two_contacts():
    pos = _random_grasp(1, 3)
    contact = torch.tensor([[True, False, False]])
    f = internal_forces(pos, torch.tensor([5.0], dtype=torch.float64), contact)
    assert torch.count_nonzero(f) == 0


def test_fingers_out_of_contact_get_no_force_and_the_rest_stay_balanced():
    pos = _random_grasp(4, 4, seed=3)
    contact = torch.tensor([[True, True, True, False]] * 4)
    f = internal_forces(pos, torch.full((4,), 3.0, dtype=torch.float64), contact)
    assert torch.all(f[:, 3] == 0)
    centre = pos[:, :3].mean(-2)
    assert net_wrench(pos[:, :3], f[:, :3], centre).abs().max() < 1e-9


def test_load_share_carries_weight_and_inertia_without_torque():
    pos = _random_grasp(5, 3, seed=4)
    mass = torch.tensor([0.1, 0.5, 0.9, 0.5, 0.5], dtype=torch.float64)
    acc = torch.randn(5, 3, dtype=torch.float64)
    f = load_share(pos, mass, acc)
    centre = pos.mean(-2)
    wrench = net_wrench(pos, f, centre)
    expected = mass[:, None] * (acc - torch.tensor([0.0, 0.0, -9.81], dtype=torch.float64))
    torch.testing.assert_close(wrench[:, :3], expected)
    torch.testing.assert_close(wrench[:, 3:], torch.zeros(5, 3, dtype=torch.float64))


def test_distribution_of_a_symmetric_pinch_is_known():
    """Two fingers on opposite faces, a 0.5 kg object accelerated at 1 m/s^2 along +x: each
    finger pushes inward with F* and carries half of m (a - g), the least-norm share."""
    pos = torch.tensor([[-0.02, 0.0, 0.0], [0.02, 0.0, 0.0]], dtype=torch.float64)
    acc = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    mass = torch.tensor(0.5, dtype=torch.float64)
    f = distribute_grasp_force(pos, torch.tensor(2.0, dtype=torch.float64), mass, acc)
    half = 0.5 * 0.5 * torch.tensor([1.0, 0.0, 9.81], dtype=torch.float64)
    squeeze = torch.tensor([[2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(f, squeeze + half)
    # no mass: the squeeze alone; a third finger out of contact: no force, the pinch unchanged
    only = distribute_grasp_force(pos, torch.tensor(2.0, dtype=torch.float64))
    torch.testing.assert_close(only, squeeze)
    three = torch.cat([pos, torch.tensor([[0.0, 0.02, 0.0]], dtype=torch.float64)])
    contact = torch.tensor([True, True, False])
    f3 = distribute_grasp_force(three, torch.tensor(2.0, dtype=torch.float64), mass, acc, contact)
    torch.testing.assert_close(f3, torch.cat([squeeze + half, torch.zeros(1, 3).double()]))
    # given push directions (finger 0's pad tilted 45 degrees): the only squeeze of two points
    # is along the line between them, scaled so the mean normal part along the given directions
    # is F*: a (cos 45 + 1) / 2 = 2 N
    tilt = torch.tensor([[0.5**0.5, 0.0, 0.5**0.5], [-1.0, 0.0, 0.0]], dtype=torch.float64)
    ft = distribute_grasp_force(pos, torch.tensor(2.0, dtype=torch.float64), directions=tilt)
    torch.testing.assert_close(ft, squeeze * 2 / (0.5**0.5 + 1))


def test_grasp_matrix_shape_and_torque_rows():
    pos = torch.tensor([[[0.0, 1.0, 0.0]]])
    g = grasp_matrix(pos, torch.zeros(1, 3))
    assert g.shape == (1, 6, 3)
    force = torch.tensor([1.0, 0.0, 0.0])
    torch.testing.assert_close(g[0] @ force, torch.tensor([1.0, 0, 0, 0, 0, -1.0]))
