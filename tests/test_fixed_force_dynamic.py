"""The dynamic tier's fixed-force analysis (benchmarks/fixed_force.py --tier dynamic) on synthetic
trials, and the tier's recipes: they load and stay within the env's action bounds."""

from __future__ import annotations

import os
import sys

import pytest
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "benchmarks"))

import fixed_force  # noqa: E402


def _trial(force, held, duration, slip, residual):
    return {
        "force": force, "held": held, "grasp_duration": duration, "duration": 25.0,
        "max_slip_mm": slip, "final_slip_mm": slip, "spread": 0.01, "bias": 0.0,
        "valid_steps": len(residual), "residual": residual,
        "has_reference": [1] * len(residual), "control_period": 0.1,
    }  # fmt: skip


def test_analysis_band_least_hold_lead_and_best_fixed_force():
    quiet = [0.01] * 250
    # pair a: lost at once at 1-2 N, lost after 10 s at 3 N with the residual up for its last
    # 1 s, held with slip at 4 N, clean from 5 N
    lost = [0.01] * 90 + [1.0] * 10
    a = [_trial(1.0, False, 0.2, 11, [0.01] * 2), _trial(2.0, False, 0.3, 11, [0.01] * 3),
         _trial(3.0, False, 10.0, 10.5, lost), _trial(4.0, True, 25.0, 3.0, quiet),
         _trial(5.0, True, 25.0, 0.5, quiet), _trial(6.0, True, 25.0, 0.4, quiet),
         _trial(15.0, True, 25.0, 0.3, quiet)]  # fmt: skip
    # pair b: needs 12 N; 11 N lost at 8 s with no warning
    b = [_trial(f, False, 0.5, 11, [0.01] * 5) for f in range(1, 11)]
    b += [_trial(11.0, False, 8.0, 10.2, [0.01] * 80), _trial(12.0, True, 25.0, 1.0, quiet),
          _trial(13.0, True, 25.0, 0.5, quiet), _trial(15.0, True, 25.0, 0.4, quiet)]  # fmt: skip
    res = fixed_force.dynamic_analysis({"a": a, "b": [dict(t, force=float(t["force"])) for t in b]})
    pa, pb = res["pairs"]
    assert pa["least_hold_force"] == 4.0 and pa["greatest_failed_below"] == 3.0
    assert pa["band"] == [3.0, 4.0] and pa["band_width"] == 1.0
    # the first step above the threshold ends at 9.1 s, 0.9 s before the loss
    assert pa["lead_times"] == [0.9] and pa["lead_detail"][0]["final_run"] == 0.9
    assert pb["least_hold_force"] == 12.0 and pb["band"] == [11.0] and pb["band_width"] == 0.0
    assert pb["lead_times"] == [0.0]
    assert res["least_hold_span"] == 3.0
    # 12 N holds both (a counts as held above its clear hold at 5-6 N); no lower force does
    assert res["best_fixed_force"] == 12.0 and res["best_fixed_failed_pairs"] == []
    assert res["best_fixed_over_2x_pairs"] == ["a"]
    assert res["lead_share_0p5s"] == 0.5 and res["final_run_share_0p5s"] == 0.5


def test_slip_analysis_compares_the_two_signals():
    """The lead-time rule per signal: the dissipation rises 2 s before the loss while the energy
    residual stays at its held level; a taxel trial is compared with the contact-sensor one."""
    quiet = [0.01] * 250

    def trial(force, held, duration, residual, dissipation):
        return dict(_trial(force, held, duration, 1.0, residual), dissipation=dissipation)

    lost = trial(3.0, False, 12.0, [0.01] * 120, [0.001] * 100 + [0.5] * 20)
    held = trial(4.0, True, 25.0, quiet, [0.001] * 250)
    contact = {"a": [_trial(3.0, False, 12.0, 10, [0.01] * 120),
                     _trial(4.0, True, 24.9, 1.0, quiet)]}  # fmt: skip
    res = fixed_force.slip_analysis({"a": [lost, held]}, contact)
    p = res["pairs"][0]
    assert p["dissipation"]["lead_times"] == [1.9] and p["energy"]["lead_times"] == [0.0]
    assert res["lead_share_0p5s_dissipation"] == 1.0 and res["lead_share_0p5s_energy"] == 0.0
    assert res["false_alarms_dissipation"] == [0, 1] and res["lost_trials"] == 1
    assert res["same_physics"] == [1, 2]  # the held trial's duration differs: flagged


@pytest.mark.parametrize("task", fixed_force.dynamic_tasks())
def test_tier_recipe_within_action_bounds(task):
    from envs.shadow_hand.env import MAX_ANGULAR_VELOCITY, MAX_LINEAR_VELOCITY
    from torchrl_energy.config import load_config

    cfg = load_config([f"task={task}"])
    motion = cfg.task.motion.build()
    u = motion.command(torch.arange(1, 601, dtype=torch.float64) * cfg.task.control_period)
    assert u[:, :3].abs().max() <= MAX_LINEAR_VELOCITY + 1e-9, "the env would clip v"
    assert u[:, 3:].abs().max() <= MAX_ANGULAR_VELOCITY + 1e-9, "the env would clip omega"
    assert fixed_force.executed_peak_acceleration(motion) > 0
