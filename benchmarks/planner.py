"""Planner latency and quality: our CEM and gradient pMPC vs torchrl's ``CEMPlanner``, one core.

The model is a ``FourierGaussianModel`` (``--features``, default 128 as in the recipes) fitted
on simulated energy transitions (0.9 kg, Z-lift, random forces; cached in ``--out``). Each
planner is called on the same sequence of real energy states in closed-loop order (ours
warm-start from their previous plan), horizon 10, mass reference 0.9 kg:

* ``cem_p50_ms`` / ``cem_p99_ms``, ``gradient_p50_ms`` / ``gradient_p99_ms``: our latency per step;
* ``torchrl_cem_p50_ms``: torchrl's ``CEMPlanner`` (64 candidates, 4 iterations, top 8, as ours)
  on ``EnergyModelEnv`` over the same model; ``speedup_vs_torchrl`` = theirs / our CEM (p50);
* ``cost_ratio_vs_torchrl``: median over states of the expected cost (32 fresh particles) of
  holding each planner's chosen force over the horizon, ours / theirs (lower is better);
* ours runs the recipes' settings (``recipes/planner/cem.yaml``, ``gradient.yaml``: candidates,
  elites, iterations, particles, steps); ``cem_64x4_p50_ms`` and ``budget_cost_ratio`` are our
  CEM at torchrl's budget (64 candidates x 4 iterations, top 8) and the expected cost of the
  recipe's choice over that budget's (median over states, the same judge);
  ``gradient_cost_ratio_vs_cem`` the gradient planner's choice over the CEM's (the same judge) and
  ``gradient_vs_cem_force_mae`` the mean gap between their forces (N; each planner follows its
  own plans, rate-limited from its own last force, so the two drift apart where the cost is flat).

    python benchmarks/planner.py [--quick] [--features 256]

The last line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

os.environ.setdefault("MUJOCO_GL", "disable")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _percentile(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer calls and less data")
    parser.add_argument("--features", type=int, default=128)
    parser.add_argument("--out", default="benchmarks/out")
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)

    import torch
    from tensordict import TensorDict
    from torchrl.modules.planners import CEMPlanner

    from envs.shadow_hand.trials import collect_energy_trials
    from torchrl_energy.models import FourierGaussianModel
    from torchrl_energy.models.model_env import EnergyModelEnv
    from torchrl_energy.motion import NominalMotion
    from torchrl_energy.planners import PMPC
    from torchrl_energy.transforms import MassFluctuationCost

    torch.set_num_threads(1)
    start = time.time()
    path = os.path.join(args.out, f"planner_data{'_quick' if args.quick else ''}.pt")
    if os.path.exists(path):
        data = torch.load(path, weights_only=False)
    else:
        data = collect_energy_trials(
            0.9, "z_lift", trials=2 if args.quick else 6, force_range=(4.0, 12.0), seed=2
        )
        data = data.select(("energy", "state"), "action", ("next", "energy", "state"),
                           ("next", "tactile", "time"))  # fmt: skip
        torch.save(data, path)
    model = FourierGaussianModel(num_features=args.features)
    model.fit(data, iterations=30 if args.quick else 80)
    motion = NominalMotion("z_lift")
    cost = MassFluctuationCost(energy_scale=0.01, effort_weight=0.05)
    bounds = (0.0, 15.0)
    calls = 40 if args.quick else 200
    states = data["next", "energy", "state"][:calls].float()
    times = data["next", "tactile", "time"][:calls].float()

    def step_td(k: int) -> TensorDict:
        return TensorDict(
            {
                "energy": {"state": states[k], "mass_reference": torch.tensor([0.9])},
                "tactile": {"time": times[k]},
                "action": torch.zeros(7),
            },
            [],
        )

    import yaml

    recipes = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "recipes")
    settings = {}
    for method in ("cem", "gradient"):
        with open(os.path.join(recipes, "planner", f"{method}.yaml")) as f:
            r = yaml.safe_load(f)
        keys = ("candidates", "elites", "iterations", "particles", "gradient_steps", "knots")
        settings[method] = {k: r[k] for k in keys if k in r}

    def run_ours(method: str, **override):
        kw = {**settings[method], **override}
        planner = PMPC(model, cost, motion, method=method, force_bounds=bounds, seed=0, **kw)
        lat, forces = [], []
        carry = {}
        planner(step_td(0))  # warm-up
        for k in range(calls):
            td = step_td(k)
            td.update(carry)
            t0 = time.perf_counter()
            out = planner(td)
            lat.append(time.perf_counter() - t0)
            forces.append(float(out["action"][6]))
            carry = {
                "planner": {"plan": out["planner", "plan"], "has_plan": out["planner", "has_plan"]}
            }
        return lat, forces

    cem_lat, cem_f = run_ours("cem")
    grad_lat, grad_f = run_ours("gradient")
    big_lat, big_f = run_ours("cem", candidates=64, iterations=4, elites=8)

    menv = EnergyModelEnv(model, motion, cost, force_bounds=bounds)
    theirs = CEMPlanner(menv, planning_horizon=10, optim_steps=4, num_candidates=64, top_k=8)
    t_lat, t_f = [], []
    for k in range(calls + 1):
        s = TensorDict(
            {
                "energy": {"state": states[k % calls], "mass_reference": torch.tensor([0.9])},
                "time": times[k % calls][-1:],
            },
            [],
        )
        t0 = time.perf_counter()
        out = theirs(s)
        if k:  # the first call is the warm-up
            t_lat.append(time.perf_counter() - t0)
            t_f.append(float(menv.force_from_action(out["action"])))

    # common evaluator: a constant force over the horizon, 32 fresh particles
    judge = PMPC(model, cost, motion, force_bounds=bounds, particles=32, seed=123)
    weights = model.sample_weights(32, generator=torch.Generator().manual_seed(7))
    ratios, budget, grad_vs_cem = [], [], []
    for k in range(calls):
        td = step_td(k)
        vel = judge._horizon_inputs(td["tactile", "time"][-1])
        f = torch.tensor([[cem_f[k]] * 10, [t_f[k]] * 10, [big_f[k]] * 10, [grad_f[k]] * 10],
                         dtype=torch.float64)  # fmt: skip
        c = judge.sequence_cost(
            td["energy", "state"], td["energy", "mass_reference"], vel, f, weights
        )
        ratios.append(float(c[0] / c[1]))
        budget.append(float(c[0] / c[2]))
        grad_vs_cem.append(float(c[3] / c[0]))
    ms = 1000.0
    summary = {
        "cem_p50_ms": round(statistics.median(cem_lat) * ms, 2),
        "cem_p99_ms": round(_percentile(cem_lat, 0.99) * ms, 2),
        "gradient_p50_ms": round(statistics.median(grad_lat) * ms, 2),
        "gradient_p99_ms": round(_percentile(grad_lat, 0.99) * ms, 2),
        "torchrl_cem_p50_ms": round(statistics.median(t_lat) * ms, 2),
        "speedup_vs_torchrl": round(statistics.median(t_lat) / statistics.median(cem_lat), 2),
        "cost_ratio_vs_torchrl": round(statistics.median(ratios), 3),
        "cem_64x4_p50_ms": round(statistics.median(big_lat) * ms, 2),
        "budget_cost_ratio": round(statistics.median(budget), 4),
        "cem_settings": settings["cem"],
        "gradient_cost_ratio_vs_cem": round(statistics.median(grad_vs_cem), 4),
        "gradient_vs_cem_force_mae": round(
            statistics.mean(abs(a - b) for a, b in zip(cem_f, grad_f, strict=True)), 3
        ),
        "features": args.features,
        "calls": calls,
        "wall_s": round(time.time() - start, 1),
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
