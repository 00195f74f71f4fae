"""Tests of the Ctrl-Z revert decision (pure: no ROS)."""

import numpy as np
import pytest

from ctrlz_ros.core.decision import Decision, decide, rho_against_history
from ctrlz_ros.core.history import History
from ctrlz_ros.core.statistics import ReturnsError, TESTS, TIES
from oracles import history_matrix, rho


def build(evaluations, retention='all', k=None):
    history = History(retention, k)
    for checkpoint_id, returns in evaluations:
        history.add(checkpoint_id, returns)
    return history


@pytest.mark.parametrize('test', TESTS)
def test_empty_history_never_reverts(test):
    decision = decide(0, [1.0, 2.0, 3.0], History(), test=test)
    assert decision == Decision(0, False, None, None, 0.1, test, 0, 'no earlier checkpoint',
                                argmin_id=None, current_mean=2.0)


@pytest.mark.parametrize('test', TESTS)
def test_single_checkpoint(test):
    history = build([(0, [100.0, 110.0, 90.0])])
    worse = decide(1, [0.0, 1.0, 2.0], history, test=test)
    assert worse.revert and worse.target_id == 0 and worse.min_rho < 1e-3
    assert worse.compared == 1 and worse.argmin_id == 0 and worse.current_mean == 1.0
    better = decide(1, [200.0, 210.0, 190.0], history, test=test)
    assert not better.revert and better.target_id is None and better.min_rho > 0.999


@pytest.mark.parametrize('test', TESTS)
def test_improving_sequence_never_reverts(test):
    rng = np.random.default_rng(21)
    history = History()
    for checkpoint_id in range(60):
        returns = rng.normal(50.0 * checkpoint_id, 5.0, size=20)
        decision = decide(checkpoint_id, returns, history, test=test)
        assert not decision.revert, decision.reason
        assert decision.compared == checkpoint_id
        if checkpoint_id:
            assert decision.min_rho > 0.9 and decision.argmin_id == checkpoint_id - 1
        history.add(checkpoint_id, returns)


@pytest.mark.parametrize('test', TESTS)
def test_collapse_reverts_to_best_earlier_checkpoint(test):
    rng = np.random.default_rng(22)
    levels = [100.0, 300.0, 900.0, 500.0, 700.0]
    history = build([(i, rng.normal(level, 10.0, size=20)) for i, level in enumerate(levels)])
    decision = decide(5, rng.normal(-50.0, 10.0, size=20), history, test=test)
    # rho is 0 (saturated) against all five: the highest mean wins, not the oldest.
    assert decision.min_rho == 0.0
    assert decision.revert and decision.target_id == 2 and decision.argmin_id == 2
    assert decision.compared == 5
    assert decision.reason.startswith('rho 0 < 0.1 against checkpoint 2 (mean 9')


def test_tie_in_mean_goes_to_newest():
    history = build([(0, [10.0, 20.0]), (1, [15.0, 15.0]), (2, [12.0, 18.0]), (3, [1.0, 2.0])])
    decision = decide(4, [0.0, 0.0], history)
    # rho 0 against all four; 0, 1 and 2 share the highest mean, 15.
    assert decision.min_rho == 0.0 and decision.target_id == 2


def test_widest_margin_beats_higher_mean():
    # Not saturated: the minimum rho decides, whatever the means.
    history = build([(0, [10.0, 11.0, 12.0, 13.0]), (1, [0.0, 0.0, 0.0, 1000.0])])
    decision = decide(2, [5.0, 6.0, 7.0, 8.0], history, threshold=0.5)
    assert decision.min_rho == 0.0 and decision.target_id == 0


@pytest.mark.parametrize('test', TESTS)
def test_threshold_zero_never_reverts(test):
    history = build([(0, [1000.0, 990.0]), (1, [2000.0, 1990.0])])
    decision = decide(2, [-1000.0, -990.0], history, test=test, threshold=0.0)
    assert decision.min_rho == 0.0 and not decision.revert and decision.target_id is None
    assert decision.argmin_id == 1
    assert decision.reason == 'min rho 0 >= 0 (against checkpoint 1, of 2 compared)'


def test_threshold_is_strict():
    history = build([(0, [0.5, 2.0])])
    # Against [0.5, 2]: only 1 > 0.5 of the four pairs: rho = 0.25 exactly.
    assert not decide(1, [0.0, 1.0], history, threshold=0.25).revert
    assert decide(1, [0.0, 1.0], history, threshold=0.2501).revert
    assert decide(1, [0.0, 1.0], history, threshold=0.2501).min_rho == 0.25


@pytest.mark.parametrize('test', TESTS)
def test_identical_evaluations_give_half_and_no_revert(test):
    solved = [1000.0] * 20  # a solved InvertedPendulum
    decision = decide(1, solved, build([(0, solved)]), test=test, threshold=0.5)
    assert decision.min_rho == 0.5 and not decision.revert
    rng = np.random.default_rng(23)
    returns = rng.normal(812.3, 40.0, size=20)
    history = build([(0, returns)])
    decision = decide(1, rng.permutation(returns), history, test=test, threshold=0.5)
    assert decision.min_rho == 0.5 and not decision.revert


def test_ties_zero_is_the_papers_rule_identical_evaluations_revert():
    # The paper's eq. (1): identical evaluations give rho 0, so they revert (to the newest of
    # the tied, all of equal mean); the other tests ignore the setting.
    solved = [1000.0] * 20
    history = build([(0, solved), (1, solved)])
    decision = decide(2, solved, history, threshold=0.1, ties='zero')
    assert decision.min_rho == 0.0 and decision.revert and decision.target_id == 1
    # Touching from below: the lowest earlier return equals the highest current one.
    touching = decide(2, [5.0, 7.0], build([(0, [7.0, 9.0]), (1, [1.0, 2.0])]), ties='zero')
    assert touching.min_rho == 0.0 and touching.target_id == 0
    for test in ('gaussian', 'mean'):
        assert decide(2, solved, history, test=test, ties='zero').min_rho == 0.5
    with pytest.raises(ValueError, match='unknown ties'):
        decide(2, solved, history, ties='none')


def test_current_id_in_history_is_ignored():
    history = build([(0, [100.0, 101.0]), (1, [10.0, 11.0])])
    decision = decide(1, [10.0, 11.0], history)
    assert decision.compared == 1 and decision.revert and decision.target_id == 0
    alone = decide(0, [100.0, 101.0], build([(0, [100.0, 101.0])]))
    assert alone.compared == 0 and alone.min_rho is None and not alone.revert


@pytest.mark.parametrize('test', TESTS)
def test_history_path_matches_matrix_rho(test):
    rng = np.random.default_rng(24)
    history = History()
    for checkpoint_id in range(50):
        size = int(rng.integers(2, 25))
        history.add(checkpoint_id, np.round(rng.normal(checkpoint_id % 7, 2.0, size=size)))
    current = np.round(rng.normal(3.0, 2.0, size=20))
    ids, result, means = rho_against_history(test, current, history)
    all_ids, previous, counts, all_means = history_matrix(history)
    expected = rho(test, current, previous, counts)
    np.testing.assert_array_equal(ids, all_ids)
    np.testing.assert_array_equal(means, all_means)
    if test == 'gaussian':
        np.testing.assert_allclose(result, expected, rtol=1e-12, atol=1e-15)
    else:
        np.testing.assert_array_equal(result, expected)
    assert 0.0 < result.min() < result.max() < 1.0 or test == 'mean'
    ids, excluded, _ = rho_against_history(test, current, history, exclude_id=7)
    assert 7 not in ids.tolist() and ids.size == 49
    np.testing.assert_array_equal(excluded, np.delete(result, 7))
    decision = decide(99, current, history, test=test)
    assert decision.min_rho == result.min()


def test_gaussian_needs_two_returns():
    history = build([(0, [1.0, 2.0]), (1, [5.0]), (2, [3.0, 4.0])])
    with pytest.raises(ReturnsError, match=r'checkpoint\(s\) 1 have 1'):
        decide(3, [1.0, 2.0], history, test='gaussian')
    with pytest.raises(ReturnsError, match='at least 2'):
        decide(3, [1.0], build([(0, [1.0, 2.0])]), test='gaussian')
    # The one-return checkpoint is the current one: ignored, fine.
    decision = decide(1, [5.0, 6.0], history, test='gaussian')
    assert decision.compared == 2
    # Mann-Whitney takes a single return.
    assert decide(3, [100.0], history).min_rho == 1.0


@pytest.mark.parametrize('threshold', [-0.1, 1.1, float('nan'), True, '0.1', None])
def test_bad_threshold_rejected(threshold):
    with pytest.raises(ValueError, match='threshold'):
        decide(0, [1.0], History(), threshold=threshold)


def test_threshold_one_reverts_below_certainty():
    history = build([(0, [1.0, 2.0])])
    assert decide(1, [1.5, 3.0], history, threshold=1.0).revert  # rho 0.75
    assert not decide(1, [3.0, 4.0], history, threshold=1.0).revert  # rho 1


def test_bad_arguments_rejected():
    with pytest.raises(ValueError, match='mann_whitney, gaussian, mean'):
        decide(0, [1.0], History(), test='wilcoxon')
    with pytest.raises(ReturnsError, match='NaN at index 0'):
        decide(0, [float('nan')], History())
    with pytest.raises(TypeError):
        decide(True, [1.0], History())
    assert decide(np.int64(3), [1.0], History()).checkpoint_id == 3


def test_reason_mentions_numbers():
    history = build([(4, [800.0, 812.3, 824.6])])
    decision = decide(5, [95.1, 95.1], history)
    assert decision.reason == 'rho 0 < 0.1 against checkpoint 4 (mean 812.3 vs current 95.1)'
    close = decide(5, [810.0, 830.0, 790.0], history)
    assert close.reason == 'min rho 0.444 >= 0.1 (against checkpoint 4, of 1 compared)'
    # rho just below the threshold must not print as equal to it.
    history = build([(0, np.arange(100000.0))])
    decision = decide(1, [9998.5], history)  # above 9999 of 100000: rho 0.09999
    assert decision.revert and decision.min_rho == 0.09999
    assert decision.reason.startswith('rho 0.09999 < 0.1 against checkpoint 0')


@pytest.mark.parametrize('ties', TIES)
@pytest.mark.parametrize('test', TESTS)
def test_decision_from_candidates_equals_the_decision_over_every_row(test, ties):
    # decide() computes Mann-Whitney only against the evaluations that overlap the current
    # one; the minimum, its tie-breaks and the target must be those of every row's rho.
    rng = np.random.default_rng(7)
    for trial in range(150):
        retention = 'best_k' if trial % 3 == 0 else 'all'
        history = History(retention, 5 if retention == 'best_k' else None)
        tied = trial % 4 == 1  # small integers: ties within and across evaluations
        for checkpoint_id in range(int(rng.integers(1, 40))):
            size = int(rng.integers(2, 8))
            returns = (rng.integers(0, 6, size).astype(float) if tied
                       else rng.normal(checkpoint_id % 5, 2.0, size))
            history.add(checkpoint_id, returns)
            if rng.random() < 0.2:
                target = history.ids()[int(rng.integers(len(history)))]
                history.pool(target, rng.normal(2.0, 2.0, int(rng.integers(1, 5))))
        current = (rng.integers(0, 6, 5).astype(float) if tied
                   else rng.normal(rng.uniform(-6.0, 12.0), 2.0, 6))
        decision = decide(1000, current, history, test=test, threshold=0.3, ties=ties)
        ids, previous, counts, means = history_matrix(history)
        full = rho(test, current, previous, counts, ties=ties)
        if test != 'gaussian':
            np.testing.assert_array_equal(
                rho_against_history(test, current, history, ties=ties)[1], full)
        low = np.flatnonzero(full == full.min())
        low = low[means[low] == means[low].max()]
        if test == 'gaussian':
            assert decision.min_rho == pytest.approx(full.min(), rel=1e-12, abs=1e-15)
        else:
            assert decision.min_rho == full.min()
            assert decision.argmin_id == ids[low[np.argmax(ids[low])]]
        assert decision.compared == ids.size


@pytest.mark.parametrize('test', TESTS)
def test_retired_checkpoints_decide_as_if_they_were_never_held(test):
    # The revert cap's oracle: a retired checkpoint is out of the test and never a target, so
    # the decision is the one over a history that never held it (only the count differs).
    rng = np.random.default_rng(11)
    for trial in range(120):
        evaluations = []
        for checkpoint_id in range(int(rng.integers(1, 25))):
            size = int(rng.integers(2, 8))
            evaluations.append((checkpoint_id, rng.normal(checkpoint_id % 6, 2.0, size)))
        ids = [cid for cid, _ in evaluations]
        retired = {int(c) for c in rng.choice(ids, int(rng.integers(0, len(ids) + 1)),
                                               replace=False)}
        retired.add(5000)  # not held: ignored
        current = rng.normal(rng.uniform(-4.0, 8.0), 2.0, 6)
        decision = decide(1000, current, build(evaluations), test=test, threshold=0.3,
                          retired=retired)
        kept = [(cid, r) for cid, r in evaluations if cid not in retired]
        expected = decide(1000, current, build(kept), test=test, threshold=0.3)
        assert decision.retired == len(retired) - 1
        assert (decision.revert, decision.target_id, decision.argmin_id, decision.compared) == (
            expected.revert, expected.target_id, expected.argmin_id, expected.compared)
        assert decision.min_rho == expected.min_rho or decision.min_rho == pytest.approx(
            expected.min_rho, rel=1e-12, abs=1e-15)
        if decision.retired and kept:
            assert decision.reason == f'{expected.reason}; {decision.retired} retired'
        if not kept:
            assert decision.reason == f'every earlier checkpoint retired ({decision.retired})'


def test_retiring_the_best_sends_a_collapse_to_the_next_best():
    history = build([(0, [10.0, 11.0]), (1, [50.0, 51.0]), (2, [30.0, 31.0])])
    assert decide(3, [0.0, 1.0], history).target_id == 1
    decision = decide(3, [0.0, 1.0], history, retired={1})
    assert decision.revert and decision.target_id == 2 and decision.compared == 2
    assert not decide(3, [0.0, 1.0], history, retired={0, 1, 2}).revert
