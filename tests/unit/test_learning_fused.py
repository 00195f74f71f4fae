"""The fused CPU update (agent_node/fused.py) computes what the autograd update computes.

Gradients against autograd in float64 (tight), whole updates against the autograd path in
float32 (to rounding), the flat optimizer steps against torch.optim, and checkpoints across
both paths. ``tests/unit/test_learning_reference.py`` holds the default (fused) path to the recorded
reference as well.
"""

import copy

import numpy as np
import pytest
import torch

from agent_node.buffer import ReplayBuffer
from agent_node.fused import FlatActor, FlatCritics, FlatOptimizer, flatten_parameters
from agent_node.networks import Actor, CriticEnsemble, make_optimizer, seeded
from agent_node.td3 import TD3, TD3Config

torch.set_num_threads(1)

OBS, ACT = 11, 3
LOW = np.array([-1.0, 0.0, -2.0], dtype=np.float32)
HIGH = np.array([1.0, 2.0, 2.0], dtype=np.float32)


def filled_buffer(n=300, seed=5):
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(OBS, ACT, 1000, np.random.default_rng(seed + 1))
    for i in range(n):
        buf.add(rng.normal(size=OBS), rng.uniform(LOW, HIGH), rng.normal(), rng.normal(size=OBS),
                terminated=(i % 7 == 0))
    return buf


def batch64(seed=0, batch=100):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(batch, OBS, generator=g, dtype=torch.float64)
    actions = torch.rand(batch, ACT, generator=g, dtype=torch.float64) * 2 - 1
    y = torch.randn(batch, 1, generator=g, dtype=torch.float64)
    return obs, actions, y


@pytest.mark.parametrize('n_critics', [1, 2])
def test_critic_gradients_equal_autograd_in_float64(n_critics):
    with seeded(1):
        critics = CriticEnsemble(OBS, ACT, (400, 300), n_critics).double()
    reference = copy.deepcopy(critics)
    obs, actions, y = batch64()
    loss = (reference(obs, actions) - y).square().mean(dim=(1, 2)).sum()
    expected = torch.autograd.grad(loss, list(reference.parameters()))

    flat = FlatCritics(critics)
    with torch.no_grad():
        q, saved = flat.forward(obs, actions)
        error = q - y
        flat.backward(error * (2.0 / error.shape[1]), saved)
    got_loss = float(error.square().mean(dim=(1, 2)).sum())
    assert got_loss == pytest.approx(float(loss.detach()), rel=1e-12)
    offset = 0
    for param, grad in zip(critics.parameters(), expected):
        got = flat.grad[offset:offset + param.numel()].view_as(param)
        offset += param.numel()
        assert torch.allclose(got, grad, rtol=1e-10, atol=1e-12)
    assert offset == flat.grad.numel()


def test_actor_gradients_equal_autograd_in_float64():
    with seeded(2):
        actor = Actor(OBS, ACT, (400, 300), LOW, HIGH).double()
        critics = CriticEnsemble(OBS, ACT, (400, 300), 2).double()
    reference = copy.deepcopy(actor)
    obs, _, _ = batch64(seed=3)
    loss = -critics.member(obs, reference(obs), 0).mean()
    expected = torch.autograd.grad(loss, list(reference.parameters()))

    flat_actor, flat_critics = FlatActor(actor), FlatCritics(critics)
    with torch.no_grad():
        actions, actor_saved = flat_actor.forward(obs)
        q, critic_saved = flat_critics.member_forward(obs, actions, 0)
        grad_action = flat_critics.member_action_grad(
            torch.full_like(q, -1.0 / q.shape[0]), critic_saved, ACT, 0)
        flat_actor.backward(grad_action, actor_saved)
    assert float(-q.mean()) == pytest.approx(float(loss.detach()), rel=1e-12)
    offset = 0
    for param, grad in zip(actor.parameters(), expected):
        got = flat_actor.grad[offset:offset + param.numel()].view_as(param)
        offset += param.numel()
        assert torch.allclose(got, grad, rtol=1e-10, atol=1e-12)


def test_flatten_keeps_values_and_shares_memory():
    with seeded(3):
        actor = Actor(OBS, ACT, (400, 300), LOW, HIGH)
    before = {k: v.clone() for k, v in actor.state_dict().items()}
    flat = flatten_parameters(actor)
    for key, value in actor.state_dict().items():
        assert torch.equal(value, before[key])
    flat.mul_(0.5)  # one write through the buffer reaches every parameter
    assert torch.equal(actor.net[0].weight, before['net.0.weight'] * 0.5)
    actor.load_state_dict(before)  # and a load writes into the buffer
    assert torch.equal(flat[:OBS * 400].view(400, OBS), before['net.0.weight'])


@pytest.mark.parametrize('name', ['rmsprop', 'adam'])
def test_flat_optimizer_steps_as_torch_optim(name):
    with seeded(4):
        net = torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.ReLU(), torch.nn.Linear(7, 2))
    reference = copy.deepcopy(net)
    ref_opt = make_optimizer(name, reference.parameters(), 1e-3)
    opt = make_optimizer(name, net.parameters(), 1e-3)
    flat = flatten_parameters(net)
    grad = torch.zeros_like(flat)
    flat_opt = FlatOptimizer(opt, flat, grad)
    g = torch.Generator().manual_seed(0)
    for step in range(5):
        grads = [torch.randn(p.shape, generator=g) for p in reference.parameters()]
        grads[1][::2] = 0.0  # exact zeros: the sqrt's special case
        for p, gr in zip(reference.parameters(), grads):
            p.grad = gr.clone()
        ref_opt.step()
        grad.copy_(torch.cat([gr.reshape(-1) for gr in grads]))
        flat_opt.step()
        for p, q in zip(net.parameters(), reference.parameters()):
            assert torch.allclose(p, q, rtol=1e-6, atol=1e-7), (name, step)
    # The state is torch's, in torch's format.
    ours, theirs = opt.state_dict(), ref_opt.state_dict()
    for index, entries in theirs['state'].items():
        assert set(ours['state'][index]) == set(entries)
        for key, value in entries.items():
            assert torch.allclose(ours['state'][index][key], value, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize('algo', ['td3', 'ddpg'])
@pytest.mark.parametrize('optimizer', ['rmsprop', 'adam'])
def test_fused_updates_match_autograd_updates(algo, optimizer):
    make = TD3Config.td3 if algo == 'td3' else TD3Config.ddpg
    agents = [TD3(OBS, ACT, LOW, HIGH, make(optimizer=optimizer, fused_update=fused), seed=9)
              for fused in (True, False)]
    assert agents[0]._fused is not None and agents[1]._fused is None
    buffers = [filled_buffer(), filled_buffer()]
    for update in range(10):
        fused, plain = (agent.update(buf) for agent, buf in zip(agents, buffers))
        assert set(fused) == set(plain)
        for key in plain:
            assert float(fused[key]) == pytest.approx(float(plain[key]), rel=1e-4, abs=1e-5), \
                (update, key)
    obs = np.linspace(-1, 1, OBS).astype(np.float32)
    actions = [agent.act(obs, explore=False, rng=np.random.default_rng(0)) for agent in agents]
    assert np.allclose(*actions, rtol=1e-3, atol=1e-4)
    # The numpy actor reads the flat buffer: it acts as the updated module does.
    with torch.no_grad():
        module_action = agents[0].actor(torch.as_tensor(obs)[None])[0].numpy()
    assert np.allclose(actions[0], module_action, atol=1e-6)
    for online, target in ((agents[0].actor, agents[0].actor_target),
                           (agents[0].critics, agents[0].critic_targets)):
        moved = [not torch.equal(p, q) for p, q in zip(online.parameters(), target.parameters())]
        assert all(moved)  # targets follow slowly, not copied


@pytest.mark.parametrize('optimizer', ['rmsprop', 'adam'])
def test_checkpoints_cross_between_the_paths(optimizer):
    fused = TD3(OBS, ACT, LOW, HIGH, TD3Config.td3(optimizer=optimizer), seed=1)
    plain = TD3(OBS, ACT, LOW, HIGH, TD3Config.td3(optimizer=optimizer, fused_update=False),
                seed=2)
    buf = filled_buffer()
    for _ in range(5):
        fused.update(buf)
    saved = fused.state_tensors()
    assert any('/state/' in key for key in saved)  # optimizer state travels
    plain.load_state_tensors(saved)
    assert plain.state_tensors().keys() == saved.keys()
    for key, value in plain.state_tensors().items():
        assert np.array_equal(value, saved[key]), key

    # Both continue the same way from the same state (same minibatches, same noise).
    other = TD3(OBS, ACT, LOW, HIGH, TD3Config.td3(optimizer=optimizer), seed=3)
    other.load_state_tensors(plain.state_tensors())
    plain.noise_generator.manual_seed(11)
    other.noise_generator.manual_seed(11)
    bufs = [filled_buffer(), filled_buffer()]
    for _ in range(4):
        a, b = plain.update(bufs[0]), other.update(bufs[1])
        for key in a:
            assert float(b[key]) == pytest.approx(float(a[key]), rel=1e-4, abs=1e-5)
    # The loaded fused learner kept stepping its (re-linked) optimizer state.
    assert all(float(s['step']) == 5 + 4 for s in other.critic_optimizer.state.values())


def test_fresh_learner_has_no_optimizer_state_until_its_first_update():
    agent = TD3(OBS, ACT, LOW, HIGH, TD3Config.td3(), seed=0)
    assert not any('/state/' in key for key in agent.state_tensors())
    agent.update(filled_buffer())
    assert any(key.startswith('critic_optimizer/state/') for key in agent.state_tensors())
