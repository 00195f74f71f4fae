"""TD3's update on a CPU without autograd: the ``fused_update`` fast path.

At 400-300 and batch 100 on one thread, the matrix products of one update take about 2 ms; the
autograd path spent as much again around them (graph nodes, per-parameter optimizer kernels,
and a slow path of ``torch.sqrt`` for exact zeros, which RMSProp's ``square_avg`` holds for
every weight of a ReLU unit that was never active). Here every network keeps its parameters in
one contiguous buffer (the modules' parameters become views of it, so state dicts, checkpoints
and :class:`~agent_node.networks.NumpyActor` see the same memory), the backward passes are
written out by hand (``addmm``/``baddbmm`` forward, ``mm``/``bmm`` backward straight into a
flat gradient buffer, ReLU masks from the activations), and an optimizer step or a soft target
update is a handful of vector operations over one buffer.

It is the same arithmetic as :meth:`agent_node.td3.TD3.update` (same minibatches, same noise
draws, same formulas; sums may round in another order): ``tests/unit/test_learning_fused.py``
compares gradients with autograd in float64 and steps with the autograd path in float32, and
``tests/unit/test_learning_reference.py`` holds both paths to the recorded reference. The
optimizers' state stays in the ``torch.optim`` objects, as views of the flat buffers, so
checkpoints are the same whichever path wrote them.
"""

from typing import Dict, List, Tuple

import numpy as np
import torch
from torch import nn

_threshold_backward = torch.ops.aten.threshold_backward
_tanh_backward = torch.ops.aten.tanh_backward


def flatten_parameters(module: nn.Module) -> torch.Tensor:
    """
    Move ``module``'s parameters into one contiguous buffer, in ``parameters()`` order.

    :return: The buffer; each parameter's ``data`` is now a view of it.
    """
    params = list(module.parameters())
    flat = torch.empty(sum(p.numel() for p in params), dtype=params[0].dtype,
                       device=params[0].device)
    offset = 0
    for param in params:
        view = flat[offset:offset + param.numel()].view_as(param)
        view.copy_(param.detach())
        param.data = view
        offset += param.numel()
    return flat


def views_like(flat: torch.Tensor, params: List[torch.Tensor]) -> List[torch.Tensor]:
    """:return: Views of ``flat`` shaped as ``params``, laid out as :func:`flatten_parameters`."""
    views, offset = [], 0
    for param in params:
        views.append(flat[offset:offset + param.numel()].view_as(param))
        offset += param.numel()
    return views


def _sqrt(source: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    # numpy's sqrt: the same correctly rounded IEEE result, without torch's slow path for zeros.
    np.sqrt(source.numpy(), out=out.numpy())
    return out


class FlatOptimizer:
    """
    ``torch.optim.RMSprop`` or ``Adam`` (default constants, as :func:`make_optimizer` builds
    them) stepped over one flat parameter buffer and one flat gradient buffer.

    The per-parameter state (``step``, ``square_avg`` or ``exp_avg``/``exp_avg_sq``) stays in
    ``optimizer.state``, as views of flat buffers held here; :meth:`link` re-points it after a
    ``load_state_dict`` replaced those tensors. As torch does, state appears at the first step.

    :param optimizer: The optimizer whose update rule and state this applies.
    :param flat: The flat parameter buffer of the optimizer's parameters.
    :param grad: The flat gradient buffer.
    """

    def __init__(self, optimizer: torch.optim.Optimizer, flat: torch.Tensor, grad: torch.Tensor):
        self.optimizer = optimizer
        self.flat = flat
        self.grad = grad
        self.params = [p for group in optimizer.param_groups for p in group['params']]
        self.adam = isinstance(optimizer, torch.optim.Adam)
        self.keys = ('exp_avg', 'exp_avg_sq') if self.adam else ('square_avg',)
        self.buffers = {key: torch.zeros_like(flat) for key in self.keys}
        self.denom = torch.empty_like(flat)
        self.steps: List[torch.Tensor] = []
        self.link()

    def link(self) -> None:
        """Take the optimizer's state (if any) into the flat buffers and leave views there."""
        state = self.optimizer.state
        if not all(p in state and state[p] for p in self.params):
            for buffer in self.buffers.values():
                buffer.zero_()
            self.steps = []  # created at the first step, as torch does
            return
        for key, buffer in self.buffers.items():
            for param, view in zip(self.params, views_like(buffer, self.params)):
                view.copy_(state[param][key])
                state[param][key] = view
        self.steps = [state[p]['step'] for p in self.params]

    def _create_state(self) -> None:
        state = self.optimizer.state
        for param in self.params:
            state[param]['step'] = torch.tensor(0.0)
        for key, buffer in self.buffers.items():
            for param, view in zip(self.params, views_like(buffer, self.params)):
                state[param][key] = view
        self.steps = [state[p]['step'] for p in self.params]

    @torch.no_grad()
    def step(self) -> None:
        """One step of the update rule with the gradient in :attr:`grad`."""
        if not self.steps:
            self._create_state()
        group = self.optimizer.param_groups[0]
        lr, eps, grad, denom = group['lr'], group['eps'], self.grad, self.denom
        torch._foreach_add_(self.steps, 1.0)
        if not self.adam:
            alpha = group['alpha']
            square_avg = self.buffers['square_avg']
            square_avg.mul_(alpha).addcmul_(grad, grad, value=1 - alpha)
            _sqrt(square_avg, denom).add_(eps)
            self.flat.addcdiv_(grad, denom, value=-lr)
            return
        beta1, beta2 = group['betas']
        exp_avg, exp_avg_sq = self.buffers['exp_avg'], self.buffers['exp_avg_sq']
        exp_avg.lerp_(grad, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        step = float(self.steps[0])
        bias_correction1 = 1 - beta1 ** step
        bias_correction2 = 1 - beta2 ** step
        _sqrt(exp_avg_sq, denom).div_(bias_correction2 ** 0.5).add_(eps)
        self.flat.addcdiv_(exp_avg, denom, value=(lr / bias_correction1) * -1)


class FlatActor:
    """Forward and backward of an :class:`~agent_node.networks.Actor` on flat buffers."""

    def __init__(self, actor: nn.Module):
        self.flat = flatten_parameters(actor)
        self.grad = torch.zeros_like(self.flat)
        linears = [m for m in actor.net if isinstance(m, nn.Linear)]
        self.layers = [(m.weight, m.bias) for m in linears]
        params = list(actor.parameters())
        grads = dict(zip(map(id, params), views_like(self.grad, params)))
        self.grads = [(grads[id(w)], grads[id(b)]) for w, b in self.layers]
        self.scale, self.bias = actor.action_scale, actor.action_bias

    def forward(self, obs: torch.Tensor) -> Tuple[torch.Tensor, List[torch.Tensor]]:
        """:return: The actions and what :meth:`backward` needs (inputs of each layer, tanh)."""
        x, saved = obs, []
        last = len(self.layers) - 1
        for i, (weight, bias) in enumerate(self.layers):
            saved.append(x)
            x = torch.addmm(bias, x, weight.t())
            if i < last:
                x.relu_()
        x = torch.tanh(x)
        saved.append(x)
        return x * self.scale + self.bias, saved

    def backward(self, grad_action: torch.Tensor, saved: List[torch.Tensor]) -> None:
        """Write d loss / d parameters into :attr:`grad`, given d loss / d action."""
        grad = _tanh_backward(grad_action * self.scale, saved[-1])
        for i in range(len(self.layers) - 1, -1, -1):
            weight_grad, bias_grad = self.grads[i]
            torch.mm(grad.t(), saved[i], out=weight_grad)
            torch.sum(grad, 0, out=bias_grad)
            if i:
                grad = _threshold_backward(torch.mm(grad, self.layers[i][0]), saved[i], 0)


class FlatCritics:
    """Forward and backward of a :class:`~agent_node.networks.CriticEnsemble` on flat buffers."""

    def __init__(self, critics: nn.Module):
        self.flat = flatten_parameters(critics)
        self.grad = torch.zeros_like(self.flat)
        self.layers = list(zip(critics.weights, critics.biases))
        params = list(critics.parameters())
        grads = dict(zip(map(id, params), views_like(self.grad, params)))
        self.grads = [(grads[id(w)], grads[id(b)]) for w, b in self.layers]
        self.n = len(critics)

    def forward(self, obs: torch.Tensor, action: torch.Tensor):
        """:return: ``(n, batch, 1)`` values and the inputs of each layer, for :meth:`backward`."""
        x = torch.cat([obs, action], dim=-1)
        x = x.expand(self.n, *x.shape)
        saved = []
        last = len(self.layers) - 1
        for i, (weight, bias) in enumerate(self.layers):
            saved.append(x)
            x = torch.baddbmm(bias, x, weight)
            if i < last:
                x.relu_()
        return x, saved

    def backward(self, grad_q: torch.Tensor, saved: List[torch.Tensor]) -> None:
        """Write d loss / d parameters into :attr:`grad`, given d loss / d values."""
        grad = grad_q
        for i in range(len(self.layers) - 1, -1, -1):
            weight_grad, bias_grad = self.grads[i]
            torch.bmm(saved[i].transpose(1, 2), grad, out=weight_grad)
            torch.sum(grad, 1, keepdim=True, out=bias_grad)
            if i:
                grad = _threshold_backward(
                    torch.bmm(grad, self.layers[i][0].transpose(1, 2)), saved[i], 0)

    def member_forward(self, obs: torch.Tensor, action: torch.Tensor, index: int = 0):
        """:return: ``(batch, 1)``: Q_index(s, a), and the layers' inputs."""
        x = torch.cat([obs, action], dim=-1)
        saved = []
        last = len(self.layers) - 1
        for i, (weight, bias) in enumerate(self.layers):
            saved.append(x)
            x = torch.addmm(bias[index], x, weight[index])
            if i < last:
                x.relu_()
        return x, saved

    def member_action_grad(self, grad_q: torch.Tensor, saved: List[torch.Tensor],
                           act_dim: int, index: int = 0) -> torch.Tensor:
        """:return: d loss / d action through member ``index`` (no parameter gradients)."""
        grad = grad_q
        for i in range(len(self.layers) - 1, 0, -1):
            grad = _threshold_backward(torch.mm(grad, self.layers[i][0][index].t()), saved[i], 0)
        # Only the action's columns of the first layer's input.
        first = self.layers[0][0][index]
        return torch.mm(grad, first[first.shape[0] - act_dim:].t())


class FusedUpdate:
    """
    :meth:`agent_node.td3.TD3.update` without autograd, for a TD3 on a CPU.

    Built by :class:`~agent_node.td3.TD3` before anything else holds views of its parameters;
    :meth:`reset` after its optimizers' state was loaded.

    :param agent: The TD3 whose update this replaces.
    """

    def __init__(self, agent):
        self.agent = agent
        self.actor = FlatActor(agent.actor)
        self.actor_target = FlatActor(agent.actor_target)
        self.critics = FlatCritics(agent.critics)
        self.critic_targets = FlatCritics(agent.critic_targets)
        self.actor_optimizer = FlatOptimizer(agent.actor_optimizer, self.actor.flat,
                                             self.actor.grad)
        self.critic_optimizer = FlatOptimizer(agent.critic_optimizer, self.critics.flat,
                                              self.critics.grad)
        self.act_dim = agent.action_low.numel()

    def reset(self) -> None:
        """Re-link the optimizers' state after a checkpoint load replaced its tensors."""
        self.actor_optimizer.link()
        self.critic_optimizer.link()

    def update(self, buffer) -> Dict[str, torch.Tensor]:
        """One gradient step, as :meth:`TD3.update`; :return: its losses."""
        agent = self.agent
        batch = buffer.sample(agent.config.batch_size)
        agent.n_updates += 1
        y = self.target_q(batch.next_obs, batch.rewards, batch.not_done)
        metrics = {'critic_loss': self.critic_step(batch.obs, batch.actions, y)}
        if agent.n_updates % agent.config.policy_freq == 0:
            metrics['actor_loss'] = self.actor_step(batch.obs)
            self.update_targets()
        return metrics

    @torch.no_grad()
    def target_q(self, next_obs, rewards, not_done) -> torch.Tensor:
        """As :meth:`TD3.target_q`, drawing the same noise from the same generator."""
        agent = self.agent
        next_actions, _ = self.actor_target.forward(next_obs)
        if agent.config.policy_noise > 0:
            noise = torch.randn(next_actions.shape, generator=agent.noise_generator)
            noise = (noise * agent._noise_std).clamp(-agent._noise_limit, agent._noise_limit)
            next_actions = (next_actions + noise).clamp(agent.action_low, agent.action_high)
        next_q = self.critic_targets.forward(next_obs, next_actions)[0].amin(0)
        return rewards + agent.config.discount * not_done * next_q

    @torch.no_grad()
    def critic_step(self, obs, actions, y) -> torch.Tensor:
        """One optimizer step on sum_i MSE(Q_i(s, a), y); :return: the loss."""
        q, saved = self.critics.forward(obs, actions)
        error = q - y
        self.critics.backward(error * (2.0 / error.shape[1]), saved)
        self.critic_optimizer.step()
        return error.square().mean(dim=(1, 2)).sum()

    @torch.no_grad()
    def actor_step(self, obs) -> torch.Tensor:
        """One optimizer step on -mean Q_1(s, pi(s)); :return: the loss."""
        actions, actor_saved = self.actor.forward(obs)
        q, critic_saved = self.critics.member_forward(obs, actions, 0)
        grad_q = torch.full_like(q, -1.0 / q.shape[0])
        grad_action = self.critics.member_action_grad(grad_q, critic_saved, self.act_dim, 0)
        self.actor.backward(grad_action, actor_saved)
        self.actor_optimizer.step()
        return -q.mean()

    @torch.no_grad()
    def update_targets(self) -> None:
        """Polyak averaging of both target networks, one ``lerp_`` each."""
        tau = self.agent.config.tau
        self.actor_target.flat.lerp_(self.actor.flat, tau)
        self.critic_targets.flat.lerp_(self.critics.flat, tau)
