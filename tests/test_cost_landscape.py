"""benchmarks/cost_landscape.py: a run's planner cost against a constant F*, split into terms."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

from torchrl_energy.config import load_config
from torchrl_energy.loop import train

ROOT = Path(__file__).resolve().parents[1]
TINY = ["task.duration=2.0", "loop.trials=3", "loop.success_trials=0", "model.num_features=32",
        "model.iterations=10", "planner.candidates=16", "planner.iterations=2",
        "log.rerun=false", "log.plots=false", "log.progress=false"]  # fmt: skip


def load(name):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("landscape")
    train(load_config([*TINY, f"out_dir={out}", "run_name=tiny"]), echo=lambda *a: None)
    return out / "tiny"


def test_the_terms_add_up_to_the_planners_expected_cost(run_dir):
    """energy term + effort term = PMPC.sequence_cost of the same particles at the same state;
    the effort term is effort_weight x H x (F / force_scale)^2; the energy term is >= 0 (squared
    residuals and variances); the state is the last learned trial's first one with a reference."""
    from torchrl_energy.rl.distill import planner_data, restore_run

    cl = load("cost_landscape")
    r = cl.landscape(str(run_dir), states=1, seed=3)
    assert r["trial"] == 2 and r["states"] == 1 and r["method"] == "energy_tactile"
    run = restore_run(run_dir)
    p, data = run.planner, planner_data(run)
    grid = torch.tensor(cl.GRID, dtype=torch.float64)
    effort = p.cost.effort_weight * p.horizon * (grid / p.cost.force_scale) ** 2
    assert torch.allclose(torch.tensor(r["curves"]["effort"], dtype=torch.float64), effort,
                          atol=1e-4)  # fmt: skip
    idx = torch.nonzero(data.trial == 2).squeeze(-1)
    i = int(idx[data.reference[idx, 0] > 0][0])
    forces = grid.unsqueeze(-1).expand(len(grid), p.horizon)
    w = p.model.sample_weights(p.particles, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        total = p.sequence_cost(data.state[i], data.reference[i],
                                p._horizon_inputs(data.time[i].reshape(())), forces, w)  # fmt: skip
    q1, med, q3 = (torch.tensor(q, dtype=torch.float64) for q in r["curves"]["energy_q"])
    assert torch.equal(q1, med) and torch.equal(med, q3)  # one state: its own curve
    energy = total.double() - effort
    assert torch.allclose(med, energy, rtol=1e-4, atol=1e-3), (med - energy).abs().max()
    assert (med >= -1e-6).all() and r["argmin_total"] in cl.GRID and r["chosen_force"] > 0
    run.env.close()


def test_the_command_writes_its_plot_and_json(run_dir, tmp_path, capsys):
    cl = load("cost_landscape")
    out = cl.main([str(run_dir), "--quick", "--out", str(tmp_path)])
    assert len(out["runs"]) == 1 and out["runs"][0]["states"] == 8
    assert Path(out["plot"]).stat().st_size > 10_000
    assert Path(out["plot"]).with_suffix(".json").exists()
