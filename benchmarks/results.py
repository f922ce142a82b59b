"""Regenerate docs/RESULTS.md's tables and figures from the run directories and benchmark outputs.

Three stages, each a superset of the next:

    python benchmarks/results.py --rerun [--quick]   # run every benchmark and both sweeps first
    python benchmarks/results.py --collect           # gather run dirs + outputs into docs/data
    python benchmarks/results.py                     # render docs/RESULTS.md from docs/data

``--rerun`` runs each benchmark (``benchmarks/<name>.py``; the study and comparison sweeps skip
finished runs, so a rerun resumes them) and keeps its last output line, the JSON object, in
``benchmarks/out/<name>.result.json`` (and ``fixed_force.py --tier dynamic`` / ``--tier creep``,
which write ``benchmarks/out/fixed_force_{dynamic,creep}.json``). ``--collect`` copies those,
with the command and the machine, to ``docs/data/`` (``bench/`` for the first) and gathers the
metrics of every study, comparison and ablation run (``benchmarks/out/study``, ``comparison``,
``dynamic_comparison``, ``ablations``) into ``docs/data/*_runs.json``: the
published evidence, small enough to commit. Rendering rewrites the blocks between
``<!-- BEGIN generated:KEY -->`` and ``<!-- END generated:KEY -->`` in RESULTS.md (the prose
around them is written by hand) and the figures ``docs/study*.png``. The last output line is one
JSON object naming what was regenerated.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import re
import statistics
import subprocess
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))

import ablations  # noqa: E402
import before_after  # noqa: E402
import comparison  # noqa: E402
import study  # noqa: E402

from torchrl_energy.config import LEARNING_METHODS  # noqa: E402

ROW_KEYS = ("trial", "policy", "grasp_duration", "interaction_time", "mass_estimate_final",
            "true_mass", "mass_rel_err", "mean_force", "max_slip_mm")  # fmt: skip
# benchmark -> (arguments of the full run, arguments of --quick)
BENCHMARKS = {
    "fixed_force": ([], ["--quick"]),
    "sim_speed": ([], ["--quick"]),
    "mass_estimate": ([], ["--quick"]),
    "model": ([], ["--quick"]),
    "planner": ([], ["--quick"]),
    "learning": (["--quick", "--whole-runs"], ["--quick"]),
    "hardware_loop": ([], ["--quick"]),
    "slip_signal": (["--calibrate"], ["--quick"]),
    "study": (["--seeds", "20"], ["--quick"]),
    "comparison": ([], ["--quick"]),
    "dynamic_comparison": (["--tier", "dynamic"], ["--tier", "dynamic", "--quick"]),
    "ablations": ([], ["--quick"]),
    "before_after": ([], ["--quick"]),
    "before_after_study": (["--study"], ["--study", "--quick"]),
    "profile_run": (
        ["--before", before_after.BEFORE],
        ["--quick", "--before", before_after.BEFORE],
    ),
}

# benchmark -> its script, where they differ
SCRIPTS = {"dynamic_comparison": "comparison", "before_after_study": "before_after"}


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    return (
        f"{os.cpu_count()} cores ({cpu}), {platform.system()}, Python {platform.python_version()}"
    )


# --- stage 1: run ---
def rerun(quick: bool, out: Path, only: list[str] | None = None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, (full, fast) in BENCHMARKS.items():
        if only and name not in only:
            continue
        args = fast if quick else full
        script = SCRIPTS.get(name, name)
        cmd = [sys.executable, f"benchmarks/{script}.py", *args]
        print(f"[results] {' '.join(cmd[1:])}", flush=True)
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True,
                              env=dict(os.environ, MUJOCO_GL="disable"))  # fmt: skip
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
        if proc.returncode != 0 or not lines:
            print(proc.stdout[-2000:], proc.stderr[-2000:], file=sys.stderr)
            raise SystemExit(f"[results] benchmarks/{script}.py failed (exit {proc.returncode})")
        record = {"command": f"python benchmarks/{script}.py {' '.join(args)}".strip(),
                  "date": datetime.date.today().isoformat(), "machine": machine(),
                  "result": json.loads(lines[-1])}  # fmt: skip
        (out / f"{name}.result.json").write_text(json.dumps(record, indent=1))
    # the dynamic tier's analysis and the creep table write their own JSON (collect_dynamic)
    for name, command in DYNAMIC_FILES.items():
        if only and name not in only:
            continue
        args = command.split()[1:] + (["--quick"] if quick else [])
        print(f"[results] {' '.join(args)}", flush=True)
        proc = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True,
                              env=dict(os.environ, MUJOCO_GL="disable"))  # fmt: skip
        if proc.returncode != 0:
            print(proc.stdout[-2000:], proc.stderr[-2000:], file=sys.stderr)
            raise SystemExit(f"[results] {' '.join(args)} failed (exit {proc.returncode})")


# --- stage 2: collect ---
def _trim(rows: list[dict]) -> list[dict]:
    return [{k: r.get(k) for k in ROW_KEYS} for r in rows]


def collect(out: Path, data: Path) -> dict:
    data.mkdir(parents=True, exist_ok=True)
    (data / "bench").mkdir(exist_ok=True)
    found = {}
    for name in BENCHMARKS:
        src = out / f"{name}.result.json"
        if src.exists():
            record = json.loads(src.read_text())
            if "result" not in record:  # a bare JSON line saved by hand
                record = {"command": f"python benchmarks/{name}.py", "machine": machine(),
                          "date": datetime.date.today().isoformat(), "result": record}  # fmt: skip
            (data / "bench" / f"{name}.json").write_text(json.dumps(record, indent=1))
            found[name] = True
    record = _study_record(out / "study")
    if record["runs"]:
        (data / "study_runs.json").write_text(json.dumps(record))
        found["study_runs"] = sum(len(r) for r in record["runs"].values())
    found.update(collect_study_variants(out, data))
    comp = {}
    for method in comparison.METHODS.split(","):
        by_task = study.load_runs(str(out / "comparison"), seeds=1000, method=method)
        if by_task:
            comp[method] = {t: [_trim(r) for r in rs] for t, rs in by_task.items()}
    if comp:
        (data / "comparison_runs.json").write_text(json.dumps({"runs": comp}))
        found["comparison_runs"] = sum(len(r) for m in comp.values() for r in m.values())
    found.update(collect_dynamic(out, data))
    found.update(collect_dynamic_comparison(out, data))
    found.update(collect_ablations(out, data))
    found.update(collect_rl(out, data))
    return found


# each tier's rl.py output; its command as the run records it (or, in a record from before it
# did, the tier's plain command)
RL_TIERS = {"rl": "python benchmarks/rl.py", "rl_dynamic": "python benchmarks/rl.py --tier dynamic"}


def collect_rl(out: Path, data: Path) -> dict:
    """``benchmarks/out/rl/rl.json`` (the full run's summary and its evaluations) ->
    ``docs/data/bench/rl.json``, and ``rl_dynamic/rl.json`` (``--tier dynamic``) ->
    ``bench/rl_dynamic.json``. The runs' learning curves are in ``docs/data/rl_runs.json``,
    which ``benchmarks/rl.py`` writes itself as each run finishes."""
    got = {}
    for name, command in RL_TIERS.items():
        src = out / name / "rl.json"
        if not src.exists():
            continue
        result = json.loads(src.read_text())
        record = {"command": result.get("command", command), "machine": machine(),
                  "date": datetime.date.today().isoformat(), "result": result}  # fmt: skip
        (data / "bench").mkdir(parents=True, exist_ok=True)
        (data / "bench" / f"{name}.json").write_text(json.dumps(record, indent=1))
        got[name] = True
    return got


# studies of one model setting beside the recipes' (``benchmarks/study.py --out`` and the
# overrides they ran with): out dir -> (docs/data file, its setting)
STUDY_VARIANTS = {
    "study_ssgp": ("study_runs_ssgp.json", "model.learn_frequencies=true"),
    "study_m512": ("study_runs_m512.json", "model.num_features=512"),
}


def _study_record(src: Path) -> dict:
    """A study sweep's finished runs (trimmed) and the planner settings they ran with."""
    runs = study.load_runs(str(src), seeds=1000)
    return {"method": "energy_tactile", "planner": study.planner_settings(str(src)),
            "runs": {t: [_trim(r) for r in rs] for t, rs in runs.items()}}  # fmt: skip


def collect_study_variants(out: Path, data: Path) -> dict:
    """Each finished study of ``STUDY_VARIANTS`` -> its ``docs/data`` file, with the sweep's
    wall time (``study.json``, written when the whole sweep has run)."""
    found = {}
    for name, (fname, setting) in STUDY_VARIANTS.items():
        src = out / name
        summary = src / "study.json"
        if not summary.exists():
            continue
        record = {**_study_record(src), "setting": setting,
                  "wall_s": json.loads(summary.read_text())["wall_s"]}  # fmt: skip
        (data / fname).write_text(json.dumps(record))
        found[name] = sum(len(r) for r in record["runs"].values())
    return found


def collect_ablations(out: Path, data: Path) -> dict:
    """The ablation runs -> ``docs/data/ablation_runs.json``: ``{tier: {variant: {task: [runs]}}}``
    (the dynamic tier's ``full`` variant from the method comparison's runs), with each run's seed
    under ``seeds`` in the same layout.

    Runs already in ``data`` are kept: a run found in ``out`` adds its seed or replaces the stored
    run of that seed, so a sweep finished part by part on machines that keep no ``out`` between
    them collects into one file."""
    seeds = ablations.SEEDS.split(",")
    variants = [*ablations.VARIANTS, *ablations.REUSED]
    dst = data / "ablation_runs.json"
    merged = _stored_ablation_runs(dst, seeds)
    fresh = False
    for seed in seeds:
        found = ablations.load(str(out / "ablations"), ablations.TIERS, variants, [seed])
        for tier, by in found.items():
            for v, by_task in by.items():
                fresh = fresh or (v in ablations.VARIANTS and v != "full")
                for t, rs in by_task.items():
                    merged.setdefault(tier, {}).setdefault(v, {}).setdefault(t, {})[seed] = _trim(
                        rs[0]
                    )
    if not fresh:
        return {}  # nothing new in ``out``; the method comparison's runs alone are no ablation
    order = {s: k for k, s in enumerate(seeds)}
    runs: dict = {}
    run_seeds: dict = {}
    for tier, by in merged.items():
        for v, by_task in by.items():
            for t, per_seed in by_task.items():
                ks = sorted(per_seed, key=lambda s: order.get(s, len(order)))
                runs.setdefault(tier, {}).setdefault(v, {})[t] = [per_seed[k] for k in ks]
                run_seeds.setdefault(tier, {}).setdefault(v, {})[t] = ks
    plan = {"tiers": {k: list(v) for k, v in ablations.TIERS.items()},
            "variants": variants, "seeds": seeds, "trials": 10,
            "command": "python benchmarks/ablations.py"}  # fmt: skip
    dst.write_text(json.dumps(
        {"runs": runs, "seeds": run_seeds, "plan": plan,
         "date": datetime.date.today().isoformat(), "machine": machine()}))  # fmt: skip
    return {"ablation_runs": sum(len(r) for v in runs.values() for m in v.values()
                                 for r in m.values())}  # fmt: skip


def _stored_ablation_runs(path: Path, seeds: list[str]) -> dict:
    """``{tier: {variant: {task: {seed: rows}}}}`` of an ``ablation_runs.json`` (empty if none).
    A file written before runs carried their seed lists each pair's runs in seed order from the
    plan's first seed: those were collected only with every earlier seed present."""
    if not path.exists():
        return {}
    rec = json.loads(path.read_text())
    stored = rec.get("seeds", {})
    merged: dict = {}
    for tier, by in rec["runs"].items():
        for v, by_task in by.items():
            for t, rs in by_task.items():
                ks = stored.get(tier, {}).get(v, {}).get(t) or seeds[: len(rs)]
                if len(ks) != len(rs):
                    raise ValueError(
                        f"{path}: runs.{tier}.{v}.{t} holds {len(rs)} runs but "
                        f"seeds.{tier}.{v}.{t} names {len(ks)}; restore the file from git and "
                        "collect again"
                    )
                merged.setdefault(tier, {}).setdefault(v, {})[t] = dict(zip(ks, rs, strict=True))
    return merged


def collect_dynamic_comparison(out: Path, data: Path, whole_seeds: bool = True) -> dict:
    """The dynamic tier's comparison runs -> ``docs/data/dynamic_comparison_runs.json`` (the layout
    of ``comparison_runs.json``, plus the sweep's plan: what a partial sweep still lacks).

    ``whole_seeds``: only seeds whose every (task, method) run has finished, so that a seed
    part-way through the sweep does not weigh its finished pairs alone."""
    src = out / "dynamic_comparison"
    if not src.is_dir():
        return {}
    methods = comparison.DYN_METHODS.split(",")
    seeds = comparison.DYN_SEEDS.split(",")
    whole = [s for s in seeds if not whole_seeds
             or not comparison.pending(str(src), comparison.DYN_TASKS, methods, s)]  # fmt: skip
    runs = comparison.load_tier_runs(str(src), comparison.DYN_TASKS, methods, whole)
    if not runs:
        return {}
    trimmed = {m: {t: [_trim(r) for r in rs] for t, rs in by.items()} for m, by in runs.items()}
    plan = {"tasks": list(comparison.DYN_TASKS), "methods": methods, "seeds": seeds,
            "trials": 10, "command": "python benchmarks/comparison.py --tier dynamic"}  # fmt: skip
    leads = comparison.dynamic_leads(str(src), comparison.DYN_TASKS, whole)  # from checkpoints
    (data / "dynamic_comparison_runs.json").write_text(
        json.dumps(
            {
                "runs": trimmed,
                "plan": plan,
                "leads": leads,
                "date": datetime.date.today().isoformat(),
                "machine": machine(),
            }
        )  # fmt: skip
    )
    return {"dynamic_comparison_runs": sum(len(r) for m in trimmed.values() for r in m.values())}


# --- stage 3: render ---
def _pct(x) -> str:
    return "-" if x is None else f"{x:.1%}"


def _study_stats(runs: list[list[dict]]) -> dict:
    """Per-seed figures of one pair's study runs: time to the first 25 s grasp, final mass error
    and force, learned trials and those lost."""
    lost = [comparison._learned_lost(rows, study.TARGET) for rows in runs]
    return {
        "time": [study.first_target(rows) for rows in runs],
        "err": [rows[-1]["mass_rel_err"] for rows in runs if rows[-1]["mass_rel_err"] is not None],
        "force": [rows[-1]["mean_force"] for rows in runs],
        "learned": sum(n for n, _ in lost),
        "lost": sum(k for _, k in lost),
    }


def _q(values: list[float], q: float) -> float:
    import numpy as np

    return float(np.percentile(values, q)) if values else math.nan


def _planner_text(settings: dict | None) -> str:
    if not settings:
        return "planner not recorded"
    return (f"{settings['method'].upper()} {settings['candidates']} x {settings['iterations']} "
            f"(top {settings['elites']}), {settings['particles']} particles")  # fmt: skip


def _bootstrap(runs: list[list[dict]], draws: int, seed: int) -> dict:
    """The statistics this section compares, over ``draws`` resamples (with replacement) of
    ``runs``, as arrays: median time to 25 s (never: inf), median final mass error, median final
    force, share of runs reaching 25 s, share of learned trials lost."""
    import numpy as np

    per_run = [_study_stats([rows]) for rows in runs]
    t = np.array([p["time"][0] for p in per_run], dtype=float)
    e = np.array([p["err"][0] if p["err"] else np.nan for p in per_run], dtype=float)
    learned = np.array([p["learned"] for p in per_run], dtype=float)
    lost = np.array([p["lost"] for p in per_run], dtype=float)
    force = np.array([p["force"][0] for p in per_run], dtype=float)
    idx = np.random.default_rng(seed).integers(0, len(runs), (draws, len(runs)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a resample without any mass error
        err = np.nanmedian(e[idx], axis=1)
    return {"time": np.median(t[idx], axis=1), "err": err, "force": np.median(force[idx], axis=1),
            "reached": np.isfinite(t[idx]).mean(axis=1),
            "lost": lost[idx].sum(1) / np.maximum(learned[idx].sum(1), 1)}  # fmt: skip


def _worse_beyond_spread(now: list[list[dict]], before: list[list[dict]], q: float = 0.95,
                         draws: int = 4000) -> tuple[list[str], dict]:  # fmt: skip
    """Which statistics of ``now`` are worse than ``before``'s beyond both studies' seed spread:
    where at least ``q`` of the differences between independent resamples of the two (each
    of its own seeds, with replacement) are worse (a longer median time to 25 s, a larger
    median mass error, a larger median final force: the grasp the study learns is the lightest
    that holds, a smaller share of runs reaching 25 s, a larger share of learned trials lost).
    Also the 5-95% range of ``before``'s medians over its resamples."""
    import numpy as np

    a, b = _bootstrap(now, draws, 1), _bootstrap(before, draws, 0)
    big = 1e9  # a median that never reached 25 s, for the differences
    diffs = {"time": np.minimum(a["time"], big) - np.minimum(b["time"], big),
             "mass error": a["err"] - b["err"],
             "force": a["force"] - b["force"],
             "runs reaching 25 s": b["reached"] - a["reached"],
             "lost trials": a["lost"] - b["lost"]}  # fmt: skip
    why = [k for k, d in diffs.items()
           if np.isfinite(d).any() and np.nanquantile(d, 1 - q) > 1e-12]  # fmt: skip
    spread = {side: {"time": float(np.percentile(b["time"], pct)),
                     "err": float(np.nanpercentile(b["err"], pct))}
              for side, pct in (("lo", 5), ("hi", 95))}  # fmt: skip
    return why, spread


STUDY_LABELS = ("This code", "the study before it")


def render_study_before_after(data: Path, now_file: str = "study_runs.json",
                              before_file: str = "study_runs_before.json",
                              labels: tuple[str, str] = STUDY_LABELS) -> str:  # fmt: skip
    """The study on this code beside the study on the code before the planner's budget and
    rollout change (``study_runs_before.json``), per pair. A pair is worse beyond the seed
    spread where, over independent resamples of the two studies' seeds, 95% of the differences
    put this code's median time to 25 s, median final mass error, median final force or share
    of lost learned trials above the earlier study's, or its share of runs reaching 25 s
    below."""
    now = json.loads((data / now_file).read_text())
    before = json.loads((data / before_file).read_text())
    seeds_now = max(len(r) for r in now["runs"].values())
    seeds_before = max(len(r) for r in before["runs"].values())

    def fmt_t(x: float) -> str:
        return "never" if math.isinf(x) else f"{x:.1f}"

    lines = [f"{labels[0]} ({_planner_text(now.get('planner'))}, {seeds_now} seeds per pair) "
             f"beside {labels[1]} ({_planner_text(before.get('planner'))}, {seeds_before} seeds "
             f"per pair, and its first {min(seeds_now, seeds_before)} seeds: the same seeds). "
             "Medians over seeds; in brackets, the 5-95% range of the second study's median over "
             "resamples of its seeds (with replacement).", "",
             "| pair | time to 25 s (s): before [range] / same seeds / now | final mass error: "
             "before [range] / now | final force (N): before (IQR) / now | lost learned trials: "
             "before / now | worse beyond the spread |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    worse, pairs = [], 0
    for task in study.TASKS:
        if task not in now["runs"] or task not in before["runs"]:
            continue
        pairs += 1
        runs_b = before["runs"][task]
        b, n = _study_stats(runs_b), _study_stats(now["runs"][task])
        k = len(now["runs"][task])
        same = _study_stats(runs_b[:k])
        why, spread = _worse_beyond_spread(now["runs"][task], runs_b)
        hi, lo = spread["hi"], spread["lo"]
        if why:
            worse.append(task)
        lines.append(
            f"| {task} | {fmt_t(statistics.median(b['time']))} [{fmt_t(lo['time'])}-"
            f"{fmt_t(hi['time'])}] / {fmt_t(statistics.median(same['time']))} / "
            f"{fmt_t(statistics.median(n['time']))} "
            f"| {statistics.median(b['err']):.1%} [{lo['err']:.1%}-{hi['err']:.1%}] / "
            f"{statistics.median(n['err']):.1%} | {statistics.median(b['force']):.2f} "
            f"({_q(b['force'], 25):.2f}-{_q(b['force'], 75):.2f}) / "
            f"{statistics.median(n['force']):.2f} | {b['lost']}/{b['learned']} / "
            f"{n['lost']}/{n['learned']} | {', '.join(why) if why else 'no'} |"
        )
    lines += ["", f"- Pairs worse beyond the seed spread: {len(worse)} of "
              f"{pairs}" + (f" ({', '.join(worse)})." if worse else ".")]  # fmt: skip
    return "\n".join(lines)


def render_study_variant(data: Path, name: str) -> str:
    """A study of another model setting (``STUDY_VARIANTS``) beside the recipes' study on this
    code (and the count of pairs worse than the study before the speed work), with its sweep's
    wall time."""
    fname, _ = STUDY_VARIANTS[name]
    rec = json.loads((data / fname).read_text())
    n = sum(len(r) for r in rec["runs"].values())
    seeds = max(len(r) for r in rec["runs"].values())
    text = render_study_before_after(
        data, fname, "study_runs.json",
        (f"`{rec['setting']}`", "the recipes' setting in the study above"))  # fmt: skip
    before = json.loads((data / "study_runs_before.json").read_text())["runs"]
    k = max(len(r) for r in before.values())
    pairs = [t for t in study.TASKS if t in rec["runs"] and t in before]
    worse = [t for t in pairs if _worse_beyond_spread(rec["runs"][t], before[t])[0]]
    listed = f" ({', '.join(worse)})." if worse else "."
    tail = (f"- Against the study before the speed work ({k} seeds): pairs worse beyond the seed "
            f"spread: {len(worse)} of {len(pairs)}{listed}")  # fmt: skip
    return (
        f"`python benchmarks/study.py --seeds {seeds} --out benchmarks/out/{name} "
        f"{rec['setting']}`: {n} runs, {rec['wall_s']:.0f} s of wall time on 2 processes.\n\n"
        + text
        + "\n"
        + tail
    )


def render_study(data: Path, docs: Path) -> str:
    src = json.loads((data / "study_runs.json").read_text())
    runs = src["runs"]
    pairs = study.summarize(runs)
    seeds = max(len(r) for r in runs.values())
    study.plot_study(runs, str(docs / "study.png"))
    study.plot_pairs(runs, str(docs / "study_pairs.png"))
    least = _least_holding_forces(data)
    study.plot_forces(runs, str(docs / "study_forces.png"), least)
    within = [p for p in pairs if p["median_time_to_25s"] is not None
              and p["median_time_to_25s"] <= 120]  # fmt: skip
    mass_ok = [p for p in pairs if p["median_final_mass_rel_err"] is not None
               and p["median_final_mass_rel_err"] <= 0.15]  # fmt: skip
    times = [p["median_time_to_25s"] for p in within]
    reached = sum(p["reached_25s"] for p in pairs)
    total = sum(p["runs"] for p in pairs)
    lines = [f"{total} runs ({seeds} seeds per pair, energy_tactile).", "",
             study.table(pairs).rstrip(), "",
             f"- Median time to the first 25 s grasp <= 120 s of interaction: {len(within)} of "
             f"{len(pairs)} pairs"
             + (f" ({min(times):.1f}-{max(times):.1f} s)" if times else "")
             + f" (paper: learns within two minutes; target 8 of 9); {reached} of {total} runs got "
             "there.",
             f"- Median final mass-estimate error <= 15%: {len(mass_ok)} of {len(pairs)} pairs "
             "(paper: the estimates converge to the truth).",
             "- Final learned force, median (IQR) per mass: " + "; ".join(
                 f"{g}: " + ", ".join(f"{p['median_final_force']:.1f} "
                                      f"({p['final_force_iqr'][0]:.1f}-{p['final_force_iqr'][1]:.1f})"
                                      for p in pairs if p["task"].endswith(g))
                 for g in ("100g", "500g", "900g")) + " N, Z-lift / XZ-circle / Y-rotate "
             "(paper: forces converge to distinct ranges per condition).",
             "", "![study](study.png)", "", "![per pair](study_pairs.png)", "",
             "![learned force by condition](study_forces.png)"]  # fmt: skip
    return "\n".join(lines)


def _least_holding_forces(data: Path) -> dict:
    path = data / "bench" / "fixed_force.json"
    if not path.exists():
        return {}
    names = {"z_lift": "zlift", "xz_circle": "xzcircle", "y_rotate": "yrotate"}
    out = {}
    for p in json.loads(path.read_text())["result"]["pairs"]:
        if p.get("hold_force") is not None:
            out[f"{names[p['motion']]}_{round(p['mass'] * 1000)}g"] = p["hold_force"]
    return out


def comparison_table(runs: dict) -> tuple[str, dict]:
    motions = list(comparison.TASKS)
    table = {}
    for method, by_task in runs.items():
        for motion, task in comparison.TASKS.items():
            if task in by_task:
                finals = [comparison._final(r) for r in by_task[task]]
                forces = [comparison._final_force(r) for r in by_task[task]]
                table.setdefault(method, {})[motion] = (
                    statistics.median(finals),
                    len(finals),
                    statistics.median(forces),
                )
    lines = [
        "| method | " + " | ".join(motions) + " | seeds |",
        "|---|" + "---|" * (len(motions) + 1),
    ]
    for method, row in table.items():
        cells = [f"{row[m][0]:.1f} s / {row[m][2]:.1f} N" if m in row else "-" for m in motions]
        seeds = max(v[1] for v in row.values())
        lines.append(f"| {method} | " + " | ".join(cells) + f" | {seeds} |")
    return "\n".join(lines), table


def render_comparison(data: Path) -> str:
    runs = json.loads((data / "comparison_runs.json").read_text())["runs"]
    md, table = comparison_table(runs)
    ours, upper = table.get("energy_tactile", {}), table.get("interaction_observed", {})
    feedback = {k: v for k, v in table.items() if k.startswith("feedback_ctrl")}
    objective = table.get("object_observed", {})
    within, beats_fb, beats_obj, ties = [], [], [], []
    for m in comparison.TASKS:
        if m not in ours:
            continue
        o = ours[m][0]
        if m in upper and o >= 0.9 * upper[m][0]:
            within.append(m)
        best = max((v[m][0] for v in feedback.values() if m in v), default=math.inf)
        if o > best:  # no Feedback-Ctrl run on a motion: nothing beaten there
            beats_fb.append(m)
        if m in objective and o > objective[m][0]:
            beats_obj.append(m)
        elif m in objective and o == objective[m][0]:
            ties.append(m)
    lines = [md, "",
             "Cells: final grasp duration (mean of a run's last 3 trials) / mean F* over those "
             "trials, each the median over seeds.", "",
             f"- Energy-Tactile within 10% of Interaction-Observed's final duration: "
             f"{len(within)} of 3 motions ({', '.join(within) or 'none'}).",
             f"- Beats the best Feedback-Ctrl gain: {len(beats_fb)} of 3 "
             f"({', '.join(beats_fb) or 'none'}); beats Object-Observed: {len(beats_obj)} of 3 "
             f"({', '.join(beats_obj) or 'none'}) (target: each on at least 2 of 3)"
             + (f"; equal to Object-Observed on {', '.join(ties)}." if ties else ".")]  # fmt: skip
    lost = []
    for method, by_task in runs.items():
        counts = [comparison._learned_lost(run, study.TARGET) for rows in by_task.values()
                  for run in rows]  # fmt: skip
        learned, n = sum(c[0] for c in counts), sum(c[1] for c in counts)
        if method in LEARNING_METHODS and learned:
            lost.append(f"{method} {n} of {learned}")
    if lost:
        lines.append(
            f"- Learned trials that lost the object, all motions and seeds: {'; '.join(lost)}."
        )
    return "\n".join(lines)


DYN_LABELS = {"energy_tactile": "E-Tactile", "interaction_observed": "I-Observed",
              "energy_observed": "E-Observed", "object_observed": "O-Observed",
              "feedback_ctrl_k20": "Feedback K20", "fixed_force_14n": "Fixed 14 N",
              "energy_tactile_slip": "E-T+Slip"}  # fmt: skip


def render_dynamic_comparison(data: Path, docs: Path | None = None) -> str:
    """The dynamic tier's comparison: per pair and method, from dynamic_comparison_runs.json
    (and ``docs/dynamic_comparison.png``, its forces per trial, when ``docs`` is given)."""
    rec = json.loads((data / "dynamic_comparison_runs.json").read_text())
    runs, plan = rec["runs"], rec["plan"]
    ff = data / "fixed_force_dynamic.json"
    least = comparison.least_holding_forces(str(ff)) if ff.exists() else {}
    if docs is not None:
        comparison.plot_dynamic(runs, least, str(docs / "dynamic_comparison.png"), plan["tasks"])
    summ = comparison.dynamic_summary(runs, least)
    pairs = summ["pairs"]
    methods = [m for m in plan["methods"] if m in runs]
    learning = [m for m in methods if m in comparison.DYN_LEARNING]
    tasks = [t for t in plan["tasks"] if t in pairs]
    n_runs = sum(len(rs) for by in runs.values() for rs in by.values())
    planned = len(plan["tasks"]) * len(plan["methods"]) * len(plan["seeds"])
    full = [t for t in plan["tasks"] if t in pairs and len(pairs[t]) == len(plan["methods"])]
    seeds_done = min((v["seeds"] for t in full for v in pairs[t].values()), default=0)
    missing = [t for t in plan["tasks"] if t not in full]

    def cell(t, m, fn):
        v = pairs[t].get(m)
        return fn(v) if v else "-"

    head = "| pair | least hold (N) | " + " | ".join(DYN_LABELS.get(m, m) for m in methods) + " |"
    status = (f"{len(full)} pairs have every method on >= {seeds_done} seed(s)"
              + (f"; not complete yet: {', '.join(missing)}" if missing else "")
              + ("." if n_runs == planned else
                 " (the sweep goes on where it stopped: rerun the command)."))  # fmt: skip
    lines = [f"`{plan['command']}` ({rec['machine']}, {rec['date']}): {n_runs} of {planned} runs "
             f"({len(plan['tasks'])} pairs x {len(plan['methods'])} methods x "
             f"{len(plan['seeds'])} seeds, {plan['trials']} trials each); {status}", "",
             "Final grasp duration (s) / final F* over the pair's least holding force (median over "
             "seeds; final = mean of trials 8-10):", "", head,
             "|---|---|" + "---|" * len(methods)]  # fmt: skip
    for t in tasks:
        cells = [cell(t, m, lambda v: f"{v['final_grasp_duration']:.1f} / "
                      + (f"{v['force_over_least']:.2f}x" if v["force_over_least"] else
                         f"{v['final_force']:.1f} N")) for m in methods]  # fmt: skip
        lines.append(f"| {t} | {least.get(t, '-')} | " + " | ".join(cells) + " |")
    head2 = "| pair | " + " | ".join(DYN_LABELS.get(m, m) for m in learning) + " |"
    lines += ["", "Learning methods: final slip (mm, privileged: the largest displacement of the "
              "object in the hand per trial, mean of trials 8-10) / learned trials lost (all "
              "seeds) / interaction time to the first 25 s grasp (s, median; - never):", "",
              head2, "|---|" + "---|" * len(learning)]  # fmt: skip
    for t in tasks:
        cells = [cell(t, m, lambda v: f"{_num(v['final_slip_mm'])} / "
                      f"{v['learned_lost'][0]} of {v['learned_lost'][1]} / "
                      f"{_num(v['time_to_25s'])}") for m in learning]  # fmt: skip
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    sep = summ["separated"]
    lines += ["", f"- Pairs on which the paper's four learning methods do not all tie (one ends "
              f">= 1 s shorter, "
              f"or one slips >= 2x another with >= {comparison.SLIP_TIE_FLOOR_MM:g} mm): "
              f"{len(sep)} of {len(tasks)} ({', '.join(sep) or 'none'}; target >= 3)."]  # fmt: skip
    ours, upper = "energy_tactile", "interaction_observed"
    within = [t for t in tasks if ours in pairs[t] and upper in pairs[t]
              and pairs[t][ours]["final_grasp_duration"]
              >= 0.9 * pairs[t][upper]["final_grasp_duration"]]  # fmt: skip
    lines.append(f"- Energy-Tactile within 10% of Interaction-Observed's final duration: "
                 f"{len(within)} of {len(tasks)} pairs.")  # fmt: skip
    for other in ("feedback_ctrl_k20", "object_observed", "fixed_force_14n"):
        both = [t for t in tasks if ours in pairs[t] and other in pairs[t]]
        if not both:
            continue
        longer = [t for t in both if pairs[t][ours]["final_grasp_duration"]
                  > pairs[t][other]["final_grasp_duration"] + 1e-6]  # fmt: skip
        shorter = [t for t in both if pairs[t][ours]["final_grasp_duration"]
                   < pairs[t][other]["final_grasp_duration"] - 1e-6]  # fmt: skip
        less = [t for t in both if pairs[t][ours]["final_force"] < pairs[t][other]["final_force"]]
        lines.append(f"- Energy-Tactile against {DYN_LABELS[other]}: longer final grasp on "
                     f"{len(longer)}, shorter on {len(shorter)}, less force on {len(less)} of "
                     f"{len(both)} pairs.")  # fmt: skip
    slip = "energy_tactile_slip"
    for other in (ours, upper):
        both = [t for t in tasks if slip in pairs[t] and other in pairs[t]]
        if not both:
            continue
        a = [pairs[t][slip] for t in both]
        b = [pairs[t][other] for t in both]
        longer = sum(x["final_grasp_duration"] > y["final_grasp_duration"] + 1e-6
                     for x, y in zip(a, b, strict=True))  # fmt: skip
        shorter = sum(x["final_grasp_duration"] < y["final_grasp_duration"] - 1e-6
                      for x, y in zip(a, b, strict=True))  # fmt: skip
        less_slip = sum(x["final_slip_mm"] is not None and y["final_slip_mm"] is not None
                        and x["final_slip_mm"] < y["final_slip_mm"]
                        for x, y in zip(a, b, strict=True))  # fmt: skip
        less = sum(x["final_force"] < y["final_force"] for x, y in zip(a, b, strict=True))
        lines.append(f"- {DYN_LABELS[slip]} against {DYN_LABELS[other]}: longer final grasp on "
                     f"{longer}, shorter on {shorter}, less final slip on {less_slip}, less force "
                     f"on {less} of {len(both)} pairs.")  # fmt: skip
    lost = []
    for m in learning:
        n = sum(pairs[t][m]["learned_lost"][0] for t in tasks if m in pairs[t])
        d = sum(pairs[t][m]["learned_lost"][1] for t in tasks if m in pairs[t])
        lost.append(f"{DYN_LABELS[m]} {n} of {d}")
    lines.append(f"- Learned trials that lost the object, all pairs and seeds: {'; '.join(lost)}.")
    names = {"residual": "energy residual |e|", "dissipation": "dissipated work P^D"}
    for m, by_sig in rec.get("leads", {}).items():
        for sig, v in by_sig.items():
            if sig == "runs" or not by_sig["runs"]:
                continue
            fa, fl = v["held_trials_with_alarm"], v["held_trials_with_alarm_after_warmup"]
            f10 = v.get("held_trials_with_alarm_fa10")
            calibrated = (f"; with each run's threshold set so that at most 10% of its held "
                          f"trials cross it (first 2 s left out): {_pct(v['lead_share_0p5s_fa10'])}"
                          f" warned, alarms on {f10[0]} of {f10[1]}" if f10 else "")  # fmt: skip
            lines.append(
                f"- Lead before a loss, {DYN_LABELS[m]}, {names[sig]} (each run's threshold: the "
                f"99th percentile over its held trials): {v['lost_trials']} learned trials lost "
                f"after >= 5 s in {by_sig['runs']} runs, warned >= 0.5 s ahead: "
                f"{_pct(v['lead_share_0p5s'])} ({_pct(v['lead_share_0p5s_after_warmup'])} with "
                f"the first 2 s left out); held trials with an alarm: {fa[0]} of {fa[1]} "
                f"({fl[0]} of {fl[1]}){calibrated}."
            )
    if docs is not None:
        lines += ["", "![dynamic tier, method comparison](dynamic_comparison.png)"]
    return "\n".join(lines)


def render_ablations(data: Path) -> str:
    """Per tier and variant: pairs held, lost learned trials, force; per dynamic pair the cells."""
    rec = json.loads((data / "ablation_runs.json").read_text())
    runs, plan = rec["runs"], rec["plan"]
    ff = data / "fixed_force_dynamic.json"
    least = comparison.least_holding_forces(str(ff)) if ff.exists() else {}
    summ = ablations.summary(runs, least)
    lines = [f"`{plan['command']}` ({rec['machine']}, {rec['date']}); seeds "
             f"{', '.join(plan['seeds'])}, {plan['trials']} trials each.", ""]  # fmt: skip
    for tier, res in summ.items():
        variants = [v for v in plan["variants"] if v in runs[tier]]
        per, tot = res["pairs"], res["totals"]
        tasks = [t for t in plan["tiers"][tier] if t in per]
        planned = len(plan["tiers"][tier]) * len(plan["seeds"])
        lines += [f"**{tier} tier** ({len(plan['tiers'][tier])} pairs):", "",
                  "| variant | runs | pairs held 25 s (median final) | learned trials lost | "
                  "median final F* over pairs (N) | median F* / least hold |",
                  "|---|---|---|---|---|---|"]  # fmt: skip
        for v in variants:
            cells = [per[t][v] for t in tasks if v in per[t]]
            forces = [c["final_force"] for c in cells]
            ratios = [c["force_over_least"] for c in cells if c["force_over_least"]]
            t = tot[v]
            lines.append(
                f"| {v} | {t['runs']} of {planned} | {t['pairs_held']} of {t['pairs']} | "
                f"{t['learned_lost'][0]} of {t['learned_lost'][1]} | "
                f"{statistics.median(forces):.1f} | "
                + (f"{statistics.median(ratios):.2f}x |" if ratios else "- |")
            )
        lines += ["", "| pair | " + " | ".join(variants) + " |",
                  "|---|" + "---|" * len(variants)]  # fmt: skip
        for t in tasks:
            cells = [f"{per[t][v]['final_grasp_duration']:.1f} s / {per[t][v]['final_force']:.1f} N"
                     if v in per[t] else "-" for v in variants]  # fmt: skip
            lines.append(f"| {t} | " + " | ".join(cells) + " |")
        lines.append("")
    lines.append("Cells: final grasp duration / final F* (means of trials 8-10, medians over "
                 "seeds).")  # fmt: skip
    return "\n".join(lines)


def _num(x) -> str:
    return "-" if x is None else f"{x:.1f}"


HEADLINES = {
    "fixed_force": [("force tracking error (static hold)", "force_tracking_error", "")],
    "sim_speed": [("real-time factor, controlled trial", "realtime_factor", ""),
                  ("real-time factor, bare mj_step", "bare_realtime_factor", ""),
                  ("TorchRL env overhead", "env_overhead", "<= 1.5"),
                  ("ParallelEnv of 2 speed-up", "parallel_speedup", ">= 1.6")],
    "mass_estimate": [("slip / mass-error rank correlation", "slip_error_rank_corr", ">= 0.5")],
    "model": [("exact GP RMSE ratio (ours / GP)", "exact_gp_rmse_ratio", "<= 1.1"),
              ("exact GP predict speed-up", "exact_gp_predict_speedup", ">= 20"),
              ("moment matching vs Monte Carlo", "mm_vs_mc_rel_err", "< 0.05"),
              ("recipes' model: RMSE ratio, mean over frequency seeds", "default_rmse_ratio",
               "<= 1.1"),
              ("recipes' model: 95% coverage of the test transitions", "default_coverage95",
               "0.90-0.99"),
              ("recipes' model: moment matching vs Monte Carlo", "default_mm_vs_mc_rel_err",
               "< 0.05")],
    "planner": [("CEM p50 / p99 (ms)", ("cem_p50_ms", "cem_p99_ms"), ""),
                ("gradient p50 / p99 (ms)", ("gradient_p50_ms", "gradient_p99_ms"), ""),
                ("speed-up vs torchrl CEMPlanner", "speedup_vs_torchrl", ""),
                ("cost ratio vs torchrl CEMPlanner", "cost_ratio_vs_torchrl", "<= 1")],
    "learning": [("wall time of a whole 10-trial learning run, one core (s)", "wall_s_whole_run",
                  "< 60"),
                 ("wall time of a --quick run (to its first 25 s grasp, s)", "wall_s_per_run", "")],
    "slip_signal": [("taxel force vs contact sensor, static hold (rel. error)",
                     "taxel_force_rel_err", "<= 0.05"),
                    ("taxel slip speed vs object sliding (correlation)", "slip_speed_corr",
                     ">= 0.9"),
                    ("real-time factor with taxels / without", "taxel_realtime_ratio", ">= 0.5")],
    "hardware_loop": [("sustained loop rate (Hz)", "rate_hz", ">= 100"),
                      ("protocol round trip p99 (ms)", "p99_ms", "< 5"),
                      ("force-limit violations", "force_limit_violations", "0")],
    "before_after_study": [("study pairs' whole runs, this code / before, side by side",
                            "study_speedup", ">= 2")],
    "rl": [("distilled policy as deployed, p50 / p99 (ms, one core)",
            ("deployed_p50_ms", "deployed_p99_ms"), "p99 <= 0.2"),
           ("its planner, p50 / p99 (ms, one core)", ("planner_p50_ms", "planner_p99_ms"), "")],
}  # fmt: skip


def render_headlines(data: Path) -> str:
    lines = ["| benchmark | figure | value | target | command | machine, date |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for name, items in HEADLINES.items():
        path = data / "bench" / f"{name}.json"
        if not path.exists():
            lines.append(f"| {name} | (not run) | | | `python benchmarks/{name}.py` | |")
            continue
        rec = json.loads(path.read_text())
        res = rec["result"]
        for label, key, target in items:
            keys = key if isinstance(key, tuple) else (key,)
            value = " / ".join(
                f"{res.get(k):.4g}" if isinstance(res.get(k), float) else str(res.get(k))
                for k in keys
            )
            lines.append(f"| {name} | {label} | {value} | {target} | `{rec['command']}` | "
                         f"{rec['machine']}, {rec['date']} |")  # fmt: skip
    return "\n".join(lines)


def render_slip_signal(data: Path) -> str:
    rec = json.loads((data / "bench" / "slip_signal.json").read_text())
    r = rec["result"]
    rt = r["realtime_factor"]
    return "\n".join([
        f"`{rec['command']}` on {rec['machine']} ({rec['date']}):", "",
        "| measurement | value | target |", "|---|---|---|",
        f"| taxel total force vs the contact sensor, static holds at 6 and 10 N (largest relative "
        f"error of the force vector, any fingertip and sample) | {r['taxel_force_rel_err']:.1%} | "
        "<= 5% |",
        f"| taxel contact position vs the contact sensor, same holds (largest) | "
        f"{r['taxel_position_err_mm']:.2f} mm | <= 1 mm |",
        f"| slip speed in the static holds (largest) | {r['static_slip_mm_s']:.2f} mm/s | ~0 |",
        f"| slip speed vs the object's own sliding at the pads, `dyn_zlift_900g` at 5 N "
        f"(correlation; at matched 20 ms bandwidth / single sample) | {r['slip_speed_corr']:.3f} / "
        f"{r['slip_speed_corr_instant']:.3f} | >= 0.9 |",
        f"| real-time factor with taxels / without, same 25 s trial (median of 3) | "
        f"{r['taxel_realtime_ratio']:.2f} ({rt['taxels']:g} / {rt['contact_sensor']:g}) | >= 0.5 |",
        ] + (["", f"Taxel gain calibrated against the contact sensor (holds at 4, 8, 14 N): "
              f"{r['gain']:.4f}."] if "gain" in r else []))  # fmt: skip


def render_hardware(data: Path) -> str:
    path = data / "bench" / "hardware_loop.json"
    if not path.exists():
        return "(run `python benchmarks/hardware_loop.py`)"
    rec = json.loads(path.read_text())
    res = rec["result"]
    rt, rtt = res["rate"], res["round_trip"]
    lines = [f"`{rec['command']}` on {rec['machine']} ({rec['date']}):", "",
             "| measurement | p50 (ms) | p99 (ms) |", "|---|---|---|",
             f"| protocol round trip in the 100 Hz real-time loop | "
             f"{rt['protocol_round_trip']['p50_ms']} | {rt['protocol_round_trip']['p99_ms']} |",
             f"| command -> reply, lock-step sim server (10 ms of physics included) | "
             f"{rtt['sim_lockstep']['p50_ms']} | {rtt['sim_lockstep']['p99_ms']} |",
             f"| `HardwareHandEnv.step`, lock-step sim server (FK, tensordict) | "
             f"{rtt['env_step_lockstep']['p50_ms']} | {rtt['env_step_lockstep']['p99_ms']} |",
             f"| command -> reply, replay server (protocol only) | {rtt['replay']['p50_ms']} | "
             f"{rtt['replay']['p99_ms']} |", "",
             f"- Sustained rate against a real-time 100 Hz sim server: {rt['rate_hz']} Hz over "
             f"{rt['steps']} steps, {rt['missed_periods']} periods run without a command "
             "(target: 100 Hz, p99 < 5 ms).",
             f"- Force limits: {res['force_limits']['violations']} violations in "
             f"{res['force_limits']['observations_checked']} recorded observations (commands "
             "drawn from -5 to 30 N against a 15 N limit)."]  # fmt: skip
    if "learning" in res:
        lines += ["", "| env | grasp duration per trial (s), each seed | time to first 25 s "
                  "(s) | wall per run (s) |", "|---|---|---|---|"]  # fmt: skip
        for env, r in res["learning"].items():
            curves = "; ".join(" ".join(f"{d:g}" for d in c) for c in r["grasp_duration_per_trial"])
            lines.append(f"| {env} | {curves} | {r['time_to_25s']} | {r['wall_s_per_run']} |")
    return "\n".join(lines)


def _bench(data: Path, name: str) -> tuple[dict, str] | None:
    path = data / "bench" / f"{name}.json"
    if not path.exists():
        return None
    rec = json.loads(path.read_text())
    return rec["result"], f"`{rec['command']}`, {rec['machine']}, {rec['date']}"


def render_sim_speed(data: Path) -> str:
    res, src = _bench(data, "sim_speed")
    runs = " ".join(f"{x:g}" for x in res["realtime_factor_runs"])
    bare = " ".join(f"{x:g}" for x in res["bare_realtime_factor_runs"])
    par = " ".join(f"{x:g}" for x in res["parallel_steps_per_s"])
    single = " ".join(f"{x:g}" for x in res["single_steps_per_s"])
    return "\n".join([
        f"{src}:", "",
        "| | median | runs |", "|---|---|---|",
        f"| `realtime_factor` (full controlled trial) | {res['realtime_factor']} | {runs} |",
        f"| `bare_realtime_factor` (`mj_step` only) | {res['bare_realtime_factor']} | {bare} |",
        f"| `env_steps_per_s` (TorchRL env, 10 Hz steps per wall s) | {res['env_steps_per_s']} | |",
        f"| `env_overhead` (env time / controlled-scene time; target <= 1.5) | "
        f"{res['env_overhead']} | |",
        f"| `parallel_speedup` (SleepingParallelEnv of 2 / one env, median of side-by-side "
        f"pairs; target >= 1.6) | {res['parallel_speedup']} | parallel {par} / single {single} "
        "steps/s |",
        *_independent_row(res),
        *([f"| `sweep_speedup` (the same learning runs, two sweep jobs at once / one; target "
           f">= 1.7) | {res['sweep_speedup']} | {res['sweep_runs']} runs: "
           f"{res['sweep_wall_s_one_two'][0]} s / {res['sweep_wall_s_one_two'][1]} s |"]
          if "sweep_speedup" in res else []),
        "", f"Controller share of a trial's wall time: {res['controller_share']:.0%}.",
    ])  # fmt: skip


def _independent_row(res: dict) -> list[str]:
    if "independent_speedup" not in res:  # recorded before the benchmark measured it
        return []
    alone = " ".join(f"{x:g}" for x in res["independent_alone_steps_per_s"])
    together = " ".join(f"{x:g}" for x in res["independent_together_steps_per_s"])
    rows = [
        f"| `independent_speedup` (the machine's ceiling: two unsynchronised env processes / "
        f"one alone) | {res['independent_speedup']} | together {together} / alone {alone} "
        "steps/s |"
    ]
    if "lockstep_ceiling" in res:
        p50, p90 = res["worker_step_ms_p50_p90"]
        rows += [
            f"| `lockstep_efficiency` (mean worker `_step` / mean of the slower one's, step by "
            f"step) | {res['lockstep_efficiency']} | worker `_step` p50 {p50} ms, p90 {p90} ms |",
            f"| `lockstep_ceiling` (independent x efficiency: a lock-stepped pair with no "
            f"overhead) | {res['lockstep_ceiling']} | |",
        ]
    return rows


def render_mass_estimate(data: Path) -> str:
    res, src = _bench(data, "mass_estimate")
    lines = [f"{src}:", "", "| mass (kg) | motion | rel. err (ideal) | rel. err (noisy) |",
             "|---|---|---|---|"]  # fmt: skip
    for p in res["pairs"]:
        lines.append(f"| {p['mass']} | {p['motion']} | {p['rel_err']:.4f} | "
                     f"{p['rel_err_noisy']:.4f} |")  # fmt: skip
    worst = max(p["rel_err"] for p in res["pairs"])
    worst_noisy = max(p["rel_err_noisy"] for p in res["pairs"])
    lines += ["", f"- Largest error {worst:.1%} ideal / {worst_noisy:.1%} noisy (targets 20% / "
              "30%).",
              f"- Spearman rank correlation of a fixed-force trial's mass-estimate error with its "
              f"slip: {res['slip_error_rank_corr']} (target >= 0.5); median error "
              f"{res['median_err_held']:.1%} in held trials, {res['median_err_lost']:.0%} in "
              "lost ones.", "",
              "Feedback-Ctrl (F0 = 4 N), 0.9 kg, grasp duration (mean force):", "",
              "| motion | K = 0 | K = 5 | K = 10 | K = 20 | K = 40 |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    by_motion: dict[str, list[str]] = {}
    for f in res["feedback"]:
        cell = f"{f['grasp_duration']:.1f} s ({f['mean_force']:.1f} N)"
        by_motion.setdefault(f["motion"], []).append(cell)
    lines += [f"| {m} | " + " | ".join(cells) + " |" for m, cells in by_motion.items()]
    return "\n".join(lines)


def render_model(data: Path) -> str:
    res, src = _bench(data, "model")
    lines = [f"{src}:", "",
             "| M | update (us / sample) | predict (us / query) | test RMSE (std. units) | NLL "
             "| 95% coverage | vs exact GP: RMSE ratio / predict speed-up |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for m, acc in res["accuracy"].items():
        gp = (res.get("exact_gp_by_m") or {}).get(m)
        vs = f"{gp['rmse_ratio']} / {gp['predict_speedup']}x" if gp else "-"
        lines.append(f"| {m} | {res['update_us'][m]:.0f} | {res['predict_us'][m]:.0f} | "
                     f"{acc['rmse']} | {acc['nll']} | {acc['coverage95']} | {vs} |")  # fmt: skip
    gp = res.get("exact_gp") or {}
    vs_n = ", ".join(f"{res['update_us_vs_n'][n]:.0f}" for n in res["update_us_vs_n"])
    lines += ["",
              f"- Exact GP (gpytorch): RMSE {gp.get('rmse', float('nan')):.3f}, predict "
              f"{1000 * gp.get('predict_s', float('nan')):.1f} ms per query; at M = "
              f"{res['exact_gp_m']}: RMSE ratio {res['exact_gp_rmse_ratio']} (target <= 1.1) and "
              f"{res['exact_gp_predict_speedup']}x faster prediction (target >= 20x).",
              f"- Update cost vs data size N = {', '.join(res['update_us_vs_n'])}: {vs_n} us per "
              "sample (M = 256): flat in N.",
              f"- Moment matching vs 1e5-sample Monte Carlo over 10 steps: largest relative error "
              f"{res['mm_vs_mc_rel_err']:.1%} (target 5%)."]  # fmt: skip
    if "mm_vs_mc_rel_err_by_step" in res:
        steps = ", ".join(f"{e:.1%}" for e in res["mm_vs_mc_rel_err_by_step"])
        variant = res.get("default_variant", "iid")  # records before it: the iid default
        lines[-1] += (f" By step: {steps}; the recipes' model (M = {res['default_m']}, "
                      f"{variant}): {res['default_mm_vs_mc_rel_err']:.1%}")  # fmt: skip
        basis = res.get("default_mm_vs_mc_rel_err_basis")
        lines[-1] += f", without its residual points {basis:.1%}." if basis is not None else "."
    if "coverage95" in gp:
        trials = ", ".join(f"{c:.2f}" for c in gp.get("coverage95_by_trial", []))
        lines.append(f"- The exact GP's 95% intervals cover {gp['coverage95']} of the test "
                     f"transitions ({trials} by test trial).")  # fmt: skip
    variants = res.get("variants")
    if variants:
        seeds = len(res.get("seeds", []))
        lines += ["", f"At the recipes' M = {res['default_m']}, each spectral construction over "
                  f"{seeds} frequency seeds (test RMSE mean +- sd; ratio to the exact GP; 95% "
                  "coverage over all test transitions and per test trial):", "",
                  "| variant | test RMSE | vs exact GP | 95% coverage | by test trial | fit (s) |",
                  "|---|---|---|---|---|---|"]  # fmt: skip
        for name, v in variants.items():
            trials = ", ".join(f"{c:.2f}" for c in v.get("coverage95_by_trial", []))
            lines.append(f"| {name} | {v['rmse']:.3f} +- {v['rmse_sd']:.3f} | "
                         f"{v.get('rmse_ratio', '-')} | {v['coverage95']} | {trials} | "
                         f"{v['fit_s']} |")  # fmt: skip
    return "\n".join(lines)


def render_rl(data: Path, docs: Path | None = None, name: str = "rl") -> str:
    """Model-free RL against MBRL and the distilled policy against its planner, from
    ``bench/<name>.json`` (``rl`` or ``rl_dynamic``); the learning curves
    (``docs/rl_curves.png``, ``docs/rl_dynamic_curves.png``) from
    ``rl_runs.json``, the runs of that tier's pairs."""
    import rl

    rec = json.loads((data / "bench" / f"{name}.json").read_text())
    res = rec["result"]
    algos = res.get("algos", ["ppo"])
    eff = res.get("efficient_x_least_hold")
    lines = [f"`{rec['command']}`, {rec['machine']}, {rec['date']}: {res['seeds']} seeds, "
             f"MBRL {res['mbrl_trials']} trials, "
             + ", ".join(f"{a.upper()} {res[f'{a}_budget_s']:g} s" for a in algos)
             + f" of interaction per run, {res['trial_s']:g} s trials.", "",
             "| pair | least hold (N) | algorithm | time to first 25 s (s) | time to first "
             "efficient 25 s (s) | final duration (s) | final F* (N) | F* settled after (s) "
             "| trials (lost) | MBRL advantage: first 25 s / efficient |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for row in res["motions"]:
        m = row.get("task", row["motion"])
        hold = _num(row.get("least_hold_N"))
        lost = row.get("mbrl_lost_trials")
        lines.append(f"| {m} | {hold} | MBRL | {_num(row['mbrl_time_to_25s'])} | "
                     f"{_num(row.get('mbrl_time_to_efficient'))} | "
                     f"{_num(row['mbrl_final_duration'])} | {_num(row['mbrl_final_force'])} "
                     f"| - | {res['mbrl_trials']}" + (f" ({lost})" if lost is not None else "")
                     + " | - |")  # fmt: skip

        def ratio(key, row=row):
            v = row.get(key)
            return f"{v:g}x" if v is not None else "-"

        for a in algos:
            lines.append(
                f"| {m} | {hold} | {a.upper()} | {_num(row[f'{a}_time_to_25s'])} | "
                f"{_num(row.get(f'{a}_time_to_efficient'))} | "
                f"{_num(row[f'{a}_final_duration'])} | {_num(row[f'{a}_final_force'])} | "
                f"{_num(row[f'{a}_force_settled_s'])} | {row[f'{a}_trials']} "
                f"({row[f'{a}_lost_trials']}) | {ratio(f'mbrl_advantage_{a}')} / "
                f"{ratio(f'mbrl_advantage_efficient_{a}')} |"
            )
    lines += ["", "Medians over seeds (- : the median run never got there); final = mean of a "
              "run's last 3 trials; trials: the median run's count, lost: learned trials lost over "
              "all seeds; efficient: held for the whole trial at a mean F* of at most "
              f"{_num(eff)} x the least holding force of the fixed-force analysis; MBRL advantage: "
              "the algorithm's interaction time over MBRL's."]  # fmt: skip
    if "distilled_final_duration" in res["motions"][0]:
        lines += ["", "| pair | rate | distilled: duration (s) / F* (N) / slip (mm) | "
                  "planner: duration (s) / F* (N) / slip (mm) |", "|---|---|---|---|"]  # fmt: skip
        for row in res["motions"]:
            m = row.get("task", row["motion"])
            lines.append(
                f"| {m} | 10 Hz | {_num(row['distilled_final_duration'])} / "
                f"{_num(row['distilled_force'])} / {row['distilled_max_slip_mm']} | "
                f"{_num(row['planner_final_duration'])} / {_num(row['planner_force'])} / "
                f"{row['planner_max_slip_mm']} |"
            )
            hz = row.get("at_100hz")
            if hz:
                lines.append(
                    f"| {m} | 100 Hz | {_num(hz['distilled_duration'])} / "
                    f"{_num(hz['distilled_force'])} / {hz['distilled_max_slip_mm']} | "
                    f"{_num(hz['planner_duration'])} / {_num(hz['planner_force'])} / "
                    f"{hz['planner_max_slip_mm']} |"
                )
    if "deployed_p99_ms" in res:
        lines += ["", f"Latency on one core (p50 / p99, ms): distilled as deployed (numpy) "
                  f"{res['deployed_p50_ms']} / {res['deployed_p99_ms']} (target p99 <= 0.2), as "
                  f"the env's `TensorDictModule` {res['distilled_p50_ms']} / "
                  f"{res['distilled_p99_ms']}, its planner {res['planner_p50_ms']} / "
                  f"{res['planner_p99_ms']}."]  # fmt: skip
    runs_path = data / "rl_runs.json"
    if docs is not None and runs_path.exists():
        stored = json.loads(runs_path.read_text())["runs"]
        tier = rl.DYN_TASKS if res.get("tier") == "dynamic" else rl.TASKS
        tasks = {m: t for m, t in tier.items() if any(r["task"] == t for r in stored)}
        png = f"{name}_curves.png"
        rl.plot_curves([r for r in stored if r["task"] in tasks.values()], str(docs / png), tasks)
        lines += ["", f"![learning curves: MBRL, PPO, SAC]({png})"]
    return "\n".join(lines)


def render_planner(data: Path) -> str:
    res, src = _bench(data, "planner")
    return "\n".join([
        f"{src}:", "", "| | p50 (ms) | p99 (ms) |", "|---|---|---|",
        f"| ours, CEM | {res['cem_p50_ms']} | {res['cem_p99_ms']} |",
        f"| ours, gradient | {res['gradient_p50_ms']} | {res['gradient_p99_ms']} |",
        f"| torchrl `CEMPlanner` on `EnergyModelEnv`, same model | {res['torchrl_cem_p50_ms']} | |",
        "", f"`speedup_vs_torchrl` = {res['speedup_vs_torchrl']} (target >= 3), "
        f"`cost_ratio_vs_torchrl` = {res['cost_ratio_vs_torchrl']} (target <= 1).",
        *(["", f"Our CEM runs the recipe's {res['cem_settings']['candidates']} candidates x "
           f"{res['cem_settings']['iterations']} iterations (top {res['cem_settings']['elites']}); "
           f"at torchrl's 64 x 4 (top 8) it takes {res['cem_64x4_p50_ms']} ms (p50), and the "
           "recipe's choice costs "
           f"{res['budget_cost_ratio']}x that budget's (`budget_cost_ratio`, median)."]
          if "budget_cost_ratio" in res else []),
        *(["", f"The gradient planner's choice costs {res['gradient_cost_ratio_vs_cem']}x the "
           "CEM's (median over states, the same judge); their forces differ by "
           f"{res['gradient_vs_cem_force_mae']} N on average."]
          if "gradient_cost_ratio_vs_cem" in res else []),
    ])  # fmt: skip


def render_speed(data: Path) -> str:
    """Whole runs beside the earlier code (before_after.py) and the profile of each
    (profile_run.py)."""
    lines = []
    got = _bench(data, "before_after")
    if got:
        res, src = got
        lines += [f"{src}:", "",
                  f"Whole {res['run_trials']}-trial runs ({res['run_task']}), this code and commit "
                  f"`{res['before_commit']}` at the same time, each on a core of its own (cores "
                  "swapped between repeats): median wall time per run "
                  f"{res['run_wall_s']} s against {res['run_wall_s_before']} s, `speedup` = "
                  f"{res['speedup']} (each repeat: "
                  f"{' '.join(f'{x:g}' for x in res['speedup_runs'])}).", "",
                  "| version | seed | grasp duration per trial (s) | mean F* per trial (N) |",
                  "|---|---|---|---|"]  # fmt: skip
        for name in ("before", "this"):
            for seed, fig in res["figures"].get(name, {}).items():
                d = " ".join(f"{x:g}" for x in fig["durations"])
                f = " ".join(f"{x:.1f}" for x in fig["forces"])
                lines.append(f"| {name} | {seed} | {d} | {f} |")
    got = _bench(data, "before_after_study")
    if got:
        res, src = got
        pairs = ", ".join(f"{t} {x:g}" for t, x in res["study_pair_speedups"].items())
        lines += ([""] if lines else []) + [
            f"{src}: one whole {res['run_trials']}-trial run of each of the study's "
            f"{len(res['study_pair_speedups'])} pairs (seed 0), this code and commit "
            f"`{res['before_commit']}` side by side pair by pair: {res['study_wall_s']} s against "
            f"{res['study_wall_s_before']} s in all, `study_speedup` = {res['study_speedup']} "
            f"(by pair: {pairs})."]  # fmt: skip
    got = _bench(data, "profile_run")
    if got:
        res, src = got
        groups = list(res["this"]["share"])
        cols = [k for k in ("before", "this") if res.get(k)]
        lines += ["", f"{src}: a whole {res['trials']}-trial run under cProfile, seconds (share "
                  "of the profiled run) per layer:", "",
                  "| layer | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]  # fmt: skip
        for g in groups:
            cells = [f"{res[c]['seconds'][g]:.1f} s ({res[c]['share'][g]:.0%})" for c in cols]
            lines.append(f"| {g} | " + " | ".join(cells) + " |")
        lines.append("| profiled total | " + " | ".join(
            f"{res[c]['profiled_s']:.1f} s" for c in cols) + " |")  # fmt: skip
    return "\n".join(lines)


def render_learning(data: Path) -> str:
    res, src = _bench(data, "learning")
    lines = [f"{src}:", "",
             "| mass | motion | seeds | reached 25 s | median time to 25 s (s) | final mass error "
             "| final force (N) |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for m in res["motions"]:
        t = "never" if m["median_time_to_25s"] is None else m["median_time_to_25s"]
        lines.append(f"| {m['mass']} | {m['motion']} | {m['seeds']} | {m['reached_25s']} | {t} | "
                     f"{_pct(m['final_mass_rel_err'])} | {m['final_force']} |")  # fmt: skip
    lines += ["", f"Wall time of one run to its first 25 s grasp (median): {res['wall_s_per_run']} "
              f"s; all {len(res['runs'])} runs: {res['wall_s']} s on 2 processes."]  # fmt: skip
    if "whole_runs" in res:
        lines += ["", "Whole learning runs (10 trials, no early stop), each process on a core of "
                  f"its own, {res['whole_run_workers']} at once; final = mean of a run's last 3 "
                  "trials, median over seeds:", "",
                  "| motion | seeds | final grasp duration (s) | final force (N), median (each "
                  "seed) | learned trials lost | wall per run (s) |",
                  "|---|---|---|---|---|---|"]  # fmt: skip
        for r in res["whole_runs"]:
            lost = f"{r['lost_learned']} of {r['learned_trials']}"
            each = " / ".join(f"{f:g}" for f in r.get("final_force_per_seed", []))
            lines.append(f"| {r['motion']} | {r.get('seeds', 1)} | {r['final_duration']} | "
                         f"{r['final_force']} ({each}) | {lost} | {r['wall_s']} |")  # fmt: skip
        lines += ["", f"Wall time of a whole 10-trial run (median): {res['wall_s_whole_run']} s "
                  "(target: under a minute on one core)."]  # fmt: skip
    return "\n".join(lines)


# --- the dynamic tier's fixed-force analysis (benchmarks/fixed_force.py --tier dynamic/creep) ---
DYNAMIC_FILES = {"fixed_force_dynamic": "python benchmarks/fixed_force.py --tier dynamic",
                 "fixed_force_creep": "python benchmarks/fixed_force.py --tier creep",
                 "fixed_force_slip": "python benchmarks/fixed_force.py --tier slip"}  # fmt: skip


def collect_dynamic(out: Path, data: Path) -> dict:
    """benchmarks/out/fixed_force_{dynamic,creep}.json -> docs/data/, with command and machine."""
    found = {}
    for name, command in DYNAMIC_FILES.items():
        src = out / f"{name}.json"
        if src.exists():
            # the date the analysis wrote its file, not the date it was collected
            measured = datetime.date.fromtimestamp(src.stat().st_mtime).isoformat()
            record = {"command": command, "date": measured,
                      "machine": machine(), "result": json.loads(src.read_text())}  # fmt: skip
            (data / f"{name}.json").write_text(json.dumps(record, indent=1))
            found[name] = True
    return found


def render_fixed_force_dynamic(data: Path, docs: Path) -> str:
    import fixed_force

    rec = json.loads((data / "fixed_force_dynamic.json").read_text())
    res = rec["result"]
    fixed_force.plot_dynamic(res, str(docs / "fixed_force_dynamic.png"))
    pairs = res["pairs"]
    leasts = {p["name"]: p["least_hold_force"] for p in pairs if p["least_hold_force"]}
    lo, hi = min(leasts, key=leasts.get), max(leasts, key=leasts.get)
    wide = [p["name"] for p in pairs if p["band_width"] >= 1.0]
    leads = sorted(x for p in pairs for x in p["lead_times"])
    warned = [r for p in pairs for r in p["lead_detail"] if r["warned"]]
    best = res["best_fixed_force"]
    failed, over = res["best_fixed_failed_pairs"], res["best_fixed_over_2x_pairs"]
    none_hold = [p["name"] for p in pairs if p["least_hold_force"] is None]
    q = (lambda k: leads[min(len(leads) - 1, int(k * len(leads)))]) if leads else None
    lines = [fixed_force.dynamic_table(res).rstrip(), "",
             f"Source: `{rec['command']}`, {rec['machine']}, {rec['date']}; "
             f"{sum(len(p['trials']) for p in pairs)} trials of {res['duration_s']:g} s.", "",
             "| headroom target | measured | met |", "|---|---|---|",
             f"| least holding forces span >= 3x | {res['least_hold_span']}x ({leasts[lo]:g} N "
             f"{lo} to {leasts[hi]:g} N {hi}) | {'yes' if res['least_hold_span'] >= 3 else 'no'} |",
             f"| >= 4 pairs with a partial-slip band >= 1 N wide | {len(wide)} "
             f"({', '.join(wide) or '-'}); failing side alone (edge band): "
             f"{res['pairs_edge_band_ge_1N']} | {'yes' if len(wide) >= 4 else 'no'} |",
             f"| best single fixed force fails a pair, or uses >= 2x the least holding force on "
             f">= 3 pairs | {best:g} N (mean grasp duration "
             f"{res['best_fixed_mean_duration']:g} s): "
             f"fails {len(failed)} ({', '.join(failed) or '-'}), >= 2x on {len(over)} | "
             f"{'yes' if failed or len(over) >= 3 else 'no'} |",
             "", f"Energy-signal lead times ({len(leads)} trials lost after >= 5 s"
             + (f"; {len(warned)} with a residual above the threshold before the loss" if leads
                else "") + "): "
             + (f"min {leads[0]:g} s, quartiles {q(0.25):g} / {q(0.5):g} / {q(0.75):g} s, max "
                f"{leads[-1]:g} s; share with a lead >= 0.5 s: {res['lead_share_0p5s']:.0%} "
                "(target 70%)." if leads else "none.")]  # fmt: skip
    if leads:
        alarm, held = res["held_trials_with_alarm"]
        late_alarm, _ = res["held_trials_with_alarm_after_warmup"]
        lines += ["", f"The same rule on the held trials: {alarm} of {held} also have a step above "
                  f"their pair's threshold (a false alarm by the rule). The residual stays above "
                  f"the threshold for >= 0.5 s right up to the loss in "
                  f"{res['final_run_share_0p5s']:.0%} of the lost trials. Leaving out the first "
                  f"{fixed_force.LEAD_WARMUP_S:g} s of every trial (threshold and alarm): share "
                  f"with a lead >= 0.5 s {res['lead_share_0p5s_after_warmup']:.0%}, false alarms "
                  f"on {late_alarm} of {held} held trials."]  # fmt: skip
        if res.get("lead_share_0p5s_fa10") is not None:
            fa10, held10 = res["held_trials_with_alarm_fa10"]
            lines[-1] += (f" Calibrated to a false-alarm budget instead (per pair, the threshold "
                          f"that at most 10% of its held trials cross, the first "
                          f"{fixed_force.LEAD_WARMUP_S:g} s left out): share with a lead >= 0.5 s "
                          f"{res['lead_share_0p5s_fa10']:.0%}, alarms on {fa10} of {held10} held "
                          "trials.")  # fmt: skip
    if none_hold:
        lines += ["", f"No force up to 15 N held 25 s: {', '.join(none_hold)}."]
    lines += ["", "![dynamic tier, fixed force](fixed_force_dynamic.png)"]
    return "\n".join(lines)


def render_fixed_force_slip(data: Path) -> str:
    """Lead times of the energy residual and of the dissipated work, taxel sensing."""
    import fixed_force

    warmup = f"{fixed_force.LEAD_WARMUP_S:g} s"
    rec = json.loads((data / "fixed_force_slip.json").read_text())
    r = rec["result"]
    same, n = r["same_physics"]

    def share(x):
        return "-" if x is None else f"{x:.0%}"

    lines = [f"`{rec['command']}` ({rec['machine']}, {rec['date']}): {len(r['pairs'])} pairs, "
             f"{r['lost_trials']} trials lost after >= 5 s; {same} of {n} trials lasted exactly as "
             "long as with the contact sensor (same physics).", "",
             "| signal | lost trials with a lead >= 0.5 s | held trials with an alarm | the same "
             f"without the first {warmup} | calibrated: <= 10% of held trials alarm |",
             "|---|---|---|---|---|"]  # fmt: skip
    for sig, label in (
        ("energy", "energy residual (abs. e, from m~)"),
        ("dissipation", "dissipated work P^D"),
    ):
        fa, fa_late = r[f"false_alarms_{sig}"], r[f"false_alarms_{sig}_after_warmup"]
        fa10 = r.get(f"false_alarms_{sig}_fa10")
        cal = (f"{share(r[f'lead_share_0p5s_{sig}_fa10'])}, alarms on {fa10[0]} of {fa10[1]}"
               if fa10 else "-")  # fmt: skip
        lines.append(f"| {label} | {share(r[f'lead_share_0p5s_{sig}'])} | {fa[0]} of {fa[1]} | "
                     f"{share(r[f'lead_share_0p5s_{sig}_after_warmup'])}, alarms on "
                     f"{fa_late[0]} of {fa_late[1]} | {cal} |")  # fmt: skip
    lines += ["", "| pair | lead times, energy (s) | lead times, P^D (s) |", "|---|---|---|"]
    for p in r["pairs"]:
        e = ", ".join(f"{x:g}" for x in p["energy"]["lead_times_after_warmup"]) or "-"
        d = ", ".join(f"{x:g}" for x in p["dissipation"]["lead_times_after_warmup"]) or "-"
        lines.append(f"| {p['name']} | {e} | {d} |")
    lines += ["", f"Per pair: lead times with the first {warmup} left out."]
    return "\n".join(lines)


def render_fixed_force_creep(data: Path) -> str:
    import fixed_force

    rec = json.loads((data / "fixed_force_creep.json").read_text())
    res = rec["result"]
    m = res["motion"]
    return "\n".join([
        f"0.9 kg box, {m['kind']} {m['amplitude_deg']:g} deg at {m['period']:g} s, friction 1, "
        f"{res['duration_s']:g} s trials: object displacement in the hand at the end (mm).", "",
        fixed_force.creep_table(res).rstrip(), "",
        f"Source: `{rec['command']}`, {rec['machine']}, {rec['date']}."])  # fmt: skip


def replace_block(text: str, key: str, body: str) -> str:
    pattern = re.compile(
        rf"(<!-- BEGIN generated:{key} -->\n).*?(<!-- END generated:{key} -->)", re.S
    )
    if not pattern.search(text):
        raise SystemExit(f"RESULTS.md has no generated:{key} block")
    return pattern.sub(lambda m: m.group(1) + body.rstrip("\n") + "\n" + m.group(2), text)


def render(data: Path, results: Path) -> list[str]:
    text = results.read_text()
    done = []
    renderers = {
        "headlines": lambda: render_headlines(data),
        "sim_speed": lambda: render_sim_speed(data),
        "mass_estimate": lambda: render_mass_estimate(data),
        "model": lambda: render_model(data),
        "planner": lambda: render_planner(data),
        "learning": lambda: render_learning(data),
        "speed": lambda: render_speed(data),
        "hardware": lambda: render_hardware(data),
        "slip_signal": lambda: render_slip_signal(data),
        "study": lambda: render_study(data, results.parent),
        "study_before_after": lambda: render_study_before_after(data),
        **{name: (lambda n=name: render_study_variant(data, n)) for name in STUDY_VARIANTS},
        "comparison": lambda: render_comparison(data),
        "fixed_force_dynamic": lambda: render_fixed_force_dynamic(data, results.parent),
        "fixed_force_creep": lambda: render_fixed_force_creep(data),
        "fixed_force_slip": lambda: render_fixed_force_slip(data),
        "dynamic_comparison": lambda: render_dynamic_comparison(data, results.parent),
        "ablations": lambda: render_ablations(data),
        "rl": lambda: render_rl(data, results.parent),
        "rl_dynamic": lambda: render_rl(data, results.parent, "rl_dynamic"),
    }
    needs = {"study": "study_runs.json", "study_before_after": "study_runs_before.json",
             **{name: fname for name, (fname, _) in STUDY_VARIANTS.items()},
             "comparison": "comparison_runs.json",
             "fixed_force_dynamic": "fixed_force_dynamic.json",
             "fixed_force_creep": "fixed_force_creep.json",
             "fixed_force_slip": "fixed_force_slip.json",
             "dynamic_comparison": "dynamic_comparison_runs.json",
             "ablations": "ablation_runs.json", "rl": "bench/rl.json",
             "rl_dynamic": "bench/rl_dynamic.json"}  # fmt: skip
    bench = ("sim_speed", "mass_estimate", "model", "planner", "learning", "slip_signal")
    needs.update({k: f"bench/{k}.json" for k in bench})
    needs["speed"] = "bench/before_after.json"
    for key, fn in renderers.items():
        if key in needs and not (data / needs[key]).exists():
            continue
        if f"generated:{key}" in text:
            text = replace_block(text, key, fn())
            done.append(key)
    results.write_text(text)
    return done


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rerun", action="store_true", help="run every benchmark first (long)")
    p.add_argument("--quick", action="store_true", help="with --rerun: the --quick variants")
    p.add_argument("--only", default=None, help="with --rerun: these benchmarks (comma list)")
    p.add_argument("--collect", action="store_true", help="gather outputs into --data first")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "out"))
    p.add_argument("--data", default=str(ROOT / "docs" / "data"))
    p.add_argument("--results", default=str(ROOT / "docs" / "RESULTS.md"))
    args = p.parse_args(argv)
    out, data = Path(args.out), Path(args.data)
    collected = {}
    if args.rerun:
        unknown = set((args.only or "").split(",")) - set(BENCHMARKS) - set(DYNAMIC_FILES) - {""}
        if unknown:
            raise SystemExit(
                f"--only: unknown benchmarks {sorted(unknown)}; have "
                f"{list(BENCHMARKS) + list(DYNAMIC_FILES)}"
            )
        rerun(args.quick, out, args.only.split(",") if args.only else None)
    if args.rerun or args.collect:
        collected = collect(out, data)
    done = render(data, Path(args.results))
    summary = {"collected": collected, "rendered": done, "results": args.results}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
