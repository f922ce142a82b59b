"""What every grasp env emits: the TorchRL specs and done flags the sim and hardware envs share.

Keys and shapes (``docs/ARCHITECTURE.md``): ``("tactile", force | position)`` [W, F, 3],
``("tactile", contact)`` [W, F], ``("tactile", time)`` [W], and with taxel sensors
``("tactile", slip_velocity)`` [W, F, 3]; ``("proprio", qpos)`` [J], ``("privileged", k)`` for
:data:`PRIVILEGED_SHAPES` and ``grasp_duration`` [1]; action u [7].
"""

from __future__ import annotations

import torch
from torchrl.data import Binary, Bounded, Composite, Unbounded

__all__ = ["PRIVILEGED_SHAPES", "done_flags", "grasp_env_specs"]

# ground truth for the observed-state baselines and evaluation: key -> shape(W, F)
PRIVILEGED_SHAPES = {
    "object_position": lambda w, f: (3,),
    "object_orientation": lambda w, f: (4,),
    "object_linear_velocity": lambda w, f: (3,),
    "object_angular_velocity": lambda w, f: (3,),
    "object_trajectory": lambda w, f: (w, 3),
    "contact_position": lambda w, f: (w, f, 3),
    "mass": lambda w, f: (1,),
    "slip": lambda w, f: (1,),
}


def grasp_env_specs(
    window: int,
    fingers: int,
    joints: int,
    max_linear_velocity: float,
    max_angular_velocity: float,
    max_grasp_force: float,
    dtype: torch.dtype,
    privileged: tuple[str, ...] | None = None,
    slip: bool = False,
) -> dict:
    """``action_spec``, ``observation_spec``, ``reward_spec`` and ``done_spec`` of a grasp env.

    ``privileged``: the ground-truth keys the env emits (default: all of
    :data:`PRIVILEGED_SHAPES`), each with ``grasp_duration``; empty: no ``"privileged"`` entry.
    ``slip``: the env's fingertip sensors are taxel arrays that measure the slip velocity,
    ``("tactile", "slip_velocity")`` [W, F, 3] (m/s, world); off, the key is absent.
    """
    w, f, dt = window, fingers, dtype

    def real(*shape):
        return Unbounded(shape=shape, dtype=dt)

    v, om = max_linear_velocity, max_angular_velocity
    lo = torch.tensor([-v] * 3 + [-om] * 3 + [0.0], dtype=dt)
    hi = torch.tensor([v] * 3 + [om] * 3 + [max_grasp_force], dtype=dt)
    keys = tuple(PRIVILEGED_SHAPES) if privileged is None else tuple(privileged)
    unknown = sorted(set(keys) - set(PRIVILEGED_SHAPES))
    if unknown:
        raise ValueError(f"unknown privileged keys {unknown}; known: {sorted(PRIVILEGED_SHAPES)}")
    truth = {k: real(*PRIVILEGED_SHAPES[k](w, f)) for k in keys}
    if truth:
        truth["grasp_duration"] = real(1)

    def flag():
        return Binary(n=1, shape=(1,), dtype=torch.bool)

    tactile = {
        "force": real(w, f, 3),
        "position": real(w, f, 3),
        "contact": Binary(n=f, shape=(w, f), dtype=torch.bool),
        "time": real(w),
    }
    if slip:
        tactile["slip_velocity"] = real(w, f, 3)
    return {
        "action_spec": Bounded(low=lo, high=hi, shape=(7,), dtype=dt),
        "observation_spec": Composite(
            tactile=Composite(**tactile),
            proprio=Composite(qpos=real(joints)),
            **({"privileged": Composite(**truth)} if truth else {}),
        ),
        "reward_spec": real(1),
        "done_spec": Composite(done=flag(), terminated=flag(), truncated=flag()),
    }


def done_flags(terminated: bool, truncated: bool, device) -> dict[str, torch.Tensor]:
    def flag(b):
        return torch.tensor([b], dtype=torch.bool, device=device)

    return {
        "done": flag(terminated or truncated),
        "terminated": flag(terminated),
        "truncated": flag(truncated),
    }
