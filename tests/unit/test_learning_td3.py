"""TD3 and DDPG-as-configured-TD3: target maths, losses, policy delay, soft updates, acting."""

import copy

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from agent_node.buffer import ReplayBuffer
from agent_node.networks import Critic, CriticEnsemble, seeded
from agent_node.td3 import TD3, TD3Config

torch.set_num_threads(1)

LOW = np.array([-1.0, 0.0], dtype=np.float32)
HIGH = np.array([1.0, 2.0], dtype=np.float32)  # asymmetric, so scale and bias both matter


def make(config, seed=0):
    return TD3(3, 2, LOW, HIGH, config, seed=seed)


def buffer(n=64, seed=0):
    rng = np.random.default_rng(100)
    buf = ReplayBuffer(3, 2, 1000, np.random.default_rng(seed))
    for i in range(n):
        buf.add(rng.normal(size=3), rng.uniform(LOW, HIGH), rng.normal(), rng.normal(size=3),
                terminated=(i % 4 == 0))
    return buf


def params(module):
    return [p.detach().clone() for p in module.parameters()]


def same(a, b):
    return all(torch.equal(x, y) for x, y in zip(a, b))


def test_td3_target_is_clipped_double_q_with_clipped_smoothing_noise():
    # A large noise std makes the clip active, a large bound makes the action clip active.
    cfg = TD3Config.td3(hidden=(5, 4), batch_size=16, policy_noise=3.0, noise_clip=0.5)
    td3 = make(cfg)
    batch = buffer().sample(16)
    g = torch.Generator().manual_seed(0)
    g.set_state(td3.noise_generator.get_state())

    scale = torch.as_tensor((HIGH - LOW) / 2)
    with torch.no_grad():  # shift the second target critic so that neither is always the min
        gap = td3.critic_targets.member(batch.next_obs, batch.actions, 0) - \
            td3.critic_targets.member(batch.next_obs, batch.actions, 1)
        td3.critic_targets.biases[-1][1] += gap.median()
    pi = td3.actor_target(batch.next_obs)
    noise = (torch.randn(pi.shape, generator=g) * 3.0 * scale).clamp(-0.5 * scale, 0.5 * scale)
    a_next = torch.max(torch.min(pi + noise, torch.as_tensor(HIGH)), torch.as_tensor(LOW))
    q1 = td3.critic_targets.member(batch.next_obs, a_next, 0)
    q2 = td3.critic_targets.member(batch.next_obs, a_next, 1)
    expected = batch.rewards + 0.99 * batch.not_done * torch.min(q1, q2)

    y = td3.target_q(batch.next_obs, batch.rewards, batch.not_done)
    assert torch.allclose(y, expected, atol=1e-6, rtol=0)
    # terminal transitions do not bootstrap
    terminal = batch.not_done[:, 0] == 0
    assert terminal.any() and torch.equal(y[terminal], batch.rewards[terminal])
    assert (q1 < q2).any() and (q2 < q1).any()  # the min is not trivially one critic


def test_critic_loss_is_sum_of_both_mse_against_the_target():
    td3 = make(TD3Config.td3(hidden=(5, 4), batch_size=8))
    buf = buffer()
    batch = copy.deepcopy(buf).sample(8)  # the same draw the update will make
    g = torch.Generator().manual_seed(0)
    g.set_state(td3.noise_generator.get_state())
    saved = td3.noise_generator.get_state()
    y = td3.target_q(batch.next_obs, batch.rewards, batch.not_done)
    td3.noise_generator.set_state(saved)
    expected = sum(F.mse_loss(td3.critics.member(batch.obs, batch.actions, i), y)
                   for i in range(len(td3.critics)))
    metrics = td3.update(buf)
    assert torch.allclose(metrics['critic_loss'], expected, atol=1e-6)
    assert 'actor_loss' not in metrics  # first update of a delay-2 schedule


def test_ddpg_has_one_critic_and_no_policy_noise():
    ddpg = make(TD3Config.ddpg(hidden=(5, 4), batch_size=16))
    assert len(ddpg.critics) == 1 and ddpg.config.policy_freq == 1
    batch = buffer().sample(16)
    state = ddpg.noise_generator.get_state()
    y = ddpg.target_q(batch.next_obs, batch.rewards, batch.not_done)
    expected = batch.rewards + 0.99 * batch.not_done * ddpg.critic_targets.member(
        batch.next_obs, ddpg.actor_target(batch.next_obs), 0)
    assert torch.allclose(y, expected, atol=1e-6, rtol=0)
    assert torch.equal(ddpg.noise_generator.get_state(), state)  # no noise was drawn
    with pytest.raises(TypeError):
        TD3Config.ddpg(policy_freq=2)


def test_policy_freq_and_soft_update():
    tau = 0.1
    td3 = make(TD3Config.td3(hidden=(5, 4), batch_size=8, tau=tau))
    buf = buffer()
    actor0, critics0 = params(td3.actor), params(td3.critics)
    targets0 = params(td3.actor_target) + params(td3.critic_targets)

    assert 'actor_loss' not in td3.update(buf)
    assert same(params(td3.actor), actor0)
    assert not same(params(td3.critics), critics0)
    assert same(params(td3.actor_target) + params(td3.critic_targets), targets0)

    assert 'actor_loss' in td3.update(buf)
    assert not same(params(td3.actor), actor0)
    online = params(td3.actor) + params(td3.critics)
    for target, old, new in zip(params(td3.actor_target) + params(td3.critic_targets),
                                targets0, online):
        assert torch.allclose(target, (1 - tau) * old + tau * new, atol=1e-7)
    assert td3.n_updates == 2


def test_ddpg_updates_actor_every_step():
    ddpg = make(TD3Config.ddpg(hidden=(5, 4), batch_size=8))
    buf = buffer()
    for _ in range(3):
        before = params(ddpg.actor) + params(ddpg.actor_target)
        assert 'actor_loss' in ddpg.update(buf)
        after = params(ddpg.actor) + params(ddpg.actor_target)
        assert all(not torch.equal(a, b) for a, b in zip(before, after))


def test_actor_stays_in_bounds_and_exploration_uses_the_given_rng():
    td3 = make(TD3Config.td3(hidden=(5, 4), expl_noise=2.0))
    obs = np.array([0.3, -0.2, 5.0])
    det = td3.act(obs, explore=False, rng=np.random.default_rng(0))
    assert np.array_equal(det, td3.act(obs, explore=False, rng=np.random.default_rng(1)))
    assert np.all(det >= LOW) and np.all(det <= HIGH)
    a = td3.act(obs, explore=True, rng=np.random.default_rng(5))
    b = td3.act(obs, explore=True, rng=np.random.default_rng(5))
    assert np.array_equal(a, b) and not np.array_equal(a, det)
    many = np.stack([td3.act(obs, True, np.random.default_rng(s)) for s in range(50)])
    assert np.all(many >= LOW) and np.all(many <= HIGH)
    with torch.no_grad():
        extreme = td3.actor(torch.full((1, 3), 1e4))
    assert torch.all(extreme >= torch.as_tensor(LOW))
    assert torch.all(extreme <= torch.as_tensor(HIGH))


def test_initialization_is_seeded_and_leaves_global_rng_alone():
    cfg = TD3Config.td3(hidden=(5, 4))
    torch.manual_seed(42)
    a, c = make(cfg, seed=3), make(cfg, seed=4)  # same global state, different seeds
    torch.manual_seed(7)
    b = make(cfg, seed=3)                        # another global state, the same seed
    assert same(params(a.actor), params(b.actor)) and same(params(a.critics), params(b.critics))
    assert not same(params(a.actor), params(c.actor))
    assert same(params(a.actor), params(a.actor_target))
    torch.manual_seed(42)
    expected_next = torch.rand(1)
    torch.manual_seed(42)
    make(cfg, seed=3)
    assert torch.equal(torch.rand(1), expected_next)


def test_noise_is_absolute_by_default_or_scaled_by_the_half_width():
    # actions in [-2, 2]: absolute std 0.5 vs scaled std 0.5 * 2
    low, high = np.array([-2.0], np.float32), np.array([2.0], np.float32)
    stds = {}
    for scale in ('absolute', 'scaled'):
        td3 = TD3(3, 1, low, high, TD3Config.td3(hidden=(5, 4), expl_noise=0.5,
                                                 noise_scale=scale), seed=0)
        rng = np.random.default_rng(0)
        obs = np.zeros(3, np.float32)
        greedy = td3.act(obs, explore=False, rng=rng)
        assert abs(greedy[0]) < 1.0  # away from the clip, so the spread is the noise's
        samples = np.array([td3.act(obs, explore=True, rng=rng)[0] for _ in range(4000)])
        stds[scale] = float(np.std(samples[np.abs(samples) < 2.0] - greedy[0]))
        assert np.allclose(td3.noise_unit.numpy(), 1.0 if scale == 'absolute' else 2.0)
    assert abs(stds['absolute'] - 0.5) < 0.05 and stds['scaled'] > 0.75


def test_critic_ensemble_is_the_critics_it_replaces():
    # Built under one seed, the ensemble's members are the Critic modules that the same seed
    # builds one after the other (same init draws), and give the same Q values.
    with seeded(5):
        ensemble = CriticEnsemble(3, 2, (5, 4), 2)
    with seeded(5):
        critics = [Critic(3, 2, (5, 4)) for _ in range(2)]
    obs, action = torch.randn(7, 3), torch.randn(7, 2)
    q = ensemble(obs, action)
    assert q.shape == (2, 7, 1) and len(ensemble) == 2
    for i, critic in enumerate(critics):
        linears = [m for m in critic.net if isinstance(m, torch.nn.Linear)]
        for weight, bias, linear in zip(ensemble.weights, ensemble.biases, linears):
            assert torch.equal(weight[i], linear.weight.t())
            assert torch.equal(bias[i, 0], linear.bias)
        expected = critic(obs, action)
        assert torch.allclose(q[i], expected, atol=1e-6)
        assert torch.allclose(ensemble.member(obs, action, i), expected, atol=1e-6)


def test_static_tensor_update_of_the_cuda_graph_path_is_the_eager_update():
    # GraphedUpdate draws indices and noise before it runs the update on fixed tensors (what a
    # CUDA graph replays); run eagerly on a CPU it must equal TD3.update exactly.
    from agent_node.cuda_graphs import GraphedUpdate

    def device_buffer():
        rng = np.random.default_rng(100)
        buf = ReplayBuffer(3, 2, 1000, np.random.default_rng(0), device_sampling=True)
        for i in range(64):
            buf.add(rng.normal(size=3), rng.uniform(LOW, HIGH), rng.normal(),
                    rng.normal(size=3), terminated=(i % 4 == 0))
        return buf

    # The graphs capture the autograd update (the CPU's fused path is another summation order).
    cfg = TD3Config.td3(hidden=(5, 4), batch_size=8, fused_update=False)
    eager, graphed = make(cfg), make(cfg)
    buf_eager, buf_graphed = device_buffer(), device_buffer()
    static = GraphedUpdate(graphed, use_graphs=False)
    for _ in range(4):
        a, b = eager.update(buf_eager), static.update(buf_graphed)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert same(params(eager.actor) + params(eager.critic_targets),
                params(graphed.actor) + params(graphed.critic_targets))
    assert eager.n_updates == graphed.n_updates == 4
