"""Plumbing shared by the transforms: key names, required inputs, time dims, episode starts."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = [
    "MissingKeyError",
    "episode_starts",
    "key",
    "require",
    "segment_cumsum",
    "start_index",
    "time_last",
]


class MissingKeyError(KeyError):
    """A KeyError whose message prints as written (``KeyError`` shows the repr of its message,
    escaping every quote of the key names in it)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def key(prefix: NestedKey, *names: str) -> tuple[str, ...]:
    """``prefix`` (a str or a tuple) followed by ``names``, as one nested key."""
    prefix = (prefix,) if isinstance(prefix, str) else tuple(prefix)
    return prefix + names


def require(td: TensorDictBase, name: NestedKey, owner: str, shape: str = "") -> torch.Tensor:
    """``td[name]``, or a KeyError naming the key, its expected shape and who needs it.

    ``TensorDictBase.get`` returns None for a missing key in tensordict >= 0.8, which otherwise
    surfaces much later as ``AttributeError: 'NoneType' object has no attribute ...``.
    """
    value = td.get(name, None)
    if value is None:
        what = f" {shape}" if shape else ""
        raise MissingKeyError(
            f"{owner} needs the key {name!r}{what}, which this tensordict lacks "
            f"(batch_size {list(td.batch_size)}; it has {sorted(map(str, td.keys(True, True)))})"
        )
    return value


def time_last(td: TensorDictBase, time_dim: int, owner: str) -> tuple[TensorDictBase, int]:
    """The tensordict with its time dimension last (a transposed view), and that dim's index.

    Offline input is a time-ordered batch ``[*B, T]``; a tensordict without batch dims (one step)
    has no time dim, which would otherwise end in ``ZeroDivisionError`` (``time_dim % 0``).
    """
    if td.batch_dims == 0:
        raise ValueError(
            f"{owner}.forward needs a time-ordered tensordict with batch_size [*B, T] (time in "
            f"dim time_dim={time_dim}), got batch_size []; a single step is transformed inside a "
            f"TransformedEnv (reset/step), or pass td.unsqueeze(0) for a trajectory of one step"
        )
    if not -td.batch_dims <= time_dim < td.batch_dims:
        raise ValueError(
            f"{owner}: time_dim={time_dim} is out of range for batch_size {list(td.batch_size)}"
        )
    dim = time_dim % td.batch_dims
    return (td.transpose(dim, -1) if dim != td.batch_dims - 1 else td), dim


def episode_starts(td: TensorDictBase, done_key: NestedKey = "done") -> torch.Tensor:
    """[*B, T] True where an episode starts in a time-ordered tensordict (time last): from
    ``is_init`` when present, else after each ``("next", done_key)``; the first entry always."""
    init = td.get("is_init", None)
    if init is not None:
        starts = init.squeeze(-1).clone()
    else:
        done = require(td, ("next", done_key), "episode_starts", "[*B, T, 1] (or 'is_init')")
        done = done.squeeze(-1)
        starts = torch.zeros_like(done)
        starts[..., 1:] = done[..., :-1]
    starts[..., 0] = True
    return starts


def start_index(starts: torch.Tensor) -> torch.Tensor:
    """Index of the start of each entry's episode: [*B, T]."""
    t = torch.arange(starts.shape[-1], device=starts.device).expand_as(starts)
    return torch.where(starts, t, torch.zeros_like(t)).cummax(-1).values


def segment_cumsum(x: torch.Tensor, starts: torch.Tensor) -> torch.Tensor:
    """Cumulative sum along dim -2 of ``x`` [*B, T, 1], restarting where ``starts`` [*B, T]."""
    c = x.cumsum(-2)
    before = torch.cat([torch.zeros_like(c[..., :1, :]), c[..., :-1, :]], -2)
    return c - before.gather(-2, start_index(starts).unsqueeze(-1).expand_as(c))
