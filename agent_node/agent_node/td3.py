"""TD3 (Fujimoto et al. 2018), of which "our DDPG" of the same paper is a configuration.

One gradient step of :meth:`TD3.update`:

1. sample a minibatch (s, a, r, s', not_done) from the replay buffer;
2. target action  a' = clip(pi'(s') + clip(eps, -c, c), low, high), eps ~ N(0, sigma^2)
   (target policy smoothing; sigma and c in action units, as in the paper-era code, or
   fractions of the action half-width with ``noise_scale='scaled'``);
3. target          y = r + gamma * not_done * min_i Q'_i(s', a')   (clipped double Q);
4. critic loss     sum_i MSE(Q_i(s, a), y), one optimizer over all critics;
5. every ``policy_freq``-th update: actor loss -mean Q_1(s, pi(s)), then Polyak-average every
   target network with rate tau.

For speed (the same arithmetic, see ``tests/unit/test_learning_reference.py``): the critics are one
batched :class:`~agent_node.networks.CriticEnsemble` (one ``baddbmm`` per layer for both), the
optimizers step all parameters with multi-tensor kernels, the actor's gradient is taken with
respect to the actor's parameters only (the critic's weight gradients of step 5 were computed
and thrown away before), and no value is read back from the device during an update.

DDPG as configured in :meth:`TD3Config.ddpg`: one critic (so the min is that critic), no
target smoothing (sigma = 0, and no noise is drawn), delay 1 — the DDPG variant Fujimoto et al.
compare against (400-300 networks, lr 1e-3 for both, batch 100, targets updated every step).
"""

import copy
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np
import torch

from . import checkpointing
from .buffer import ReplayBuffer
from .networks import Actor, CriticEnsemble, make_optimizer, NumpyActor, seeded, soft_update


@dataclass(frozen=True)
class TD3Config:
    """TD3's hyperparameters; build with :meth:`td3` or :meth:`ddpg`."""

    discount: float = 0.99
    """gamma."""
    tau: float = 0.005
    """Target network update rate."""
    lr: float = 1e-3
    """Learning rate of the actor and of the critics."""
    optimizer: str = 'rmsprop'
    """``'rmsprop'`` or ``'adam'``."""
    batch_size: int = 100
    """Transitions per update."""
    hidden: Tuple[int, ...] = (400, 300)
    """Hidden widths of the actor and of each critic."""
    expl_noise: float = 0.1
    """Exploration noise std of :meth:`TD3.act` (see :attr:`noise_scale`)."""
    twin_critics: bool = True
    """Two critics and the minimum of their targets (clipped double Q-learning)."""
    policy_noise: float = 0.2
    """Target policy smoothing noise std (see :attr:`noise_scale`); 0 = none."""
    noise_clip: float = 0.5
    """Clip of the smoothing noise (see :attr:`noise_scale`)."""
    noise_scale: str = 'absolute'
    """``'absolute'``: the three noise sizes are in action units, as in the paper-era
    reference (sfujim/TD3, 2018: ``normal(0, 0.1)``, ``normal(0, 0.2).clamp(-0.5, 0.5)``);
    ``'scaled'``: fractions of the action half-width (the later reference, and ours before)."""
    policy_freq: int = 2
    """Critic updates per actor and target update."""
    cuda_graphs: bool = True
    """On a CUDA device, replay each update as a captured CUDA graph (see
    :mod:`agent_node.cuda_graphs`); False: eager kernels. Ignored on a CPU."""
    fused_update: bool = True
    """On a CPU, update without autograd on flat parameter buffers (see
    :mod:`agent_node.fused`; the same arithmetic); False: the autograd update. Ignored on a
    CUDA device."""

    @classmethod
    def td3(cls, **hyperparameters) -> 'TD3Config':
        """TD3 as published: twin critics, target smoothing, policy delay 2 unless given."""
        return cls(**hyperparameters)

    @classmethod
    def ddpg(cls, **hyperparameters) -> 'TD3Config':
        """"Our DDPG" of Fujimoto et al.: one critic, no target smoothing, no delay."""
        return cls(twin_critics=False, policy_noise=0.0, noise_clip=0.0, policy_freq=1,
                   **hyperparameters)


class TD3:
    """
    :param obs_dim: Observation size.
    :param act_dim: Action size.
    :param low: Lower action bounds.
    :param high: Upper action bounds.
    :param config: Hyperparameters.
    :param seed: Seeds the network initialization and the target smoothing noise.
    :param device: Torch device.
    """

    def __init__(self, obs_dim: int, act_dim: int, low: np.ndarray, high: np.ndarray,
                 config: TD3Config, seed: int = 0, device='cpu'):
        self.config = config
        self.device = torch.device(device)
        self.low = np.asarray(low, dtype=np.float32)
        self.high = np.asarray(high, dtype=np.float32)
        n_critics = 2 if config.twin_critics else 1
        with seeded(seed):
            self.actor = Actor(obs_dim, act_dim, config.hidden, low, high).to(self.device)
            self.critics = CriticEnsemble(obs_dim, act_dim, config.hidden,
                                          n_critics).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_targets = copy.deepcopy(self.critics).requires_grad_(False)
        graphs = config.cuda_graphs and self.device.type == 'cuda'
        self.actor_optimizer = make_optimizer(config.optimizer, self.actor.parameters(), config.lr,
                                              capturable=graphs)
        self.critic_optimizer = make_optimizer(config.optimizer, self.critics.parameters(),
                                               config.lr, capturable=graphs)
        # Target smoothing noise is drawn on the device, from the algorithm's own stream.
        self.noise_generator = torch.Generator(self.device).manual_seed(seed + 1)
        # The unit of the noise sizes: 1 (absolute) or the action half-width (scaled).
        half_width = (self.high - self.low) / 2
        self._noise_unit = (half_width if config.noise_scale == 'scaled'
                            else np.ones_like(half_width))
        self.noise_unit = torch.as_tensor(self._noise_unit, device=self.device)
        self.action_low = torch.as_tensor(self.low, device=self.device)
        self.action_high = torch.as_tensor(self.high, device=self.device)
        self._noise_std = config.policy_noise * self.noise_unit
        self._noise_limit = config.noise_clip * self.noise_unit
        self._actor_params = list(self.actor.parameters())
        # Before anything takes views of the parameters: the fused path moves them.
        self._fused = None
        if config.fused_update and self.device.type == 'cpu':
            from .fused import FusedUpdate
            self._fused = FusedUpdate(self)
        #: Gradient steps so far; its phase decides the delayed actor updates.
        self.n_updates = 0
        # One observation: numpy on views of the actor's weights, a fraction of torch's dispatch.
        self._numpy_actor = NumpyActor(self.actor) if self.device.type == 'cpu' else None
        self._graphed = None
        if graphs:
            from .cuda_graphs import GraphedUpdate
            self._graphed = GraphedUpdate(self)

    # --- acting --------------------------------------------------------------------------

    @torch.no_grad()
    def act(self, obs, explore: bool, rng: np.random.Generator) -> np.ndarray:
        """
        :param obs: One observation.
        :param explore: Add Gaussian exploration noise (training); False = the deterministic
            policy (evaluation).
        :param rng: The caller's generator for the exploration noise.
        :return: An action within the bounds.
        """
        if self._numpy_actor is not None:
            action = self._numpy_actor(np.asarray(obs, dtype=np.float32).ravel())
        else:
            obs = torch.as_tensor(np.ravel(obs), dtype=torch.float32, device=self.device)
            action = self.actor(obs.unsqueeze(0))[0].cpu().numpy()
        if explore:
            scale = self.config.expl_noise * self._noise_unit
            action = np.clip(action + rng.normal(0.0, scale), self.low, self.high)
        return action.astype(np.float32)

    # --- learning ------------------------------------------------------------------------

    @torch.no_grad()
    def target_q(self, next_obs: torch.Tensor, rewards: torch.Tensor,
                 not_done: torch.Tensor, noise: Optional[torch.Tensor] = None) -> torch.Tensor:
        """
        The TD target y = r + gamma * not_done * min_i Q'_i(s', a') (see the module doc).

        :param noise: Standard normal draws for the smoothing noise, one per target action;
            None draws them from :attr:`noise_generator` (a CUDA graph passes them in).
        """
        next_actions = self.actor_target(next_obs)
        if self.config.policy_noise > 0:
            if noise is None:
                noise = torch.randn(next_actions.shape, generator=self.noise_generator,
                                    device=self.device)
            noise = noise * self._noise_std
            noise = noise.clamp(-self._noise_limit, self._noise_limit)
            next_actions = (next_actions + noise).clamp(self.action_low, self.action_high)
        next_q = self.critic_targets(next_obs, next_actions).amin(0)
        return rewards + self.config.discount * not_done * next_q

    def update(self, buffer: ReplayBuffer) -> Dict[str, torch.Tensor]:
        """
        One gradient step (critics; and actor and targets every ``policy_freq`` steps).

        :param buffer: Where the minibatch comes from.
        :return: ``critic_loss`` and, on delayed steps, ``actor_loss``, as detached 0-dim
            tensors (no device synchronization unless the caller reads them).
        """
        if self._graphed is not None:
            return self._graphed.update(buffer)
        if self._fused is not None:
            return self._fused.update(buffer)
        batch = buffer.sample(self.config.batch_size)
        self.n_updates += 1
        y = self.target_q(batch.next_obs, batch.rewards, batch.not_done)
        metrics = {'critic_loss': self.critic_step(batch.obs, batch.actions, y)}
        if self.n_updates % self.config.policy_freq == 0:
            metrics['actor_loss'] = self.actor_step(batch.obs)
            self.update_targets()
        return metrics

    def critic_step(self, obs: torch.Tensor, actions: torch.Tensor,
                    y: torch.Tensor) -> torch.Tensor:
        """One optimizer step on sum_i MSE(Q_i(s, a), y); :return: the loss, detached."""
        q = self.critics(obs, actions)  # (n_critics, batch, 1)
        # Each critic's mean squared error, summed over critics (as sum_i F.mse_loss).
        critic_loss = (q - y).square().mean(dim=(1, 2)).sum()
        self.critic_optimizer.zero_grad()
        critic_loss.backward()
        self.critic_optimizer.step()
        return critic_loss.detach()

    def actor_step(self, obs: torch.Tensor) -> torch.Tensor:
        """One optimizer step on -mean Q_1(s, pi(s)); :return: the loss, detached."""
        actor_loss = -self.critics.member(obs, self.actor(obs), 0).mean()
        # Gradients for the actor's parameters only: the critic's are not wanted here.
        grads = torch.autograd.grad(actor_loss, self._actor_params)
        for param, grad in zip(self._actor_params, grads):
            param.grad = grad
        self.actor_optimizer.step()
        return actor_loss.detach()

    @torch.no_grad()
    def update_targets(self) -> None:
        """Polyak-average every target network towards its online network with rate tau."""
        soft_update(self.actor_target, self.actor, self.config.tau)
        soft_update(self.critic_targets, self.critics, self.config.tau)

    # --- checkpoints ---------------------------------------------------------------------

    def _state(self):
        modules = {'actor': self.actor, 'actor_target': self.actor_target,
                   'critics': self.critics, 'critic_targets': self.critic_targets}
        optimizers = {'actor_optimizer': self.actor_optimizer,
                      'critic_optimizer': self.critic_optimizer}
        return modules, optimizers

    def state_tensors(self) -> checkpointing.Tensors:
        """:return: Every state dict (networks, targets, optimizers) and the update count."""
        modules, optimizers = self._state()
        return checkpointing.state_tensors(modules, optimizers, {'td3/n_updates': self.n_updates})

    def set_lr(self, lr: float) -> None:
        """Set the learning rate of both optimizers (a backoff after a revert)."""
        for optimizer in (self.actor_optimizer, self.critic_optimizer):
            for group in optimizer.param_groups:
                group['lr'] = float(lr)
        if self._graphed is not None:  # a captured step holds the lr it was captured with
            self._graphed.reset()

    def load_state_tensors(self, tensors) -> None:
        """Restore what :meth:`state_tensors` returned, bitwise."""
        modules, optimizers = self._state()
        counters = checkpointing.load_state_tensors(tensors, modules, optimizers,
                                                    ('td3/n_updates',))
        self.n_updates = counters['td3/n_updates']
        if self._graphed is not None:  # the optimizers' state tensors are new ones
            self._graphed.reset()
        if self._fused is not None:
            self._fused.reset()
