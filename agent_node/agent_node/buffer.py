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

from typing import NamedTuple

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
    """

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, rng: np.random.Generator,
                 device='cpu'):
        if capacity < 1:
            raise ValueError(f'replay capacity must be >= 1, got {capacity}')
        self.capacity = int(capacity)
        self.rng = rng
        self.device = torch.device(device)
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.actions = np.zeros((capacity, act_dim), dtype=np.float32)
        self.rewards = np.zeros((capacity, 1), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.not_done = np.zeros((capacity, 1), dtype=np.float32)
        self.pos = 0    #: where the next transition goes
        self.size = 0   #: transitions stored (<= capacity)

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward: float, next_obs, terminated: bool) -> None:
        """Store one transition; ``terminated`` only, a truncation is not an end of the future."""
        i = self.pos
        self.obs[i] = np.ravel(obs)
        self.actions[i] = np.ravel(action)
        self.rewards[i] = reward
        self.next_obs[i] = np.ravel(next_obs)
        self.not_done[i] = 0.0 if terminated else 1.0
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> ReplayBatch:
        """
        :param batch_size: Transitions to draw, uniformly with replacement.
        :raises ValueError: If the buffer is empty.
        """
        if self.size == 0:
            raise ValueError('cannot sample from an empty replay buffer')
        idx = self.rng.integers(0, self.size, size=batch_size)
        return ReplayBatch(*(torch.from_numpy(a[idx]).to(self.device) for a in (
            self.obs, self.actions, self.rewards, self.next_obs, self.not_done)))
