"""benchmarks/rl.py's run store: finished model-free runs kept across machines."""

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_rl():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("rl_bench", ROOT / "benchmarks" / "rl.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def result(durations, force=6.0):
    rows = [{"trial": k, "policy": "ppo", "held": d >= 25.0, "grasp_duration": d,
             "interaction_time": 25.0 * (k + 1), "mean_force": force, "max_slip_mm": 1.0,
             "mass_rel_err": 0.01, "ppo_loss_critic": 1.2}
            for k, d in enumerate(durations)]  # fmt: skip
    return {"metrics": rows, "target": 25.0, "wall_s": 12.5}


def test_a_stored_run_is_found_by_its_job_alone_and_survives_a_new_store(tmp_path):
    rl = load_rl()
    path = tmp_path / "rl_runs.json"
    job = ("ppo", "zlift_900g", 1, "out/a", ["algo.budget_s=2500.0"])
    store = rl.RunStore(str(path))
    assert store.get(job) is None
    store.put(job, result([3.0, 25.0]))
    # another process, another out dir: the same algorithm, task, seed and overrides match
    again = rl.RunStore(str(path))
    found = again.get(("ppo", "zlift_900g", 1, "elsewhere", ["algo.budget_s=2500.0"]))
    assert [m["grasp_duration"] for m in found["metrics"]] == [3.0, 25.0]
    assert "ppo_loss_critic" not in found["metrics"][0]  # only what the summary reads
    assert set(rl.STORED_KEYS) <= set(found["metrics"][0])
    # any difference in the job is another run
    for other in [("sac", "zlift_900g", 1, "o", ["algo.budget_s=2500.0"]),
                  ("ppo", "xzcircle_900g", 1, "o", ["algo.budget_s=2500.0"]),
                  ("ppo", "zlift_900g", 2, "o", ["algo.budget_s=2500.0"]),
                  ("ppo", "zlift_900g", 1, "o", ["algo.budget_s=750.0"])]:  # fmt: skip
        assert again.get(other) is None
    # a run put again replaces its entry
    again.put(job, result([25.0, 25.0, 25.0], force=5.0))
    runs = json.loads(path.read_text())["runs"]
    assert len(runs) == 1 and runs[0]["metrics"][-1]["mean_force"] == 5.0
    res = rl.RunStore(str(path)).result(job, "out/a")
    assert res["stored"] and rl._tail(res["metrics"], "mean_force") == 5.0
    assert rl._first_full(res["metrics"], res["target"]) == 25.0


def test_a_malformed_store_names_the_file_and_the_fix(tmp_path):
    rl = load_rl()
    path = tmp_path / "rl_runs.json"
    path.write_text(json.dumps([1, 2]))
    with pytest.raises(ValueError, match="rl_runs.json: expected .*restore it from git"):
        rl.RunStore(str(path))


def test_the_efficient_grasp_is_the_first_held_trial_near_the_least_holding_force():
    rl = load_rl()
    rows = result([25.0, 25.0, 12.0, 25.0, 25.0])["metrics"]
    for row, force in zip(rows, [9.0, 6.5, 5.0, 6.0, 5.5], strict=True):
        row["mean_force"] = force
    # least hold 4 N: at most 6 N. Trial 2 is at 5 N but lost; trial 3 holds at 6.0 N
    assert rl._first_efficient(rows, 25.0, 4.0) == 100.0
    assert rl._first_efficient(rows, 25.0, 3.0) == math.inf  # nothing held at <= 4.5 N
    assert rl._first_efficient(rows, 25.0, None) == math.inf  # no fixed-force record
    assert rl._first_full(rows, 25.0) == 25.0  # held from the first trial: says nothing here


def test_least_holds_read_both_tiers_fixed_force_records(tmp_path):
    rl = load_rl()
    (tmp_path / "bench").mkdir()
    pairs = [{"mass": 0.9, "motion": "z_lift", "hold_force": 4.0, "drop_force": 3.0},
             {"mass": 0.5, "motion": "z_lift", "hold_force": 2.5, "drop_force": 2.0}]  # fmt: skip
    (tmp_path / "bench" / "fixed_force.json").write_text(json.dumps({"result": {"pairs": pairs}}))
    dyn = [{"name": "dyn_zlift_900g_mu05", "least_hold_force": 10.0}]
    (tmp_path / "fixed_force_dynamic.json").write_text(json.dumps({"result": {"pairs": dyn}}))
    got = rl.least_holds({"a": "zlift_900g", "b": "zlift_500g", "c": "dyn_zlift_900g_mu05",
                          "d": "xzcircle_900g"}, data=str(tmp_path))  # fmt: skip
    assert got == {"zlift_900g": 4.0, "zlift_500g": 2.5, "dyn_zlift_900g_mu05": 10.0,
                   "xzcircle_900g": None}  # fmt: skip
    # the committed records hold every pair the benchmark runs
    for tasks in (rl.TASKS, rl.DYN_TASKS):
        assert all(v is not None for v in rl.least_holds(tasks).values())


def test_two_stores_on_one_file_keep_each_others_runs(tmp_path):
    """Two benchmarks writing one store (the default and the dynamic tier at once): neither
    drops a run the other wrote after it had read the file."""
    rl = load_rl()
    path = str(tmp_path / "rl_runs.json")
    a, b = rl.RunStore(path), rl.RunStore(path)  # both read the file before either wrote
    a.put(("ppo", "zlift_900g", 0, "o", []), result([25.0]))
    b.put(("ppo", "dyn_zlift_900g_mu05", 0, "o", []), result([3.0]))
    a.put(("ppo", "zlift_900g", 1, "o", []), result([25.0, 25.0]))
    runs = rl.RunStore(path).runs
    assert [(r["task"], r["seed"]) for r in runs] == [
        ("dyn_zlift_900g_mu05", 0), ("zlift_900g", 0), ("zlift_900g", 1)]  # fmt: skip
    # a run put again by one process replaces the file's entry, not added beside it
    b.put(("ppo", "zlift_900g", 0, "o", []), result([25.0, 25.0, 25.0]))
    runs = rl.RunStore(path).runs
    assert (
        len(runs) == 3
        and len(rl.RunStore(path).get(("ppo", "zlift_900g", 0, "o", []))["metrics"]) == 3
    )
