"""Tests of the checkpoint history (pure: no ROS)."""

import numpy as np
import pytest

from ctrlz_ros.core.history import (
    DuplicateCheckpointError, History, HistoryError, OutOfOrderCheckpointError, Record)
from ctrlz_ros.core.statistics import moments, ReturnsError


def snapshot(history):
    ids, counts, means = history.summary()
    lows, highs = history.bounds()
    return (ids.copy(), counts.copy(), means.copy(), history.values().copy(), lows.copy(),
            highs.copy(), history.moments()[1].copy(), history.ids(), history.last_id,
            len(history))


def assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y


def assert_consistent(history, expected):
    """Check every maintained array against a brute-force rebuild from ``expected``."""
    expected = sorted(expected, key=lambda record: record.checkpoint_id)
    assert history.ids() == [r.checkpoint_id for r in expected]
    assert len(history) == len(expected)
    ids, counts, means = history.summary()
    np.testing.assert_array_equal(ids, [r.checkpoint_id for r in expected])
    np.testing.assert_array_equal(counts, [r.returns.size for r in expected])
    np.testing.assert_array_equal(means, [moments(r.returns)[0] for r in expected])
    variances = history.moments()[1]
    np.testing.assert_array_equal(variances, [moments(r.returns)[1] for r in expected])
    rebuilt = [np.sort(r.returns) for r in expected]
    lows, highs = history.bounds()
    np.testing.assert_array_equal(lows, [row[0] for row in rebuilt])
    np.testing.assert_array_equal(highs, [row[-1] for row in rebuilt])
    np.testing.assert_array_equal(history.values(),
                                  np.concatenate(rebuilt) if rebuilt else np.zeros(0))
    for k, record in enumerate(expected):
        np.testing.assert_array_equal(history.values([k]), rebuilt[k])
        assert history.get(record.checkpoint_id) == record
    if len(expected) > 2:  # any subset of rows, in any order
        rows = [len(expected) - 1, 0]
        np.testing.assert_array_equal(history.values(rows),
                                      np.concatenate([rebuilt[k] for k in rows]))
    # A run of rows as a slice (a buffer slice when there are no holes, else gathered).
    for first, stop in ((0, len(expected)), (1, len(expected)), (0, len(expected) - 1),
                        (1, 1)):
        want = [rebuilt[k] for k in range(first, stop)]
        np.testing.assert_array_equal(history.values(slice(first, stop)),
                                      np.concatenate(want) if want else np.zeros(0))
    if expected:
        top = max(r.mean for r in expected)
        assert history.best().checkpoint_id == max(
            r.checkpoint_id for r in expected if r.mean == top)
    else:
        assert history.best() is None


def test_add_and_query():
    history = History()
    assert len(history) == 0 and history.last_id is None and history.best() is None
    assert history.add(3, [1.0, 2.0, 3.0], env_step=300, stamp=12.5) == []
    assert history.add(7, [5.0]) == []
    assert len(history) == 2 and 3 in history and 7 in history and 4 not in history
    assert history.ids() == [3, 7] and history.last_id == 7
    record = history.get(3)
    assert record.checkpoint_id == 3 and record.mean == 2.0
    assert record.env_step == 300 and record.stamp == 12.5
    assert record.returns.tolist() == [1.0, 2.0, 3.0]
    assert [r.checkpoint_id for r in history.records()] == [3, 7]
    assert history.best().checkpoint_id == 7
    ids, counts, means = history.summary()
    assert ids.tolist() == [3, 7] and counts.tolist() == [3, 1] and means.tolist() == [2.0, 5.0]
    np.testing.assert_array_equal(history.values(), [1.0, 2.0, 3.0, 5.0])
    assert [b.tolist() for b in history.bounds()] == [[1.0, 5.0], [3.0, 5.0]]


def test_values_are_sorted_and_records_keep_order():
    history = History()
    history.add(0, [3.0, 1.0, 2.0])
    assert history.get(0).returns.tolist() == [3.0, 1.0, 2.0]
    assert history.values().tolist() == [1.0, 2.0, 3.0]


def test_duplicate_and_out_of_order_rejected_and_history_unchanged():
    history = History()
    history.add(1, [1.0, 2.0])
    history.add(5, [3.0, 4.0])
    before = snapshot(history)
    with pytest.raises(DuplicateCheckpointError, match='checkpoint 5 was already added'):
        history.add(5, [9.0, 9.0])
    with pytest.raises(DuplicateCheckpointError, match='checkpoint 1 was already added'):
        history.add(1, [9.0])
    with pytest.raises(OutOfOrderCheckpointError, match='checkpoint 3 arrived after checkpoint 5'):
        history.add(3, [9.0])
    with pytest.raises(ReturnsError, match='NaN at index 1'):
        history.add(6, [1.0, float('nan')])
    with pytest.raises(HistoryError, match='>= 0'):
        history.add(-1, [1.0])
    with pytest.raises(TypeError):
        history.add(True, [1.0])
    with pytest.raises(TypeError):
        history.add(6.0, [1.0])
    assert_same(snapshot(history), before)
    assert issubclass(DuplicateCheckpointError, HistoryError)
    assert issubclass(OutOfOrderCheckpointError, HistoryError)
    assert issubclass(HistoryError, ValueError)
    # A rejected id is not consumed.
    assert history.add(np.int64(6), [1.0]) == []
    assert history.ids() == [1, 5, 6]


def test_evicted_ids_stay_seen():
    history = History('best_k', k=1)
    history.add(1, [10.0])
    assert history.add(2, [20.0]) == [1]
    with pytest.raises(DuplicateCheckpointError):
        history.add(1, [30.0])
    with pytest.raises(KeyError, match='checkpoint 1 is not in the history.*evicted'):
        history.get(1)
    with pytest.raises(KeyError, match='never added'):
        history.get(99)


def test_best_k_keeps_best_and_newer_on_ties():
    history = History('best_k', k=2)
    assert history.add(0, [5.0]) == []
    assert history.add(1, [1.0]) == []
    assert history.add(2, [9.0]) == [1]
    # The new checkpoint is the worst: it is evicted itself.
    assert history.add(3, [0.0]) == [3]
    assert history.ids() == [0, 2] and history.last_id == 3
    # Equal to the lowest mean: the newer one is kept.
    assert history.add(4, [5.0]) == [0]
    assert history.ids() == [2, 4]
    assert history.add(5, [9.0]) == [4]
    assert history.ids() == [2, 5]
    assert history.best().checkpoint_id == 5  # equal means: the newest


def test_best_ties_go_to_newest():
    history = History()
    for checkpoint_id, value in enumerate([1.0, 7.0, 7.0, 3.0]):
        history.add(checkpoint_id, [value, value])
    assert history.best().checkpoint_id == 2


@pytest.mark.parametrize('retention, k, bound', [
    ('all', None, None), ('best_k', 1, None), ('best_k', 5, None), ('all', None, 4)])
def test_random_operations_match_brute_force(retention, k, bound):
    rng = np.random.default_rng(11 + (k or 0) + (bound or 0) * 7)
    history = History(retention, k, max_records=bound)
    held_at_most = k if retention == 'best_k' else bound
    evictions = 0
    expected = {}
    next_id = 0
    for step in range(120):
        action = rng.random()
        if action < 0.1 and history.last_id is not None:
            # A replay or a reordering: rejected, nothing changes.
            bad = int(rng.integers(0, history.last_id + 1))
            before = snapshot(history)
            with pytest.raises(HistoryError):
                history.add(bad, [1.0])
            assert_same(snapshot(history), before)
            continue
        if action < 0.2 and len(history):
            # A re-evaluation pooled into a held checkpoint.
            cid = int(rng.choice(history.ids()))
            extra = rng.integers(0, 6, size=int(rng.integers(1, 9))) * 1.5
            old = expected[cid]
            record = history.pool(cid, extra)
            expected[cid] = Record(cid, np.concatenate([old.returns, extra]),
                                   moments(np.concatenate([old.returns, extra]))[0],
                                   old.env_step, old.stamp, old.reevaluations + 1)
            assert record == expected[cid] and record.reevaluations == old.reevaluations + 1
            assert_consistent(history, expected.values())
            continue
        next_id += int(rng.integers(1, 4))
        count = int(rng.integers(1, 30 if step > 60 else 9))
        # Small integers: many ties within and across checkpoints.
        returns = rng.integers(0, 6, size=count) * 1.5 + (step // 40)
        evicted = history.add(next_id, returns, env_step=next_id * 10)
        expected[next_id] = Record.from_returns(next_id, returns, env_step=next_id * 10)
        if held_at_most is not None and len(expected) > held_at_most:
            # Brute force: lowest mean goes, the oldest among equals.
            worst = min(expected.values(), key=lambda r: (r.mean, r.checkpoint_id))
            assert evicted == [worst.checkpoint_id]
            del expected[worst.checkpoint_id]
            evictions += 1
        else:
            assert evicted == []
        assert_consistent(history, expected.values())
    assert history.last_id == next_id
    # Every eviction of 'all' is the bound's; best_k's are not counted as such.
    assert history.bounded_out == (evictions if retention == 'all' else 0)
    assert bound is None or (evictions > 0 and len(history) == bound)


def test_the_bound_of_all_is_checked_and_kept_by_a_reload():
    for retention, k, bound in (('all', None, 0), ('all', None, True), ('best_k', 2, 3)):
        with pytest.raises(ValueError, match='max_records'):
            History(retention, k, max_records=bound)
    history = History('all', max_records=2)
    for cid, mean in enumerate((5.0, 1.0, 3.0, 4.0)):
        history.add(cid, [mean, mean])
    assert history.ids() == [0, 3] and history.bounded_out == 2  # 1.0, then 3.0 left
    again = History.from_records(history.records(), 'all', max_records=history.max_records)
    assert again.ids() == [0, 3] and again.max_records == 2


def test_from_records_round_trip():
    rng = np.random.default_rng(7)
    source = History()
    for checkpoint_id in range(0, 40, 3):
        source.add(checkpoint_id, rng.normal(size=int(rng.integers(1, 12))),
                   env_step=checkpoint_id * 100, stamp=checkpoint_id + 0.25)
    records = source.records()
    rebuilt = History.from_records(list(reversed(records)))
    assert rebuilt.records() == records
    assert_same(snapshot(rebuilt), snapshot(source))

    best = History.from_records(records, 'best_k', 3)
    top = sorted(records, key=lambda r: (r.mean, r.checkpoint_id))[-3:]
    assert best.ids() == sorted(r.checkpoint_id for r in top)

    # A last_id from before the restart keeps evicted ids rejected.
    resumed = History.from_records(records[:2], last_id=50)
    assert resumed.last_id == 50
    with pytest.raises(DuplicateCheckpointError):
        resumed.add(50, [1.0])
    with pytest.raises(OutOfOrderCheckpointError):
        resumed.add(49, [1.0])
    assert resumed.add(51, [1.0]) == []

    with pytest.raises(DuplicateCheckpointError):
        History.from_records([records[0], records[0]])


def test_growth_past_initial_capacity():
    history = History()
    expected = []
    for checkpoint_id in range(100):
        returns = np.arange(checkpoint_id % 37 + 1, dtype=float) - checkpoint_id
        history.add(checkpoint_id, returns)
        expected.append(Record.from_returns(checkpoint_id, returns))
    assert_consistent(history, expected)


def test_views_are_read_only():
    history = History()
    history.add(0, [1.0, 2.0])
    for array in (history.summary() + history.moments() + history.bounds()
                  + (history.values(), history.values([0]))):
        with pytest.raises(ValueError):
            array[0] = 5.0
    with pytest.raises(ValueError):
        history.get(0).returns[0] = 5.0


def test_record_validation_and_equality():
    record = Record.from_returns(4, [1, 2, 3], env_step=np.int64(9), stamp=1)
    assert record.mean == 2.0 and record.returns.dtype == np.float64
    assert isinstance(record.env_step, int) and isinstance(record.stamp, float)
    assert record == Record(4, np.array([1.0, 2.0, 3.0]), 2.0, 9, 1.0)
    assert record != Record(4, np.array([1.0, 2.0, 4.0]), 2.0, 9, 1.0)
    assert record != Record(5, np.array([1.0, 2.0, 3.0]), 2.0, 9, 1.0)
    with pytest.raises(ReturnsError):
        Record(1, [], 0.0)
    with pytest.raises(AttributeError):
        record.mean = 3.0


@pytest.mark.parametrize('retention, k', [('some', None), ('best_k', None), ('best_k', 0),
                                          ('best_k', 2.5), ('best_k', True), ('all', 3)])
def test_bad_retention_rejected(retention, k):
    with pytest.raises(ValueError):
        History(retention, k)


def test_pool_refuses_unknown_ids_and_bad_returns_and_changes_nothing():
    history = History()
    history.add(0, [1.0, 2.0])
    before = snapshot(history)
    with pytest.raises(KeyError):
        history.pool(1, [1.0])
    with pytest.raises(ReturnsError):
        history.pool(0, [float('nan')])
    assert_same(snapshot(history), before)
    assert history.pool(0, [3.0]).returns.tolist() == [1.0, 2.0, 3.0]
