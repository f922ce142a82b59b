"""Ablations of Energy-Tactile on the default and dynamic tiers: what the learned energy model
itself contributes beside the cost's effort term and the loop's safeguards.

Each variant is one ``torchrl-energy sweep`` of ``method=energy_tactile`` with a few fields
changed and its own ``method.label`` (so its runs get their own directories):

- ``full``: the recipe as it is;
- ``no_effort``: ``method.effort_weight=0`` (no cost on F*: only the energy residual);
- ``no_rate_limit``: ``planner.max_force_change=15 planner.max_force_decrease=15`` (F* may jump
  across its whole 0.5-15 N range in one control step);
- ``no_loss_floor``: ``loop.loss_floor=false`` (after a lost trial the planner may go on below
  the force that lost the object);
- ``no_energy``: ``method.energy_scale=1e6`` (the energy term's weight x 1e-8, i.e. 0 in
  floating point against the effort term: the effort term and the safeguards alone);
- ``taxels``: ``env=sim_taxels`` (the same method and physics, its tactile force and position
  from the taxel arrays): the control arm of ``method=energy_tactile_slip`` in the method
  comparison, which runs on that env and adds the dissipated work P^D; E-T+Slip against this
  variant is what P^D itself contributes. That comparison is on the dynamic tier only, so this
  variant runs there only.

Default tier: 0.9 kg on Z-lift, XZ-circle and Y-rotate; dynamic tier: its 17 pairs
(``recipes/task/dyn_*.yaml``); seeds 0-2, the whole 10-trial budget (``loop.success_trials=0``),
so every variant is compared at trials 8-10 like the method comparison. On the dynamic tier the
``full`` variant's runs are the method comparison's (``benchmarks/out/dynamic_comparison``, beside
``--out``; same
command line and seeds: a finished run there is reused, a missing one is run there). Finished runs
are skipped, so rerunning resumes. ``--quick``: seed 0, one pair per tier, 4 trials, two variants;
``--variants`` and ``--seeds`` run a part (e.g. ``--tier dynamic --variants taxels --seeds 0``).

Per tier, variant and pair: final grasp duration, final F* over the pair's least holding force
(dynamic tier), learned trials lost, and the interaction time to the first 25 s grasp. The last
line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import comparison  # noqa: E402

VARIANTS = {
    "full": [],
    "no_effort": ["method.effort_weight=0"],
    "no_rate_limit": ["planner.max_force_change=15", "planner.max_force_decrease=15"],
    "no_loss_floor": ["loop.loss_floor=false"],
    "no_energy": ["method.energy_scale=1e6"],
    "taxels": ["env=sim_taxels"],
}
TIERS = {
    "default": tuple(comparison.TASKS.values()),
    "dynamic": comparison.DYN_TASKS,
}
SEEDS = "0,1,2"
OUT = "benchmarks/out/ablations"
# shown beside the variants on the dynamic tier, never run here: the method comparison's
# Energy-Tactile+Slip runs, the arm that the taxels variant controls for
REUSED = {"with_dissipation": "energy_tactile_slip"}
# variants whose counterpart exists on the dynamic tier alone (see ``taxels`` above)
DYNAMIC_ONLY = {"taxels"}


def label(variant: str) -> str:
    """The run-name label of a variant (``full`` is the recipe's own name)."""
    if variant in REUSED:
        return REUSED[variant]
    return "energy_tactile" if variant == "full" else f"energy_tactile_{variant}"


def out_dir(tier: str, variant: str, out: str, quick: bool = False) -> str:
    """Where a variant's runs live; ``--quick`` runs (shorter budget) never share a directory
    with whole runs, which would skip them as finished."""
    if quick:
        return os.path.join(out + "_quick", tier)
    if tier == "dynamic" and (variant == "full" or variant in REUSED):  # the comparison's runs
        return os.path.join(os.path.dirname(os.path.normpath(out)), "dynamic_comparison")
    return os.path.join(out, tier)


def sweep(tier, variant, tasks, seeds: str, trials: int, out: str, jobs: int, quick: bool) -> None:
    cmd = [sys.executable, "-m", "torchrl_energy.cli", "sweep", f"seed={seeds}",
           f"task={','.join(tasks)}", "method=energy_tactile", *VARIANTS[variant],
           *([] if variant == "full" else [f"++method.label={label(variant)}"]),
           f"loop.trials={trials}", "loop.success_trials=0",
           f"out_dir={out_dir(tier, variant, out, quick)}", "log.rerun=false", "log.progress=false",
           "log.plot_every_s=1e9", f"hydra.launcher.n_jobs={jobs}"]  # fmt: skip
    print(" ".join(cmd[2:]), flush=True)
    subprocess.run(cmd, check=True, env=dict(os.environ, MUJOCO_GL="disable"))


def load(out: str, tiers, variants, seeds, quick: bool = False) -> dict:
    """``{tier: {variant: {task: [rows of each seed's run]}}}`` (finished runs only)."""
    found: dict = {}
    for tier in tiers:
        for variant in variants:
            runs = comparison.load_tier_runs(
                out_dir(tier, variant, out, quick), TIERS[tier], [label(variant)], seeds
            )
            if runs:
                found.setdefault(tier, {})[variant] = runs[label(variant)]
    return found


def summary(runs: dict, least: dict) -> dict:
    """Per tier: per variant and pair the comparison's measures, and per variant over all pairs:
    runs, pairs whose median final grasp is the full 25 s, learned trials lost."""
    tiers = {}
    for tier, by_variant in runs.items():
        per = comparison.dynamic_summary(by_variant, least)["pairs"]  # {task: {variant: ...}}
        totals = {}
        for variant in by_variant:
            cells = [per[t][variant] for t in per if variant in per[t]]
            totals[variant] = {
                "pairs": len(cells),
                "runs": sum(c["seeds"] for c in cells),
                "pairs_held": sum(
                    c["final_grasp_duration"] >= comparison.TARGET - 1e-6 for c in cells
                ),  # fmt: skip
                "learned_lost": [sum(c["learned_lost"][k] for c in cells) for k in (0, 1)],
            }
        tiers[tier] = {"pairs": per, "totals": totals}
    return tiers


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--summarize-only", action="store_true")
    p.add_argument("--tier", choices=("default", "dynamic", "both"), default="both")
    p.add_argument("--out", default=OUT)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument(
        "--variants",
        default=None,
        help=f"a comma-separated subset of {','.join(VARIANTS)} (default: all)",
    )
    p.add_argument("--seeds", default=None, help=f"comma-separated seeds (default: {SEEDS})")
    args = p.parse_args(argv)
    tiers = ("default", "dynamic") if args.tier == "both" else (args.tier,)
    variants = ("full", "no_energy") if args.quick else tuple(VARIANTS)
    if args.variants:
        variants = tuple(v for v in args.variants.split(",") if v)
        unknown = [v for v in variants if v not in VARIANTS]
        if unknown:
            p.error(f"--variants: unknown {unknown}; choose from {', '.join(VARIANTS)}")
    seeds = args.seeds or ("0" if args.quick else SEEDS)
    trials = 4 if args.quick else 10
    start = time.time()
    if not args.summarize_only:
        for tier in tiers:
            tasks = TIERS[tier][:1] if args.quick else TIERS[tier]
            for variant in variants:
                if tier == "default" and variant in DYNAMIC_ONLY:
                    continue
                sweep(tier, variant, tasks, seeds, trials, args.out, args.jobs, args.quick)
    runs = load(args.out, tiers, variants, seeds.split(","), args.quick)
    result = summary(runs, comparison.least_holding_forces())
    print(json.dumps({"tiers": result, "wall_s": round(time.time() - start, 1)}))
    return result


if __name__ == "__main__":
    main()
