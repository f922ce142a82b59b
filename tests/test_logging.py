"""Rerun logging: the torchrl Logger writes a recording that rerun reads back."""

from __future__ import annotations

import os
import subprocess
import sys

import torch

from torchrl_energy.logging import RerunLogger


def test_rerun_logger_writes_a_valid_recording(tmp_path):
    log = RerunLogger("exp", log_dir=str(tmp_path))
    for step in range(5):
        log.log_scalar("loss", 1.0 / (step + 1), step=step)
    log.log_hparams({"lr": 0.1, "horizon": 10})
    log.log_histogram("forces", torch.randn(100))
    log.log_video("frames", torch.zeros(2, 3, 8, 8, dtype=torch.uint8), step=0)
    log.close()
    path = tmp_path / "exp.rrd"
    assert path.stat().st_size > 0
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    out = subprocess.run([rerun, "rrd", "verify", str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "RerunLogger" in repr(log)
