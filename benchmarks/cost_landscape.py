"""Why a learning run settles where it does: its planner's expected cost against a constant F*.

For each finished learning run given (``RUN_DIR ...``, or ``--pair TASK --seed K`` for the
dynamic-tier comparison's runs of the four learning methods and Energy-Tactile+Slip), the run's
final model and planner are restored and, on states of its last learned trial, the planner's
expected cost of holding one force F* over its horizon is evaluated on a grid of forces, split
into the energy term (the model's predicted energy residual, and the dissipated work where the
method weighs it) and the effort term. Where that cost is lowest, against the F* the run chose
and the pair's least holding force (fixed-force analysis), says whether a run that stays high
does so because its model predicts a large residual at lower forces (the energy term rises as
F* falls), or because nothing pulls it down (a flat energy term beside the effort term).

Per run: ``chosen_force`` (median F* over the trial's steps), ``argmin_total`` and
``argmin_energy`` (the forces of the grid where the median cost over the sampled states is
lowest; the energy term alone is usually lowest at the top of the grid), ``energy_at`` (the
median energy term at the least holding force, at the chosen force, at 15 N), the model's
training points. ``cost_landscape.png``: one panel per run, the median and interquartile range
over states of each term against F*.

    python benchmarks/cost_landscape.py --pair dyn_zlift_900g --seed 0
    python benchmarks/cost_landscape.py runs/demo

The last line of output is one JSON object. ``--quick``: 8 states per run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "disable")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

METHODS = ("energy_tactile", "energy_tactile_slip", "energy_observed", "object_observed",
           "interaction_observed")  # fmt: skip
GRID = [0.5 + 0.25 * k for k in range(59)]  # 0.5-15 N


def landscape(run_dir: str, states: int = 24, seed: int = 0) -> dict:
    """The run's planner cost over ``GRID`` on ``states`` states of its last learned trial."""
    import torch

    from torchrl_energy.rl.distill import planner_data, restore_run

    run = restore_run(run_dir)
    planner, data = run.planner, planner_data(run)
    last = int(data.trial.max())
    idx = torch.nonzero(data.trial == last).squeeze(-1)
    if planner.cost_terms is None:  # the energy residual needs a mass reference to plan
        idx = idx[data.reference[idx, 0] > 0]
    idx = idx[torch.linspace(0, len(idx) - 1, min(states, len(idx))).round().long()]
    grid = torch.tensor(GRID, dtype=torch.float64)
    forces = grid.unsqueeze(-1).expand(len(grid), planner.horizon)
    gen = torch.Generator().manual_seed(seed)
    weights = (planner.model.sample_weights(planner.particles, generator=gen)
               if planner.uncertainty == "particles" else None)  # fmt: skip
    effort = (planner.cost.effort_weight * (forces / planner.cost.force_scale) ** 2).sum(-1)
    energy = []
    with torch.no_grad():
        for i in idx.tolist():
            velocity = planner._horizon_inputs(data.time[i].reshape(()))
            total = planner.sequence_cost(data.state[i], data.reference[i], velocity, forces,
                                          weights)  # fmt: skip
            energy.append((total.double() - effort.to(total.dtype)).double())
    run.env.close()
    energy = torch.stack(energy)  # [S, G]
    total = energy + effort
    med_e, med_t = energy.median(0).values, total.median(0).values
    chosen = float(data.force[data.trial == last].median())
    import comparison

    least = comparison.least_holding_forces().get(run.cfg.task.name)  # None off the tier

    def at(f):
        return None if f is None else round(float(med_e[(grid - f).abs().argmin()]), 3)

    return {
        "run": os.path.basename(os.path.normpath(run_dir)),
        "task": run.cfg.task.name,
        "method": run.cfg.method.label or run.cfg.method.name,
        "trial": last,
        "states": len(idx),
        "model_points": run.metrics[-1].get("model_points"),
        "chosen_force": round(chosen, 2),
        "least_hold_force": least,
        "argmin_total": float(grid[med_t.argmin()]),
        "argmin_energy": float(grid[med_e.argmin()]),
        "energy_at": {"least_hold": at(least), "chosen": at(chosen), "15N": at(15.0)},
        "curves": {
            "energy_q": [
                [round(float(v), 4) for v in q]
                for q in energy.quantile(torch.tensor([0.25, 0.5, 0.75], dtype=energy.dtype), 0)
            ],
            "effort": [round(float(v), 4) for v in effort],
        },  # fmt: skip
    }


def plot(results: list[dict], path: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = len(results)
    fig = Figure(figsize=(3.6 * n, 3.4))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, r in zip(axes, results, strict=True):
        q1, med, q3 = r["curves"]["energy_q"]
        effort = r["curves"]["effort"]
        ax.fill_between(GRID, q1, q3, color="tab:blue", alpha=0.2)
        ax.plot(GRID, med, color="tab:blue", label="energy term (median, IQR)")
        ax.plot(GRID, effort, color="tab:gray", ls=":", label="effort term")
        ax.plot(GRID, [a + b for a, b in zip(med, effort, strict=True)], color="k", lw=1.5,
                label="total (median)")  # fmt: skip
        ax.axvline(r["chosen_force"], color="tab:red", lw=1, label="F* chosen (median)")
        if r["least_hold_force"]:
            ax.axvline(r["least_hold_force"], color="k", ls="--", lw=0.8, label="least hold")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_title(f"{r['method']}\n{r['task']}, trial {r['trial']}", fontsize=8)
        ax.set_xlabel("constant F* over the horizon (N)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("expected cost over the horizon")
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dirs", nargs="*")
    p.add_argument("--pair", default=None, help="a dynamic-tier pair (dyn_zlift_900g)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--runs", default="benchmarks/out/dynamic_comparison")
    p.add_argument("--states", type=int, default=24)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default="benchmarks/out/cost_landscape")
    args = p.parse_args(argv)
    dirs = list(args.run_dirs)
    if args.pair:
        dirs += [
            d
            for m in METHODS
            if os.path.exists(
                os.path.join(
                    d := os.path.join(args.runs, f"{args.pair}_{m}_seed{args.seed}"), "done"
                )
            )
        ]
    if not dirs:
        p.error("no finished run: give RUN_DIRs or a --pair whose runs are finished")
    import torch

    torch.set_num_threads(1)
    start = time.time()
    results = []
    for d in dirs:
        r = landscape(d, states=8 if args.quick else args.states)
        print(json.dumps({k: v for k, v in r.items() if k != "curves"}), flush=True)
        results.append(r)
    os.makedirs(args.out, exist_ok=True)
    name = args.pair or os.path.basename(os.path.normpath(dirs[0]))
    png = os.path.join(args.out, f"{name}_seed{args.seed}.png" if args.pair else f"{name}.png")
    plot(results, png)
    summary = {"runs": [{k: v for k, v in r.items() if k != "curves"} for r in results],
               "plot": png, "wall_s": round(time.time() - start, 1)}  # fmt: skip
    with open(png.removesuffix(".png") + ".json", "w") as fh:
        json.dump({**summary, "curves": {r["run"]: r["curves"] for r in results}}, fh)
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
