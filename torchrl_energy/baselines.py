"""Non-learning grasp-force baselines, as TensorDict policies that write ``action[..., 6]`` (F*).

Compose them after a :class:`~torchrl_energy.motion.MotionPolicy` (which writes the velocity part)
in a ``TensorDictSequential``:

* :class:`FixedForce`: a constant F* (the paper's Fig. 3 analysis).
* :class:`RandomForce`: piecewise-constant random F* (the exploration trials of the learning loop).
* :class:`FeedbackCtrl`: the paper's Feedback-Ctrl, F* = F0 + K * d with d the relative deviation
  of the tactile mass estimate from the episode's running reference, |m~ - m_ref| / m_ref. The
  deviation is guarded: 0 where the step is not valid or no reference exists yet, and capped at
  ``max_deviation``; F* is clipped to the force bounds.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["FeedbackCtrl", "FixedForce", "RandomForce"]


def _check_force(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite force >= 0 N, got {value!r}")


def _set_force(td: TensorDictBase, key: NestedKey, index: int, force: torch.Tensor) -> None:
    action = td.get(key).clone()
    action[..., index] = force.to(action.dtype)
    td.set(key, action)


class FixedForce(TensorDictModuleBase):
    """Writes a constant F* into ``action[..., force_index]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictSequential
        >>> from torchrl_energy.baselines import FixedForce
        >>> from torchrl_energy.motion import MotionPolicy, NominalMotion
        >>> policy = TensorDictSequential(MotionPolicy(NominalMotion("z_lift")), FixedForce(5.0))
        >>> td = TensorDict(tactile={"time": torch.tensor([[0.4], [1.3], [2.6]])}, batch_size=[3])
        >>> action = policy(td)["action"]  # the motion's velocities, then F*
        >>> action.shape, action[:, 6]
        (torch.Size([3, 7]), tensor([5., 5., 5.]))
    """

    def __init__(self, force: float, action_key: NestedKey = "action", force_index: int = 6):
        super().__init__()
        _check_force("FixedForce.force", force)
        self.force, self.action_key, self.force_index = force, action_key, force_index
        self.in_keys = [action_key]
        self.out_keys = [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key)
        _set_force(
            tensordict,
            self.action_key,
            self.force_index,
            torch.full(action.shape[:-1], self.force),
        )
        return tensordict


class FeedbackCtrl(TensorDictModuleBase):
    """F* = clip(F0 + gain * d, min_force, max_force), d = guarded |m~ - m_ref| / m_ref.

    Args:
        base_force: F0, N.
        gain: K, N per unit relative deviation.
        max_deviation: cap on d (a single wild estimate cannot command the maximum force).
        min_force, max_force: bounds of F*, N.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.baselines import FeedbackCtrl
        >>> ctrl = FeedbackCtrl(base_force=3.0, gain=10.0, max_deviation=0.5)
        >>> td = TensorDict(
        ...     energy={
        ...         "mass": torch.tensor([[1.1], [2.0], [1.0], [5.0]]),  # m~, kg
        ...         "mass_reference": torch.tensor([[1.0], [1.0], [0.0], [1.0]]),  # none in row 2
        ...         "valid": torch.tensor([[True], [True], [True], [False]]),
        ...     },
        ...     action=torch.zeros(4, 7),
        ...     batch_size=[4],
        ... )
        >>> ctrl.deviation(td)  # guarded: capped at 0.5, 0 without a reference or a valid step
        tensor([0.1000, 0.5000, 0.0000, 0.0000])
        >>> ctrl(td)["action"][:, 6]  # F* = 3 + 10 d, N
        tensor([4., 8., 3., 3.])
    """

    def __init__(
        self,
        base_force: float,
        gain: float,
        max_deviation: float = 1.0,
        min_force: float = 0.0,
        max_force: float = 15.0,
        mass_key: NestedKey = ("energy", "mass"),
        reference_key: NestedKey = ("energy", "mass_reference"),
        valid_key: NestedKey = ("energy", "valid"),
        action_key: NestedKey = "action",
        force_index: int = 6,
    ):
        super().__init__()
        for name, v in (
            ("FeedbackCtrl.base_force", base_force),
            ("FeedbackCtrl.gain", gain),
            ("FeedbackCtrl.max_deviation", max_deviation),
            ("FeedbackCtrl.min_force", min_force),
        ):
            _check_force(name, v)
        if not max_force >= min_force:
            raise ValueError(f"FeedbackCtrl.max_force ({max_force}) must be >= min_force")
        self.base_force, self.gain, self.max_deviation = base_force, gain, max_deviation
        self.min_force, self.max_force = min_force, max_force
        self.mass_key, self.reference_key, self.valid_key = mass_key, reference_key, valid_key
        self.action_key, self.force_index = action_key, force_index
        self.in_keys = [mass_key, reference_key, valid_key, action_key]
        self.out_keys = [action_key]

    def deviation(self, tensordict: TensorDictBase) -> torch.Tensor:
        m = tensordict.get(self.mass_key).squeeze(-1)
        ref = tensordict.get(self.reference_key).squeeze(-1)
        valid = tensordict.get(self.valid_key).squeeze(-1) & (ref > 0)
        d = (m - ref).abs() / torch.where(valid, ref, torch.ones_like(ref))
        return torch.where(valid, d, torch.zeros_like(d)).clamp(max=self.max_deviation)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        force = (self.base_force + self.gain * self.deviation(tensordict)).clamp(
            self.min_force, self.max_force
        )
        _set_force(tensordict, self.action_key, self.force_index, force)
        return tensordict


class RandomForce(TensorDictModuleBase):
    """Piecewise-constant random F*, uniform in [low, high], a new value every ``hold`` seconds.

    Stateless and reproducible: the value of period k = floor(t / hold) is drawn from a generator
    seeded with (seed, k), t read from ``time_key`` (the last tactile sample time), so it works
    batched, in parallel envs and after resets without carried state.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.baselines import RandomForce
        >>> policy = RandomForce(low=2.0, high=10.0, hold=1.0, seed=0)
        >>> td = TensorDict(
        ...     tactile={"time": torch.tensor([[0.2], [0.9], [1.5]])},  # s, last sample
        ...     action=torch.zeros(3, 7),
        ...     batch_size=[3],
        ... )
        >>> policy(td)["action"][:, 6]  # one value per 1 s hold period, in [2, 10] N
        tensor([5.9701, 5.9701, 8.0611])
    """

    def __init__(
        self,
        low: float,
        high: float,
        hold: float = 1.0,
        seed: int = 0,
        time_key: NestedKey = ("tactile", "time"),
        action_key: NestedKey = "action",
        force_index: int = 6,
    ):
        super().__init__()
        _check_force("RandomForce.low", low)
        _check_force("RandomForce.high", high)
        if not high >= low:
            raise ValueError(f"RandomForce.high ({high}) must be >= RandomForce.low ({low})")
        if not hold > 0:
            raise ValueError(f"RandomForce.hold must be > 0 s, got {hold}")
        self.low, self.high, self.hold, self.seed = low, high, hold, seed
        self.time_key, self.action_key, self.force_index = time_key, action_key, force_index
        self.in_keys = [time_key, action_key]
        self.out_keys = [action_key]

    def value(self, period: torch.Tensor) -> torch.Tensor:
        flat = period.reshape(-1).tolist()
        u = [
            torch.rand(
                (), generator=torch.Generator().manual_seed(self.seed * 1_000_003 + k)
            ).item()
            for k in flat
        ]
        u = torch.tensor(u, dtype=torch.float64).reshape(period.shape)
        return self.low + (self.high - self.low) * u

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        t = tensordict.get(self.time_key)[..., -1].double()
        period = torch.floor((t + 1e-6) / self.hold).long()
        _set_force(tensordict, self.action_key, self.force_index, self.value(period))
        return tensordict
