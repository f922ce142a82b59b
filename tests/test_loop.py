"""Learning loop: recipe validation, a tiny end-to-end run, kill-and-resume equivalence."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl_energy.baselines import RandomForce
from torchrl_energy.config import ConfigError, load_config
from torchrl_energy.loop import CheckpointError, LearningRun, train

TINY = [
    "task.duration=2.0",
    "loop.trials=3",
    "loop.random_trials=1",
    "model.num_features=32",
    "model.iterations=10",
    "planner.candidates=16",
    "planner.iterations=2",
    "log.rerun=false",
]
TIMING = ("collect_s", "fit_s", "planner_latency_ms_p50")


def rows(path: Path) -> list[dict]:
    out = []
    for line in (path / "metrics.jsonl").read_text().splitlines():
        r = json.loads(line)
        out.append({k: v for k, v in r.items() if k not in TIMING})
    return out


@pytest.mark.parametrize(
    "override, field",
    [
        ("planner.horizon=abc", "planner.horizon"),
        ("task.object.mass=-1", "task.object.mass"),
        ("task.motion.period=0", "task.motion.period"),
        ("method.name=magic", "method.name"),
        ("planner.knots=50", "planner.knots"),
        ("loop.random_trials=11", "loop.random_trials"),
        ("loop.success_trials=-1", "loop.success_trials"),
        ("planner.horizon=0", "planner.horizon"),  # was reported as a planner.knots error
        ("planner.elites=100", "planner.elites"),
        ("planner.particles=0", "planner.particles"),
        ("planner.risk=-1", "planner.risk"),
        ("planner.max_force_decrease=0", "planner.max_force_decrease"),
        ("method.energy_scale=0", "method.energy_scale"),
        ("method.force_scale=nan", "method.force_scale"),
        ("model.clip_quantile=0.7", "model.clip_quantile"),
        ("model.spectral=halton", "model.spectral"),
        ("model.calibration_folds=1", "model.calibration_folds"),
        ("model.residual_points=-4", "model.residual_points"),
        ("task.control_period=0", "task.control_period"),  # was a ZeroDivisionError
        ("task.object.mass=4.8", "task.object.mass"),  # heavier than 3 mu F*_max can hold
        ("task.duration=inf", "task.duration"),
    ],
)
def test_bad_fields_fail_at_start_naming_the_field(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")) as err:
        load_config([override])
    assert "\n" not in str(err.value)  # one line


def test_env_level_errors_come_before_anything_on_disk_moves(tmp_path):
    """A run that cannot start leaves the previous run under its name where it was."""
    good = TINY + [f"out_dir={tmp_path}", "run_name=same", "loop.trials=1", "log.plots=false"]
    train(load_config(good), echo=lambda *a: None)
    before = sorted(p.name for p in tmp_path.iterdir())
    for bad, field in [
        (["task.control_period=0.05"], "task.control_period"),  # the sim env steps at 10 Hz
        (["+env.kwargs.bogus=1"], "env.kwargs"),  # was a TypeError traceback
    ]:
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            LearningRun(load_config(good + bad), echo=lambda *a: None)
        assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_model_options_reach_the_model_and_a_run_learns_with_them(tmp_path):
    """model.spectral / learn_frequencies / calibration_folds build that model, its learned
    spectral points are saved in the checkpoint, and a checkpoint written before these fields
    existed (its model identity without them) resumes as the fixed iid model it was, whatever
    the defaults are now, and not as an SSGP run."""
    from torchrl_energy.loop import _comparable, _identity

    opts = ["model.spectral=orthogonal", "model.learn_frequencies=true",
            "model.calibration_folds=3"]  # fmt: skip
    cfg = load_config(TINY + [f"out_dir={tmp_path}", "loop.trials=2", "log.plots=false", *opts])
    run = LearningRun(cfg, echo=lambda *a: None)
    assert run.model.spectral == "orthogonal" and run.model.learn_frequencies
    omega0 = run.model.omega.clone()
    metrics = run.run()
    assert len(metrics) == 2 and all(math.isfinite(r["grasp_duration"]) for r in metrics)
    saved = torch.load(run.dir / "checkpoint.pt", weights_only=False)["model"]["omega"]
    assert not torch.equal(saved, omega0)  # the frequencies were fitted, and saved
    iid = ["model.spectral=iid", "model.learn_frequencies=false", "model.calibration_folds=0"]
    fixed = _identity(load_config(TINY + iid))
    old = _identity(load_config(TINY + iid))
    for name in ("spectral", "learn_frequencies", "calibration_folds"):
        old["model"].pop(name)
    assert _comparable(old) == _comparable(fixed)
    ssgp = _identity(load_config(TINY + ["model.learn_frequencies=true"]))
    assert _comparable(old) != _comparable(ssgp)


def test_residual_points_leave_a_particle_run_unchanged_and_its_checkpoints_resumable(tmp_path):
    """The particle planner reads weight samples, never the residual variance: a run with the
    recipes' residual points and one without give the same trials, so a checkpoint written
    before the field existed resumes under today's default; a moment-matching run's plans do
    depend on it, and there it is part of what a checkpoint must match."""
    from torchrl_energy.loop import _comparable, _identity

    runs = []
    for name, extra in (("with", []), ("without", ["model.residual_points=0"])):
        cfg = load_config(TINY + [f"out_dir={tmp_path}", f"run_name={name}", "loop.trials=2",
                                  "log.plots=false", *extra])  # fmt: skip
        run = LearningRun(cfg, echo=lambda *a: None)
        run.run()
        runs.append(rows(run.dir))
        assert len(run.model.residual_z) == (0 if extra else min(128, int(run.model.count)))
    assert runs[0] == runs[1] and len(runs[0]) == 2
    default = _identity(load_config(TINY))
    assert default["model"]["residual_points"] == 128
    old = _identity(load_config(TINY))
    old["model"].pop("residual_points")  # a checkpoint from before the field
    assert _comparable(old) == _comparable(default)
    moments = ["planner.uncertainty=moments"]
    old_m, new_m = _identity(load_config(TINY + moments)), _identity(load_config(TINY + moments))
    old_m["model"].pop("residual_points")
    assert _comparable(old_m) != _comparable(new_m)  # it ran without them: 0, not 128
    assert _comparable(old_m) == _comparable(
        _identity(load_config(TINY + moments + ["model.residual_points=0"]))
    )


@pytest.mark.parametrize("recipe", ["hardware", "hardware_sim"])
def test_a_hardware_checkpoint_from_before_the_taxels_field_still_resumes(recipe):
    """env=hardware / hardware_sim gained ``env.kwargs.taxels: false``: a checkpoint written
    before (its env kwargs without the field) matches today's config, either way round, and one
    that asks for taxels does not."""
    import copy

    from torchrl_energy.loop import _comparable, _identity

    now = _identity(load_config(TINY + [f"env={recipe}"]))
    assert now["env"]["kwargs"]["taxels"] is False
    old = copy.deepcopy(now)
    old["env"]["kwargs"].pop("taxels")
    assert _comparable(old) == _comparable(now)
    assert _comparable(now) == _comparable(old)
    taxels = _identity(load_config(TINY + [f"env={recipe}", "env.kwargs.taxels=true"]))
    assert _comparable(old) != _comparable(taxels)


def test_unknown_field_and_unknown_recipe_are_rejected():
    with pytest.raises(ConfigError, match="planner.foo"):
        load_config(["planner.foo=1"])
    with pytest.raises(ConfigError, match="task/nope"):
        load_config(["task=nope"])


def test_every_task_recipe_composes():
    for mass in (100, 500, 900):
        for motion in ("zlift", "xzcircle", "yrotate"):
            cfg = load_config([f"task={motion}_{mass}g"])
            assert cfg.task.object.mass == pytest.approx(mass / 1000)
            assert cfg.task.motion.kind.replace("_", "") == motion
            assert cfg.task.object.shape == "box" and cfg.task.object.friction == 1.0


def test_tiny_end_to_end_run_writes_its_outputs(tmp_path):
    cfg = load_config(TINY + [f"out_dir={tmp_path}", "run_name=tiny", "log.rerun=true"])
    metrics = train(cfg, echo=lambda *a: None)
    run = tmp_path / "tiny"
    assert len(metrics) == 3 and metrics[0]["policy"] == "random"
    assert metrics[1]["policy"] == "learned" and metrics[1]["model_points"] > 0
    for name in ("config.yaml", "metrics.jsonl", "checkpoint.pt", "learning.png", "recording.rrd"):
        assert (run / name).exists(), name
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    verify = subprocess.run(
        [rerun, "rrd", "verify", str(run / "recording.rrd")], capture_output=True
    )
    assert verify.returncode == 0, verify.stderr
    assert len(rows(run)) == 3
    # the checkpoint holds the stored steps, not the replay buffer's whole preallocated storage
    data = torch.load(run / "checkpoint.pt", weights_only=False)["data"]
    stored = sum(v.numel() * v.element_size() for v in data.values(True, True))
    assert (run / "checkpoint.pt").stat().st_size < stored + 5e6
    # the metrics report the forces the stored steps applied, trial by trial
    ends = torch.tensor([0] + [round(r["duration"] / 0.1) for r in metrics]).cumsum(0).tolist()
    forces = [data["action"][a:b, 6].double() for a, b in zip(ends, ends[1:], strict=False)]
    assert ends[-1] == len(data["action"])
    assert [r["mean_force"] for r in metrics] == [round(f.mean().item(), 3) for f in forces]
    # the random trial's forces are RandomForce's draws for its seed, one per 1 s hold period
    lp = cfg.loop
    draws = RandomForce(lp.random_force_min, lp.random_force_max, lp.random_hold,
                        seed=cfg.seed * 10_007).value(torch.arange(4))  # fmt: skip
    assert set(forces[0].float().tolist()) <= set(draws.float().tolist())
    assert len(set(forces[0].tolist())) >= 2  # 2 s: at least two hold periods
    for r in metrics:
        assert 0 < r["grasp_duration"] <= 2.0 + 1e-6
    assert metrics[-1]["interaction_time"] == pytest.approx(sum(r["duration"] for r in metrics))


def test_the_loop_stops_after_k_successes_or_runs_the_whole_budget(tmp_path):
    # fixed_force at a holding force: every 2 s TINY trial holds
    base = TINY + ["method=fixed_force", "method.fixed_force=12.0", "loop.trials=3",
                   "log.plots=false", f"out_dir={tmp_path}"]  # fmt: skip
    early = train(load_config(base + ["loop.success_trials=1", "run_name=a"]), echo=lambda *a: None)
    assert [r["grasp_duration"] for r in early] == [2.0]
    full = train(load_config(base + ["loop.success_trials=0", "run_name=b"]), echo=lambda *a: None)
    assert [r["grasp_duration"] for r in full] == [2.0, 2.0, 2.0]


def test_a_trial_is_one_episode_the_same_as_a_collectors(tmp_path, monkeypatch):
    """A trial steps the env until its done flags and no further (no reset after them), and
    keeps exactly the trajectory that torchrl's Collector collects in one batch of the whole
    trial (the loop's earlier collection): a lost random trial, then a learned one."""
    import warnings

    from torchrl.collectors import Collector

    base = TINY + ["task.duration=3.0", "loop.trials=2", "loop.random_force_min=0.5",
                   "loop.random_force_max=0.6", "log.plots=false",
                   f"out_dir={tmp_path}"]  # fmt: skip

    def collector(run):
        def collect(policy, steps):
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="Nested TransformedEnvs")
                c = Collector(run.env, policy, frames_per_batch=steps, total_frames=-1,
                              trajs_per_batch=1, traj_format="cat", max_frames_per_traj=steps,
                              auto_register_policy_transforms=False)  # fmt: skip
            try:
                return next(iter(c))
            finally:
                c.shutdown()

        return collect

    def trials(name, reference=False):
        run = LearningRun(load_config(base + [f"run_name={name}"]), echo=lambda *a: None)
        env, calls = run.env.base_env, {"step": 0, "reset": 0}
        for what in calls:
            fn = getattr(env, f"_{what}")

            def counted(*args, _fn=fn, _what=what, **kwargs):
                calls[_what] += 1
                return _fn(*args, **kwargs)

            monkeypatch.setattr(env, f"_{what}", counted)
        if reference:
            monkeypatch.setattr(run, "collect", collector(run))
        out = []
        for _ in range(2):
            before = dict(calls)
            row = run.run_trial()
            out.append(({k: v for k, v in row.items() if k not in TIMING},
                        {k: calls[k] - before[k] for k in calls}))  # fmt: skip
        return out

    ours, theirs = trials("ours"), trials("collector", reference=True)
    assert [r for r, _ in ours] == [r for r, _ in theirs]  # bit for bit, planner included
    (lost, lost_calls), (learned, learned_calls) = ours
    assert lost["policy"] == "random" and not lost["held"] and learned["policy"] == "learned"
    assert (
        lost_calls == {"step": round(lost["duration"] / 0.1), "reset": 1}
        and lost_calls["step"] < 30
    )
    assert learned_calls == {"step": round(learned["duration"] / 0.1), "reset": 1}
    # the Collector stepped the lost trial's whole batch, resetting the env after each loss
    assert theirs[0][1]["step"] == 30 and theirs[0][1]["reset"] > 1


def test_a_lost_learned_trial_raises_the_force_floor_for_good(tmp_path):
    from tensordict import TensorDict

    cfg = load_config(TINY + [f"out_dir={tmp_path}", "run_name=floor", "loop.trials=5"])
    run = LearningRun(cfg, echo=lambda *a: None)
    run.planner.initial_force = 3.0

    def lost_at(forces):
        action = torch.zeros(len(forces), 7)
        action[:, 6] = torch.tensor(forces)
        return TensorDict({"action": action}, batch_size=[len(forces)])

    run._raise_floor(lost_at([9.0] * 10 + [4.0] * 5 + [6.0] * 5))  # last second: mean 5 N
    assert run.planner.f_min == pytest.approx(5.0 * 1.2)
    assert run.planner.initial_force == pytest.approx(6.0)  # starts no lower than the floor
    run._raise_floor(lost_at([2.0] * 20))  # a later loss lower down never lowers it
    assert run.planner.f_min == pytest.approx(6.0)
    run._raise_floor(lost_at([14.0] * 20))  # capped at the planner's upper bound
    assert run.planner.f_min == pytest.approx(cfg.planner.force_max)
    run.checkpoint()
    cfg.resume = str(tmp_path / "floor")
    resumed = LearningRun(cfg, echo=lambda *a: None)
    assert resumed.restore() and resumed.planner.f_min == pytest.approx(cfg.planner.force_max)


@pytest.mark.parametrize(
    "method", ["energy_observed", "object_observed", "interaction_observed", "feedback_ctrl"]
)
def test_every_method_runs_a_tiny_loop(tmp_path, method, random_trial):
    cfg = load_config(TINY + [f"out_dir={tmp_path}", f"method={method}", "loop.trials=2"])
    metrics = train(cfg, echo=lambda *a: None)
    assert len(metrics) == 2
    if method == "feedback_ctrl":  # no model, no exploration: F* = F0 + K d with d >= 0
        assert [r["policy"] for r in metrics] == ["learned", "learned"]
        assert all(r["model_points"] is None for r in metrics)
        assert all(r["mean_force"] >= cfg.method.base_force for r in metrics)
        return
    # the first trial explores with the seed's random forces, whatever the method
    assert metrics[0]["policy"] == "random" and metrics[1]["policy"] == "learned"
    for key in ("mean_force", "grasp_duration", "held", "duration", "max_slip_mm"):
        assert metrics[0][key] == random_trial[key], key


@pytest.fixture(scope="module")
def random_trial(tmp_path_factory):
    """The random trial of the default method, energy-based, at TINY's seed."""
    out = tmp_path_factory.mktemp("reference")
    cfg = load_config(TINY + [f"out_dir={out}", "loop.trials=1", "log.plots=false"])
    (row,) = train(cfg, echo=lambda *a: None)
    return row


def test_the_sim_realistic_recipe_runs_the_learning_loop(tmp_path):
    """env=sim_realistic: the same physics and the same random trial as env=sim (its forces are
    drawn from the seed alone), but measured through the noisy, biased, quantised sensor; the
    learned trial plans on a model fitted to those measurements."""
    from envs.shadow_hand.sensors import TactileSensorConfig

    base = TINY + [f"out_dir={tmp_path}", "log.plots=false"]
    cfg = load_config(base + ["env=sim_realistic", "run_name=real", "loop.trials=2"])
    run = LearningRun(cfg, echo=lambda *a: None)
    assert run.env.base_env.sensor_cfg == TactileSensorConfig.realistic()
    real = run.run()
    ideal = train(load_config(base + ["run_name=ideal", "loop.trials=1"]), echo=lambda *a: None)
    assert [r["policy"] for r in real] == ["random", "learned"]
    # the model is refit after each trial on every step so far (0.1 s each)
    steps = [round(r["duration"] / 0.1) for r in real]
    assert [r["model_points"] for r in real] == [steps[0], steps[0] + steps[1]]
    assert real[0]["mean_force"] == ideal[0]["mean_force"]
    assert real[0]["grasp_duration"] == ideal[0]["grasp_duration"]
    assert real[0]["max_slip_mm"] == ideal[0]["max_slip_mm"]  # the same physics
    # but other measurements: the mass estimate is the noisy sensor's
    assert real[0]["mass_estimate_final"] != ideal[0]["mass_estimate_final"]
    for r in real:
        assert r["mass_rel_err"] < 0.5, r  # still an estimate of the 0.9 kg, not noise


def test_resume_continues_where_the_checkpoint_left_off(tmp_path):
    base = TINY + [f"out_dir={tmp_path}"]
    full = train(load_config(base + ["run_name=full"]), echo=lambda *a: None)
    # stop after two trials, then resume in a fresh process-like object
    cfg = load_config(base + ["run_name=part"])
    run = LearningRun(cfg, echo=lambda *a: None)
    run.run_trial()
    run.checkpoint()
    run.run_trial()
    run.checkpoint()
    cfg.resume = str(tmp_path / "part")
    resumed = train(cfg, echo=lambda *a: None)

    def strip(metrics):
        return [{k: v for k, v in r.items() if k not in TIMING} for r in metrics]

    assert len(resumed) == 3
    assert strip(resumed) == strip(full)


def test_corrupt_or_foreign_checkpoint_gives_a_clear_error(tmp_path):
    run_dir = tmp_path / "c"
    cfg = load_config(TINY + [f"out_dir={tmp_path}", "run_name=c", f"resume={run_dir}"])
    run_dir.mkdir()
    (run_dir / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="unreadable"):
        LearningRun(cfg).restore()
    torch.save({"version": 999}, run_dir / "checkpoint.pt")
    with pytest.raises(CheckpointError, match="version"):
        LearningRun(cfg).restore()
    LearningRun(cfg).checkpoint()
    other = load_config(TINY + [f"out_dir={tmp_path}", "run_name=c", "seed=5", f"resume={run_dir}"])
    with pytest.raises(CheckpointError, match="another configuration"):
        LearningRun(other).restore()


def test_a_new_run_under_a_used_name_keeps_the_old_one(tmp_path):
    cfg = load_config(TINY + [f"out_dir={tmp_path}", "run_name=same", "loop.trials=1"])
    train(cfg, echo=lambda *a: None)
    train(cfg, echo=lambda *a: None)
    assert len([p for p in tmp_path.iterdir() if p.name.startswith("same")]) == 2


def test_sigkill_mid_trial_resumes_to_the_same_trials(tmp_path):
    cli = [sys.executable, "-m", "torchrl_energy.cli", "train", *TINY, f"out_dir={tmp_path}"]
    env = dict(os.environ, MUJOCO_GL="disable")
    subprocess.run(cli + ["run_name=ref"], check=True, env=env, capture_output=True)
    proc = subprocess.Popen(cli + ["run_name=kill"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    ckpt = tmp_path / "kill" / "checkpoint.pt"
    deadline = time.time() + 120
    while time.time() < deadline and not ckpt.exists():
        time.sleep(0.05)
    time.sleep(0.3)  # into the next trial
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert ckpt.exists()
    done = len(rows(tmp_path / "kill"))
    assert done < 3, "the run finished before it could be killed; make the trials longer"
    subprocess.run(
        [sys.executable, "-m", "torchrl_energy.cli", "train", f"resume={tmp_path / 'kill'}"],
        check=True, env=env, capture_output=True,
    )  # fmt: skip
    assert rows(tmp_path / "kill") == rows(tmp_path / "ref")


def test_eval_and_plot_commands_on_a_finished_run(tmp_path, capsys):
    from torchrl_energy.cli import main

    cfg = load_config(TINY + [f"out_dir={tmp_path}", "run_name=ev"])
    train(cfg, echo=lambda *a: None)
    assert main(["eval", str(tmp_path / "ev"), "--trials", "2"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    assert [r["eval_trial"] for r in lines] == [0, 1]
    assert all(0 < r["grasp_duration"] <= 2.0 + 1e-6 for r in lines)  # TINY trials last 2 s
    out = tmp_path / "overlay.png"
    assert main(["plot", str(tmp_path / "ev"), str(tmp_path / "ev"), "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    assert main(["eval", str(tmp_path / "missing")]) == 2


@pytest.mark.slow
def test_learning_holds_longer_than_the_random_trial_end_to_end(tmp_path):
    """The method's claim, end to end: 0.9 kg Z-lift, the default recipe (1 random trial, then
    pMPC on the model learned so far), 4 trials of up to 25 s. Measured (seed 0): the random
    trial held 3.1 s (mean F* 7.8 N), the learned trials 25.0 / 25.0 / 25.0 s (median 25.0 s, mean
    F* 14.3 / 14.6 / 14.6 N, final mass estimates 0.906 / 0.907 / 0.906 kg); 225-395 s of wall
    time on 2 shared cores."""
    import statistics

    cfg = load_config(
        [f"out_dir={tmp_path}", "run_name=e2e", "loop.trials=4", "loop.success_trials=0",
         "log.rerun=false", "log.plots=false", "log.progress=false"]
    )  # fmt: skip
    metrics = train(cfg, echo=lambda *a: None)
    assert [r["policy"] for r in metrics] == ["random", "learned", "learned", "learned"]
    random_s = metrics[0]["grasp_duration"]
    learned = [r["grasp_duration"] for r in metrics[1:]]
    assert statistics.median(learned) > random_s, (random_s, learned)
