"""Rerun logging: the torchrl Logger writes a recording that rerun reads back."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import numpy as np
import torch

from torchrl_energy.logging import RerunLogger


def _chunk_rows(dump: str, entity: str) -> list[str]:
    """The data rows of an entity's chunk in ``rerun rrd print -vvv`` output."""
    start = dump.index(f"- {entity} - ")
    end = dump.find("Chunk(", start + 1)
    return [line for line in dump[start:end].splitlines() if "row_" in line]


def test_rerun_logger_writes_a_valid_recording(tmp_path):
    log = RerunLogger("exp/1", log_dir=str(tmp_path))
    for step in range(5):
        log.log_scalar("loss", 1.0 / (step + 1), step=step)
    log.log_hparams({"lr": 0.1, "horizon": 10})
    log.log_histogram("forces", torch.linspace(0.0, 15.0, 100))
    log.log_video("frames", torch.zeros(2, 3, 8, 6, dtype=torch.uint8), step=0)
    log.close()
    path = tmp_path / "exp/1.rrd"
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    out = subprocess.run([rerun, "rrd", "verify", str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    # read back what was logged
    printed = subprocess.run([rerun, "rrd", "print", "-vvv", str(path)], capture_output=True)
    assert printed.returncode == 0, printed.stderr
    dump = printed.stdout.decode("utf-8", "replace")
    assert '"torchrl-energy-exp_1"' in dump  # the application id, the '/' made '_'
    loss = [re.search(r"┆ (\d+) +┆ \[([0-9.]+)\]", r).groups() for r in _chunk_rows(dump, "/loss")]
    assert [(int(k), float(v)) for k, v in loss] == [(k, 1.0 / (k + 1)) for k in range(5)]
    hparams = dump[dump.index("- /hparams - ") :]
    assert "[lr: 0.1" in hparams and "horizon: 10]" in hparams.split("Chunk(")[0]
    (bars,) = _chunk_rows(dump, "/forces")
    counts = np.histogram(np.linspace(0.0, 15.0, 100), bins=30)[0]
    assert counts.sum() == 100
    assert f"I64=[{', '.join(str(c) for c in counts[:12])}," in bars
    frames = _chunk_rows(dump, "/frames")
    assert len(frames) == 2  # one image per frame, each [H, W, C] = [8, 6, 3]
    assert all("width: 6, height: 8" in r and "color_model: 2" in r for r in frames)


def test_learning_plot_keeps_its_size_and_panels(tmp_path):
    # fixed margins replaced tight_layout: the PNG keeps the size that dpi 110 gives the figure
    from PIL import Image

    from torchrl_energy.plots import plot_learning

    rows = [
        {"interaction_time": 3.0 * (k + 1), "grasp_duration": 3.0 * k, "mean_force": 8.0 - k,
         "mass_estimate_final": 0.9 + 0.01 * k, "true_mass": 0.9, "max_slip_mm": 1.0 / (k + 1)}
        for k in range(4)
    ]  # fmt: skip
    plot_learning([rows], tmp_path / "one.png", title="run")
    plot_learning([rows, rows[:2]], tmp_path / "two.png", labels=["a", "b"])
    no_slip = [{**r, "max_slip_mm": None} for r in rows]
    plot_learning([no_slip], tmp_path / "three.png")
    sizes = [Image.open(tmp_path / f"{n}.png").size for n in ("one", "two", "three")]
    assert sizes == [(1892, 418), (1892, 418), (1419, 418)]  # 4.3 in per panel x 3.8 in
