"""The distilled policy: its data from a finished run, behaviour cloning, latency, the commands."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict.nn import TensorDictSequential

from torchrl_energy.baselines import FixedForce
from torchrl_energy.cli import main
from torchrl_energy.config import load_config
from torchrl_energy.loop import make_env, train
from torchrl_energy.motion import MotionPolicy
from torchrl_energy.rl import FORCE_KEY, GraspForceControl, make_rl_env
from torchrl_energy.rl.distill import (
    DistilledNet,
    PlannerForcePolicy,
    _control,
    compare_latency,
    distill,
    fit,
    load_distilled,
    make_distilled_env,
    mass_reference,
    observation,
    planner_data,
    planner_forces,
    restore_run,
)

# three 3 s trials (one random, two learned) of a small model and planner
TINY = ["task.duration=3.0", "loop.trials=3", "loop.success_trials=0", "model.num_features=32",
        "model.iterations=10", "planner.candidates=16", "planner.iterations=2",
        "log.rerun=false", "log.plots=false", "log.progress=false"]  # fmt: skip


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("mbrl")
    train(load_config([*TINY, f"out_dir={out}", "run_name=tiny"]), echo=lambda *a: None)
    return out / "tiny"


def test_the_offline_observation_is_the_one_the_env_emits():
    """The distillation data rebuilds each step's observation from what a checkpoint stores
    (states, validity, actions): the mass reference equals EnergyAbstraction's online one, and
    the whole observation the force-control env emits."""
    cfg = load_config(["task.duration=2.0"])
    env = make_env(cfg, seed=3)
    policy = TensorDictSequential(MotionPolicy(cfg.task.motion.build()), FixedForce(6.0))
    traj = env.rollout(20, policy)
    ref = mass_reference(traj["next", "energy", "state"], traj["next", "energy", "valid"])
    assert (traj["energy", "mass_reference"] > 0).sum() > 10  # a reference exists most steps
    assert torch.allclose(ref.float(), traj["energy", "mass_reference"], rtol=1e-5, atol=1e-7)
    rl = make_rl_env(cfg, num_envs=1, history=1)
    traj = rl.rollout(20)
    control = _control(cfg)
    obs = observation(control, traj["energy", "state"], traj["energy", "mass_reference"],
                      traj["tactile", "time"][:, -1], traj[FORCE_KEY].squeeze(-1))  # fmt: skip
    assert torch.allclose(obs, traj["observation"], rtol=1e-5, atol=1e-5)
    env.close()
    rl.close()


def test_behaviour_cloning_reproduces_the_planner_on_its_training_states(run_dir):
    """Cloned on the run's final planner's decisions over every learned step, the policy's F*
    (after the rate limits) stays within a fraction of what holding the last force would miss;
    the deployed form (standardisation folded in) gives the same forces."""
    run = restore_run(run_dir)
    data = planner_data(run)
    assert len(data) == 2 * (30 - 1)  # two learned 3 s trials, their first steps left out
    assert torch.all(data.force >= data.lo - 1e-4) and torch.all(data.force <= data.hi + 1e-4)
    recorded = data.force.clone()
    data.force = planner_forces(run.planner, data)
    assert torch.all(data.force >= data.lo - 1e-4) and torch.all(data.force <= data.hi + 1e-4)
    control = _control(run.cfg, floor=run.planner.f_min, initial=run.planner.initial_force)
    p = run.cfg.planner
    net = DistilledNet(data.observation.shape[-1], (64, 64), (p.force_min, p.force_max), 4.0)
    stats = fit(net, control, data, steps=500)
    assert stats["mae_N"] < 0.15, stats
    assert stats["mae_N"] < 0.5 * stats["hold_last_mae_N"], stats
    # the recorded decisions are the planner's too: its bounds held at every step
    assert float((recorded - data.last).abs().max()) <= run.cfg.planner.max_force_change + 1e-4
    run.env.close()


def test_the_planner_as_a_force_policy_is_the_learning_loops_planner(run_dir):
    """In the force-control env the distilled policy runs in, the run's planner (through
    PlannerForcePolicy) chooses the forces it chooses in the learning loop's env: the same trial,
    step for step, so the two policies are compared under the same limits."""
    run = restore_run(run_dir)
    loop_policy = run._policy(run.cfg.loop.trials)
    run.planner.generator.manual_seed(7)
    run.env.set_seed(123)
    ref = run.env.rollout(30, loop_policy, break_when_any_done=True)
    meta = {"control_period": 0.1, "force_floor": run.planner.f_min,
            "initial_force": run.planner.initial_force}  # fmt: skip
    env = make_distilled_env(run.cfg, meta)
    control = next(t for t in env.transform if isinstance(t, GraspForceControl))
    run.planner.generator.manual_seed(7)
    env.set_seed(123)
    traj = env.rollout(30, PlannerForcePolicy(run.planner, control), break_when_any_done=True)
    assert traj.shape == ref.shape
    assert torch.allclose(traj["next", *FORCE_KEY].squeeze(-1), ref["action"][:, 6], atol=1e-4)
    env.close()
    run.env.close()


def test_the_distilled_policy_is_far_faster_than_its_planner(run_dir, tmp_path):
    """Single-sample latency on one core, both measured in this process on the run's states:
    the distilled MLP needs a small fraction of the planner's time per decision."""
    path, meta = distill(run_dir, out=tmp_path / "d.pt", steps=300, echo=lambda *a: None)
    lat = compare_latency(run_dir, path, calls=300, planner_calls=30)
    assert lat["distilled"]["p50_ms"] * 10 < lat["planner"]["p50_ms"], lat
    assert lat["deployed"]["calls"] == 300 and lat["deployed"]["p50_ms"] > 0
    assert lat["ratio_p50"] >= 10
    module, loaded = load_distilled(path)
    assert loaded["force_floor"] == meta["force_floor"] and loaded["labels"] == "planner"


def test_the_deployed_numpy_policy_makes_the_modules_decision(run_dir, tmp_path):
    """distilled.npz through DeployedPolicy: the TensorDictModule's action and
    GraspForceControl's projection of it (rate limits, bounds, the run's loss floor), on the
    run's own observations; other control periods scale the rate limits in N per second."""
    import numpy as np

    from torchrl_energy.errors import CheckpointError
    from torchrl_energy.rl.deploy import DeployedPolicy

    path, meta = distill(run_dir, out=tmp_path / "d.pt", steps=300, echo=lambda *a: None)
    assert meta["deployed"] == str(tmp_path / "d.npz")
    policy = DeployedPolicy(tmp_path / "d.npz")
    module, loaded = load_distilled(path)
    run = restore_run(run_dir)
    data = planner_data(run)
    control = _control(run.cfg, floor=loaded["force_floor"], initial=loaded["initial_force"])
    run.env.close()
    obs = data.observation
    with torch.no_grad():
        a = module.module(obs).squeeze(-1).double()
    applied = control.project(control.requested_force(a), obs[:, -1].double())
    ours_a = torch.tensor([policy.action(x) for x in obs.numpy()], dtype=torch.float64)
    ours_f = torch.tensor([policy.force(x) for x in obs.numpy()], dtype=torch.float64)
    assert (ours_a - a).abs().max() < 1e-5
    assert (ours_f - applied).abs().max() < 1e-4
    assert (applied - obs[:, -1]).abs().max() > 0.1  # the decisions do change the force
    x = obs[len(obs) // 2].numpy().astype(np.float64)
    fast = policy.force(x, period=policy.control_period / 10)  # 100 Hz: a tenth of the change
    assert abs(fast - x[-1]) <= policy.max_force_change / 10 + 1e-9
    assert policy.floor == pytest.approx(loaded["force_floor"])
    with pytest.raises(ValueError, match="observation: expected shape"):
        policy.action(x[:-1])
    with pytest.raises(CheckpointError, match="torchrl-energy distill"):
        DeployedPolicy(tmp_path / "missing.npz")


def test_distill_and_eval_commands(run_dir, capsys):
    """`distill` (with a DAgger round) writes the policy and prints its figures as JSON;
    `eval --policy distilled` runs it on the run's task."""
    assert main(["distill", str(run_dir), "--dagger", "1", "--steps", "300", "--no-latency"]) == 0
    (line,) = [x for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    out = json.loads(line)
    assert out["labels"] == "planner" and out["dagger"] == 1
    assert out["dagger_1"]["steps"] > out["bc"]["steps"]  # the visited states were added
    assert (run_dir / "distilled.pt").exists() and (run_dir / "distilled.npz").exists()
    assert main(["eval", str(run_dir), "--policy", "distilled", "--trials", "1"]) == 0
    rows = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    assert len(rows) == 1 and 0 < rows[0]["grasp_duration"] <= 3.0 + 1e-6
    assert main(["eval", str(run_dir), "--policy", "distilled", "--distilled",
                 str(run_dir / "missing.pt")]) == 2  # fmt: skip
