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


def write_run(root: Path, task: str, method: str, seed: int, rows: list[dict]) -> None:
    run = root / f"{task}_{method}_seed{seed}"
    run.mkdir(parents=True)
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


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
    )
    write_run(
        study_dir,
        "zlift_900g",
        "energy_tactile",
        1,
        [row(0, 5.0, 5.0, 6.0, policy="random"), row(1, 30.0, 25.0, 11.0, err=0.04)],
    )
    write_run(
        study_dir,
        "zlift_900g",
        "energy_tactile",
        2,
        [row(0, 2.0, 2.0, 5.0, policy="random"), row(1, 4.0, 2.0, 4.0, err=0.06)],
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
        )
    for method, force in (("energy_tactile", 5.0), ("object_observed", 14.0)):  # both hold
        write_run(
            comp_dir,
            "xzcircle_900g",
            method,
            0,
            [row(k, 25.0 * (k + 1), 25.0, force) for k in range(3)],
        )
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
