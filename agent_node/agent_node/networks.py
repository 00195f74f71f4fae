"""Networks and the small torch utilities the algorithms share.

As in Fujimoto et al. (2018): fully connected ReLU layers (400-300 for TD3 and DDPG), an actor
whose tanh output is scaled to the action bounds, and critics Q(s, a) that take the state and the
action concatenated at the input. PyTorch's default layer initialization, as in their code; the
caller seeds it (see :func:`seeded`), never the global RNG.
"""

from contextlib import contextmanager
from typing import Iterable, Sequence

import numpy as np
import torch
from torch import nn


@contextmanager
def seeded(seed: int):
    """Run a block (e.g. network construction) under its own torch RNG, restoring the global one."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def mlp(sizes: Sequence[int]) -> nn.Sequential:
    """Linear layers of the given sizes with ReLU between them (none after the last)."""
    layers = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        if i:
            layers.append(nn.ReLU())
        layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Deterministic policy pi(s): an MLP with a tanh output scaled to [low, high]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int],
                 low: np.ndarray, high: np.ndarray):
        super().__init__()
        self.net = mlp([obs_dim, *hidden, act_dim])
        low = torch.as_tensor(np.asarray(low, dtype=np.float32))
        high = torch.as_tensor(np.asarray(high, dtype=np.float32))
        # Buffers, so that they follow .to(device) and travel in the state dict.
        self.register_buffer('action_scale', (high - low) / 2)
        self.register_buffer('action_bias', (high + low) / 2)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs)) * self.action_scale + self.action_bias


class NumpyActor:
    """
    An :class:`Actor`'s forward pass for one observation in numpy, on a CPU.

    For one observation, a dozen torch dispatches through ``nn.Module`` calls cost several
    times the arithmetic; numpy on views of the same parameters does not. The views share the
    tensors' memory, so in-place optimizer steps and checkpoint loads (``copy_``) show at once.
    """

    def __init__(self, actor: Actor):
        linears = [m for m in actor.net if isinstance(m, nn.Linear)]
        self.layers = [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in linears]
        self.scale = actor.action_scale.numpy()
        self.bias = actor.action_bias.numpy()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """:param obs: One flat float32 observation. :return: The action, float32."""
        x = obs
        last = len(self.layers) - 1
        for i, (weight, bias) in enumerate(self.layers):
            x = weight @ x + bias
            if i < last:
                np.maximum(x, 0.0, out=x)
        return np.tanh(x) * self.scale + self.bias


class Critic(nn.Module):
    """Action value Q(s, a): an MLP on the concatenated state and action."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int]):
        super().__init__()
        self.net = mlp([obs_dim + act_dim, *hidden, 1])

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, action], dim=-1))


class CriticEnsemble(nn.Module):
    """
    ``n`` critics Q_i(s, a) (as :class:`Critic`) evaluated as one batched network.

    Layer ``l`` of every member is one stacked weight ``weights[l]`` of shape
    ``(n, n_in, n_out)`` and bias ``biases[l]`` of shape ``(n, 1, n_out)``, so the twin critics
    of TD3 take one ``baddbmm`` per layer, forward and backward, instead of one ``addmm`` per
    critic and layer (half the kernel calls and autograd nodes, the same arithmetic). Each
    member is initialized exactly as a :class:`Critic` built in its place would be (same
    layers, same order of random draws), so a seed gives the same networks as before.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int], n: int):
        super().__init__()
        members = [mlp([obs_dim + act_dim, *hidden, 1]) for _ in range(n)]
        linears = [[m for m in member if isinstance(m, nn.Linear)] for member in members]
        with torch.no_grad():
            # nn.Linear keeps (out, in); stacked (in, out) so that x @ W needs no transpose.
            self.weights = nn.ParameterList(
                torch.stack([member[i].weight.t() for member in linears]).contiguous()
                for i in range(len(linears[0])))
            self.biases = nn.ParameterList(
                torch.stack([member[i].bias[None] for member in linears]).contiguous()
                for i in range(len(linears[0])))
        self.n = n

    def __len__(self) -> int:
        return self.n

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """:return: ``(n, batch, 1)``: every member's Q(s, a) on the same batch."""
        x = torch.cat([obs, action], dim=-1)
        x = x.expand(self.n, *x.shape)
        last = len(self.weights) - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(bias, x, weight)
            if i < last:
                x = torch.relu(x)
        return x

    def member(self, obs: torch.Tensor, action: torch.Tensor, index: int = 0) -> torch.Tensor:
        """:return: ``(batch, 1)``: Q_index(s, a) alone (the actor's objective uses Q_1)."""
        x = torch.cat([obs, action], dim=-1)
        last = len(self.weights) - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            x = torch.addmm(bias[index], x, weight[index])
            if i < last:
                x = torch.relu(x)
        return x


class GaussianPolicy(nn.Module):
    """
    REINFORCE's stochastic policy N(mu(s), diag(sigma^2)).

    The mean is an :class:`Actor` (so it stays within the action bounds and the deterministic
    evaluation policy, the mean, is a valid action); the log standard deviation is one learnable
    parameter per action dimension, independent of the state, as in the classic Gaussian
    REINFORCE policies. Samples are not squashed: the environment gets them clipped to the bounds
    while the log-likelihood is of the sample itself.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int],
                 low: np.ndarray, high: np.ndarray, log_std: float = 0.0):
        super().__init__()
        self.mean = Actor(obs_dim, act_dim, hidden, low, high)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std)))

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.mean(obs), self.log_std.exp())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mean(obs)


def make_optimizer(name: str, params: Iterable[torch.nn.Parameter], lr: float,
                   capturable: bool = False):
    """
    :param name: ``'rmsprop'`` (the paper, "to isolate ... without the influence of momentum")
        or ``'adam'`` (Fujimoto et al.); PyTorch's default constants otherwise.
    :param params: The parameters to optimize.
    :param lr: The learning rate.
    :param capturable: Keep the step counts on the parameters' device, so that a CUDA graph
        can capture the step (see :mod:`agent_node.cuda_graphs`).
    """
    # foreach: one multi-tensor kernel per step of the update rule over all parameters, not a
    # Python loop of kernels per parameter; the same arithmetic, element by element.
    if name == 'rmsprop':
        return torch.optim.RMSprop(params, lr=lr, foreach=True, capturable=capturable)
    if name == 'adam':
        return torch.optim.Adam(params, lr=lr, foreach=True, capturable=capturable)
    raise ValueError(f"unknown optimizer {name!r}: 'rmsprop' or 'adam'")


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging: ``target <- (1 - tau) target + tau source``, parameters only."""
    target_params = list(target.parameters())
    torch._foreach_lerp_(target_params, list(source.parameters()), tau)


def resolve_device(name: str) -> torch.device:
    """
    :param name: ``'cpu'``, ``'cuda'`` or ``'cuda:<index>'``.
    :return: The device.
    :raises ValueError: If a CUDA device is asked for and this torch cannot use it.
    """
    device = torch.device(name)
    if device.type == 'cuda':
        if not torch.cuda.is_available():
            raise ValueError(
                f'device {name!r} requested but CUDA is not available (torch {torch.__version__}, '
                f'built for CUDA {torch.version.cuda}); use device=cpu')
        index = device.index or 0
        if index >= torch.cuda.device_count():
            raise ValueError(f'device {name!r} requested but only {torch.cuda.device_count()} '
                             f'CUDA device(s) are visible')
    elif device.type != 'cpu':
        raise ValueError(f"device must be 'cpu' or 'cuda[:<index>]', got {name!r}")
    return device
