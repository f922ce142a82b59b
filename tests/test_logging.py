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


def _recorded_rows(path) -> dict:
    """{entity: sorted rows} of a recording, each row {column: value}, without the row ids and
    the wall clock (log_time, whose presence is kept as a column name)."""
    import pyarrow as pa
    import rerun as rr

    out: dict = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        cols = {}
        for i, field in enumerate(batch.schema):
            col = batch.column(i)
            if pa.types.is_duration(col.type) or pa.types.is_timestamp(col.type):
                col = col.cast(pa.int64())
            cols[field.name] = col.to_pylist()
        for r in range(batch.num_rows):
            row = {n: v[r] for n, v in cols.items() if n != "rerun.controls.RowId"}
            if "log_time" in row:
                row["log_time"] = "present"
            out.setdefault((chunk.entity_path, chunk.is_static), []).append(row)
    return {k: sorted(v, key=repr) for k, v in out.items() if k[0] != "/__properties"}


def _log_trial_per_step(rec, traj, row, t0):
    """The per-step rr.log calls that RunRecorder.log_trial replaced by send_columns."""
    import rerun as rr

    nxt = traj["next"]
    force = traj["action"][:, 6].numpy()
    mass = nxt["energy", "mass"].squeeze(-1).numpy()
    valid = nxt["energy", "valid"].squeeze(-1).numpy()
    ref = nxt["energy", "mass_reference"].squeeze(-1).numpy()
    tw = nxt["tactile", "time"].double()
    dt = (tw[:, -1] - tw[:, 0]) * tw.shape[-1] / max(tw.shape[-1] - 1, 1)
    dt = torch.where(dt > 0, dt, torch.ones_like(dt)).numpy()
    pa = nxt["energy", "applied_power"].sum(-1).double().numpy() / dt
    pr = nxt["energy", "retained_power"].sum(-1).double().numpy() / dt
    contacts = nxt["tactile", "position"][:, -1].numpy()
    forces = nxt["tactile", "force"][:, -1].numpy()
    slip = nxt["privileged", "slip"].squeeze(-1).numpy()
    obj = nxt["privileged", "object_position"].numpy()
    quat = nxt["privileged", "object_orientation"].numpy()
    times = t0 + nxt["tactile", "time"][:, -1].numpy()
    names = [f"fingertip {k}" for k in range(contacts.shape[-2])]
    for i, t in enumerate(times):
        rec.set_time("interaction", duration=float(t))
        rec.log("control/grasp_force_N", rr.Scalars([float(force[i])]))
        if valid[i]:
            rec.log("energy/mass_estimate_kg", rr.Scalars([float(mass[i])]))
        rec.log("energy/mass_reference_kg", rr.Scalars([float(ref[i])]))
        rec.log("energy/applied_power_W", rr.Scalars([float(pa[i])]))
        rec.log("energy/retained_power_W_per_kg", rr.Scalars([float(pr[i])]))
        if np.isfinite(slip[i]):
            rec.log("truth/slip_mm", rr.Scalars([float(slip[i])]))
        rec.log("scene/contacts", rr.Points3D(contacts[i], radii=0.003, labels=names))
        rec.log("scene/forces", rr.Arrows3D(origins=contacts[i], vectors=0.005 * forces[i]))
        if not np.isfinite(obj[i]).all():
            continue
        w, x, y, z = (float(v) for v in quat[i])
        q = rr.Quaternion(xyzw=[x, y, z, w])
        rec.log("scene/object", rr.Transform3D(translation=obj[i], quaternion=q))
        if i == 0:
            rgb = [[255, 0, 0], [0, 255, 0], [0, 0, 255]]
            axes = rr.Arrows3D(origins=np.zeros((3, 3)), vectors=0.03 * np.eye(3), colors=rgb)
            rec.log("scene/object/axes", axes)
    rec.set_time("trial", sequence=int(row["trial"]))
    for key in ("grasp_duration", "mean_force", "max_slip_mm", "mass_estimate_final"):
        if row.get(key) is not None:
            rec.log(f"trials/{key}", rr.Scalars([float(row[key])]))


def _trial(steps: int, seed: int, holes: bool):
    from tensordict import TensorDict

    g = torch.Generator().manual_seed(seed)
    w, f = 10, 3
    time = 0.1 * torch.arange(1.0, steps + 1)[:, None] + torch.linspace(-0.09, 0.0, w)
    obj = torch.randn(steps, 3, generator=g) * 0.01
    slip = torch.rand(steps, 1, generator=g)
    valid = torch.rand(steps, 1, generator=g) > 0.3
    if holes:  # what the masks handle: a lost pose (the first step's too), a missing slip
        obj[0], obj[3], slip[5] = float("nan"), float("nan"), float("nan")
    quat = torch.nn.functional.normalize(torch.randn(steps, 4, generator=g), dim=-1)
    return TensorDict(
        action=torch.rand(steps, 7, generator=g) * 10,
        next={
            "energy": {
                "mass": torch.rand(steps, 1, generator=g), "valid": valid,
                "mass_reference": torch.rand(steps, 1, generator=g),
                "applied_power": torch.randn(steps, 3, generator=g),
                "retained_power": torch.randn(steps, 4, generator=g),
            },
            "tactile": {
                "time": time, "position": torch.randn(steps, w, f, 3, generator=g) * 0.02,
                "force": torch.randn(steps, w, f, 3, generator=g),
            },
            "privileged": {"slip": slip, "object_position": obj, "object_orientation": quat},
        },
        batch_size=[steps],
    )  # fmt: skip


def test_run_recorder_columns_hold_the_rows_of_per_step_logging(tmp_path):
    import rerun as rr

    from torchrl_energy.logging import RunRecorder

    trials = [
        (_trial(12, 0, False), {"trial": 0, "grasp_duration": 1.2, "mean_force": 8.0}, 0.0),
        (_trial(9, 1, True), {"trial": 1, "grasp_duration": 0.9, "max_slip_mm": 2.0}, 1.2),
        (_trial(7, 2, False), {"trial": 2, "grasp_duration": 0.7, "mean_force": 6.0}, 2.1),
    ]
    rec = RunRecorder(tmp_path / "columns.rrd")
    for traj, row, t0 in trials:
        rec.log_trial(traj, row, t0)
    rec.close()
    ref = rr.RecordingStream("torchrl-energy")
    ref.save(str(tmp_path / "per_step.rrd"))
    for traj, row, t0 in trials:
        _log_trial_per_step(ref, traj, row, t0)
    ref.flush()
    ref.disconnect()
    got, want = _recorded_rows(tmp_path / "columns.rrd"), _recorded_rows(tmp_path / "per_step.rrd")
    assert sorted(got) == sorted(want)
    for entity in want:
        assert got[entity] == want[entity], entity
    # the timelines: interaction everywhere, trial from the second trial's steps on, log_time
    steps = want[("/control/grasp_force_N", False)]
    assert sum("trial" in r for r in steps) == 9 + 7 and all("log_time" in r for r in steps)
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    out = subprocess.run(
        [rerun, "rrd", "verify", str(tmp_path / "columns.rrd")], capture_output=True
    )
    assert out.returncode == 0, out.stderr
