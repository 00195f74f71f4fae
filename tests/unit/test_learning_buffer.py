"""ReplayBuffer: circular overwrite, own-rng sampling, not_done = 1 - terminated."""

import numpy as np
import pytest
import torch

from agent_node.buffer import ReplayBatch, ReplayBuffer

torch.set_num_threads(1)


def filled(capacity, n, seed=0):
    buf = ReplayBuffer(2, 1, capacity, np.random.default_rng(seed))
    for i in range(n):
        buf.add([i, -i], [i / 10], float(i), [i + 1, -i - 1], terminated=(i % 3 == 0))
    return buf


def test_capacity_wraparound_overwrites_oldest():
    buf = filled(3, 5)
    assert len(buf) == 3 and buf.pos == 2
    assert sorted(buf.rewards[:, 0].tolist()) == [2.0, 3.0, 4.0]
    assert buf.obs[0].tolist() == [3.0, -3.0]  # item 3 went where item 0 was
    batch = buf.sample(200)
    assert set(batch.rewards[:, 0].tolist()) == {2.0, 3.0, 4.0}


def test_sample_shapes_and_types():
    batch = filled(10, 10).sample(7)
    assert isinstance(batch, ReplayBatch)
    assert batch.obs.shape == (7, 2) and batch.next_obs.shape == (7, 2)
    assert batch.actions.shape == (7, 1) and batch.rewards.shape == (7, 1)
    assert batch.not_done.shape == (7, 1) and batch.obs.dtype == torch.float32
    # transitions stay aligned across fields
    assert torch.equal(batch.next_obs[:, 0], batch.obs[:, 0] + 1)
    assert torch.equal(batch.rewards[:, 0], batch.obs[:, 0])


def test_not_done_is_one_minus_terminated():
    batch = filled(10, 10).sample(100)
    index = batch.obs[:, 0].long()
    assert torch.equal(batch.not_done[:, 0], (index % 3 != 0).float())


def test_sampling_uses_its_own_rng_reproducibly():
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    a, b, c = filled(50, 50, seed=1), filled(50, 50, seed=1), filled(50, 50, seed=2)
    sa, sb, sc = a.sample(20), b.sample(20), c.sample(20)
    assert torch.equal(sa.obs, sb.obs) and not torch.equal(sa.obs, sc.obs)
    assert np.array_equal(np.random.get_state()[1], before)


def test_empty_buffer_refuses_to_sample():
    with pytest.raises(ValueError):
        ReplayBuffer(2, 1, 5, np.random.default_rng(0)).sample(1)
