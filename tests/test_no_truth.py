"""The learning loop on a hand that measures no ground truth: touch and proprioception only.

A real hand has no slip sensor, no object pose and often no scale. ``serve sim --no-truth``
serves exactly that (no ``privileged`` map; ``lost`` only when the fingertips lose contact), and
``env.kwargs.truth=false`` makes the hardware env report no weighed mass either, so the env
emits no ``("privileged", ...)`` key at all. Train, resume, extend, eval, plot and the recording
must all work on it, and report only what the run could measure.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict.nn import TensorDictSequential
from test_hardware import serving
from torchrl.envs.utils import check_env_specs

from envs.hardware.env import HardwareHandEnv
from envs.hardware.server import SimBackend
from envs.shadow_hand import make_env as make_sim_env
from envs.specs import PRIVILEGED_SHAPES, grasp_env_specs
from torchrl_energy.baselines import FixedForce
from torchrl_energy.config import ConfigError, load_config
from torchrl_energy.loop import TRUTH_METRICS, LearningRun, grasp_duration
from torchrl_energy.motion import MotionPolicy, NominalMotion

TINY = [
    "task.duration=2.0",
    "model.num_features=32",
    "model.iterations=10",
    "planner.candidates=16",
    "planner.iterations=2",
]
NO_TRUTH = ["env=hardware_sim", "env.kwargs.truth=false"]


@pytest.mark.parametrize("force, lost", [(0.5, True), (8.0, False)])
def test_grasp_duration_from_the_done_flags_equals_the_sims_own_count(force, lost):
    env = make_sim_env(mass=0.9, motion="z_lift", duration=2.0, seed=0)
    policy = TensorDictSequential(MotionPolicy(NominalMotion("z_lift"), 0.1), FixedForce(force))
    traj = env.rollout(20, policy, break_when_any_done=True)
    assert bool(traj["next", "terminated"].any()) == lost
    counted = float(traj["next", "privileged", "grasp_duration"][-1])
    assert grasp_duration(traj, env.control_period) == pytest.approx(counted, abs=1e-6)
    assert (counted < 2.0) == lost


def test_specs_without_truth_have_no_privileged_entry():
    specs = grasp_env_specs(10, 4, 24, 0.5, 3.0, 15.0, torch.float32, privileged=())
    assert "privileged" not in specs["observation_spec"].keys()
    some = grasp_env_specs(10, 4, 24, 0.5, 3.0, 15.0, torch.float32, privileged=("mass",))
    assert set(some["observation_spec"]["privileged"].keys()) == {"mass", "grasp_duration"}
    with pytest.raises(ValueError, match="unknown privileged keys"):
        grasp_env_specs(10, 4, 24, 0.5, 3.0, 15.0, torch.float32, privileged=("pose",))


def test_a_no_truth_server_gives_an_env_without_privileged_keys():
    with serving(SimBackend(mass=0.9, no_truth=True)) as server:
        env = HardwareHandEnv(address=server.endpoint, duration=1.0, seed=0)
        assert env.privileged_keys == ()
        assert "privileged" not in env.observation_spec.keys()
        check_env_specs(env, seed=0)
        td = env.rollout(5)
        assert "privileged" not in td.keys() and "privileged" not in td["next"].keys()
        env.close()
    with serving(SimBackend(mass=0.9)) as server:  # with truth: all of it, as before
        env = HardwareHandEnv(address=server.endpoint, duration=1.0, seed=0)
        assert set(env.privileged_keys) == set(PRIVILEGED_SHAPES)
        env.close()


def test_no_truth_loss_comes_from_the_fingertips_within_a_period_of_the_sims_slip_rule():
    """A dropped box: the simulator's rule (slip > 10 mm) and the tactile rule (fewer than two
    fingertips touch for a whole period) end the trial at most one control period apart."""
    ends = {}
    for no_truth in (False, True):
        with serving(SimBackend(mass=0.9, no_truth=no_truth)) as server:
            env = HardwareHandEnv(address=server.endpoint, duration=2.0, seed=3)
            policy = TensorDictSequential(
                MotionPolicy(NominalMotion("z_lift"), 0.1), FixedForce(0.5)
            )
            traj = env.rollout(20, policy, break_when_any_done=True)
            assert bool(traj["next", "terminated"].any())
            ends[no_truth] = grasp_duration(traj, env.control_period)
            env.close()
    assert 0 <= ends[True] - ends[False] <= 0.1 + 1e-9


def test_baselines_that_need_truth_are_refused_before_anything_on_disk_moves(tmp_path):
    cfg = load_config([*TINY, *NO_TRUTH, "method=object_observed", f"out_dir={tmp_path}"])
    with pytest.raises(ConfigError, match="method.name.*object_observed.*energy_tactile"):
        LearningRun(cfg, echo=lambda *_: None)
    assert not any(tmp_path.iterdir())


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL="disable")
    cmd = [sys.executable, "-m", "torchrl_energy.cli", *args]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)


def _rrd_ok(path: Path) -> bool:
    rerun = Path(sys.executable).with_name("rerun")
    out = subprocess.run([str(rerun), "rrd", "verify", str(path)], capture_output=True)
    return out.returncode == 0


def test_train_resume_extend_eval_plot_without_ground_truth(tmp_path):
    run = tmp_path / "nt"
    args = [*TINY, *NO_TRUTH, "loop.trials=2", "loop.success_trials=0", f"out_dir={tmp_path}",
            "run_name=nt", "log.plot_every_s=0"]  # fmt: skip
    first = _cli("train", *args)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "true" not in first.stdout and "slip" not in first.stdout  # the progress lines
    # resume twice, each time with a larger budget: the run is extended, every recording kept
    for trials in (3, 4):
        more = _cli("train", f"resume={run}", f"loop.trials={trials}", "planner.horizon=3")
        assert more.returncode == 0, more.stderr[-2000:]
        assert "ignored planner.horizon=3" in more.stderr
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in rows] == [0, 1, 2, 3]
    for r in rows:
        assert r["ground_truth"] == []
        assert not set(TRUTH_METRICS) & set(r), r  # absent, not None or NaN
        assert 0 <= r["grasp_duration"] <= 2.0 + 1e-9
    recordings = [run / "recording.1.rrd", run / "recording.2.rrd", run / "recording.rrd"]
    assert all(p.stat().st_size > 1000 and _rrd_ok(p) for p in recordings)
    data = torch.load(run / "checkpoint.pt", weights_only=False)["data"]
    assert "privileged" not in data.keys(True)
    assert (run / "learning.png").stat().st_size > 1000

    ev = _cli("eval", str(run), "--trials", "1")
    assert ev.returncode == 0, ev.stderr[-2000:]
    (line,) = [json.loads(x) for x in ev.stdout.splitlines() if x.startswith("{")]
    assert line["ground_truth"] == [] and "max_slip_mm" not in line
    out = tmp_path / "overlay.png"
    assert _cli("plot", str(run), "--out", str(out)).returncode == 0
    assert out.stat().st_size > 1000
