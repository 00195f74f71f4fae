"""Baseline-free REINFORCE: returns-to-go, direction of one update, deterministic evaluation."""

import numpy as np
import pytest
import torch

from agent_node.reinforce import Reinforce, ReinforceConfig, returns_to_go

torch.set_num_threads(1)


def make(seed=0, **kw):
    return Reinforce(1, 1, np.array([-3.0]), np.array([3.0]),
                     ReinforceConfig(hidden=(4,), lr=0.01, **kw), seed=seed)


def test_returns_to_go_hand_example():
    assert returns_to_go([1.0, 2.0, 3.0], 0.5) == pytest.approx([2.75, 3.5, 3.0])
    assert returns_to_go([1.0] * 3, 0.0) == pytest.approx([1.0, 1.0, 1.0])
    assert returns_to_go([], 0.9).shape == (0,)


@pytest.mark.parametrize('reward,sign', [(1.0, 1), (-1.0, -1)])
def test_one_update_moves_the_mean_towards_rewarded_actions(reward, sign):
    agent = make()
    obs = np.array([0.5])
    mean0 = agent.act(obs, explore=False)
    agent.observe(obs, mean0 + 1.0, reward, obs, False, False)
    agent.end_episode(train=True)
    mean1 = agent.act(obs, explore=False)
    assert np.sign(mean1 - mean0)[0] == sign
    assert agent.n_updates == 1


def test_evaluation_episodes_are_not_learned_from():
    agent = make()
    before = agent.state_tensors()
    agent.observe(np.array([0.5]), np.array([1.0]), 10.0, np.array([0.5]), False, False)
    agent.end_episode(train=False)
    after = agent.state_tensors()
    assert all(np.array_equal(before[k], after[k]) for k in before)
    agent.end_episode(train=True)  # the dropped transition is not learned later either
    assert agent.n_updates == 0


def test_deterministic_action_is_the_mean_and_sampling_is_seeded():
    a, b = make(seed=1), make(seed=1)
    obs = np.array([0.2])
    mean = a.act(obs, explore=False)
    with torch.no_grad():
        assert np.allclose(mean, a.policy.mean(torch.tensor([[0.2]]))[0].numpy())
    samples = [a.act(obs, explore=True) for _ in range(5)]
    assert all(np.array_equal(s, b.act(obs, explore=True)) for s in samples)
    assert not any(np.array_equal(s, mean) for s in samples)
    assert np.array_equal(a.act(obs, explore=False), mean)
