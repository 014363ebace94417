"""The batch container every policy-side module shares: padded whole episodes.

A batch of N episodes of at most T steps is stored as padded tensors (sb3-contrib style):

* ``obs [N, T, obs_dim]``, ``actions [N, T, act_dim]``, ``rewards [N, T]``;
* ``mask [N, T]`` (bool): True on valid steps; an episode's valid steps are a prefix;
* ``prev_actions [N, T, act_dim]``: a_{t-1}, with a_{-1} = 0 (the LSTM policy's input,
  docs/method.md §4); derived from ``actions`` unless given;
* ``next_obs [N, T, obs_dim]`` (optional): s_{t+1}, what a dynamics model is fitted to.

Padded steps are zeroed when a batch is built, whatever the producer left there.

A flat (MLP) batch is the same container: the MLP ignores the time axis, and every loss averages
over the valid steps only, so padded steps never change a result.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import torch
from torch import Tensor


def pad_sequences(seqs: Sequence[Tensor], length: int | None = None) -> tuple[Tensor, Tensor]:
    """Stack variable-length sequences ``[T_i, ...]`` into ``[N, T, ...]`` plus a ``[N, T]`` mask.

    Padding is zeros. ``length`` (default: the longest sequence) must cover every sequence.
    """
    if len(seqs) == 0:
        raise ValueError("pad_sequences: got an empty list of sequences")
    lengths = [int(s.shape[0]) for s in seqs]
    if min(lengths) < 1:
        raise ValueError(f"pad_sequences: every sequence needs >= 1 step, got lengths {lengths}")
    tail = seqs[0].shape[1:]
    if any(s.shape[1:] != tail for s in seqs):
        raise ValueError(f"pad_sequences: trailing shapes differ: {[tuple(s.shape) for s in seqs]}")
    T = max(lengths) if length is None else int(length)
    if T < max(lengths):
        raise ValueError(f"pad_sequences: length={T} is shorter than the longest sequence")
    out = seqs[0].new_zeros((len(seqs), T, *tail))
    mask = torch.zeros(len(seqs), T, dtype=torch.bool)
    for i, s in enumerate(seqs):
        out[i, : lengths[i]] = s
        mask[i, : lengths[i]] = True
    return out, mask


def shift_right(actions: Tensor, mask: Tensor) -> Tensor:
    """a_{t-1} for every step: zeros at t = 0 and on padded steps."""
    prev = torch.zeros_like(actions)
    prev[:, 1:] = actions[:, :-1]
    return prev * mask.unsqueeze(-1).to(actions.dtype)


@dataclass
class Trajectories:
    """N padded episodes of at most T steps (see the module docstring for the layout)."""

    obs: Tensor
    actions: Tensor
    rewards: Tensor
    mask: Tensor
    next_obs: Tensor | None = None
    prev_actions: Tensor | None = None

    def __post_init__(self) -> None:
        for name in ("obs", "actions"):
            if getattr(self, name).ndim != 3:
                raise ValueError(f"Trajectories: {name} must be [N, T, dim], got shape "
                                 f"{tuple(getattr(self, name).shape)}")
        N, T = self.obs.shape[:2]
        if self.mask.dtype != torch.bool:
            raise TypeError(f"Trajectories: mask must be bool, got {self.mask.dtype}")
        for name, want in (("actions", (N, T)), ("rewards", (N, T)), ("mask", (N, T))):
            got = tuple(getattr(self, name).shape[:2])
            if got != want or (name != "actions" and getattr(self, name).ndim != 2):
                raise ValueError(f"Trajectories: {name} has shape "
                                 f"{tuple(getattr(self, name).shape)}, expected leading {want}")
        if N == 0 or not bool(self.mask[:, 0].all()):
            raise ValueError("Trajectories: need >= 1 episode, each with a valid first step")
        if bool((self.mask[:, 1:] & ~self.mask[:, :-1]).any()):
            raise ValueError("Trajectories: mask must be a prefix (no valid step after padding)")
        for name in ("obs", "actions", "rewards"):
            vals = getattr(self, name)[self.mask]
            if not bool(torch.isfinite(vals).all()):
                raise ValueError(f"Trajectories: {name} has NaN/inf on valid steps")
        if self.next_obs is not None and self.next_obs.shape != self.obs.shape:
            raise ValueError(f"Trajectories: next_obs shape {tuple(self.next_obs.shape)} != obs "
                             f"shape {tuple(self.obs.shape)}")
        if self.prev_actions is None:
            self.prev_actions = shift_right(self.actions, self.mask)
        elif self.prev_actions.shape != self.actions.shape:
            raise ValueError(f"Trajectories: prev_actions shape {tuple(self.prev_actions.shape)} "
                             f"!= actions shape {tuple(self.actions.shape)}")
        # Zero the padded steps (new tensors; inputs untouched), so whatever a producer left
        # there (even NaN after a simulated termination) can never reach a loss or a gradient.
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "mask" and value is not None:
                m = self.mask if value.ndim == 2 else self.mask.unsqueeze(-1)
                setattr(self, f.name, torch.where(m, value, torch.zeros((), dtype=value.dtype)))

    @classmethod
    def from_episodes(cls, episodes: Sequence[dict[str, Tensor]],
                      length: int | None = None) -> Trajectories:
        """Pad a list of episodes, each a dict with ``obs [T_i, ·]``, ``actions``, ``rewards`` and
        optionally ``next_obs``/``prev_actions`` (the same keys in every episode)."""
        if len(episodes) == 0:
            raise ValueError("Trajectories.from_episodes: got no episodes")
        keys = set(episodes[0])
        if any(set(ep) != keys for ep in episodes):
            raise ValueError("Trajectories.from_episodes: episodes have different keys")
        padded = {}
        for key in keys:
            padded[key], mask = pad_sequences([ep[key] for ep in episodes], length)
        return cls(mask=mask, **padded)

    @property
    def n_episodes(self) -> int:
        return int(self.obs.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.obs.shape[1])

    @property
    def n_steps(self) -> int:
        """Number of valid (real or simulated) steps."""
        return int(self.mask.sum())

    @property
    def lengths(self) -> Tensor:
        """Valid steps per episode, ``[N]``."""
        return self.mask.sum(1)

    def episode_returns(self) -> Tensor:
        """Undiscounted return of each episode, ``[N]``."""
        return (self.rewards * self.mask).sum(1)

    def timesteps(self) -> Tensor:
        """Step index t within its episode, ``[N, T]`` (float)."""
        return torch.arange(self.horizon, dtype=self.rewards.dtype).expand(self.n_episodes, -1)

    def to(self, dtype: torch.dtype) -> Trajectories:
        """A copy with every floating tensor cast to ``dtype`` (e.g. float64 for exact checks)."""
        cast = {f.name: getattr(self, f.name) for f in fields(self)}
        return Trajectories(**{k: v.to(dtype) if v is not None and v.is_floating_point() else v
                               for k, v in cast.items()})

    def cpu(self) -> Trajectories:
        """The batch on the CPU: itself when it is there (a GPU's simulated batch goes to the
        CPU's TRPO step so)."""
        if self.obs.device.type == "cpu":
            return self
        return Trajectories(**{f.name: None if getattr(self, f.name) is None
                               else getattr(self, f.name).cpu() for f in fields(self)})

    def flatten(self) -> dict[str, Tensor]:
        """The valid steps as flat ``[n_steps, ·]`` tensors (e.g. dynamics-model training data)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "mask"}
        return {k: v[self.mask] for k, v in out.items() if v is not None}


def concat(batches: Sequence[Trajectories]) -> Trajectories:
    """Concatenate batches along the episode axis, padding each to the longest horizon."""
    if len(batches) == 0:
        raise ValueError("concat: got no batches")
    T = max(b.horizon for b in batches)

    def pad(x: Tensor | None) -> Tensor | None:
        if x is None:
            return None
        extra = T - x.shape[1]
        return torch.cat([x, x.new_zeros((x.shape[0], extra, *x.shape[2:]))], 1) if extra else x

    has_next = [b.next_obs is not None for b in batches]
    if any(has_next) and not all(has_next):
        raise ValueError("concat: some batches have next_obs and some do not")
    return Trajectories(
        obs=torch.cat([pad(b.obs) for b in batches]),
        actions=torch.cat([pad(b.actions) for b in batches]),
        rewards=torch.cat([pad(b.rewards) for b in batches]),
        mask=torch.cat([pad(b.mask) for b in batches]),
        next_obs=torch.cat([pad(b.next_obs) for b in batches]) if all(has_next) else None,
        prev_actions=torch.cat([pad(b.prev_actions) for b in batches]),
    )


def split_steps(batch: Trajectories, first: int, second: int
                ) -> tuple[Trajectories, Trajectories | None]:
    """The first ``first`` valid steps of ``batch`` in time order (episode after episode), then
    the next ``second``; the rest is dropped. An episode that straddles a boundary is cut there:
    its first piece ends the first part, its second piece (a segment that starts mid-episode, so
    its ``prev_actions`` keep the real a_{t-1}) opens the second part. This is how the original
    code splits each iteration's real data into training and held-out transitions.

    Returns the two parts (the second is None when ``second`` is 0 or no step is left for it).
    """
    if not (isinstance(first, int) and first >= 1 and isinstance(second, int) and second >= 0):
        raise ValueError(f"split_steps: need first >= 1 and second >= 0, got {first}, {second}")
    if batch.n_steps < first:
        raise ValueError(f"split_steps: the batch has {batch.n_steps} steps, fewer than "
                         f"first={first}")
    keys = [f.name for f in fields(batch)
            if f.name != "mask" and getattr(batch, f.name) is not None]
    parts: tuple[list, list] = ([], [])
    offset = 0
    for i, length in enumerate(batch.lengths.tolist()):
        for part, (lo, hi) in enumerate(((0, first), (first, first + second))):
            a, b = max(lo - offset, 0), min(hi - offset, length)
            if a < b:
                parts[part].append({k: getattr(batch, k)[i, a:b] for k in keys})
        offset += length
    train = Trajectories.from_episodes(parts[0])
    return train, (Trajectories.from_episodes(parts[1]) if parts[1] else None)
