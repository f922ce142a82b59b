"""Learning-curve plots (the paper's Fig. 5 panels) from one or more runs' metrics."""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["load_metrics", "plot_learning"]


def load_metrics(run_dir: str | Path) -> list[dict]:
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: is {run_dir} a run directory?")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def plot_learning(runs: list[list[dict]], path: str | Path, target: float = 25.0, title=""):
    """Grasp duration, mass estimate and force vs interaction time; one line per run, and the
    median with the interquartile band when there are several (same trial index)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    panels = (
        ("grasp_duration", "grasp duration (s)"),
        ("mass_estimate_final", "mass estimate (kg)"),
        ("mean_force", "mean grasp force F* (N)"),
    )
    for ax, (key, label) in zip(axes, panels, strict=True):
        for rows in runs:
            t = [r["interaction_time"] for r in rows]
            v = [np.nan if r.get(key) is None else r[key] for r in rows]
            ax.plot(t, v, "o-", ms=3, alpha=0.35 if len(runs) > 1 else 1.0)
        if len(runs) > 1:
            n = min(len(r) for r in runs)
            t = np.median([[r[i]["interaction_time"] for i in range(n)] for r in runs], axis=0)
            v = np.array(
                [[np.nan if r[i].get(key) is None else r[i][key] for i in range(n)] for r in runs]
            )
            q1, med, q3 = np.nanpercentile(v, [25, 50, 75], axis=0)
            ax.plot(t, med, "k-", lw=2, label="median")
            ax.fill_between(t, q1, q3, color="k", alpha=0.15, label="IQR")
            ax.legend()
        if key == "grasp_duration":
            ax.axhline(target, color="g", ls="--", lw=1)
        if key == "mass_estimate_final" and runs and runs[0]:
            ax.axhline(runs[0][0]["true_mass"], color="g", ls="--", lw=1, label="true")
        ax.set_xlabel("interaction time (s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
