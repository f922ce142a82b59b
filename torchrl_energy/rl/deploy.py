"""The distilled policy as plain numpy: what a real-time force loop on a hand runs.

``torchrl-energy distill`` writes ``distilled.npz`` beside ``distilled.pt``: the fused MLP's
weights (float64) and everything the decision needs, the force bounds, the run's loss floor and
the planner's rate limits. :class:`DeployedPolicy` computes the same decision as the
``TensorDictModule`` followed by ``GraspForceControl`` (the requested F*, projected into the rate
limits around the force applied last), in a few numpy operations and no torch or TensorDict
dispatch: tens of microseconds on one core where the TensorDict module takes a few hundred
(``docs/RESULTS.md``). The file is numbers only (``numpy.load(..., allow_pickle=False)``), so a C++
controller can read it too.

The observation is the force-control observation of :mod:`torchrl_energy.rl.control` without
history, float32 or float64, in this order: the energy state per second of the last control
step (D = 10 entries, 11 with the dissipated work; ``energy_rate``), the mass reference (1), the
nominal command at the end of the next step and its time derivative (12; ``command_features``),
the F* applied last (1, N). At another control rate than the run's, pass ``period``: the rate
limits stay the same in N per second.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from torchrl_energy.errors import CheckpointError

__all__ = ["DEPLOYED", "DeployedPolicy", "export_numpy", "export_policy"]

DEPLOYED = "distilled.npz"
VERSION = 1


@torch.no_grad()
def export_numpy(net: nn.Module, *, force_bounds: tuple[float, float], force_floor: float,
                 initial_force: float, max_force_change: float, max_force_decrease: float,
                 control_period: float) -> dict[str, np.ndarray]:  # fmt: skip
    """The arrays of a fused :class:`~torchrl_energy.rl.distill.DistilledNet` (standardisation
    folded into its first layer) and of its force control, float64."""
    if not isinstance(getattr(net, "std", None), nn.Identity):
        raise ValueError("export a fused net (torchrl_energy.rl.distill.fused(net))")
    linear = [m for m in net.mlp if isinstance(m, nn.Linear)]
    if any(not isinstance(m, (nn.Linear, nn.Tanh)) for m in net.mlp):
        raise ValueError("a DistilledNet's MLP is Linear and Tanh layers only")
    arrays = {f"w{i}": m.weight.double().numpy().copy() for i, m in enumerate(linear)}
    arrays.update({f"b{i}": m.bias.double().numpy().copy() for i, m in enumerate(linear)})
    f_min, f_max = (float(f) for f in force_bounds)
    arrays["control"] = np.array(
        [float(net.alpha), float(net.gamma), float(net.step), f_min, f_max, float(force_floor),
         float(initial_force), float(max_force_change), float(max_force_decrease),
         float(control_period)], dtype=np.float64)  # fmt: skip
    arrays["version"] = np.array(VERSION)
    return arrays


def export_policy(path: str | Path, out: str | Path | None = None) -> Path:
    """``<name>.pt`` -> ``<name>.npz`` (default: beside it; a run directory's ``distilled.pt``
    -> its ``distilled.npz``); returns the written path."""
    from torchrl_energy.rl.distill import load_distilled

    module, meta = load_distilled(path)
    cfg = meta["config"]["planner"]
    arrays = export_numpy(module.module, force_bounds=meta["force_bounds"],
                          force_floor=meta["force_floor"],
                          initial_force=meta["initial_force"],
                          max_force_change=cfg["max_force_change"],
                          max_force_decrease=cfg["max_force_decrease"],
                          control_period=meta["control_period"])  # fmt: skip
    path = Path(path)
    if out is None:
        out = path / DEPLOYED if path.is_dir() else path.with_suffix(".npz")
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(out)
    return out


class DeployedPolicy:
    """The distilled policy's decision in numpy (module docstring).

    Args:
        source: a ``distilled.npz`` path (or a run directory holding one), or the arrays of
            :func:`export_numpy`.

    Examples:
        >>> import numpy as np, torch
        >>> from torchrl_energy.rl.deploy import DeployedPolicy, export_numpy
        >>> from torchrl_energy.rl.distill import DistilledNet, fused
        >>> net = fused(DistilledNet(obs_dim=24, hidden=(16, 16)))
        >>> policy = DeployedPolicy(export_numpy(
        ...     net, force_bounds=(0.5, 15.0), force_floor=2.0, initial_force=7.0,
        ...     max_force_change=2.0, max_force_decrease=0.5, control_period=0.1))
        >>> x = np.zeros(24); x[-1] = 7.0  # the force applied last: 7 N
        >>> bool(abs(policy.action(x) - float(net(torch.tensor(x, dtype=torch.float32)))) < 1e-6)
        True
        >>> 6.5 <= policy.force(x) <= 9.0  # within -0.5 / +2 N of the last force
        True
    """

    def __init__(self, source: str | Path | dict[str, np.ndarray]):
        if isinstance(source, dict):
            arrays = source
        else:
            path = Path(source)
            path = path / DEPLOYED if path.is_dir() else path
            if not path.exists():
                raise CheckpointError(
                    f"{path} not found: `torchrl-energy distill RUN_DIR` writes it beside "
                    "distilled.pt (or torchrl_energy.rl.deploy.export_policy)"
                )
            with np.load(path, allow_pickle=False) as f:
                arrays = {k: f[k] for k in f.files}
        if int(arrays.get("version", -1)) != VERSION:
            raise CheckpointError(f"{source} is not a deployed policy of version {VERSION}")
        n = sum(k.startswith("w") for k in arrays)
        self.weights = [np.ascontiguousarray(arrays[f"w{i}"]) for i in range(n)]
        self.biases = [np.ascontiguousarray(arrays[f"b{i}"]) for i in range(n)]
        (self.alpha, self.gamma, self.step, self.f_min, self.f_max, floor, initial,
         self.max_force_change, self.max_force_decrease,
         self.control_period) = (float(v) for v in arrays["control"])  # fmt: skip
        # GraspForceControl's rule: the floor within the bounds, the initial force above it
        self.floor = min(max(floor, self.f_min), self.f_max)
        self.initial_force = min(max(initial, self.floor), self.f_max)
        self.obs_dim = self.weights[0].shape[1]

    def action(self, observation) -> float:
        """``GraspForceControl``'s action a in [-1, 1]: the requested F* over the force bounds."""
        x = np.asarray(observation, dtype=np.float64)
        if x.shape != (self.obs_dim,):
            raise ValueError(f"observation: expected shape ({self.obs_dim},), got {x.shape}")
        h = x
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = np.tanh(w @ h + b)
        change = float(np.tanh(self.weights[-1] @ h + self.biases[-1])[0]) * self.step
        return min(1.0, max(-1.0, (float(x[-1]) + change) * self.alpha + self.gamma))

    def force(self, observation, last: float | None = None, period: float | None = None) -> float:
        """The F* to apply, N: the requested force projected into the rate limits around
        ``last`` (default: the observation's last entry) and the bounds, with the run's loss floor
        (``GraspForceControl.project``); ``period``: the control period if not the run's."""
        a = self.action(observation)
        requested = self.f_min + 0.5 * (a + 1.0) * (self.f_max - self.f_min)
        last = float(observation[-1]) if last is None else float(last)
        scale = 1.0 if period is None else float(period) / self.control_period
        lo = max(last - self.max_force_decrease * scale, self.floor)
        hi = min(last + self.max_force_change * scale, self.f_max)
        return min(max(requested, lo), hi)
