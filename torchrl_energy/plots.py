"""Learning-curve plots (the paper's Fig. 5 panels) from one or more runs' metrics."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

__all__ = ["load_metrics", "plot_learning"]

# the figure's margins and the gap between panels, inches: room for the tick labels and the
# axis labels (tight_layout put 0.63 in left, 0.15 right, 0.59 bottom, 0.47 top with a title
# and 0.30 without, 0.85 between panels for the labels of this figure's metrics)
_LEFT, _RIGHT, _BOTTOM, _TOP, _TOP_TITLED, _GAP = 0.7, 0.15, 0.6, 0.3, 0.47, 0.9


def load_metrics(run_dir: str | Path) -> list[dict]:
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: is {run_dir} a run directory?")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def plot_learning(
    runs: list[list[dict]],
    path: str | Path,
    target: float = 25.0,
    title: str = "",
    labels: list[str] | None = None,
):
    """Grasp duration, mass estimate, force and (where ground truth measured it) slip vs
    interaction time; one line per run (labelled with ``labels``), and with several runs the
    median and interquartile band per trial index over the runs that reached it."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    panels = [
        ("grasp_duration", "grasp duration (s)"),
        ("mass_estimate_final", "mass estimate m~ (kg)"),
        ("mean_force", "mean grasp force F* (N)"),
    ]
    if any(r.get("max_slip_mm") is not None for rows in runs for r in rows):
        panels.append(("max_slip_mm", "max slip (mm, ground truth)"))
    # a Figure of its own, not pyplot's: no global figure registry to add to and close, and
    # nothing carried from one redraw to the next. Fixed margins instead of tight_layout, which
    # laid out every tick label and text in an extra pass (0.4 of the redraw's 1.1 s of CPU)
    width, height = 4.3 * len(panels), 3.8
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels))
    fig.subplots_adjust(
        left=_LEFT / width, right=1 - _RIGHT / width, bottom=_BOTTOM / height,
        top=1 - (_TOP_TITLED if title else _TOP) / height,
        wspace=_GAP * len(panels) / (width - _LEFT - _RIGHT - _GAP * (len(panels) - 1)),
    )  # fmt: skip
    labels = labels or [None] * len(runs)
    for ax, (key, label) in zip(axes, panels, strict=True):
        for rows, name in zip(runs, labels, strict=True):
            t = [r["interaction_time"] for r in rows]
            v = [np.nan if r.get(key) is None else r[key] for r in rows]
            ax.plot(t, v, "o-", ms=3, alpha=0.35 if len(runs) > 1 else 1.0, label=name)
        if len(runs) > 1:
            # per trial index over the runs that got that far, so runs stopped early (after
            # their successes) do not cut the median short
            n = max(len(r) for r in runs)

            def at(i, field, rows):
                return np.nan if i >= len(rows) or rows[i].get(field) is None else rows[i][field]

            t = np.array([[at(i, "interaction_time", r) for i in range(n)] for r in runs])
            v = np.array([[at(i, key, r) for i in range(n)] for r in runs])
            keep = np.isfinite(v).any(0) & np.isfinite(t).any(0)
            with warnings.catch_warnings():  # an all-NaN column: a NaN median is right
                warnings.simplefilter("ignore", RuntimeWarning)
                tm = np.nanmedian(t[:, keep], axis=0)
                q1, med, q3 = np.nanpercentile(v[:, keep], [25, 50, 75], axis=0)
            ax.plot(tm, med, "k-", lw=2, label="median")
            ax.fill_between(tm, q1, q3, color="k", alpha=0.15, label="IQR")
        if key == "grasp_duration":
            ax.axhline(target, color="g", ls="--", lw=1, label="target")
        true = runs[0][0].get("true_mass") if runs and runs[0] else None
        if key == "mass_estimate_final" and true is not None:  # absent without ground truth
            ax.axhline(true, color="g", ls="--", lw=1, label="true mass")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        ax.set_xlabel("interaction time (s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    # zlib level 1, not PIL's default 6: the same pixels, encoded in 64 instead of 85 ms, in a
    # file 10% larger
    fig.savefig(path, dpi=110, pil_kwargs={"compress_level": 1})
