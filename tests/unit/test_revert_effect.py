"""experiments.revert_effect: the report's tables of what the reverts did (pure, oracle by hand)."""

from types import SimpleNamespace

import numpy as np
import pytest

from experiments.episodes import Episodes
from experiments.revert_effect import around_reverts, below_baseline_by_reverts, revert_bin


def episodes(rows):
    """rows: (phase, return, checkpoint, reverted); one step each."""
    phase, ret, ckpt, rev = zip(*rows)
    n = len(rows)
    return Episodes(np.arange(1, n + 1), np.arange(n), np.asarray(phase, dtype='<U5'),
                    np.asarray(ret, dtype=float), np.ones(n, dtype=np.int64),
                    np.asarray(ckpt, dtype=np.int64), np.asarray(rev, dtype=np.int64))


def test_around_a_revert_the_blocks_either_side_and_the_target_evaluation():
    ep = episodes([('train', 1, -1, 0), ('train', 3, -1, 0),      # block 0
                   ('eval', 10, 0, 0), ('eval', 20, 0, 0),        # checkpoint 0 evaluated at 15
                   ('train', 2, 0, 0), ('train', 2, 0, 0),
                   ('eval', 0, 1, 0), ('eval', 1, 1, 0),          # checkpoint 1 rejected
                   ('train', 8, 0, 1), ('train', 6, 0, 0), ('train', 4, 0, 0)])
    # Training returns 1 3 2 2 | 8 6 4: the revert is the 5th training episode.
    [a] = around_reverts(ep, n=2)
    assert (a.before, a.after, a.target_eval) == (2.0, 7.0, 15.0)
    [a] = around_reverts(ep, n=30)  # fewer at the ends of the run
    assert (a.before, a.after) == (2.0, 6.0)


def test_a_revert_without_an_evaluation_of_its_target_has_none():
    ep = episodes([('train', 1, 0, 0), ('train', 5, 0, 1)])  # rolling: no evaluation episodes
    [a] = around_reverts(ep, n=30)
    assert (a.before, a.after) == (1.0, 5.0) and np.isnan(a.target_eval)
    assert around_reverts(episodes([('train', 1, 0, 1)])) == []  # nothing before it


def test_runs_below_their_seeds_baseline_binned_by_reverts():
    def run(variant, seed, lifetime, reverts=0, env='E'):
        return SimpleNamespace(env=env, algo='td3', variant=variant, seed=seed,
                               lifetime=lifetime, reverts=reverts)
    runs = [run('baseline', 0, 10.0), run('baseline', 1, 10.0),
            run('ctrlz', 0, 9.0, 0), run('ctrlz', 1, 11.0, 0),    # no revert: 1 of 2 below
            run('ctrlz', 2, 0.0, 5),                               # no baseline of seed 2
            run('other', 0, 10.0, 2), run('other', 1, 1.0, 3)]    # a tie is not below
    assert below_baseline_by_reverts(runs) == {
        'ctrlz': {'no revert': (1, 2), '1-2 reverts': (0, 0), '3+ reverts': (0, 0)},
        'other': {'no revert': (0, 0), '1-2 reverts': (0, 1), '3+ reverts': (1, 1)}}
    assert [revert_bin(k) for k in (0, 1, 2, 3, 40)] == [
        'no revert', '1-2 reverts', '1-2 reverts', '3+ reverts', '3+ reverts']
    with pytest.raises(ValueError):
        revert_bin(-1)


def test_a_revert_followed_by_its_re_evaluation_splits_the_training_episodes_there():
    # reevaluate_reverts: the episode carrying `reverted` is the re-evaluation's first.
    ep = episodes([('train', 1, -1, 0), ('train', 3, -1, 0), ('eval', 10, 0, 0),
                   ('train', 0, 0, 0), ('eval', 0, 1, 0),
                   ('eval', 30, 0, 1), ('eval', 20, 0, 0), ('train', 9, 0, 0)])
    [a] = around_reverts(ep, n=3)
    assert (a.before, a.after, a.target_eval) == ((1 + 3 + 0) / 3, 9.0, 20.0)
