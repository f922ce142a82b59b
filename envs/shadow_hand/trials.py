"""Fixed-force trials: the building block of the Fig. 3 analysis, the demo and the benchmarks."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from envs.shadow_hand.task import GraspEnvironment
from torchrl_energy.motion import NominalMotion

__all__ = ["TrialResult", "run_fixed_force_trial"]


@dataclasses.dataclass
class TrialResult:
    """Outcome of one trial.

    Attributes:
        grasp_duration: time until the object was lost, or the full duration if held, s.
        held: the object was held for the whole trial.
        max_slip: largest object displacement in the hand, mm.
        final_slip: displacement at the end, mm.
        mean_normal: time-mean realized normal force per fingertip over the trial, N.
        steps: control steps run.
        trace: per-step time series when recorded (``record=True``): ``time`` [T] s, ``slip``
            [T] mm, ``normal`` [T, F] N, ``object_position`` [T, 3] m, ``contact_position``
            [T, F, 3] m, ``contact_force`` [T, F, 3] N (last sample of each window).
    """

    grasp_duration: float
    held: bool
    max_slip: float
    final_slip: float
    mean_normal: np.ndarray
    steps: int
    trace: dict[str, np.ndarray] | None = None


def run_fixed_force_trial(
    env: GraspEnvironment,
    motion: NominalMotion | None,
    grasp_force: float,
    record: bool = False,
) -> TrialResult:
    """Run one episode at a constant grasp force F* while ``motion`` drives the centroid."""
    ts = env.reset()
    task = env.task
    period = 1.0 / task.cfg.control_rate
    n_steps = int(round(task.cfg.duration * task.cfg.control_rate))
    if motion is not None:
        times = torch.arange(1, n_steps + 1, dtype=torch.float64) * period
        commands = motion.command(times).numpy()
    else:
        commands = np.zeros((n_steps, 6))
    action = np.zeros(7)
    action[6] = grasp_force
    max_slip, normals, k = 0.0, [], 0
    trace: dict[str, list] = {k: [] for k in ("time", "slip", "object_position")}
    trace.update(contact_position=[], contact_force=[])
    for k in range(n_steps):
        action[:6] = commands[k]
        ts = env.step(action)
        obs = ts.observation
        max_slip = max(max_slip, float(obs["slip"][0]))
        normals.append(task.fingers.measured_normal(env.physics))
        if record:
            trace["time"].append((k + 1) * period)
            trace["slip"].append(float(obs["slip"][0]))
            trace["object_position"].append(obs["object_position"])
            trace["contact_position"].append(obs["tactile_position"][-1])
            trace["contact_force"].append(obs["tactile_force"][-1])
        if ts.last():
            break
    lost = bool(ts.observation["lost"][0])
    steps = k + 1
    return TrialResult(
        grasp_duration=(steps if lost else n_steps) * period,
        held=not lost,
        max_slip=max_slip,
        final_slip=float(ts.observation["slip"][0]),
        mean_normal=np.mean(normals, axis=0),
        steps=steps,
        trace={k: np.asarray(v) for k, v in trace.items()} | {"normal": np.asarray(normals)}
        if record
        else None,
    )


def collect_energy_trials(
    mass: float = 0.9,
    motion: str = "z_lift",
    trials: int = 10,
    force_range: tuple[float, float] = (3.0, 10.0),
    hold: float = 1.0,
    duration: float = 25.0,
    seed: int = 0,
):
    """Transitions of ``trials`` episodes with piecewise-constant random F* (the learning loop's
    exploration policy) through ``EnergyAbstraction``: a TensorDict ``[N]`` with
    ``("energy", "state")``, ``action`` and ``("next", "energy", "state")`` among its keys."""
    import torch
    from tensordict.nn import TensorDictSequential
    from torchrl.envs import TransformedEnv

    from envs.shadow_hand.env import make_env
    from torchrl_energy.baselines import RandomForce
    from torchrl_energy.motion import MotionPolicy
    from torchrl_energy.transforms import EnergyAbstraction

    nominal = NominalMotion(motion)
    env = TransformedEnv(
        make_env(mass=mass, motion=nominal, duration=duration, seed=seed), EnergyAbstraction()
    )
    steps = int(round(duration / env.base_env.control_period))
    out = []
    for k in range(trials):
        policy = TensorDictSequential(
            MotionPolicy(nominal, env.base_env.control_period),
            RandomForce(*force_range, hold=hold, seed=seed * 1000 + k),
        )
        out.append(env.rollout(steps, policy, break_when_any_done=True))
    return torch.cat(out, 0)
