"""SAC on the energy reward (``algo=sac``): learning, exact resume, the commands."""

from __future__ import annotations

import json

import pytest
from synthetic_grasp import SyntheticGrasp
from torchrl.envs import Compose, TransformedEnv

from torchrl_energy.config import ConfigError, load_config
from torchrl_energy.rl import rl_transforms
from torchrl_energy.rl.sac import SACRun

QUIET = ["log.rerun=false", "log.plots=false", "log.progress=false"]
TIMING = ("collect_s", "fit_s")


def synthetic(cfg):
    return TransformedEnv(SyntheticGrasp(duration=2.0, best=4.0), Compose(*rl_transforms(cfg)))


def test_sac_moves_the_force_towards_where_the_reward_is_higher(tmp_path):
    """On a synthetic grasp whose reward peaks at 4 N, SAC (SACLoss, twin Q, SoftUpdate, replay
    buffer) brings the applied F* from around its 7 N start down to the peak, learning from
    every stored step many times. Measured (seed 0): mean F* of the first 4 trials 8.5 N, of the
    last 4 4.2 N; within 0.7 N of the peak from the 7th trial (140 steps) on."""
    cfg = load_config(["algo=sac", "task.duration=2.0", "algo.budget_frames=600",
                       "algo.frames_per_env=20", "algo.minibatch=64", "algo.lr=1e-3",
                       f"out_dir={tmp_path}", *QUIET])  # fmt: skip
    metrics = SACRun(cfg, echo=lambda *a: None, env=synthetic(cfg)).run()
    assert len(metrics) == 30 and all(r["policy"] == "sac" for r in metrics)
    first = sum(r["mean_force"] for r in metrics[:4]) / 4
    last = sum(r["mean_force"] for r in metrics[-4:]) / 4
    assert first > 6.0 and last < first - 2.0, (first, last)
    assert abs(last - 4.0) < 1.0, last
    assert metrics[-1]["episode_return"] > metrics[0]["episode_return"]
    # updates start once the buffer holds a minibatch (64 steps: the 4th iteration)
    assert "sac_alpha" not in metrics[2] and "sac_alpha" in metrics[3]
    assert metrics[-1]["sac_alpha"] < metrics[3]["sac_alpha"]  # the temperature is learned


def test_a_resumed_sac_run_continues_exactly_as_an_uninterrupted_one(tmp_path):
    """Stopped after 3 of 6 iterations and resumed with the larger budget, a run has the same
    trials, forces and losses as one that ran through: the checkpoint carries the replay buffer,
    the Q networks, their targets and the temperature."""
    from torchrl_energy.loop import train

    base = ["algo=sac", "task.duration=2.0", "algo.frames_per_env=20", "algo.minibatch=16",
            f"out_dir={tmp_path}", *QUIET]  # fmt: skip
    ref = SACRun(load_config([*base, "algo.budget_frames=120", "run_name=ref"]),
                 echo=lambda *a: None).run()  # fmt: skip
    part = load_config([*base, "algo.budget_frames=60", "run_name=cut"])
    assert len(SACRun(part, echo=lambda *a: None).run()) == 3
    resumed = load_config([*base, "algo.budget_frames=120", "run_name=cut",
                           f"resume={tmp_path / 'cut'}"])  # fmt: skip
    out = train(resumed, echo=lambda *a: None)

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]

    assert len(out) == 6 and strip(out) == strip(ref)
    lines = (tmp_path / "cut" / "metrics.jsonl").read_text().splitlines()
    assert strip([json.loads(x) for x in lines]) == strip(ref)


def test_sac_fields_fail_at_start_naming_the_field_and_eval_runs_its_actor(tmp_path, capsys):
    from torchrl_energy.cli import main

    for overrides, field in ((["algo=sac", "algo.tau=0"], "algo.tau"),
                             (["algo=sac", "algo.buffer_size=10"], "algo.buffer_size"),
                             (["algo=sac", "algo.updates_per_step=-1"], "algo.updates_per_step"),
                             (["algo=sac", "method=feedback_ctrl"], "method.name")):  # fmt: skip
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            load_config(overrides)
    assert load_config(["algo=sac"]).run_name == "zlift_900g_energy_tactile_sac_seed0"
    cfg = ["algo=sac", "task.duration=1.0", "algo.budget_frames=20", "algo.minibatch=8",
           f"out_dir={tmp_path}", "run_name=s", *QUIET]  # fmt: skip
    assert main(["train", *cfg]) == 0
    capsys.readouterr()
    assert main(["eval", str(tmp_path / "s"), "--trials", "1"]) == 0
    (row,) = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    assert 0 < row["grasp_duration"] <= 1.0 + 1e-6
