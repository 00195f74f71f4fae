"""Checkpoints: bitwise round trip of every state dict through ctrlz bytes; local history."""

import math

import numpy as np
import pytest
import torch

from ctrlz_msgs_py.codec import CheckpointMeta, decode_checkpoint, encode_checkpoint

from agent_node.buffer import ReplayBuffer
from agent_node.checkpointing import LocalCheckpoint, LocalCheckpoints
from agent_node.reinforce import Reinforce, ReinforceConfig
from agent_node.td3 import TD3, TD3Config

torch.set_num_threads(1)

LOW, HIGH = -np.ones(2, dtype=np.float32), np.ones(2, dtype=np.float32)


def buffer(seed=0):
    rng = np.random.default_rng(9)
    buf = ReplayBuffer(3, 2, 500, np.random.default_rng(seed))
    for i in range(100):
        buf.add(rng.normal(size=3), rng.uniform(-1, 1, size=2), rng.normal(),
                rng.normal(size=3), terminated=(i % 7 == 0))
    return buf


def through_bytes(tensors, algorithm='td3'):
    blob = encode_checkpoint(tensors, CheckpointMeta(0, 'run', 1, algorithm))
    return decode_checkpoint(blob).tensors


def assert_same_state(a, b):
    """Every parameter, buffer and optimizer state tensor equal bitwise, param groups equal."""
    modules_a, optims_a = a._state()
    modules_b, optims_b = b._state()
    for name in modules_a:
        sa, sb = modules_a[name].state_dict(), modules_b[name].state_dict()
        assert sa.keys() == sb.keys()
        for key in sa:
            assert sa[key].dtype == sb[key].dtype and torch.equal(sa[key], sb[key]), (name, key)
    for name in optims_a:
        sa, sb = optims_a[name].state_dict(), optims_b[name].state_dict()
        assert sa['param_groups'] == sb['param_groups'], name
        assert sa['state'].keys() == sb['state'].keys()
        for index in sa['state']:
            for key, value in sa['state'][index].items():
                other = sb['state'][index][key]
                assert value.dtype == other.dtype and torch.equal(value, other), (name, index, key)
    assert a.n_updates == b.n_updates


@pytest.mark.parametrize('make_config,optimizer', [
    (TD3Config.td3, 'rmsprop'), (TD3Config.td3, 'adam'), (TD3Config.ddpg, 'rmsprop')])
def test_round_trip_is_bitwise_including_targets_and_optimizers(make_config, optimizer):
    cfg = make_config(hidden=(6, 5), batch_size=8, optimizer=optimizer)
    trained = TD3(3, 2, LOW, HIGH, cfg, seed=0)
    buf = buffer()
    for _ in range(5):
        trained.update(buf)
    fresh = TD3(3, 2, LOW, HIGH, cfg, seed=1)  # different init, empty optimizer state
    assert not torch.equal(fresh.actor.net[0].weight, trained.actor.net[0].weight)
    fresh.load_state_tensors(through_bytes(trained.state_tensors()))
    assert_same_state(trained, fresh)
    names = set(trained.state_tensors())
    for part in ('actor/', 'actor_target/', 'critics/weights.', 'critic_targets/biases.',
                 'actor_optimizer/state/', 'critic_optimizer/state/', 'critic_optimizer/json'):
        assert any(n.startswith(part) for n in names), part
    assert trained.state_tensors()['critics/weights.0'].shape[0] == (2 if cfg.twin_critics else 1)


@pytest.mark.parametrize('optimizer', ['rmsprop', 'adam'])
def test_training_continues_identically_after_a_round_trip(optimizer):
    cfg = TD3Config.td3(hidden=(6, 5), batch_size=8, optimizer=optimizer)
    a = TD3(3, 2, LOW, HIGH, cfg, seed=0)
    buf_a, buf_b = buffer(seed=4), buffer(seed=4)
    for _ in range(5):
        a.update(buf_a)
    b = TD3(3, 2, LOW, HIGH, cfg, seed=1)
    b.load_state_tensors(through_bytes(a.state_tensors()))
    # The random streams are not learning state: align them so only the checkpoint differs.
    b.noise_generator.set_state(a.noise_generator.get_state())
    buf_b.rng.bit_generator.state = buf_a.rng.bit_generator.state
    for _ in range(5):
        a.update(buf_a)
        b.update(buf_b)
    assert_same_state(a, b)


def test_reinforce_round_trip_and_continuation():
    cfg = ReinforceConfig(hidden=(4,), optimizer='adam')
    rng = np.random.default_rng(0)

    def episode(agent):
        for _ in range(5):
            obs = rng.normal(size=1)
            agent.observe(obs, agent.act(obs, explore=True), float(obs[0]), obs, False, False)
        agent.end_episode(train=True)

    a = Reinforce(1, 1, np.array([-3.0]), np.array([3.0]), cfg, seed=0)
    episode(a)
    b = Reinforce(1, 1, np.array([-3.0]), np.array([3.0]), cfg, seed=1)
    b.load_state_tensors(through_bytes(a.state_tensors(), 'reinforce'))
    b.generator.set_state(a.generator.get_state())
    state = rng.bit_generator.state
    episode(a)
    rng.bit_generator.state = state
    episode(b)
    sa, sb = a.state_tensors(), b.state_tensors()
    assert sa.keys() == sb.keys() and all(np.array_equal(sa[k], sb[k]) for k in sa)
    assert 'policy/log_std' in sa and 'optimizer/state/0/exp_avg' in sa


def test_loading_another_learners_checkpoint_is_refused():
    td3 = TD3(3, 2, LOW, HIGH, TD3Config.td3(hidden=(6, 5)), seed=0)
    ddpg = TD3(3, 2, LOW, HIGH, TD3Config.ddpg(hidden=(6, 5)), seed=0)
    # The twin critics are one two-member ensemble, DDPG's critic a one-member one.
    before = {k: v.copy() for k, v in ddpg.state_tensors().items()}
    with pytest.raises(ValueError, match='critics/weights.0 has shape'):
        ddpg.load_state_tensors(td3.state_tensors())
    after = ddpg.state_tensors()  # refused before anything was loaded
    assert all(np.array_equal(before[k], after[k]) for k in before)
    with pytest.raises(ValueError, match='shape'):
        td3.load_state_tensors(ddpg.state_tensors())
    wide = TD3(3, 2, LOW, HIGH, TD3Config.td3(hidden=(7, 5)), seed=0)
    with pytest.raises(ValueError, match='shape'):
        wide.load_state_tensors(td3.state_tensors())


def entry(i, mean):
    return LocalCheckpoint(i, b'blob%d' % i, 'sha%d' % i, mean, 10 * i)


def test_local_checkpoints_evict_lowest_mean_but_never_newest():
    local = LocalCheckpoints(3)
    for i, mean in enumerate([5.0, 1.0, 3.0]):
        assert local.add(entry(i, mean)) == []
    assert local.add(entry(3, 0.0)) == [1]      # the newest is the worst but stays
    assert local.ids() == [0, 2, 3]
    assert local.add(entry(4, 2.0)) == [3]
    assert local.ids() == [0, 2, 4] and local.describe_ids() == '0, 2, 4'
    assert local.add(entry(5, math.nan)) == [4]  # NaN ranks lowest, except as newest
    assert local.add(entry(6, 9.0)) == [5]
    assert 6 in local and 5 not in local and local.get(6).sha256 == 'sha6'


def test_local_checkpoint_ids_as_ranges():
    local = LocalCheckpoints(100)
    assert local.describe_ids() == 'none'
    for i in [0, 1, 2, 3, 5, 7, 8]:
        local.add(entry(i, float(i)))
    assert local.describe_ids() == '0-3, 5, 7-8'
