"""The replay buffer of the off-policy learners.

A circular store of transitions (the oldest overwritten first), sampled uniformly with
replacement as in Fujimoto et al. (2018). Gymnasium 1.x distinguishes an episode that
*terminated* (a terminal state: no future reward, so no bootstrapping) from one that was
*truncated* (e.g. a time limit: the state has a future), so the buffer stores only
``terminated``: its batches carry ``not_done = 1 - terminated`` and a truncated transition
bootstraps like any other.

The buffer is not part of a checkpoint: a Ctrl-Z revert restores the learning state and keeps
the experience.
"""

from typing import NamedTuple, Optional

import numpy as np
import torch


class ReplayBatch(NamedTuple):
    """A minibatch of transitions, as float32 tensors on the learner's device."""

    obs: torch.Tensor       #: (batch, obs_dim)
    actions: torch.Tensor   #: (batch, act_dim)
    rewards: torch.Tensor   #: (batch, 1)
    next_obs: torch.Tensor  #: (batch, obs_dim)
    not_done: torch.Tensor  #: (batch, 1): 0 where the episode terminated, else 1


class ReplayBuffer:
    """
    :param obs_dim: Observation size (observations are flattened).
    :param act_dim: Action size.
    :param capacity: Transitions kept; older ones are overwritten.
    :param rng: The buffer's own generator, used for sampling only.
    :param device: Where sampled batches go.
    :param device_sampling: Keep a copy of the store on ``device`` and draw minibatches there
        (default: on a GPU): one host-to-device copy of each transition as it is added, none
        per update; the indices come from a ``torch.Generator`` seeded from ``rng``, so the
        draws are uniform as on a CPU but another stream.

    One preallocated float32 row per transition, ``[obs, action, reward, next_obs, not_done]``,
    so a minibatch is one gather of rows (and, on a GPU, one host-to-device copy) whose
    columns are the batch's tensors, as views. ``obs``, ``actions``, ``rewards``, ``next_obs``
    and ``not_done`` are numpy views of those columns.
    """

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, rng: np.random.Generator,
                 device='cpu', device_sampling: Optional[bool] = None):
        if capacity < 1:
            raise ValueError(f'replay capacity must be >= 1, got {capacity}')
        self.capacity = int(capacity)
        self.rng = rng
        self.device = torch.device(device)
        o, a = int(obs_dim), int(act_dim)
        # Column offsets of each field within a row.
        self._cols = (0, o, o + a, o + a + 1, 2 * o + a + 1, 2 * o + a + 2)
        # np.zeros maps pages lazily: a 1e6-transition buffer costs memory only as it fills.
        self.storage = np.zeros((self.capacity, self._cols[-1]), dtype=np.float32)
        self._storage_t = torch.from_numpy(self.storage)  # the same memory, for index_select
        names = ('obs', 'actions', 'rewards', 'next_obs', 'not_done')
        for name, begin, end in zip(names, self._cols[:-1], self._cols[1:]):
            setattr(self, name, self.storage[:, begin:end])
        self.pos = 0    #: where the next transition goes
        self.size = 0   #: transitions stored (<= capacity)
        self.device_sampling = (self.device.type != 'cpu' if device_sampling is None
                                else bool(device_sampling))
        if self.device_sampling:
            self._device_storage = (self._storage_t if self.device.type == 'cpu' else
                                    torch.zeros(self.storage.shape, device=self.device))
            self.generator = torch.Generator(self.device).manual_seed(
                int(rng.integers(2 ** 62)))

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward: float, next_obs, terminated: bool) -> None:
        """Store one transition; ``terminated`` only, a truncation is not an end of the future."""
        row = self.storage[self.pos]
        c = self._cols
        row[c[0]:c[1]] = np.ravel(obs)
        row[c[1]:c[2]] = np.ravel(action)
        row[c[2]] = reward
        row[c[3]:c[4]] = np.ravel(next_obs)
        row[c[4]] = 0.0 if terminated else 1.0
        if self.device_sampling and self.device.type != 'cpu':
            self._device_storage[self.pos].copy_(torch.from_numpy(row))
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> ReplayBatch:
        """
        :param batch_size: Transitions to draw, uniformly with replacement.
        :raises ValueError: If the buffer is empty.
        """
        if self.size == 0:
            raise ValueError('cannot sample from an empty replay buffer')
        if self.device_sampling:
            idx = torch.empty(batch_size, dtype=torch.long, device=self.device)
            return self.gather(self.draw_indices(idx))
        idx = torch.from_numpy(self.rng.integers(0, self.size, size=batch_size))
        rows = torch.index_select(self._storage_t, 0, idx)
        if self.device.type != 'cpu':
            rows = rows.to(self.device, non_blocking=False)
        c = self._cols
        return ReplayBatch(*(rows[:, begin:end] for begin, end in zip(c[:-1], c[1:])))

    # --- on the device (device_sampling), in two halves so that a CUDA graph can hold the second

    def draw_indices(self, out: torch.Tensor) -> torch.Tensor:
        """Fill ``out`` (int64, on the device) with uniform indices of stored transitions."""
        if self.size == 0:
            raise ValueError('cannot sample from an empty replay buffer')
        return torch.randint(0, self.size, out.shape, generator=self.generator,
                             device=self.device, out=out)

    def gather(self, idx: torch.Tensor) -> ReplayBatch:
        """:return: The transitions at ``idx`` (from :meth:`draw_indices`), on the device."""
        rows = torch.index_select(self._device_storage, 0, idx)
        c = self._cols
        return ReplayBatch(*(rows[:, begin:end] for begin, end in zip(c[:-1], c[1:])))
