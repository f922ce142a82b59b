"""Baseline policies: FixedForce and Feedback-Ctrl (guarded proportional law)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential

from torchrl_energy.baselines import FeedbackCtrl, FixedForce
from torchrl_energy.motion import MotionPolicy, NominalMotion


def energy_td(mass, reference, valid):
    n = len(mass)
    return TensorDict(
        {
            "energy": {
                "mass": torch.tensor(mass).unsqueeze(-1),
                "mass_reference": torch.tensor(reference).unsqueeze(-1),
                "valid": torch.tensor(valid).unsqueeze(-1),
            },
            "tactile": {"time": torch.zeros(n, 10)},
        },
        batch_size=[n],
    )


def test_feedback_law_is_guarded_and_clipped():
    policy = TensorDictSequential(
        MotionPolicy(NominalMotion("z_lift"), grasp_force=0.0),
        FeedbackCtrl(base_force=4.0, gain=10.0, max_deviation=0.5, max_force=8.0),
    )
    td = energy_td(
        mass=[0.9, 1.08, 0.5, 0.0, 3.0],
        reference=[0.9, 0.9, 0.9, 0.0, 0.9],
        valid=[True, True, False, True, True],
    )
    force = policy(td)["action"][:, 6]
    # exact estimate -> F0; 20% off -> F0 + 2 N; invalid or no reference -> F0; capped deviation
    torch.testing.assert_close(force, torch.tensor([4.0, 6.0, 4.0, 4.0, 8.0]))
    assert td["action"].shape == (5, 7)


def test_fixed_force_overwrites_the_planner_slot_only():
    policy = TensorDictSequential(
        MotionPolicy(NominalMotion("xz_circle"), grasp_force=1.0), FixedForce(6.5)
    )
    td = energy_td([0.9], [0.9], [True])
    td["tactile", "time"] = torch.full((1, 10), 1.0)
    out = policy(td)["action"][0]
    assert out[6].item() == 6.5
    expected = NominalMotion("xz_circle").command(torch.tensor([1.1], dtype=torch.float64))[0]
    torch.testing.assert_close(out[:6], expected.float())


def test_bad_parameters_are_rejected_by_name():
    with pytest.raises(ValueError, match="FeedbackCtrl.gain"):
        FeedbackCtrl(4.0, -1.0)
    with pytest.raises(ValueError, match="FixedForce.force"):
        FixedForce(float("nan"))
    with pytest.raises(ValueError, match="grasp_force"):
        MotionPolicy(NominalMotion("z_lift"), grasp_force=-1.0)
