"""The interface the training loop drives, and the factory that builds a learner from a config.

Two implementations: :class:`OffPolicyLearner` (TD3 or DDPG with its replay buffer) and
:class:`agent_node.reinforce.Reinforce`. The loop never looks inside either; a checkpoint is
whatever :meth:`Learner.state_tensors` returns.
"""

from typing import Dict, Optional, Protocol

import gymnasium as gym
import numpy as np
import torch

from .buffer import ReplayBuffer
from .checkpointing import Tensors
from .config import TrainerConfig
from .networks import resolve_device
from .reinforce import Reinforce, ReinforceConfig
from .td3 import TD3, TD3Config


class Learner(Protocol):
    """What the training loop needs of a learning algorithm."""

    #: ``'td3'``, ``'ddpg'`` or ``'reinforce'`` (the checkpoint's ``algorithm``).
    algorithm: str
    #: Training steps of uniformly random actions before the policy acts and updates begin.
    start_steps: int
    #: Whether the loop owes it one :meth:`update` per environment step (off-policy).
    learns_per_step: bool

    def act(self, obs, explore: bool) -> np.ndarray:
        """An action for ``obs``: exploring (training, ``eval_actions='explore'``) or the
        policy's own, noise-free (``eval_actions='deterministic'``)."""

    def observe(self, obs, action, reward: float, next_obs, terminated: bool,
                truncated: bool) -> None:
        """One transition; ``action`` is what :meth:`act` returned (or the random warm-up one)."""

    def update(self, n: int) -> Dict[str, torch.Tensor]:
        """``n`` gradient steps (off-policy); REINFORCE ignores it."""

    def end_episode(self, train: bool) -> Dict[str, torch.Tensor]:
        """The episode just ended (REINFORCE learns here after a training episode)."""

    def end_evaluation(self) -> Dict[str, torch.Tensor]:
        """An evaluation phase just ended (REINFORCE may learn from its episodes here)."""

    @property
    def n_updates(self) -> int:
        """Gradient steps made so far (restored by a revert)."""

    def state_tensors(self) -> Tensors:
        """Every state dict of the learning state (networks, targets, optimizers), as copies."""

    def load_state_tensors(self, tensors: Tensors) -> None:
        """Restore :meth:`state_tensors` bitwise."""

    def set_lr(self, lr: float) -> None:
        """Set every optimizer's learning rate (``revert_lr_factor``)."""


class OffPolicyLearner:
    """
    TD3 or DDPG with its replay buffer, as a :class:`Learner`.

    :param algorithm: The algorithm's name.
    :param agent: The TD3 instance (DDPG is a configured TD3).
    :param buffer: Every transition goes there, evaluation ones included.
    :param rng: The exploration noise's generator.
    :param start_steps: Random warm-up steps.
    """

    def __init__(self, algorithm: str, agent: TD3, buffer: ReplayBuffer,
                 rng: np.random.Generator, start_steps: int):
        self.algorithm = algorithm
        self.agent = agent
        self.buffer = buffer
        self.rng = rng
        self.start_steps = start_steps
        self.learns_per_step = True

    def act(self, obs, explore: bool) -> np.ndarray:
        return self.agent.act(obs, explore=explore, rng=self.rng)

    def observe(self, obs, action, reward, next_obs, terminated, truncated) -> None:
        self.buffer.add(obs, action, reward, next_obs, terminated)

    def update(self, n: int) -> Dict[str, torch.Tensor]:
        metrics = {}
        for _ in range(n):
            metrics = self.agent.update(self.buffer)
        return metrics

    def end_episode(self, train: bool) -> Dict[str, torch.Tensor]:
        return {}

    def end_evaluation(self) -> Dict[str, torch.Tensor]:
        return {}  # the evaluation transitions are already in the replay buffer

    @property
    def n_updates(self) -> int:
        return self.agent.n_updates

    def state_tensors(self) -> Tensors:
        return self.agent.state_tensors()

    def load_state_tensors(self, tensors: Tensors) -> None:
        self.agent.load_state_tensors(tensors)

    def set_lr(self, lr: float) -> None:
        self.agent.set_lr(lr)


def _box_dims(obs_space: gym.Space, act_space: gym.Space):
    if not isinstance(act_space, gym.spaces.Box):
        raise ValueError(f'continuous control only: the action space must be a Box, '
                         f'got {act_space}')
    if not np.all(np.isfinite(act_space.low)) or not np.all(np.isfinite(act_space.high)):
        raise ValueError(f'the action space must be bounded, got {act_space}')
    if not isinstance(obs_space, gym.spaces.Box):
        raise ValueError(f'the observation space must be a Box, got {obs_space}')
    return int(np.prod(obs_space.shape)), int(np.prod(act_space.shape))


def make_learner(config: TrainerConfig, obs_space: gym.Space, act_space: gym.Space,
                 device: Optional[torch.device] = None) -> Learner:
    """
    Build the configured learner, seeded from ``config.seed`` alone.

    :param config: The config in force (sentinels are resolved here if they are not yet).
    :param obs_space: The environment's observation space (a Box).
    :param act_space: Its action space (a bounded Box).
    :param device: Defaults to ``config.device``, checked by :func:`resolve_device`.
    """
    config = config.resolved()
    device = device if device is not None else resolve_device(config.device)
    obs_dim, act_dim = _box_dims(obs_space, act_space)
    low, high = act_space.low.ravel(), act_space.high.ravel()
    # Independent streams, so that e.g. a larger batch does not shift the exploration noise.
    init_seq, explore_seq, replay_seq = np.random.SeedSequence(config.seed).spawn(3)
    torch_seed = int(init_seq.generate_state(1)[0])

    if config.algo == 'reinforce':
        return Reinforce(obs_dim, act_dim, low, high, ReinforceConfig(
            discount=config.discount, lr=config.lr, optimizer=config.optimizer,
            hidden=config.reinforce_hidden, log_std=config.reinforce_log_std,
            learn_from_eval=config.learn_from_eval and config.eval_actions == 'explore'),
            seed=torch_seed, device=device)

    common = dict(discount=config.discount, tau=config.tau, lr=config.lr,
                  optimizer=config.optimizer, batch_size=config.batch_size, hidden=config.hidden,
                  expl_noise=config.expl_noise, noise_scale=config.noise_scale,
                  fused_update=config.fused_update)
    if config.algo == 'td3':
        td3_config = TD3Config.td3(policy_noise=config.policy_noise, noise_clip=config.noise_clip,
                                   policy_freq=config.policy_freq, **common)
    elif config.algo == 'ddpg':
        td3_config = TD3Config.ddpg(**common)
    else:
        raise ValueError(f'unknown algorithm {config.algo!r}')
    agent = TD3(obs_dim, act_dim, low, high, td3_config, seed=torch_seed, device=device)
    buffer = ReplayBuffer(obs_dim, act_dim, config.buffer_size,
                          np.random.default_rng(replay_seq), device=device)
    return OffPolicyLearner(config.algo, agent, buffer, np.random.default_rng(explore_seq),
                            config.start_steps)
