"""The study table is regenerated from run directories and matches their metrics files."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_study():
    spec = importlib.util.spec_from_file_location("study", ROOT / "benchmarks" / "study.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_run(root: Path, task: str, seed: int, rows: list[dict], done: bool = True) -> None:
    run = root / f"{task}_energy_tactile_seed{seed}"
    run.mkdir(parents=True)
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if done:  # the loop marks a finished run
        (run / "done").write_text("")


def row(t, duration, err, force):
    return {
        "interaction_time": t,
        "grasp_duration": duration,
        "mass_rel_err": err,
        "mean_force": force,
    }


def test_table_matches_the_fixture_runs(tmp_path):
    study = load_study()
    write_run(tmp_path, "zlift_900g", 0, [row(3.0, 3.0, None, 7.0), row(28.0, 25.0, 0.02, 9.0)])
    write_run(tmp_path, "zlift_900g", 1, [row(5.0, 5.0, 0.5, 6.0), row(30.0, 25.0, 0.04, 8.0)])
    write_run(tmp_path, "zlift_900g", 2, [row(2.0, 2.0, 0.1, 5.0), row(4.0, 2.0, 0.06, 4.0)])
    write_run(tmp_path, "yrotate_100g", 0, [row(1.0, 1.0, None, 2.0)])
    # a run still in progress is not counted
    write_run(tmp_path, "yrotate_100g", 1, [row(1.0, 25.0, 0.01, 3.0)], done=False)
    pairs = {p["task"]: p for p in study.summarize_runs(str(tmp_path), seeds=3)}
    assert set(pairs) == {"zlift_900g", "yrotate_100g"}
    z = pairs["zlift_900g"]
    # first 25 s grasp at 28 and 30 s, never in seed 2 (infinite): median 30
    assert (z["runs"], z["reached_25s"], z["median_time_to_25s"]) == (3, 2, 30.0)
    assert z["median_final_mass_rel_err"] == 0.04 and z["median_final_force"] == 8.0
    y = pairs["yrotate_100g"]
    assert y["median_time_to_25s"] is None and y["median_final_mass_rel_err"] is None
    md = study.table(list(pairs.values()))
    assert "| zlift_900g | 3 | 2 | 30.0 | 4.0% | 8.00 |" in md
    assert "| yrotate_100g | 1 | 0 | never | - | 2.00 |" in md
    assert not math.isnan(z["median_final_force"])


def test_recipe_overrides_reach_every_run_of_the_sweep_and_task_or_seed_are_refused(
    tmp_path, monkeypatch
):
    """``study.py KEY=VALUE ...`` (a study of another model setting) passes the overrides to the
    sweep's command; task and seed belong to the study and are refused by name."""
    import pytest

    study = load_study()
    seen = []

    class Stop(Exception):
        pass

    def fake_run(cmd, **kw):
        seen.append(cmd)
        raise Stop

    monkeypatch.setattr(study.subprocess, "run", fake_run)
    with pytest.raises(Stop):
        study.main(["--seeds", "2", "--out", str(tmp_path), "model.num_features=512"])
    assert seen[0][-2:] == ["model.num_features=512", "hydra.launcher.n_jobs=2"]
    assert "seed=0,1" in seen[0]
    for bad in ("seed=3", "task=zlift_100g", "model.num_features"):
        with pytest.raises(SystemExit):
            study.main(["--out", str(tmp_path), bad])
    assert len(seen) == 1  # nothing ran for the refused ones
