"""Fixed-force analysis (the paper's Fig. 3): slip and grasp duration vs commanded grasp force.

For every mass x motion pair, 25 s trials at a grid of constant F*; reports the least F* that held
the whole trial and the greatest F* that failed before it, the slippage (object displacement
relative to the grasp centroid, mm), and the force tracking of a static hold (realized mean
fingertip normal force vs F*). Writes a markdown table and a PNG in the paper's layout (one column
per mass, one line per motion) to ``--out``; the last line of output is one JSON object.

    python benchmarks/fixed_force.py            # full grid, ~2 min on 2 cores
    python benchmarks/fixed_force.py --quick    # coarse grid, 6 s trials, < 1 min

``--tier dynamic`` runs the same analysis on the dynamic tier, the task recipes
``recipes/task/dyn_*.yaml`` (faster motions, friction 0.5, the prism, the hammer, the mixed motion),
through the TorchRL env and ``EnergyAbstraction`` as a learning run sees them (fixed F*, 25 s,
seed 0). Per pair: the least F* that held 25 s (1 N grid from 1 N, 0.5 N at the edge), the
partial-slip band (forces whose trials slipped >= 2 mm, or held >= 5 s and were then lost), the
spread of the mass estimate m~ vs F*, and the lead time of the energy residual before each loss
after >= 5 s (see ``dynamic_analysis``); for the tier: the span of the least holding forces and the
best single fixed force. Trials are appended to ``--out``/fixed_force_dynamic/trials.jsonl as they
finish, and a rerun skips the ones there that were run with the recipe's current fields.

    python benchmarks/fixed_force.py --tier dynamic           # ~25 min on 2 free cores
    python benchmarks/fixed_force.py --tier dynamic --quick   # 2 pairs, 4 forces, 6 s, < 1 min

``--tier creep`` measures the Y-rotate creep of a 0.9 kg box (slip after 25 s at three forces)
under each physics setting of ``CREEP_SETTINGS`` (``--quick``: two settings, 6 s).

``--tier slip`` reruns the dynamic tier's pairs that have a trial lost after >= 5 s, at the same
forces, with taxel sensing (``env=sim_taxels``: the same physics, checked trial by trial) and the
dissipated work P^D in the energy state, and applies the lead-time rule to both signals: the
energy residual |e| and P^D per step (``slip_analysis``). Trials go to
``--out``/fixed_force_slip/trials.jsonl and are reused. ``--quick``: one pair.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("MUJOCO_GL", "disable")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

MASSES = (0.1, 0.5, 0.9)
MOTIONS = ("z_lift", "xz_circle", "y_rotate")
FORCES = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)
QUICK_FORCES = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0)
TRACKING_FORCES = (3.0, 4.0, 6.0, 8.0, 10.0)


def _sweep_pair(args: tuple[float, str, tuple[float, ...], float]) -> dict:
    from envs.shadow_hand.scene import SceneConfig
    from envs.shadow_hand.task import TaskConfig, make_environment
    from envs.shadow_hand.trials import run_fixed_force_trial
    from torchrl_energy.motion import NominalMotion

    mass, motion, forces, duration = args
    env = make_environment(SceneConfig(mass=mass), TaskConfig(duration=duration), seed=0)
    trials = []
    for f in forces:
        r = run_fixed_force_trial(env, NominalMotion(motion), f)
        trials.append(
            {
                "force": f,
                "grasp_duration": r.grasp_duration,
                "held": r.held,
                "max_slip_mm": r.max_slip,
            }
        )
    held = [t["force"] for t in trials if t["held"]]
    hold_force = min(held) if held else None
    failed = [t["force"] for t in trials if not t["held"]]
    drop_force = max([f for f in failed if hold_force is None or f < hold_force], default=None)
    return {
        "mass": mass,
        "motion": motion,
        "hold_force": hold_force,
        "drop_force": drop_force,
        "failed_above_hold": [f for f in failed if hold_force is not None and f > hold_force],
        "trials": trials,
    }


def _tracking(args: tuple[float, tuple[float, ...], float]) -> list[dict]:
    from envs.shadow_hand.scene import SceneConfig
    from envs.shadow_hand.task import TaskConfig, make_environment
    from envs.shadow_hand.trials import run_fixed_force_trial

    mass, forces, duration = args
    env = make_environment(SceneConfig(mass=mass), TaskConfig(duration=duration), seed=0)
    rows = []
    for f in forces:
        r = run_fixed_force_trial(env, None, f)
        realized = float(r.mean_normal.mean())
        rows.append(
            {
                "mass": mass,
                "force": f,
                "held": r.held,
                "realized": realized,
                "rel_err": abs(realized - f) / f,
            }
        )
    return rows


def _plot(pairs: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(MASSES), figsize=(4 * len(MASSES), 6.5), sharex=True)
    colors = {"z_lift": "tab:blue", "xz_circle": "tab:orange", "y_rotate": "tab:green"}
    for j, mass in enumerate(MASSES):
        for p in (p for p in pairs if p["mass"] == mass):
            f = [t["force"] for t in p["trials"]]
            axes[0, j].plot(f, [t["max_slip_mm"] for t in p["trials"]], "o-",
                            color=colors[p["motion"]], label=p["motion"])  # fmt: skip
            axes[1, j].plot(f, [t["grasp_duration"] for t in p["trials"]], "o-",
                            color=colors[p["motion"]], label=p["motion"])  # fmt: skip
        axes[0, j].set_title(f"{mass:g} kg")
        axes[0, j].set_yscale("symlog", linthresh=1.0)
        axes[0, j].set_ylabel("max slip (mm)")
        axes[1, j].set_ylabel("grasp duration (s)")
        axes[1, j].set_xlabel("commanded grasp force F* (N)")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0, 0].legend()
    fig.suptitle("Fixed-force trials: slippage and grasp duration vs grasp force")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _table(pairs: list[dict], tracking: list[dict]) -> str:
    lines = [
        "| mass (kg) | motion | drop force (N) | hold force (N) | fails above hold |",
        "|---|---|---|---|---|",
    ]
    for p in pairs:
        lines.append(
            f"| {p['mass']:g} | {p['motion']} | {p['drop_force']} | {p['hold_force']} | "
            f"{p['failed_above_hold'] or '-'} |"
        )
    lines += [
        "",
        "| mass (kg) | F* (N) | realized mean normal (N) | rel. error |",
        "|---|---|---|---|",
    ]
    for r in tracking:
        lines.append(
            f"| {r['mass']:g} | {r['force']:g} | {r['realized']:.3f} | {r['rel_err']:.3f} |"
        )
    return "\n".join(lines) + "\n"


# --- the dynamic tier (``--tier dynamic``) ---
DYN_PREFIX = "dyn_"
DYN_MAX_FORCE = 15.0  # N, the controller's limit
DYN_UPPER = (9.0, 12.0, DYN_MAX_FORCE)  # N, run above a pair's clear hold
DYN_QUICK_PAIRS = ("dyn_xzcircle_900g", "dyn_zlift_500g_mu05")
DYN_QUICK_FORCES = (3.0, 7.0, 11.0, 15.0)
BAND_SLIP_MM = 2.0  # a trial that slipped this much is in the partial-slip band
BAND_HELD_S = 5.0  # ... and so is one lost after holding this long
LEAD_PERCENTILE = 99.0
LEAD_WARMUP_S = 2.0  # the variant that ignores the first seconds (start ramp, first references)
LEAD_FALSE_ALARM = 0.1  # the calibrated variant: at most this share of held trials alarms
_ENVS: dict = {}  # per worker process: built envs by (task, duration)


def dynamic_tasks() -> list[str]:
    """The dynamic tier's task recipes (``recipes/task/dyn_*.yaml``), in name order."""
    from torchrl_energy.config import recipes_dir

    return sorted(p.stem for p in (recipes_dir() / "task").glob(f"{DYN_PREFIX}*.yaml"))


def task_condition(task: str) -> dict:
    """The recipe's motion and object fields (what a stored trial was run with)."""
    import dataclasses

    from torchrl_energy.config import load_config

    tc = load_config([f"task={task}"]).task
    return {"motion": dataclasses.asdict(tc.motion), "object": dataclasses.asdict(tc.object)}


def _dyn_env(task: str, duration: float, env: str = "sim"):
    from torchrl_energy.config import load_config
    from torchrl_energy.loop import make_base_env

    key = (task, duration, env)
    if key not in _ENVS:
        cfg = load_config([f"task={task}", f"task.duration={duration}", f"env={env}"])
        _ENVS[key] = (make_base_env(cfg, seed=0), cfg.task)
    return _ENVS[key]


def _dyn_trial(args: tuple[str, float, float] | tuple[str, float, float, bool]) -> dict:
    """One fixed-F* trial of a dynamic-tier task through the TorchRL env, with the energy
    abstraction applied to the whole rollout (offline: the same keys as online, in one pass).

    ``residual`` per step is |e|, e = 1^T P^A - m_ref 1^T P~^R (J) with m_ref the episode's
    running mass reference before the step, 0 while there is none: the residual that
    ``MassFluctuationCost`` penalises."""
    import numpy as np
    import torch

    from torchrl_energy.motion import MotionPolicy
    from torchrl_energy.transforms import EnergyAbstraction, residual_vector

    torch.set_num_threads(1)
    task, force, duration, taxels = (*args, False)[:4]
    env, tcfg = _dyn_env(task, duration, "sim_taxels" if taxels else "sim")
    env.set_seed(0)
    steps = int(round(duration / env.control_period))
    policy = MotionPolicy(env.motion, env.control_period, grasp_force=force)
    start = time.time()
    with torch.no_grad():
        energy = EnergyAbstraction(dissipation=taxels)
        td = energy(env.rollout(steps, policy, break_when_any_done=True))
    nxt = td["next"]
    slip = nxt["privileged", "slip"].squeeze(-1).double().numpy()
    lost = bool(nxt["terminated"][-1, 0])
    ref = td["energy", "mass_reference"].double()
    state = nxt["energy", "state"].double()
    e = (residual_vector(ref, state.shape[-1]) * state).sum(-1)
    e = torch.where(ref.squeeze(-1) > 0, e, torch.zeros_like(e)).abs().numpy()
    valid = nxt["energy", "valid"].squeeze(-1).numpy()
    rel = nxt["energy", "mass"].squeeze(-1).double().numpy()[valid] / tcfg.object.mass - 1
    return {
        "task": task,
        "force": force,
        "duration": duration,
        "held": not lost,
        "grasp_duration": round(len(slip) * env.control_period, 3) if lost else duration,
        "max_slip_mm": round(float(slip.max()), 3),
        "final_slip_mm": round(float(slip[-1]), 3),
        "spread": round(float(rel.std()), 5) if valid.sum() > 2 else None,
        "bias": round(float(np.median(rel)), 5) if valid.sum() > 2 else None,
        "valid_steps": int(valid.sum()),
        "residual": [round(float(x), 6) for x in e],
        **(
            {
                "dissipation": [
                    round(float(x), 7)
                    for x in nxt["energy", "dissipated_power"].squeeze(-1).double()
                ]
            }
            if taxels
            else {}
        ),  # fmt: skip
        "has_reference": (ref.squeeze(-1) > 0).numpy().astype(int).tolist(),
        "control_period": env.control_period,
        "condition": task_condition(task),
        "wall_s": round(time.time() - start, 2),
    }


def _dyn_pair(
    args: tuple[str, float, tuple[float, ...] | None, str]
    | tuple[str, float, tuple[float, ...] | None, str, bool],
) -> list[dict]:
    """The trials of one pair. ``forces`` None: the adaptive grid -- 1 N steps up from 1 N until
    two forces in a row hold with < ``BAND_SLIP_MM`` slip (the clear hold), then ``DYN_UPPER``
    forces above it, then F_hold - 0.5 N where F_hold - 1 N failed. A fifth element True: with
    taxel sensing and P^D (``_dyn_trial``'s ``taxels``; the same physics).
    Trials already in ``log`` (jsonl) are reused; new ones are appended as they finish."""
    task, duration, forces, log, taxels = (*args, False)[:5]
    done, condition = {}, task_condition(task)
    if os.path.exists(log):
        with open(log) as fh:
            for line in fh:
                t = json.loads(line)
                # a trial of the same recipe, run with the fields it has now
                if (t["task"], t["duration"], t.get("condition")) == (task, duration, condition):
                    done[t["force"]] = t

    def run(f: float) -> dict:
        if f not in done:
            done[f] = _dyn_trial((task, f, duration, taxels))
            with open(log, "a") as fh:
                fh.write(json.dumps(done[f]) + "\n")
        return done[f]

    if forces is not None:
        for f in forces:
            run(f)
        return [done[f] for f in sorted(forces)]
    clear, f = 0, 1.0
    while f <= DYN_MAX_FORCE:
        t = run(f)
        clear = clear + 1 if t["held"] and t["max_slip_mm"] < BAND_SLIP_MM else 0
        f += 1.0
        if clear == 2:
            break
    for g in DYN_UPPER:
        if g >= f:
            run(g)
    held = [g for g, t in done.items() if t["held"]]
    if held:
        h = min(held)
        if h - 1.0 in done and not done[h - 1.0]["held"]:
            run(h - 0.5)
    return [done[g] for g in sorted(done)]


def _percentile(xs, q: float) -> float:
    import numpy as np

    return float(np.percentile(np.asarray(xs, dtype=float), q)) if len(xs) else float("inf")


def lead_times(trials: list[dict], key: str) -> dict:
    """The lead-time rule on one pair's trials for the per-step signal ``trials[k][key]``.

    Threshold: the 99th percentile of the signal over the steps (with a mass reference) of the
    pair's held trials. For each trial lost after >= 5 s, ``lead_times``: from the end of the
    first step above the threshold to the loss (0 when no step is). ``held_trials_with_alarm``:
    held trials with a step above it (false alarms, of how many). ``*_after_warmup``: the same
    with the first ``LEAD_WARMUP_S`` of every trial left out, threshold and alarm alike.
    ``*_fa10``: the rule calibrated to a false-alarm budget, with the warm-up left out: the
    threshold is the lowest peak signal of the held trials that at most ``LEAD_FALSE_ALARM`` of
    them exceed (numpy's "higher" quantile of their peaks), so at most 10% of held trials
    alarm, and a lost trial's lead runs from its first step above it."""
    held = [t for t in trials if t["held"]]
    ref = [e for t in held for e, h in zip(t[key], t["has_reference"], strict=True) if h]
    threshold = _percentile(ref, LEAD_PERCENTILE)
    k0 = int(round(LEAD_WARMUP_S / trials[0]["control_period"]))
    late = [e for t in held for e, h in list(zip(t[key], t["has_reference"],
                                                  strict=True))[k0:] if h]  # fmt: skip
    late_threshold = _percentile(late, LEAD_PERCENTILE)
    import numpy as np

    def peak(t):
        xs = [e for e, h in list(zip(t[key], t["has_reference"], strict=True))[k0:] if h]
        return max(xs, default=0.0)

    peaks = [peak(t) for t in held]
    fa_threshold = (float(np.quantile(peaks, 1.0 - LEAD_FALSE_ALARM, method="higher"))
                    if peaks else float("inf"))  # fmt: skip
    fa_leads = []
    leads, lead_rows, false_alarms, late_alarms, late_leads = [], [], [], [], []
    for t in trials:
        above = [e > threshold for e in t[key]]
        first = above.index(True) if any(above) else None
        late_above = [k for k, e in enumerate(t[key]) if k >= k0 and e > late_threshold]
        if t["held"]:  # what the same rule says on a trial that was not lost
            false_alarms.append(first is not None)
            late_alarms.append(bool(late_above))
            continue
        if t["grasp_duration"] < BAND_HELD_S:
            continue
        dt = t["control_period"]
        warned_at = (first + 1) * dt if first is not None else t["grasp_duration"]
        lead = round(t["grasp_duration"] - warned_at, 2)
        # the final run of steps above the threshold that reaches the loss (its last or
        # second-to-last step): from the end of its first step to the loss, like the lead
        k = len(above) - 1 if above[-1] else len(above) - 2
        while k >= 0 and above[k]:
            k -= 1
        run = t["grasp_duration"] - (k + 2) * dt if k + 1 < len(above) and above[k + 1] else 0
        leads.append(lead)
        late_at = (late_above[0] + 1) * dt if late_above else t["grasp_duration"]
        late_leads.append(round(t["grasp_duration"] - late_at, 2))
        fa_above = [k for k, e in enumerate(t[key]) if k >= k0 and e > fa_threshold]
        fa_at = (fa_above[0] + 1) * dt if fa_above else t["grasp_duration"]
        fa_leads.append(round(t["grasp_duration"] - fa_at, 2))
        lead_rows.append({"force": t["force"], "lost_at": t["grasp_duration"], "lead": lead,
                          "warned": first is not None,
                          "final_run": round(max(run, 0.0), 2)})  # fmt: skip
    return {
        "threshold": threshold if ref else None,
        "lead_times": leads,
        "lead_detail": lead_rows,
        "held_trials_with_alarm": [sum(false_alarms), len(false_alarms)],
        "lead_times_after_warmup": late_leads,
        "held_trials_with_alarm_after_warmup": [sum(late_alarms), len(late_alarms)],
        "threshold_fa10": fa_threshold if peaks else None,
        "lead_times_fa10": fa_leads,
        "held_trials_with_alarm_fa10": [sum(x > fa_threshold for x in peaks), len(peaks)],
    }


def dynamic_analysis(pairs: dict[str, list[dict]], imputed_above_clear: bool = True) -> dict:
    """The tier's figures from each pair's trials (``{task: [trial, ...]}``, see ``_dyn_trial``).

    Per pair: ``least_hold_force`` (least F* that held the whole trial), ``band`` (forces whose
    trials slipped >= 2 mm or held >= 5 s before they were lost) and ``band_width`` (its highest
    minus its lowest force, 0 for one force), the m~ spread per force, and ``lead_times``: for
    each trial lost after >= 5 s, the time from the first step whose |e| exceeded the 99th
    percentile of |e| over the steps (with a reference) of the pair's held trials to the loss
    (0 when no step did). Tier: the best single fixed force, the one F* of the 1 N grid that
    maximises the mean grasp duration over the pairs (the least of ties); a pair not run at a
    force above its clear hold (two held forces in a row) counts as held there."""
    out_pairs = []
    for name, trials in pairs.items():
        trials = sorted(trials, key=lambda t: t["force"])
        held = [t for t in trials if t["held"]]
        least = min((t["force"] for t in held), default=None)
        band = [t["force"] for t in trials
                if (t["held"] and t["max_slip_mm"] >= BAND_SLIP_MM)
                or (not t["held"] and t["grasp_duration"] >= BAND_HELD_S)]  # fmt: skip
        lead = lead_times(trials, "residual")
        leads, lead_rows, threshold = lead["lead_times"], lead["lead_detail"], lead["threshold"]
        out_pairs.append({
            "name": name,
            "least_hold_force": least,
            "greatest_failed_below": max((t["force"] for t in trials if not t["held"]
                                          and (least is None or t["force"] < least)),
                                         default=None),
            "band": band,
            "band_width": round(max(band) - min(band), 2) if band else 0.0,
            # the failing side alone: from the least force lost after >= 5 s to the least hold
            "edge_band_width": round(least - min(late), 2) if least and (late := [
                t["force"] for t in trials if not t["held"] and t["force"] < least
                and t["grasp_duration"] >= BAND_HELD_S]) else 0.0,
            "lead_times": leads,
            "lead_detail": lead_rows,
            "residual_threshold": threshold,
            "held_trials_with_alarm": lead["held_trials_with_alarm"],
            "lead_times_after_warmup": lead["lead_times_after_warmup"],
            "held_trials_with_alarm_after_warmup": lead["held_trials_with_alarm_after_warmup"],
            "lead_times_fa10": lead["lead_times_fa10"],
            "held_trials_with_alarm_fa10": lead["held_trials_with_alarm_fa10"],
            "duration": max(t["duration"] for t in trials),
            "trials": [{k: t[k] for k in ("force", "held", "grasp_duration", "max_slip_mm",
                                          "final_slip_mm", "spread", "bias", "valid_steps")}
                       for t in trials],
        })  # fmt: skip
    grid = [float(f) for f in range(1, int(DYN_MAX_FORCE) + 1)]

    def duration_at(p: dict, f: float) -> float | None:
        by_force = {t["force"]: t for t in p["trials"]}
        if f in by_force:
            return by_force[f]["grasp_duration"]
        ts = p["trials"]
        for a, b in zip(ts, ts[1:], strict=False):  # the clear hold: two held in a row
            if a["held"] and b["held"] and b["force"] - a["force"] == 1.0 and f > b["force"]:
                return ts[-1]["grasp_duration"] if imputed_above_clear else None
        return None

    best, best_mean = None, -1.0
    for f in grid:
        durations = [duration_at(p, f) for p in out_pairs]
        if any(d is None for d in durations) or not durations:
            continue
        mean = sum(durations) / len(durations)
        if mean > best_mean + 1e-9:
            best, best_mean = f, mean
    failed = [p["name"] for p in out_pairs if best is not None
              and duration_at(p, best) < p["duration"] - 1e-9]  # fmt: skip
    over = [p["name"] for p in out_pairs if best is not None and p["least_hold_force"]
            and best >= 2 * p["least_hold_force"]]  # fmt: skip
    leasts = [p["least_hold_force"] for p in out_pairs if p["least_hold_force"]]
    all_leads = [x for p in out_pairs for x in p["lead_times"]]
    runs = [r["final_run"] for p in out_pairs for r in p["lead_detail"]]
    alarms = [sum(x) for x in zip(*(p["held_trials_with_alarm"] for p in out_pairs), strict=True)]
    late_alarms = [sum(x) for x in zip(*(p["held_trials_with_alarm_after_warmup"]
                                         for p in out_pairs), strict=True)]  # fmt: skip
    late_leads = [x for p in out_pairs for x in p["lead_times_after_warmup"]]
    fa_leads = [x for p in out_pairs for x in p["lead_times_fa10"]]
    fa_alarms = [sum(x) for x in zip(*(p["held_trials_with_alarm_fa10"] for p in out_pairs),
                                     strict=True)]  # fmt: skip
    return {
        "pairs": out_pairs,
        "least_hold_span": round(max(leasts) / min(leasts), 2) if leasts else None,
        "pairs_band_ge_1N": sum(p["band_width"] >= 1.0 for p in out_pairs),
        "pairs_edge_band_ge_1N": sum(p["edge_band_width"] >= 1.0 for p in out_pairs),
        "best_fixed_force": best,
        "best_fixed_mean_duration": round(best_mean, 2) if best is not None else None,
        "best_fixed_failed_pairs": failed,
        "best_fixed_over_2x_pairs": over,
        "lead_share_0p5s": round(sum(x >= 0.5 for x in all_leads) / len(all_leads), 3)
        if all_leads
        else None,
        "lead_count": len(all_leads),
        # the same rule on held trials: how many had a step above their pair's threshold
        "held_trials_with_alarm": alarms if alarms else [0, 0],
        "final_run_share_0p5s": round(sum(x >= 0.5 for x in runs) / len(runs), 3) if runs else None,
        # the rule with the first LEAD_WARMUP_S of every trial left out (threshold and alarm)
        "lead_share_0p5s_after_warmup": round(
            sum(x >= 0.5 for x in late_leads) / len(late_leads), 3
        )
        if late_leads
        else None,
        "held_trials_with_alarm_after_warmup": late_alarms if late_alarms else [0, 0],
        # the rule calibrated to <= 10% false alarms per pair (lead_times: *_fa10)
        "lead_share_0p5s_fa10": round(sum(x >= 0.5 for x in fa_leads) / len(fa_leads), 3)
        if fa_leads
        else None,
        "held_trials_with_alarm_fa10": fa_alarms if fa_alarms else [0, 0],
    }


def executed_peak_acceleration(motion, control_period: float = 0.1) -> float:
    """Peak centroid acceleration of ``motion`` as the env executes it, m/s^2: the base ramps
    linearly between the commanded velocities of successive control steps (clipped to the
    action bounds), so its acceleration is the largest |v_k - v_{k-1}| / control_period after
    the start ramp."""
    import torch

    from envs.shadow_hand.env import MAX_LINEAR_VELOCITY

    t = torch.arange(1, 601, dtype=torch.float64) * control_period
    v = motion.command(t)[:, :3].clamp(-MAX_LINEAR_VELOCITY, MAX_LINEAR_VELOCITY)
    a = (v[1:] - v[:-1]).norm(dim=-1) / control_period
    return float(a[t[1:] > motion.ramp + control_period].max())


def dynamic_conditions(tasks: list[str]) -> dict[str, dict]:
    """What each task recipe sets: object, motion, and the motion's peak accelerations."""
    import math

    from torchrl_energy.config import load_config

    out = {}
    for task in tasks:
        tc = load_config([f"task={task}"]).task
        motion = tc.motion.build()
        ob = tc.object
        amp = None if motion.kind == "mixed" else motion.amplitude
        out[task] = {
            "shape": ob.shape,
            "mass": ob.mass,
            "friction": ob.friction,
            "motion": motion.kind,
            "period": None if motion.kind == "mixed" else motion.period,
            "amplitude": round(math.degrees(amp), 2) if motion.kind == "y_rotate" else amp,
            "amplitude_unit": "deg" if motion.kind == "y_rotate" else "m",
            "peak_acceleration": round(motion.peak_acceleration(), 2),
            "executed_peak_acceleration": round(executed_peak_acceleration(motion), 2),
        }
    return out


_MOTION_COLOURS = {"z_lift": "tab:blue", "xz_circle": "tab:orange", "y_rotate": "tab:green",
                   "mixed": "tab:purple"}  # fmt: skip


def _group(c: dict) -> str:
    return f"{c['shape']} {c['mass']:g} kg" if c["shape"] == "box" else f"{c['shape']}"


def plot_dynamic(analysis: dict, path: str) -> None:
    """Fig. 3 for the dynamic tier: max slip, grasp duration and m~ spread vs F*, one column per
    object, one line per motion (solid mu 1, dashed mu 0.5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = analysis["conditions"]
    order = {"box": 0, "prism": 1, "hammer": 2}
    named = sorted((order.get(c["shape"], 3), c["mass"], _group(c)) for c in conds.values())
    groups = list(dict.fromkeys(g for _, _, g in named))
    fig, axes = plt.subplots(3, len(groups), figsize=(3.3 * len(groups), 8.6), sharex=True,
                             squeeze=False)  # fmt: skip
    for p in analysis["pairs"]:
        c = conds[p["name"]]
        j = groups.index(_group(c))
        f = [t["force"] for t in p["trials"]]
        style = dict(color=_MOTION_COLOURS[c["motion"]], ls="-" if c["friction"] >= 1 else "--",
                     marker="o", ms=3, label=f"{c['motion']} mu {c['friction']:g}")  # fmt: skip
        axes[0, j].plot(f, [max(t["max_slip_mm"], 0.05) for t in p["trials"]], **style)
        axes[1, j].plot(f, [t["grasp_duration"] for t in p["trials"]], **style)
        spread = [(t["force"], t["spread"]) for t in p["trials"] if t["spread"] is not None]
        axes[2, j].plot([x for x, _ in spread], [y for _, y in spread], **style)
    for j, g in enumerate(groups):
        axes[0, j].set_title(g)
        axes[0, j].set_yscale("log")
        axes[0, j].axhline(BAND_SLIP_MM, color="grey", lw=0.8, ls=":")
        axes[2, j].set_yscale("log")
        axes[2, j].set_xlabel("fixed grasp force F* (N)")
        axes[0, j].legend(fontsize=6)
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("max slip (mm)")
    axes[1, 0].set_ylabel("grasp duration (s)")
    axes[2, 0].set_ylabel("m~ spread (std of m~/m - 1)")
    fig.suptitle("Dynamic tier, fixed F*: slippage, grasp duration and m~ spread vs grasp force")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def dynamic_table(analysis: dict) -> str:
    """Markdown: one row per pair."""
    conds = analysis["conditions"]
    lines = ["| pair | object | motion (period, amplitude) | peak acc. nominal / executed (m/s^2)"
             " | mu | least hold (N) | greatest fail below (N) | band (N) | band width / edge (N) "
             "| m~ spread at least hold / 15 N | lead times (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for p in analysis["pairs"]:
        c = conds[p["name"]]
        spread = {t["force"]: t["spread"] for t in p["trials"]}
        at = [spread.get(p["least_hold_force"]), spread.get(DYN_MAX_FORCE)]
        mo = (
            c["motion"]
            if c["period"] is None
            else (f"{c['motion']} ({c['period']:g} s, {c['amplitude']:g} {c['amplitude_unit']})")
        )
        lines.append(
            f"| {p['name']} | {c['shape']} {c['mass']:g} kg | {mo} | "
            f"{c['peak_acceleration']:.1f} / {c['executed_peak_acceleration']:.1f} | "
            f"{c['friction']:g} | {p['least_hold_force']} | {p['greatest_failed_below']} | "
            f"{', '.join(f'{f:g}' for f in p['band']) or '-'} | {p['band_width']:g} / "
            f"{p['edge_band_width']:g} | "
            + " / ".join("-" if s is None else f"{s:.3f}" for s in at)
            + f" | {', '.join(f'{x:g}' for x in p['lead_times']) or '-'} |"
        )
    return "\n".join(lines) + "\n"


def run_dynamic(args) -> dict:
    start = time.time()
    out = os.path.join(args.out, "fixed_force_dynamic")
    os.makedirs(out, exist_ok=True)
    tasks = list(DYN_QUICK_PAIRS) if args.quick else dynamic_tasks()
    if args.pairs:
        tasks = args.pairs.split(",")
    duration = args.duration or (6.0 if args.quick else 25.0)
    forces = DYN_QUICK_FORCES if args.quick else None
    log = os.path.join(out, "trials_quick.jsonl" if args.quick else "trials.jsonl")
    jobs = [(t, duration, forces, log) for t in tasks]
    pairs = {}
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for task, trials in zip(tasks, pool.map(_dyn_pair, jobs), strict=True):
            pairs[task] = trials
            held = [t["force"] for t in trials if t["held"]]
            print(f"{task}: least hold {min(held) if held else None} N, "
                  f"{len(trials)} trials", flush=True)  # fmt: skip
    analysis = dynamic_analysis(pairs)
    analysis["conditions"] = dynamic_conditions(tasks)
    analysis["duration_s"] = duration
    analysis["quick"] = bool(args.quick)
    name = "fixed_force_dynamic_quick" if args.quick else "fixed_force_dynamic"
    with open(os.path.join(args.out, f"{name}.json"), "w") as fh:
        json.dump(analysis, fh, indent=1)
    with open(os.path.join(args.out, f"{name}.md"), "w") as fh:
        fh.write(dynamic_table(analysis))
    plot_dynamic(analysis, os.path.join(args.out, f"{name}.png"))
    summary = {
        "pairs": [
            {k: p[k] for k in ("name", "least_hold_force", "band_width", "lead_times")}
            for p in analysis["pairs"]
        ],  # fmt: skip
        **{
            k: analysis[k]
            for k in (
                "best_fixed_force",
                "best_fixed_failed_pairs",
                "best_fixed_over_2x_pairs",
                "lead_share_0p5s",
                "least_hold_span",
                "pairs_band_ge_1N",
            )
        },  # fmt: skip
        "duration_s": duration,
        "wall_s": round(time.time() - start, 1),
    }
    print(json.dumps(summary))
    return summary


# --- the slip signals (``--tier slip``): energy residual and dissipated work, taxel sensing ---
SLIP_SIGNALS = {"energy": "residual", "dissipation": "dissipation"}


def slip_analysis(pairs: dict[str, list[dict]], contact: dict[str, list[dict]]) -> dict:
    """Per pair and signal the lead-time rule (:func:`lead_times`), and over the tier the share
    of lost trials with a lead >= 0.5 s per signal; ``same_physics``: trials whose grasp
    duration equals the contact-sensor trial's at the same force (taxels change no physics)."""
    out, shares = [], {}
    same = [0, 0]
    for name, trials in pairs.items():
        by_force = {t["force"]: t for t in contact.get(name, [])}
        for t in trials:
            if t["force"] in by_force:
                same[1] += 1
                same[0] += abs(by_force[t["force"]]["grasp_duration"] - t["grasp_duration"]) < 1e-9
        row = {"name": name}
        for sig, key in SLIP_SIGNALS.items():
            lead = lead_times(trials, key)
            row[sig] = {k: lead[k] for k in ("threshold", "lead_times", "held_trials_with_alarm",
                                              "lead_times_after_warmup",
                                              "held_trials_with_alarm_after_warmup",
                                              "threshold_fa10", "lead_times_fa10",
                                              "held_trials_with_alarm_fa10")}  # fmt: skip
        out.append(row)
    for sig in SLIP_SIGNALS:
        for tag, key in (("", "lead_times"), ("_after_warmup", "lead_times_after_warmup"),
                         ("_fa10", "lead_times_fa10")):  # fmt: skip
            xs = [x for p in out for x in p[sig][key]]
            shares[f"lead_share_0p5s_{sig}{tag}"] = (
                round(sum(x >= 0.5 for x in xs) / len(xs), 3) if xs else None
            )
        for tag, key in (("", "held_trials_with_alarm"),
                         ("_after_warmup", "held_trials_with_alarm_after_warmup"),
                         ("_fa10", "held_trials_with_alarm_fa10")):  # fmt: skip
            shares[f"false_alarms_{sig}{tag}"] = [sum(p[sig][key][k] for p in out) for k in (0, 1)]
    return {"pairs": out, **shares, "lost_trials": sum(len(p["energy"]["lead_times"]) for p in out),
            "same_physics": same}  # fmt: skip


def run_slip(args) -> dict:
    """The pairs of the dynamic tier with a trial lost after >= 5 s, at the forces of the
    fixed-force analysis (``benchmarks/out/fixed_force_dynamic/trials.jsonl``), with taxels."""
    start = time.time()
    src = os.path.join(args.out, "fixed_force_dynamic", "trials.jsonl")
    if not os.path.exists(src):
        raise SystemExit(f"--tier slip needs {src}: run --tier dynamic first")
    duration = args.duration or 25.0
    contact: dict[str, dict[float, dict]] = {}
    with open(src) as fh:
        for line in fh:
            t = json.loads(line)
            if t["duration"] == duration and t.get("condition") == task_condition(t["task"]):
                contact.setdefault(t["task"], {})[t["force"]] = t
    tasks = [task for task, ts in contact.items() if any(
        not t["held"] and t["grasp_duration"] >= BAND_HELD_S for t in ts.values())]  # fmt: skip
    tasks = sorted(set(tasks) & set(args.pairs.split(","))) if args.pairs else sorted(tasks)
    if args.quick:
        tasks = tasks[:1]
    out = os.path.join(args.out, "fixed_force_slip")
    os.makedirs(out, exist_ok=True)
    log = os.path.join(out, "trials.jsonl")
    jobs = [(t, duration, tuple(sorted(contact[t])), log, True) for t in tasks]
    pairs = {}
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for task, trials in zip(tasks, pool.map(_dyn_pair, jobs), strict=True):
            pairs[task] = trials
            print(f"{task}: {len(trials)} trials with taxels", flush=True)
    result = slip_analysis(pairs, {k: list(v.values()) for k, v in contact.items()})
    result["duration_s"] = duration
    name = "fixed_force_slip_quick" if args.quick else "fixed_force_slip"
    with open(os.path.join(args.out, f"{name}.json"), "w") as fh:
        json.dump(result, fh, indent=1)
    summary = {k: v for k, v in result.items() if k != "pairs"}
    summary["wall_s"] = round(time.time() - start, 1)
    print(json.dumps(summary))
    return summary


# --- Y-rotate creep (``--tier creep``): slip after 25 s vs F* per physics setting ---
CREEP_MOTION = {"kind": "y_rotate", "period": 0.37, "amplitude_deg": 10.0}
CREEP_FORCES = (5.0, 15.0)
# name -> overrides: scene (SceneConfig fields), opt (MuJoCo options set after the build),
# geom (fingertip and object geoms: condim, torsional friction), controller (ControllerConfig)
CREEP_SETTINGS: dict[str, dict] = {
    "default": {},
    "solref 0.01 1": {"scene": {"contact_solref": (0.01, 1.0)}},
    "noslip 30": {"scene": {"noslip_iterations": 30}},
    "impratio 100": {"scene": {"impratio": 100.0}},
    "timestep 1 ms": {"scene": {"timestep": 0.001}},
    "pyramidal cone": {"opt": {"cone": 0}},
    "condim 3 (no torsional friction)": {"geom": {"condim": 3}},
    "torsional friction 0.05": {"geom": {"torsion": 0.05}},
    "base PD bandwidth 20 Hz": {"controller": {"base_bandwidth": 20.0}},
    "timestep 1 ms + solref 0.002 2": {
        "scene": {"timestep": 0.001, "contact_solref": (0.002, 2.0)}
    },
    "solimp 0.99 0.9999": {"geom": {"solimp": (0.99, 0.9999, 0.001)}},
}


def _creep_trial(args: tuple[str, dict, float, float, float]) -> dict:
    import math

    import mujoco
    import torch

    from envs.shadow_hand.controller import ControllerConfig
    from envs.shadow_hand.env import make_env
    from envs.shadow_hand.scene import SceneConfig
    from torchrl_energy.motion import MotionPolicy, NominalMotion

    torch.set_num_threads(1)
    name, motion_fields, mass, force, duration = args
    setting = CREEP_SETTINGS[name]
    motion = NominalMotion(motion_fields["kind"], period=motion_fields["period"],
                           amplitude=math.radians(motion_fields["amplitude_deg"]))  # fmt: skip
    kwargs = {"scene": SceneConfig(**setting.get("scene", {}))}
    if "controller" in setting:
        kwargs["controller"] = ControllerConfig(**setting["controller"])
    env = make_env(mass=mass, motion=motion, duration=duration, seed=0, **kwargs)
    model = env._dm.physics.model.ptr
    for k, v in setting.get("opt", {}).items():
        setattr(model.opt, k, v)
    for i in range(model.ngeom):
        geom = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or ""
        if (geom.startswith("robot0:C_") and geom.endswith("distal")) or geom.startswith("object"):
            if "condim" in setting.get("geom", {}):
                model.geom_condim[i] = setting["geom"]["condim"]
            if "torsion" in setting.get("geom", {}):
                model.geom_friction[i, 1] = setting["geom"]["torsion"]
            if "solimp" in setting.get("geom", {}):
                model.geom_solimp[i, :3] = setting["geom"]["solimp"]
    steps = int(round(duration / env.control_period))
    policy = MotionPolicy(motion, env.control_period, grasp_force=force)
    with torch.no_grad():
        td = env.rollout(steps, policy, break_when_any_done=True)
    slip = td["next", "privileged", "slip"].squeeze(-1)
    lost = bool(td["next", "terminated"][-1, 0])
    return {"setting": name, "motion": motion_fields, "mass": mass, "force": force,
            "duration": duration, "held": not lost,
            "grasp_duration": round(len(slip) * env.control_period, 2)
            if lost else duration, "final_slip_mm": round(float(slip[-1]), 2),
            "max_slip_mm": round(float(slip.max()), 2)}  # fmt: skip


def run_creep(args) -> dict:
    start = time.time()
    duration = args.duration or (6.0 if args.quick else 25.0)
    settings = list(CREEP_SETTINGS)[:2] if args.quick else list(CREEP_SETTINGS)
    forces = CREEP_FORCES[:1] if args.quick else CREEP_FORCES
    jobs = [(s, CREEP_MOTION, 0.9, f, duration) for s in settings for f in forces]
    # rows already measured (same setting, motion, force, duration) are reused
    os.makedirs(os.path.join(args.out, "fixed_force_creep"), exist_ok=True)
    log = os.path.join(args.out, "fixed_force_creep", "rows_quick.jsonl" if args.quick
                       else "rows.jsonl")  # fmt: skip
    done = {}
    if os.path.exists(log):
        with open(log) as fh:
            for line in fh:
                r = json.loads(line)
                done[(r["setting"], json.dumps(r["motion"]), r["force"], r["duration"])] = r
    key = lambda j: (j[0], json.dumps(j[1]), j[3], j[4])  # noqa: E731
    todo = [j for j in jobs if key(j) not in done]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for j, r in zip(todo, pool.map(_creep_trial, todo), strict=True):
            done[key(j)] = r
            with open(log, "a") as fh:
                fh.write(json.dumps(r) + "\n")
    rows = [done[key(j)] for j in jobs]
    result = {"motion": CREEP_MOTION, "mass": 0.9, "duration_s": duration, "rows": rows}
    name = "fixed_force_creep_quick" if args.quick else "fixed_force_creep"
    with open(os.path.join(args.out, f"{name}.json"), "w") as fh:
        json.dump(result, fh, indent=1)
    with open(os.path.join(args.out, f"{name}.md"), "w") as fh:
        fh.write(creep_table(result))
    summary = {"creep_mm": {s: [r["final_slip_mm"] for r in rows if r["setting"] == s]
                            for s in settings}, "forces": list(forces),
               "wall_s": round(time.time() - start, 1)}  # fmt: skip
    print(json.dumps(summary))
    return summary


def creep_table(result: dict) -> str:
    forces = sorted({r["force"] for r in result["rows"]})
    lines = ["| setting | " + " | ".join(f"slip at {f:g} N (mm)" for f in forces) + " |",
             "|---|" + "---|" * len(forces)]  # fmt: skip
    for s in dict.fromkeys(r["setting"] for r in result["rows"]):
        cells = []
        for f in forces:
            r = next(r for r in result["rows"] if r["setting"] == s and r["force"] == f)
            if r["final_slip_mm"] > 1000:  # the object flew off: the simulation went unstable
                cells.append(f"unstable (lost at {r['grasp_duration']:g} s)")
                continue
            cells.append(f"{r['final_slip_mm']:.1f}" + ("" if r["held"]
                         else f" (lost at {r['grasp_duration']:g} s)"))  # fmt: skip
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="coarse grid, short trials")
    parser.add_argument("--duration", type=float, default=None, help="trial length, s")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="benchmarks/out")
    parser.add_argument(
        "--tier",
        choices=("default", "dynamic", "creep", "slip"),
        default="default",
        help="default: 3 masses x 3 motions; dynamic: recipes/task/dyn_*.yaml; creep: Y-rotate "
        "creep vs F* per physics setting; slip: the dynamic tier's lost pairs again with taxels, "
        "lead times of the energy residual and of the dissipated work",
    )
    parser.add_argument("--pairs", default=None, help="--tier dynamic: these tasks (comma list)")
    args = parser.parse_args(argv)
    if args.tier == "dynamic":
        return run_dynamic(args)
    if args.tier == "creep":
        return run_creep(args)
    if args.tier == "slip":
        return run_slip(args)
    duration = args.duration or (6.0 if args.quick else 25.0)
    forces = QUICK_FORCES if args.quick else FORCES
    os.makedirs(args.out, exist_ok=True)

    start = time.time()
    jobs = [(m, mo, forces, duration) for m in MASSES for mo in MOTIONS]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        tracking_future = pool.submit(_tracking, (0.5, TRACKING_FORCES, 3.0))
        pairs = []
        for p in pool.map(_sweep_pair, jobs):
            pairs.append(p)
            print(
                f"{p['mass']:g} kg {p['motion']:<9}: drop {p['drop_force']} N, "
                f"hold {p['hold_force']} N",
                flush=True,
            )
        tracking = tracking_future.result()
    held_tracking = [r for r in tracking if r["held"]]
    tracking_error = max((r["rel_err"] for r in held_tracking), default=None)

    with open(os.path.join(args.out, "fixed_force.md"), "w") as fh:
        fh.write(_table(pairs, tracking))
    with open(os.path.join(args.out, "fixed_force.json"), "w") as fh:
        json.dump({"pairs": pairs, "tracking": tracking, "duration": duration}, fh, indent=1)
    _plot(pairs, os.path.join(args.out, "fixed_force.png"))
    summary = {
        "pairs": [{k: p[k] for k in ("mass", "motion", "hold_force", "drop_force")} for p in pairs],
        "force_tracking_error": tracking_error,
        "duration_s": duration,
        "wall_s": round(time.time() - start, 1),
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
