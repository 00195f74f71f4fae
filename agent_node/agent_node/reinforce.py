"""Baseline-free REINFORCE (Williams 1992) with a Gaussian policy.

The paper's threshold-sensitivity learner, "known to have high variance": on InvertedPendulum,
32-32 hidden units, discount 0.95. After each *training* episode, one gradient step on

    loss = - sum_t G_t * log pi(a_t | s_t),    G_t = sum_{k >= t} gamma^(k - t) r_k,

the discounted returns-to-go of that episode, with no baseline and no normalization (the
estimator itself; the gamma^t weighting of the exact discounted gradient is left out, as is
common practice). A truncated episode has no critic to bootstrap from, so its returns-to-go
are of the observed rewards.

Evaluation episodes sample from the frozen policy (the paper's Algorithm 1 evaluates with the
training action selection), so they are on-policy samples of the policy that was just
checkpointed. With ``learn_from_eval`` they are kept and, when the phase ends
(:meth:`Reinforce.end_evaluation`), learned from: one gradient step per evaluation episode,
in the order played, exactly the step a training episode would have made. The first step is
on-policy; each later one is on data of the policy one step older (RMSProp moves each
parameter by about ``lr`` per step, so M = 20 steps drift by about 20 lr). Noise-free (mean
action) evaluation episodes are never learned from: they are not samples of the policy.

This class implements :class:`agent_node.learner.Learner` directly.
"""

from dataclasses import dataclass
from typing import Dict, List, Tuple

import numpy as np
import torch

from . import checkpointing
from .networks import GaussianPolicy, make_optimizer, NumpyActor, seeded


@dataclass(frozen=True)
class ReinforceConfig:
    """REINFORCE's hyperparameters."""

    discount: float = 0.95
    """gamma of the returns-to-go (the paper: 0.95)."""
    lr: float = 1e-3
    """Learning rate."""
    optimizer: str = 'rmsprop'
    """``'rmsprop'`` or ``'adam'``."""
    hidden: Tuple[int, ...] = (32, 32)
    """Hidden widths of the policy mean."""
    log_std: float = 0.0
    """Initial log standard deviation (learned)."""
    learn_from_eval: bool = True
    """Learn from (sampled) evaluation episodes when their phase ends."""


def returns_to_go(rewards, discount: float) -> np.ndarray:
    """
    :param rewards: One episode's rewards r_0 .. r_{T-1}.
    :param discount: gamma.
    :return: G_t = r_t + gamma G_{t+1}, G_T = 0, as float64.
    """
    returns = np.zeros(len(rewards), dtype=np.float64)
    running = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        running = rewards[t] + discount * running
        returns[t] = running
    return returns


class Reinforce:
    """
    :param obs_dim: Observation size.
    :param act_dim: Action size.
    :param low: Lower action bounds.
    :param high: Upper action bounds.
    :param config: Hyperparameters.
    :param seed: Seeds the policy initialization and the action sampling.
    :param device: Torch device.
    """

    algorithm = 'reinforce'
    #: On-policy: a random warm-up would not be samples of its own policy.
    start_steps = 0
    #: Learns once per training episode, in :meth:`end_episode`.
    learns_per_step = False

    def __init__(self, obs_dim: int, act_dim: int, low: np.ndarray, high: np.ndarray,
                 config: ReinforceConfig, seed: int = 0, device='cpu'):
        self.config = config
        self.device = torch.device(device)
        with seeded(seed):
            self.policy = GaussianPolicy(obs_dim, act_dim, config.hidden, low, high,
                                         config.log_std).to(self.device)
        self.optimizer = make_optimizer(config.optimizer, self.policy.parameters(), config.lr)
        self.generator = torch.Generator(self.device).manual_seed(seed + 1)
        self._act_dim = int(act_dim)
        # On a CPU, act() runs the mean in numpy views of the parameters (half of REINFORCE's
        # time per step went to torch dispatch for one observation through a 32-32 MLP).
        self._numpy_mean = NumpyActor(self.policy.mean) if self.device.type == 'cpu' else None
        self._log_std = (self.policy.log_std.detach().numpy() if self._numpy_mean is not None
                         else None)
        self.n_updates = 0
        self._obs: List[np.ndarray] = []
        self._actions: List[np.ndarray] = []
        self._rewards: List[float] = []
        #: Evaluation episodes kept for :meth:`end_evaluation`: (obs, actions, rewards).
        self._eval_episodes: List[Tuple[List, List, List]] = []

    def act(self, obs, explore: bool) -> np.ndarray:
        """
        :return: A sample if ``explore`` (training), else the mean action (not clipped: the
            loop clips what the environment gets; :meth:`observe` wants the sample back).
        """
        obs = np.asarray(obs, dtype=np.float32).ravel()
        if self._numpy_mean is not None:
            mean = self._numpy_mean(obs)
            std = np.exp(self._log_std)
        else:
            with torch.no_grad():
                mean = self.policy.mean(torch.as_tensor(obs, device=self.device)[None])[0]
                mean = mean.cpu().numpy()
                std = self.policy.log_std.exp().cpu().numpy()
        if not explore:
            return mean
        return mean + std * self._noise()

    def _noise(self) -> np.ndarray:
        """The next standard normal draw of the action noise, from the policy's generator."""
        return torch.randn(self._act_dim, generator=self.generator, device=self.device).numpy(
            force=True)

    def observe(self, obs, action, reward, next_obs, terminated, truncated) -> None:
        self._obs.append(np.array(obs, dtype=np.float32).ravel())
        self._actions.append(np.array(action, dtype=np.float32).ravel())
        self._rewards.append(float(reward))

    def update(self, n: int) -> Dict[str, torch.Tensor]:
        """On-policy: no per-step updates; learning happens in :meth:`end_episode`."""
        return {}

    def end_episode(self, train: bool) -> Dict[str, torch.Tensor]:
        """
        After a training episode, one policy-gradient step on it; an evaluation episode is
        kept for :meth:`end_evaluation` when ``learn_from_eval``.
        """
        metrics = {}
        episode = (self._obs, self._actions, self._rewards)
        if train and self._rewards:
            metrics = self._learn(*episode)
        elif not train and self._rewards and self.config.learn_from_eval:
            self._eval_episodes.append(episode)
        self._obs, self._actions, self._rewards = [], [], []
        return metrics

    def end_evaluation(self) -> Dict[str, torch.Tensor]:
        """After an evaluation phase: one gradient step per kept episode, in order."""
        metrics = {}
        episodes, self._eval_episodes = self._eval_episodes, []
        for episode in episodes:
            metrics = self._learn(*episode)
        return metrics

    def _learn(self, obs, actions, rewards) -> Dict[str, torch.Tensor]:
        obs = torch.as_tensor(np.stack(obs), device=self.device)
        actions = torch.as_tensor(np.stack(actions), device=self.device)
        returns = torch.as_tensor(returns_to_go(rewards, self.config.discount),
                                  dtype=torch.float32, device=self.device)
        log_prob = self.policy.distribution(obs).log_prob(actions).sum(-1)
        loss = -(returns * log_prob).sum()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        self.n_updates += 1
        return {'policy_loss': loss.detach()}

    def state_tensors(self) -> checkpointing.Tensors:
        return checkpointing.state_tensors({'policy': self.policy}, {'optimizer': self.optimizer},
                                           {'reinforce/n_updates': self.n_updates})

    def set_lr(self, lr: float) -> None:
        """Set the optimizer's learning rate (a backoff after a revert)."""
        for group in self.optimizer.param_groups:
            group['lr'] = float(lr)

    def load_state_tensors(self, tensors) -> None:
        counters = checkpointing.load_state_tensors(
            tensors, {'policy': self.policy}, {'optimizer': self.optimizer},
            ('reinforce/n_updates',))
        self.n_updates = counters['reinforce/n_updates']
