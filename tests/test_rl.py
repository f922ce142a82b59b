"""PPO on the energy reward (``algo=ppo``): force control, learning, outputs, SIGKILL resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
from synthetic_grasp import SyntheticGrasp
from torchrl.envs import Compose, TransformedEnv

from torchrl_energy.config import ConfigError, load_config
from torchrl_energy.motion import MotionPolicy, NominalMotion
from torchrl_energy.rl import FORCE_KEY, GraspForceControl, make_rl_env, rl_transforms
from torchrl_energy.rl.control import applied_action
from torchrl_energy.rl.ppo import PPORun

QUIET = ["log.rerun=false", "log.plots=false", "log.progress=false"]
# 1 s trials (10 steps), one trial per iteration, 4 iterations, small updates
TINY = ["algo=ppo", "task.duration=1.0", "algo.budget_frames=40", "algo.epochs=2",
        "algo.minibatch=5"]  # fmt: skip
TIMING = ("collect_s", "fit_s")


def rows(path: Path) -> list[dict]:
    out = []
    for line in (path / "metrics.jsonl").read_text().splitlines():
        out.append({k: v for k, v in json.loads(line).items() if k not in TIMING})
    return out


def test_ppo_moves_the_force_towards_where_the_reward_is_higher(tmp_path):
    """On a synthetic grasp whose reward peaks at 4 N, PPO (this package's run: ClipPPOLoss, GAE,
    collector, replay buffer) brings the applied F* from around its 7 N start down to the peak.
    Measured (seed 0): mean F* of the first 4 trials 8.0 N, of the last 4 3.9 N."""
    cfg = load_config(["algo=ppo", "task.duration=2.0", "algo.budget_frames=800",
                       "algo.frames_per_env=40", "algo.minibatch=20", "algo.epochs=4",
                       "algo.lr=1e-3", f"out_dir={tmp_path}", *QUIET])  # fmt: skip
    env = TransformedEnv(SyntheticGrasp(duration=2.0, best=4.0), Compose(*rl_transforms(cfg)))
    metrics = PPORun(cfg, echo=lambda *a: None, env=env).run()
    assert len(metrics) == 40  # two 2 s trials per 40-step iteration
    first = sum(r["mean_force"] for r in metrics[:4]) / 4
    last = sum(r["mean_force"] for r in metrics[-4:]) / 4
    assert first > 6.0 and last < first - 2.0, (first, last)
    assert abs(last - 4.0) < 1.0, last
    assert metrics[-1]["episode_return"] > metrics[0]["episode_return"]


def test_the_applied_force_keeps_the_planners_bounds_and_rate_limits_exactly():
    """Whatever the policy requests (here uniform in [-1.2, 1.2], beyond the action's range too),
    the env receives an F* within [force_min, force_max] (above the floor, when one is set) that
    moved at most +max_force_change / -max_force_decrease from the force applied last (the
    initial force after a reset), and the requested one wherever that lies inside the limits."""
    cfg = load_config(["algo=ppo", "task.duration=1.0"])
    p = cfg.planner
    g = torch.Generator().manual_seed(0)

    def policy(td):
        td["action"] = 2.4 * torch.rand(1, generator=g) - 1.2
        return td

    for floor in (None, 6.0):
        base = SyntheticGrasp(duration=1.0)
        env = TransformedEnv(base, Compose(*rl_transforms(cfg, force_floor=floor)))
        control = next(t for t in env.transform if isinstance(t, GraspForceControl))
        traj = env.rollout(150, policy, break_when_any_done=False)  # 15 trials, resets between
        last = traj[FORCE_KEY].squeeze(-1).double()  # what the step started from
        applied = traj["next", *FORCE_KEY].squeeze(-1).double()
        assert applied.tolist() == [float(u[6]) for u in base.received]  # what the env got
        starts = torch.arange(150) % 10 == 0
        assert torch.all(last[starts] == control.initial_force)
        lo = torch.clamp(last - p.max_force_decrease, min=floor or p.force_min)
        hi = torch.clamp(last + p.max_force_change, max=p.force_max)
        assert torch.all(applied >= lo - 1e-5) and torch.all(applied <= hi + 1e-5)
        a = traj["action"].squeeze(-1).double().clamp(-1, 1)
        requested = p.force_min + 0.5 * (a + 1) * (p.force_max - p.force_min)
        inside = (requested > lo) & (requested < hi)
        assert inside.sum() >= 5 and (~inside).sum() >= 50  # both cases were exercised
        assert torch.allclose(applied[inside], requested[inside], atol=1e-5)
        assert torch.allclose(applied[~inside], torch.where(requested <= lo, lo, hi)[~inside],
                              atol=1e-5)  # fmt: skip
    # where the limits cross (the force applied last below a raised floor), the upper one wins,
    # as in the planner: at most max_force_change per step, even towards the floor
    control = GraspForceControl(NominalMotion("z_lift"), 0.1, (0.5, 15.0), 2.0, 0.5, 7.0, 10.0)
    out = control.project(torch.tensor([0.5, 12.0, 15.0]), torch.tensor([5.0, 11.0, 14.8]))
    assert out.tolist() == pytest.approx([7.0, 12.0, 15.0])


def test_the_sim_env_gets_the_nominal_motion_and_the_cost_as_reward():
    """On the simulated hand, the 7-d action is what the learning loop composes (MotionPolicy's
    velocities at the end of the step, then F*), and the reward is -MassFluctuationCost's cost
    (the recipe's weights) wherever the object is not lost."""
    from torchrl_energy.loop import method_cost

    cfg = load_config(["algo=ppo", "task.duration=1.0"])
    env = make_rl_env(cfg)
    traj = env.rollout(10)
    u = applied_action(traj)
    nominal = MotionPolicy(cfg.task.motion.build(), cfg.task.control_period)(traj.clone())
    assert torch.allclose(u[:, :6], nominal["action"][:, :6], atol=1e-6)
    cost = method_cost(cfg)
    expected = -cost.cost(traj["next", "energy", "state"], traj["energy", "mass_reference"],
                          u[:, 6:])  # fmt: skip
    held = ~traj["next", "terminated"].squeeze(-1)
    assert torch.allclose(traj["next", "reward"][held], expected[held], rtol=1e-5, atol=1e-6)
    obs = traj["observation"]
    assert obs.shape == (10, 4 * 10 + 1 + 12 + 1) and torch.isfinite(obs).all()
    (cat,) = [t for t in env.transform if type(t).__name__ == "CatTensors"]
    assert not any(k[0] == "privileged" for k in cat.in_keys)  # ground truth never observed
    env.close()


def test_ppo_recipe_fields_fail_at_start_naming_the_field():
    for override, field in [
        (["algo=ppo", "method=fixed_force"], "method.name"),
        (["algo=ppo", "algo.budget_s=0"], "algo.budget_s"),
        (["algo=ppo", "algo.gamma=1.5"], "algo.gamma"),
        (["algo=ppo", "algo.hidden=[]"], "algo.hidden"),
        (["algo.name=a2c"], "algo.name"),
    ]:
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            load_config(override)
    assert load_config(["algo=ppo"]).run_name == "zlift_900g_energy_tactile_ppo_seed0"
    assert load_config([]).algo.name == "mbrl"  # the default: today's loop


def test_a_ppo_run_writes_the_loops_outputs_and_resumes_after_sigkill(tmp_path, capsys):
    """A run killed with SIGKILL mid-training resumes from its last checkpoint and finishes
    with the same trials, forces and losses as a run that was never interrupted; the run
    directory holds what a learning run's does, with the loop's per-trial keys."""
    from torchrl_energy.cli import main
    from torchrl_energy.config import load_saved_config
    from torchrl_energy.loop import train

    base = [*TINY, f"out_dir={tmp_path}"]
    cli = [sys.executable, "-m", "torchrl_energy.cli", "train", *base, *QUIET]
    env = dict(os.environ, MUJOCO_GL="disable")
    # the run to kill starts first; a watcher kills it once its first checkpoint is written,
    # while this process runs the uninterrupted reference
    proc = subprocess.Popen(cli + ["run_name=kill"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    ckpt = tmp_path / "kill" / "checkpoint.pt"

    def watch():
        deadline = time.time() + 300
        while time.time() < deadline and not ckpt.exists() and proc.poll() is None:
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)

    watcher = threading.Thread(target=watch)
    watcher.start()
    ref = PPORun(load_config([*base, "run_name=ref", "log.rerun=true", "log.progress=false"]),
                 echo=lambda *a: None).run()  # fmt: skip
    watcher.join()
    proc.wait()
    assert len(ref) == 4 and [r["iteration"] for r in ref] == list(range(4))
    for key in ("trial", "policy", "grasp_duration", "held", "duration", "interaction_time",
                "mass_estimate_final", "max_slip_mm", "true_mass", "mean_force", "force_floor",
                "collect_s", "fit_s", "episode_return", "ppo_loss_objective"):  # fmt: skip
        assert key in ref[0], key
    assert [r["interaction_time"] for r in ref] == pytest.approx([1.0 * (k + 1) for k in range(4)])
    for name in ("config.yaml", "metrics.jsonl", "checkpoint.pt", "learning.png", "recording.rrd"):
        assert (tmp_path / "ref" / name).exists(), name
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    verify = subprocess.run([rerun, "rrd", "verify", str(tmp_path / "ref" / "recording.rrd")],
                            capture_output=True)  # fmt: skip
    assert verify.returncode == 0, verify.stderr
    assert ckpt.exists()
    done = len(rows(tmp_path / "kill"))
    assert 1 <= done < 4, f"killed after {done} of 4 iterations; make the run longer"
    resumed = train(load_saved_config(tmp_path / "kill"), echo=lambda *a: None)
    assert len(resumed) == 4
    assert rows(tmp_path / "kill") == rows(tmp_path / "ref")
    # its actor evaluates deterministically through `eval`
    assert main(["eval", str(tmp_path / "kill"), "--trials", "1"]) == 0
    out = capsys.readouterr().out
    (row,) = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    assert 0 < row["grasp_duration"] <= 1.0 + 1e-6 and row["eval_trial"] == 0


def test_the_example_script_trains_a_few_iterations():
    """examples/ppo_energy_reward.py (the README's own-script example) runs as documented."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "examples" / "ppo_energy_reward.py"
    spec = importlib.util.spec_from_file_location("ppo_energy_reward", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    history = example.main(["--iterations", "2", "--duration", "1.0"])
    assert [r["iteration"] for r in history] == [0, 1]
    for r in history:
        assert r["mean_reward"] < 0 and 0.5 <= r["mean_force_N"] <= 15.0


def test_a_ppo_checkpoint_from_before_a_new_field_still_matches_and_a_changed_one_does_not():
    """Fields added to the recipes since a checkpoint was written compare at their defaults; a
    field the run was started with differently is still a mismatch (and the budget may grow)."""
    from torchrl_energy.rl.ppo import comparable, identity

    cfg = load_config(TINY)
    now = identity(cfg)
    old = json.loads(json.dumps(now))
    del old["algo"]["epochs"], old["method"]["dissipation"], old["env"]["kwargs"]
    old["loop"]["trials"] = 99
    assert comparable(old) != comparable({**old, "algo": {**old["algo"], "epochs": 7}})
    old["algo"]["epochs"] = now["algo"]["epochs"]  # (TINY sets it: not at its default)
    assert comparable(old) == comparable(now)
    changed = json.loads(json.dumps(now))
    changed["method"]["energy_scale"] = 0.5
    assert comparable(changed) != comparable(now)
    grown = load_config([*TINY[:2], "algo.budget_frames=400", *TINY[3:]])
    assert comparable(identity(grown)) == comparable(now)
