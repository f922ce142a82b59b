"""RESULTS.md is regenerated from the run data: fixture runs give the expected tables, and the
committed RESULTS.md matches what docs/data renders to."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def load(name: str):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def row(k, t, duration, force, err=0.02, policy="learned"):
    return {"trial": k, "policy": policy, "grasp_duration": duration, "interaction_time": t,
            "mass_estimate_final": 0.9 * (1 + err), "true_mass": 0.9, "mass_rel_err": err,
            "mean_force": force, "max_slip_mm": 1.0}  # fmt: skip


def write_run(
    root: Path, task: str, method: str, seed: int, rows: list[dict], done: bool = False
) -> None:
    run = root / f"{task}_{method}_seed{seed}"
    run.mkdir(parents=True)
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if done:  # the loop marks a finished run
        (run / "done").write_text("")


TEMPLATE = """# R
<!-- BEGIN generated:study -->
stale
<!-- END generated:study -->
text kept
<!-- BEGIN generated:comparison -->
<!-- END generated:comparison -->
"""


def test_fixture_runs_regenerate_the_tables(tmp_path):
    results = load("results")
    out = tmp_path / "out"
    study_dir, comp_dir = out / "study", out / "comparison"
    write_run(
        study_dir,
        "zlift_900g",
        "energy_tactile",
        0,
        [row(0, 3.0, 3.0, 7.0, policy="random"), row(1, 28.0, 25.0, 9.0)],
        done=True,
    )
    write_run(
        study_dir,
        "zlift_900g",
        "energy_tactile",
        1,
        [row(0, 5.0, 5.0, 6.0, policy="random"), row(1, 30.0, 25.0, 11.0, err=0.04)],
        done=True,
    )
    write_run(
        study_dir,
        "zlift_900g",
        "energy_tactile",
        2,
        [row(0, 2.0, 2.0, 5.0, policy="random"), row(1, 4.0, 2.0, 4.0, err=0.06)],
        done=True,
    )
    for method, durations in {"energy_tactile": [25.0, 25.0, 25.0],
                              "interaction_observed": [20.0, 25.0, 25.0],
                              "object_observed": [10.0, 12.0, 14.0],
                              "feedback_ctrl_k10": [1.0, 2.0, 3.0]}.items():  # fmt: skip
        write_run(
            comp_dir,
            "zlift_900g",
            method,
            0,
            [row(k, 25.0 * (k + 1), d, 8.0) for k, d in enumerate(durations)],
            done=True,
        )
    for method, force in (("energy_tactile", 5.0), ("object_observed", 14.0)):  # both hold
        write_run(
            comp_dir,
            "xzcircle_900g",
            method,
            0,
            [row(k, 25.0 * (k + 1), 25.0, force) for k in range(3)],
            done=True,
        )
    # a run still in progress is not a whole run: not collected
    write_run(study_dir, "zlift_900g", "energy_tactile", 3, [row(0, 1.0, 1.0, 3.0)], done=False)
    data = tmp_path / "data"
    found = results.collect(out, data)
    assert found["study_runs"] == 3 and found["comparison_runs"] == 6
    doc = tmp_path / "RESULTS.md"
    doc.write_text(TEMPLATE)
    assert results.render(data, doc) == ["study", "comparison"]
    text = doc.read_text()
    assert "stale" not in text and "text kept" in text
    # first 25 s grasp at 28 and 30 s, never in seed 2: median 30; final errors 2/4/6% -> 4%;
    # final forces 9/11/4 -> 9
    assert "| zlift_900g | 3 | 2 | 30.0 | 4.0% | 9.00 |" in text
    assert "3 runs (3 seeds per pair" in text
    # comparison: mean of the last 3 trials / their mean force
    assert "| energy_tactile | 25.0 s / 8.0 N | 25.0 s / 5.0 N | - | 1 |" in text
    assert "| interaction_observed | 23.3 s / 8.0 N | - | - | 1 |" in text
    assert "| object_observed | 12.0 s / 8.0 N | 25.0 s / 14.0 N | - | 1 |" in text
    assert (
        "Beats the best Feedback-Ctrl gain: 1 of 3 (z_lift); beats Object-Observed: 1 of 3" in text
    )
    assert "equal to Object-Observed on xz_circle." in text  # a tie is not a win
    # learned trials under 25 s (feedback_ctrl does not learn: not counted)
    assert "energy_tactile 0 of 6; object_observed 3 of 6; interaction_observed 1 of 3." in text
    for png in ("study.png", "study_pairs.png", "study_forces.png"):
        assert (tmp_path / png).stat().st_size > 10_000


def test_study_before_after_flags_pairs_worse_beyond_the_earlier_spread(tmp_path):
    """Per pair, this code's study beside an earlier one: a pair is worse where 95% of the
    differences between resamples of the two studies' seeds put its median time to 25 s, median
    mass error or share of lost learned trials above the earlier study's (or its share of runs
    reaching 25 s below); a difference that seed noise explains is not."""
    results = load("results")

    def run(t_first: float, err: float, lost: bool = False) -> list[dict]:
        rows = [row(0, 3.0, 3.0, 7.0, policy="random")]
        rows += [row(1, t_first, 25.0, 8.0, err=err)]
        rows += [row(2, t_first + 25.0, 10.0 if lost else 25.0, 8.0, err=err)]
        return rows

    before = {"zlift_900g": [run(28.0, 0.01), run(30.0, 0.02), run(32.0, 0.03), run(34.0, 0.04)],
              "xzcircle_900g": [run(28.0, 0.01), run(30.0, 0.02), run(32.0, 0.03),
                                run(34.0, 0.04)]}  # fmt: skip
    now = {
        "zlift_900g": [run(29.0, 0.02), run(31.0, 0.03)],  # inside the spread
        "xzcircle_900g": [run(40.0, 0.02), run(42.0, 0.02, lost=True)],
    }  # slower, loses one
    planner = {"method": "cem", "candidates": 16, "elites": 4, "iterations": 2, "particles": 8,
               "horizon": 10}  # fmt: skip
    data = tmp_path / "data"
    data.mkdir()
    (data / "study_runs.json").write_text(json.dumps({"planner": planner, "runs": now}))
    (data / "study_runs_before.json").write_text(json.dumps(
        {"planner": {**planner, "candidates": 64, "elites": 8, "iterations": 4},
         "runs": before}))  # fmt: skip
    text = results.render_study_before_after(data)
    assert "CEM 16 x 2 (top 4), 8 particles, 2 seeds per pair" in text
    assert "CEM 64 x 4 (top 8), 8 particles, 4 seeds per pair" in text
    # before: times 28/30/32/34 (median 31.0), errors 1-4%; seeds 0-1 alone: 29.0
    rows = {ln.split(" | ")[0][2:]: ln for ln in text.splitlines() if ln.startswith("| ")}
    zl, xz = rows["zlift_900g"], rows["xzcircle_900g"]
    assert zl.startswith("| zlift_900g | 31.0 [") and "] / 29.0 / 30.0 | 2.5% [" in zl
    lo, hi = (float(x) for x in zl.split("[")[1].split("]")[0].split("-"))
    assert 28.0 <= lo < 31.0 < hi <= 34.0  # the median's resampling range, inside the data
    # now 30.0 and 2.5%: inside the spread of both studies
    assert zl.endswith("| 0/8 / 0/4 | no |")
    # now 41.0 against 28-34 in every resample: worse; 1 lost of 4 learned trials in 2 runs is
    # not (a resample of the two runs without the lost one, a quarter of them, loses none)
    assert xz.endswith("| 0/8 / 1/4 | time |")
    assert "worse beyond the seed spread: 1 of 2 (xzcircle_900g)." in text
    # a pair of the same runs is never worse than itself, whatever its losses
    (data / "study_runs.json").write_text(json.dumps({"planner": planner, "runs": before}))
    assert "worse beyond the seed spread: 0 of 2." in results.render_study_before_after(data)
    # the same times and errors at a firmer final grasp (12 N against 8 N): worse by its force
    firm = [[{**r, "mean_force": 12.0} for r in rows] for rows in before["zlift_900g"]]
    (data / "study_runs.json").write_text(json.dumps(
        {"planner": planner, "runs": {**before, "zlift_900g": firm}}))  # fmt: skip
    text = results.render_study_before_after(data)
    assert "| 8.00 (8.00-8.00) / 12.00 | 0/8 / 0/8 | force |" in text


def test_committed_results_match_the_committed_data(tmp_path):
    results = load("results")
    data = ROOT / "docs" / "data"
    if not (data / "study_runs.json").exists():
        pytest.skip("no published study data")
    doc = tmp_path / "RESULTS.md"
    shutil.copy(ROOT / "docs" / "RESULTS.md", doc)
    results.render(data, doc)
    assert doc.read_text() == (ROOT / "docs" / "RESULTS.md").read_text(), (
        "docs/RESULTS.md is out of date with docs/data: run python benchmarks/results.py"
    )


def test_dynamic_comparison_summary_and_table(tmp_path):
    """Per pair and method: medians over seeds of the last 3 trials, the force over the pair's
    least holding force, lost learned trials, and which pairs separate the learning methods."""
    results = load("results")
    comparison = load("comparison")
    out = tmp_path / "out"
    src = out / "dynamic_comparison"

    def slip_row(k, duration, force, slip, policy="learned"):
        return {**row(k, 25.0 * (k + 1), duration, force, policy=policy), "max_slip_mm": slip}

    # dyn_zlift_900g (least hold 5.5 N): both learning methods hold, E-Tactile slips 4x more
    # dyn_xzcircle_900g (least hold 8.5 N): both hold, same slip: a tie
    for seed, force in enumerate((11.0, 13.0, 12.0)):  # median final force 12 -> 12/5.5 = 2.18x
        write_run(src, "dyn_zlift_900g", "energy_tactile", seed,
                  [slip_row(0, 2.0, 7.0, 10.0, "random")]
                  + [slip_row(k, 25.0, force, 4.0) for k in range(1, 4)])  # fmt: skip
        write_run(src, "dyn_zlift_900g", "interaction_observed", seed,
                  [slip_row(0, 2.0, 7.0, 10.0, "random"), slip_row(1, 3.0, 6.0, 10.0)]
                  + [slip_row(k, 25.0, 9.0, 1.0) for k in range(2, 5)])  # fmt: skip
        for method in ("energy_tactile", "interaction_observed"):
            write_run(src, "dyn_xzcircle_900g", method, seed,
                      [slip_row(k, 25.0, 10.0, 3.0) for k in range(3)])  # fmt: skip
        # Energy-Tactile+Slip ends 3.3 s shorter on xz-circle: reported, but the separation rule
        # (fixed before the tier ran) is over the paper's four learning methods
        write_run(src, "dyn_xzcircle_900g", "energy_tactile_slip", seed,
                  [slip_row(k, d, 9.0, 2.0) for k, d in enumerate((25.0, 20.0, 20.0))])  # fmt: skip
    # an unfinished run (no "done") is left out
    write_run(src, "dyn_zlift_900g", "energy_tactile", 3, [slip_row(0, 1.0, 1.0, 1.0)])
    for d in src.iterdir():
        if not d.name.endswith("seed3"):
            (d / "done").write_text("finished\n")
    methods = comparison.DYN_METHODS.split(",")
    runs = comparison.load_tier_runs(str(src), comparison.DYN_TASKS, methods, list("0123"))
    least = {"dyn_zlift_900g": 5.5, "dyn_xzcircle_900g": 8.5}
    summ = comparison.dynamic_summary(runs, least)
    et = summ["pairs"]["dyn_zlift_900g"]["energy_tactile"]
    assert et["seeds"] == 3 and et["final_grasp_duration"] == 25.0
    assert et["final_force"] == 12.0 and et["force_over_least"] == round(12.0 / 5.5, 2)
    assert et["final_slip_mm"] == 4.0 and et["slip_per_trial"] == [10.0, 4.0, 4.0, 4.0]
    assert et["learned_lost"] == [0, 9] and et["time_to_25s"] == 50.0 and et["reached"] == 3
    io = summ["pairs"]["dyn_zlift_900g"]["interaction_observed"]
    assert io["learned_lost"] == [3, 12] and io["time_to_25s"] == 75.0
    assert summ["separated"] == ["dyn_zlift_900g"]  # 4 mm >= 2 x 1 mm; xz-circle ties
    data = tmp_path / "data"
    data.mkdir()
    # no seed has all 17 x 7 runs here: whole seeds only (the default) collects nothing
    assert results.collect_dynamic_comparison(out, data) == {}
    assert results.collect_dynamic_comparison(out, data, whole_seeds=False) == {
        "dynamic_comparison_runs": 15
    }
    doc = tmp_path / "RESULTS.md"
    doc.write_text("<!-- BEGIN generated:dynamic_comparison -->\n"
                   "<!-- END generated:dynamic_comparison -->\n")  # fmt: skip
    text = results.render_dynamic_comparison(data)
    assert "15 of 595 runs" in text and "(the sweep goes on where it stopped" in text
    assert "2 pairs have every method" not in text and "0 pairs have every method" in text
    assert "| dyn_zlift_900g | - | 25.0 / 12.0 N | 25.0 / 9.0 N |" in text  # no least-hold file
    assert "| dyn_zlift_900g | 4.0 / 0 of 9 / 50.0 | 1.0 / 3 of 12 / 75.0 |" in text
    assert "do not all tie" in text and "1 of 2 (dyn_zlift_900g; target >= 3)" in text
    assert ("| dyn_xzcircle_900g | 3.0 / 0 of 9 / 25.0 | 3.0 / 0 of 9 / 25.0 "
            "| 2.0 / 6 of 9 / 25.0 |") in text  # fmt: skip
    for other in ("E-Tactile", "I-Observed"):
        assert (f"- E-T+Slip against {other}: longer final grasp on 0, shorter on 1, less final "
                "slip on 1, less force on 1 of 1 pairs.") in text  # fmt: skip
    assert "E-T+Slip 6 of 9" in text  # 2 learned trials of 3 seeds lost


def test_lead_times_of_learned_losses_from_a_runs_checkpoint(tmp_path):
    """A run whose lost learned trial shows a residual spike 1.9 s and a P^D spike 0.9 s before
    the loss: the per-run rule gives those leads; a lost random trial is left out."""
    import torch
    from tensordict import TensorDict

    comparison = load("comparison")

    def trial(steps, spike_e=None, spike_d=None, ripple=1.0):
        k = torch.arange(steps, dtype=torch.float64)
        state = torch.zeros(steps, 11, dtype=torch.float64)
        state[:, 3] = 0.01  # P~^R, J/kg
        state[:, 0] = 0.009 + ripple * 1e-5 * torch.sin(k)  # P^A: m = 0.9 up to a small ripple
        state[:, 10] = ripple * 1e-5 * (1 + torch.cos(k))  # P^D of a firm grasp
        if spike_e is not None:
            state[spike_e:, 0] = 0.02
        if spike_d is not None:
            state[spike_d:, 10] = 0.05
        return state

    # the lost trial's ripple stays under the held trials' 99th percentile until its spikes
    parts = [trial(30), trial(80), trial(80, spike_e=60, spike_d=70, ripple=0.3), trial(80)]
    policies = ["random", "learned", "learned", "learned"]
    held = [False, True, False, True]
    # the loop's rows: a lost trial's grasp_duration counts the steps before the losing one
    rows = [{"trial": k, "policy": pol, "duration": len(p) * 0.1,
             "grasp_duration": (len(p) - (0 if h else 1)) * 0.1, "held": h, "mean_force": 6.0}
            for k, (p, pol, h) in enumerate(zip(parts, policies, held, strict=True))]  # fmt: skip
    state = torch.cat(parts)
    data = TensorDict({"next": {"energy": {"state": state.float(),
                                           "valid": torch.ones(len(state), 1, dtype=torch.bool)}}},
                      batch_size=[len(state)])  # fmt: skip
    run = tmp_path / "out" / "dyn_zlift_900g_energy_tactile_slip_seed0"
    run.mkdir(parents=True)
    torch.save({"config": {"task": {"control_period": 0.1}}, "metrics": rows, "data": data},
               run / "checkpoint.pt")  # fmt: skip
    (run / "done").write_text("finished\n")
    signals = comparison.run_signals(str(run))
    assert [t["held"] for t in signals] == [False, True, False, True]
    assert signals[1]["residual"][40] == pytest.approx(0.0, abs=2e-5)  # e = 0 up to the ripple
    leads = comparison.dynamic_leads(str(tmp_path / "out"), ["dyn_zlift_900g"], ["0"])
    slip = leads["energy_tactile_slip"]
    assert slip["runs"] == 1 and slip["residual"]["lost_trials"] == 1  # the random loss is out
    assert slip["residual"]["lead_times"] == [pytest.approx(1.9)]
    assert slip["dissipation"]["lead_times"] == [pytest.approx(0.9)]
    assert slip["residual"]["lead_share_0p5s"] == 1.0
    # calibrated to <= 10% false alarms: the threshold is the held trials' highest peak after
    # the first 2 s, crossed by neither held trial; the spikes still lead by 1.9 s / 0.9 s
    assert slip["residual"]["held_trials_with_alarm_fa10"] == [0, 2]
    assert slip["residual"]["lead_times_fa10"] == [pytest.approx(1.9)]
    assert slip["dissipation"]["lead_times_fa10"] == [pytest.approx(0.9)]
    assert leads["energy_tactile"]["runs"] == 0


def test_the_dynamic_sweep_resumes_with_only_the_runs_still_to_do(tmp_path):
    comparison = load("comparison")
    out = tmp_path / "dyn"
    write_run(out, "dyn_zlift_900g", "energy_tactile", 0, [row(0, 25.0, 25.0, 5.0)])
    (out / "dyn_zlift_900g_energy_tactile_seed0" / "done").write_text("finished\n")
    write_run(out, "dyn_zlift_900g", "fixed_force_14n", 0, [row(0, 25.0, 25.0, 14.0)])  # no done
    tasks, methods = ("dyn_zlift_900g", "dyn_prism_zlift"), ("energy_tactile", "fixed_force_14n")
    assert comparison.pending(str(out), tasks, methods, 0) == [
        ("dyn_zlift_900g", "fixed_force_14n"), ("dyn_prism_zlift", "energy_tactile"),
        ("dyn_prism_zlift", "fixed_force_14n")]  # fmt: skip
    assert len(comparison.pending(str(out), tasks, methods, 1)) == 4


def test_ablation_runs_summary_and_table(tmp_path):
    """Variants' runs from their own directories (the dynamic tier's ``full`` from the method
    comparison's), totals per variant and the rendered tables."""
    results = load("results")
    out = tmp_path / "out"
    held = [row(k, 25.0 * (k + 1), 25.0, 6.0) for k in range(3)]
    lost = [row(k, 25.0 * (k + 1), d, 3.0) for k, d in enumerate((25.0, 4.0, 2.0))]
    for seed in range(3):
        write_run(out / "ablations" / "default", "zlift_900g", "energy_tactile", seed, held)
        write_run(out / "ablations" / "default", "zlift_900g", "energy_tactile_no_energy", seed,
                  lost)  # fmt: skip
        write_run(out / "dynamic_comparison", "dyn_zlift_900g", "energy_tactile", seed, held)
        write_run(out / "ablations" / "dynamic", "dyn_zlift_900g", "energy_tactile_no_effort",
                  seed, lost if seed else held)  # fmt: skip
    # the comparison's Energy-Tactile+Slip runs join the dynamic tier's table as the taxels
    # variant's other arm (seed 0 only here)
    write_run(out / "dynamic_comparison", "dyn_zlift_900g", "energy_tactile_slip", 0,
              [row(k, 25.0 * (k + 1), 25.0, 5.0) for k in range(3)])  # fmt: skip
    for d in out.glob("*/*/*_seed*"):
        (d / "done").write_text("finished\n")
    for d in out.glob("dynamic_comparison/*_seed*"):
        (d / "done").write_text("finished\n")
    data = tmp_path / "data"
    data.mkdir()
    assert results.collect_ablations(out, data) == {"ablation_runs": 13}
    text = results.render_ablations(data)
    # default tier: full holds on 1 of 1 pair, no_energy's median final is 10.3 s, 2 x 3 lost
    assert "| full | 3 of 9 | 1 of 1 | 0 of 9 | 6.0 | - |" in text
    assert "| no_energy | 3 of 9 | 0 of 1 | 6 of 9 | 3.0 | - |" in text
    assert "| zlift_900g | 25.0 s / 6.0 N | 10.3 s / 3.0 N |" in text
    # dynamic tier: full from the comparison's directory; no_effort lost on 2 of 3 seeds
    assert "| full | 3 of 51 | 1 of 1 | 0 of 9 | 6.0 | - |" in text
    assert "| no_effort | 3 of 51 | 0 of 1 | 4 of 9 | 3.0 | - |" in text
    assert "| with_dissipation | 1 of 51 | 1 of 1 | 0 of 3 | 5.0 | - |" in text
    assert "| dyn_zlift_900g | 25.0 s / 6.0 N | 10.3 s / 3.0 N | 25.0 s / 5.0 N |" in text
    # the comparison's runs alone are no ablation
    only = tmp_path / "only"
    write_run(only / "dynamic_comparison", "dyn_zlift_900g", "energy_tactile_slip", 0, held)
    (only / "dynamic_comparison" / "dyn_zlift_900g_energy_tactile_slip_seed0" / "done").write_text(
        "finished\n"
    )
    assert results.collect_ablations(only, tmp_path / "data2") == {}


def test_ablation_collect_keeps_stored_runs_and_replaces_a_seed_run_again(tmp_path):
    """A sweep finished part by part on machines that keep no ``benchmarks/out``: each collect
    adds its seeds to ``docs/data`` and keeps the others; a seed collected again replaces its
    run; a file written before runs carried their seed reads as seeds from the first."""
    results = load("results")
    data = tmp_path / "data"
    data.mkdir()
    dyn = "dyn_zlift_900g"

    def collect_one(name, seed, force):
        out = tmp_path / name
        write_run(out / "ablations" / "dynamic", dyn, "energy_tactile_no_effort", seed,
                  [row(0, 25.0, 25.0, force)], done=True)  # fmt: skip
        return results.collect_ablations(out, data)

    assert collect_one("first", 1, 7.0) == {"ablation_runs": 1}
    assert collect_one("second", 0, 6.0) == {"ablation_runs": 2}
    rec = json.loads((data / "ablation_runs.json").read_text())
    assert rec["seeds"]["dynamic"]["no_effort"][dyn] == ["0", "1"]  # in seed order
    assert [r[0]["mean_force"] for r in rec["runs"]["dynamic"]["no_effort"][dyn]] == [6.0, 7.0]
    assert collect_one("third", 1, 9.0) == {"ablation_runs": 2}  # seed 1 again: replaced
    rec = json.loads((data / "ablation_runs.json").read_text())
    assert [r[0]["mean_force"] for r in rec["runs"]["dynamic"]["no_effort"][dyn]] == [6.0, 9.0]
    # nothing new to collect: the file is left as it is
    assert results.collect_ablations(tmp_path / "empty", data) == {}
    assert json.loads((data / "ablation_runs.json").read_text()) == rec
    # a file without seeds: its two runs are seeds 0 and 1, and seed 2 joins them
    del rec["seeds"]
    (data / "ablation_runs.json").write_text(json.dumps(rec))
    assert collect_one("fourth", 2, 5.0) == {"ablation_runs": 3}
    rec = json.loads((data / "ablation_runs.json").read_text())
    assert rec["seeds"]["dynamic"]["no_effort"][dyn] == ["0", "1", "2"]
    # a seed list that does not match its runs is an error naming the field
    rec["seeds"]["dynamic"]["no_effort"][dyn] = ["0"]
    (data / "ablation_runs.json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match=f"seeds.dynamic.no_effort.{dyn} names 1"):
        collect_one("fifth", 0, 6.0)


def test_ablations_run_the_taxel_arm_on_the_dynamic_tier_only(tmp_path, monkeypatch):
    """``taxels`` controls for Energy-Tactile+Slip, which the dynamic tier's comparison alone
    runs: the whole ablation command sweeps it there and skips it on the default tier."""
    ablations = load("ablations")
    calls = []
    monkeypatch.setattr(
        ablations, "sweep", lambda tier, variant, *a, **k: calls.append((tier, variant))
    )
    ablations.main(["--variants", "no_energy,taxels", "--out", str(tmp_path / "ablations")])
    assert calls == [("default", "no_energy"), ("dynamic", "no_energy"), ("dynamic", "taxels")]


def test_rl_record_and_curves_render_from_docs_data(tmp_path):
    """The full rl.py run's summary is collected into bench/rl.json, and the section renders its
    figures per motion and algorithm, and the learning curves from the run store."""
    results, rl = load("results"), load("rl")
    out, data, docs = tmp_path / "out", tmp_path / "data", tmp_path / "docs"
    docs.mkdir()
    row_ = {"motion": "z_lift", "task": "zlift_900g", "least_hold_N": 4.0, "seeds": 3,
            "mbrl_time_to_25s": 28.2, "mbrl_time_to_efficient": None, "mbrl_lost_trials": 1,
            "mbrl_final_duration": 25.0,
            "mbrl_final_force": 7.1, "ppo_time_to_25s": 25.0, "ppo_final_duration": 24.1,
            "ppo_final_force": 6.4, "ppo_force_settled_s": 317.0, "ppo_trials": 100,
            "ppo_lost_trials": 5, "mbrl_advantage_ppo": 0.9, "ppo_time_to_efficient": 450.0,
            "mbrl_advantage_efficient_ppo": None,
            "distilled_final_duration": 25.0, "planner_final_duration": 25.0,
            "distilled_force": 6.8, "planner_force": 6.9, "distilled_max_slip_mm": 0.23,
            "planner_max_slip_mm": 0.24,
            "at_100hz": {"distilled_duration": 25.0, "distilled_force": 7.1,
                         "distilled_max_slip_mm": 0.43, "planner_duration": 24.0,
                         "planner_force": 8.2, "planner_max_slip_mm": 0.75}}  # fmt: skip
    summary = {"motions": [row_], "tier": "default", "efficient_x_least_hold": 1.5,
               "deployed_p50_ms": 0.02, "deployed_p99_ms": 0.09,
               "distilled_p50_ms": 0.3, "distilled_p99_ms": 0.7, "planner_p50_ms": 3.0,
               "planner_p99_ms": 3.6, "seeds": 3, "mbrl_trials": 10, "algos": ["ppo"],
               "ppo_budget_s": 2500.0, "sac_budget_s": 2500.0, "trial_s": 25.0}  # fmt: skip
    (out / "rl").mkdir(parents=True)
    (out / "rl" / "rl.json").write_text(json.dumps({**summary, "evals": []}))
    assert results.collect_rl(out, data) == {"rl": True}
    # the dynamic tier's learning curves alone (--no-distill): no distillation or latency keys
    dyn_row = {k: v for k, v in row_.items() if not k.startswith(("distill", "planner", "at_"))}
    dyn_row.update(task="dyn_zlift_900g_mu05", least_hold_N=10.0, ppo_time_to_25s=75.0,
                   mbrl_time_to_25s=28.1, mbrl_advantage_ppo=2.7, mbrl_time_to_efficient=28.1,
                   ppo_time_to_efficient=150.0, mbrl_advantage_efficient_ppo=5.3)  # fmt: skip
    dyn = {k: v for k, v in summary.items() if not k.endswith("_ms")}
    (out / "rl_dynamic").mkdir()
    cmd = "python benchmarks/rl.py --tier dynamic --no-distill --algos ppo"
    (out / "rl_dynamic" / "rl.json").write_text(
        json.dumps({**dyn, "tier": "dynamic", "motions": [dyn_row], "evals": [], "command": cmd})
    )
    assert results.collect_rl(out, data) == {"rl": True, "rl_dynamic": True}
    assert results.collect_rl(tmp_path / "none", data) == {}  # nothing to collect: kept
    store = rl.RunStore(str(data / "rl_runs.json"))
    for task in ("zlift_900g", "dyn_zlift_900g_mu05"):
        for algo, force in (("mbrl", 7.0), ("ppo", 6.0)):
            store.put((algo, task, 0, "o", []), {"target": 25.0, "wall_s": 1.0, "metrics": [
                {"trial": k, "held": True, "grasp_duration": 25.0,
                 "interaction_time": 25.0 * (k + 1), "mean_force": force}
                for k in range(3)]})  # fmt: skip
    text = results.render_rl(data, docs)
    assert "| zlift_900g | 4.0 | MBRL | 28.2 | - | 25.0 | 7.1 | - | 10 (1) | - |" in text
    ppo = "| zlift_900g | 4.0 | PPO | 25.0 | 450.0 | 24.1 | 6.4 | 317.0 | 100 (5) | 0.9x / - |"
    assert ppo in text
    assert "| zlift_900g | 100 Hz | 25.0 / 7.1 / 0.43 | 24.0 / 8.2 / 0.75 |" in text
    assert "0.02 / 0.09 (target p99 <= 0.2)" in text
    assert "at most 1.5 x the least holding force" in text
    assert (docs / "rl_curves.png").stat().st_size > 10_000
    text = results.render_rl(data, docs, "rl_dynamic")
    assert text.startswith(f"`{cmd}`")  # the command the run recorded
    ppo = "| dyn_zlift_900g_mu05 | 10.0 | PPO | 75.0 | 150.0 | 24.1 | 6.4 | 317.0 | 100 (5) |"
    assert f"{ppo} 2.7x / 5.3x |" in text
    assert "100 Hz" not in text and "Latency" not in text  # learning curves only
    assert "rl_dynamic_curves.png" in text and "zlift_900g |" not in text
    assert (docs / "rl_dynamic_curves.png").stat().st_size > 10_000


def test_a_study_of_another_setting_is_collected_with_its_wall_time_and_compared(tmp_path):
    """A finished ``study.py --out benchmarks/out/study_ssgp`` sweep -> study_runs_ssgp.json (its
    runs, planner and wall time); rendered beside the recipes' study and the earlier one."""
    results = load("results")
    out, data = tmp_path / "out", tmp_path / "data"
    data.mkdir()
    src = out / "study_ssgp"

    def rows(force):
        return [row(0, 3.0, 3.0, 7.0, policy="random"), row(1, 28.0, 25.0, force)]

    for seed in range(3):
        write_run(src, "zlift_900g", "energy_tactile", seed, rows(12.0), done=True)
    assert results.collect_study_variants(out, data) == {}  # the sweep has not finished
    (src / "study.json").write_text(json.dumps({"wall_s": 1234.5}))
    assert results.collect_study_variants(out, data) == {"study_ssgp": 3}
    rec = json.loads((data / "study_runs_ssgp.json").read_text())
    assert rec["wall_s"] == 1234.5 and rec["setting"] == "model.learn_frequencies=true"
    same = {"zlift_900g": [rows(6.0) for _ in range(3)]}
    for name in ("study_runs.json", "study_runs_before.json"):
        (data / name).write_text(json.dumps({"runs": same}))
    text = results.render_study_variant(data, "study_ssgp")
    assert (
        "`python benchmarks/study.py --seeds 3 --out benchmarks/out/study_ssgp "
        "model.learn_frequencies=true`: 3 runs, 1234 s of wall time on 2 processes" in text
    )
    assert "| 6.00 (6.00-6.00) / 12.00 | 0/3 / 0/3 | force |" in text  # twice the force
    assert "- Pairs worse beyond the seed spread: 1 of 1 (zlift_900g)." in text
    assert "- Against the study before the speed work (3 seeds): pairs worse" in text


def test_the_study_slice_sums_its_pairs_side_by_side_and_renders(tmp_path, monkeypatch):
    """before_after.py --study: one run per study pair of both versions, cores swapped from one
    pair to the next; the study's speed-up is the ratio of the sums; results.py renders it."""
    before_after, results = load("before_after"), load("results")
    calls = []

    def compare(before, trials, repeats, task, echo, swap):
        calls.append((task, swap, trials, repeats))
        this, old = (10.0, 30.0) if task.startswith("zlift") else (20.0, 20.0)
        return {"run_wall_s": this, "run_wall_s_before": old, "figures": {}}

    monkeypatch.setattr(before_after, "compare", compare)
    res = before_after.study_compare("abc1234", echo=lambda *a: None)
    assert [c[0] for c in calls] == load("study").TASKS  # all 9 pairs, in the study's order
    assert [c[1] for c in calls] == [False, True] * 4 + [False]  # cores swap pair by pair
    assert {c[2:] for c in calls} == {(10, 1)}
    # 3 Z-lift pairs at 10 s / 30 s, 6 others at 20 s / 20 s: (90 + 120) / (30 + 120)
    assert res["study_wall_s"] == 150.0 and res["study_wall_s_before"] == 210.0
    assert res["study_speedup"] == 1.4 and res["study_pair_speedups"]["zlift_100g"] == 3.0
    quick = before_after.study_compare("abc1234", quick=True, echo=lambda *a: None)
    assert list(quick["study_pair_speedups"]) == ["zlift_100g", "zlift_900g"]
    data = tmp_path / "data"
    (data / "bench").mkdir(parents=True)
    record = {"command": "python benchmarks/before_after.py --study", "machine": "m",
              "date": "d", "result": res}  # fmt: skip
    (data / "bench" / "before_after_study.json").write_text(json.dumps(record))
    text = results.render_speed(data)
    assert "150.0 s against 210.0 s in all, `study_speedup` = 1.4" in text
    assert "zlift_100g 3, xzcircle_100g 1," in text
