"""experiments.paired: supervised cells against the baseline and labelled cells against their
unlabelled ones, seed by seed (pure, oracle by hand, and properties)."""

from types import SimpleNamespace

from hypothesis import given, strategies as st
import numpy as np

from experiments.episodes import Episodes
from experiments.paired import first_difference, paired_table, pairs, unlabelled
from experiments.stats import paired_comparison


def episodes(returns, reverted=None, checkpoint=None):
    n = len(returns)
    return Episodes(np.cumsum(np.ones(n, dtype=np.int64)), np.arange(n),
                    np.asarray(['train'] * n, dtype='<U5'), np.asarray(returns, dtype=float),
                    np.ones(n, dtype=np.int64),
                    np.asarray(checkpoint or [-1] * n, dtype=np.int64),
                    np.asarray(reverted or [0] * n, dtype=np.int64))


def test_the_unlabelled_name_keeps_the_test_and_the_threshold():
    assert unlabelled('ctrlz-mann_whitney:cap@0.05') == 'ctrlz-mann_whitney@0.05'
    assert unlabelled('ctrlz-mann_whitney:cap') == 'ctrlz-mann_whitney'
    assert unlabelled('ctrlz-rolling:cap@0.2') == 'ctrlz-rolling@0.2'
    assert unlabelled('ctrlz-mann_whitney@0.05') is None and unlabelled('baseline') is None


def test_the_first_difference_is_the_first_episode_that_differs_in_any_column():
    a = episodes([1, 2, 3, 4])
    assert first_difference(a, episodes([1, 2, 3, 4])) is None
    assert first_difference(a, episodes([1, 2, 9, 4])) == 2
    assert first_difference(a, episodes([1, 2, 3, 4], reverted=[0, 1, 0, 0])) == 1
    assert first_difference(a, episodes([1, 2, 3])) == 3  # a prefix: parts where it ends
    assert first_difference(episodes([]), episodes([])) is None


@given(st.lists(st.integers(0, 5), max_size=30), st.lists(st.integers(0, 5), max_size=30))
def test_the_first_difference_is_symmetric_and_the_runs_agree_before_it(x, y):
    a, b = episodes(x), episodes(y)
    k = first_difference(a, b)
    assert k == first_difference(b, a)
    if k is None:
        assert x == y
    else:
        assert x[:k] == y[:k] and (k == min(len(x), len(y)) or x[k] != y[k])


def run(variant, seed, returns, env='E'):
    ep = episodes(returns)
    return SimpleNamespace(env=env, algo='reinforce', variant=variant, seed=seed, episodes=ep,
                           lifetime=float(np.mean(returns)))


def results(runs):
    by_key = {}
    for r in runs:
        by_key.setdefault((r.env, r.algo, r.variant), []).append(r)
    return SimpleNamespace(envs=['E'], algos=['reinforce'], by_key=by_key, reps=2000, seed=0,
                           others=sorted({r.variant for r in runs} - {'baseline'}))


def test_pairs_match_seeds_of_a_labelled_cell_and_its_unlabelled_one():
    res = results([run('baseline', 0, [1, 1]),
                   run('ctrlz-mann_whitney@0.05', 0, [1, 2, 3]),
                   run('ctrlz-mann_whitney@0.05', 1, [5, 5]),
                   run('ctrlz-mann_whitney:cap@0.05', 0, [1, 2, 6]),   # parts at episode 2
                   run('ctrlz-mann_whitney:cap@0.05', 1, [5, 5]),      # never parts
                   run('ctrlz-mann_whitney:cap@0.05', 2, [9]),         # no pair: left out
                   run('ctrlz-mann_whitney:cap@0.2', 0, [1])])         # no unlabelled cell
    found = {(v, base): ps for _, _, v, base, ps in pairs(res)}
    # Every supervised cell against the baseline (seed 0 only: the baseline ran no other), the
    # labelled cell also against its unlabelled one; a label with no unlabelled cell has none.
    assert list(found) == [('ctrlz-mann_whitney:cap@0.05', 'baseline'),
                           ('ctrlz-mann_whitney:cap@0.05', 'ctrlz-mann_whitney@0.05'),
                           ('ctrlz-mann_whitney:cap@0.2', 'baseline'),
                           ('ctrlz-mann_whitney@0.05', 'baseline')]
    assert [(p.seed, p.parted_at, p.episodes, p.difference)
            for p in found[('ctrlz-mann_whitney:cap@0.05', 'ctrlz-mann_whitney@0.05')]] == [
        (0, 2, 3, 1.0), (1, None, 2, 0.0)]
    assert [(p.seed, p.parted_at, p.episodes, p.difference)
            for p in found[('ctrlz-mann_whitney:cap@0.2', 'baseline')]] == [(0, 1, 2, 0.0)]
    table = paired_table(res)
    assert any(row.startswith('| E | reinforce | ctrlz-mann_whitney:cap@0.05 | '
                              'ctrlz-mann_whitney@0.05 | 2 | 1 | 2 of 3 (seed 0) | '
                              '+0.50 [+0.00, +1.00] | 1.000 | ') for row in table)
    assert ('| E | reinforce | ctrlz-mann_whitney@0.05 | baseline '
            '| 1 | 0 | 1 of 2 (seed 0) | +1.00 [+1.00, +1.00] | 1.000 | 1.000 | level |') in table
    assert paired_table(results([run('baseline', 0, [1])])) == []


def test_against_the_baseline_the_checkpoint_column_does_not_part_the_runs():
    # A rolling run that never reverts labels its episodes with checkpoint ids, the baseline
    # with -1: the same episodes, so the same run; between two supervised cells it does count.
    res = results([run('baseline', 0, [3, 4, 5]), run('ctrlz-rolling', 0, [3, 4, 5]),
                   run('ctrlz-rolling:cap', 0, [3, 4, 5])])
    res.by_key[('E', 'reinforce', 'ctrlz-rolling')][0].episodes = episodes(
        [3, 4, 5], checkpoint=[-1, 0, 0])
    found = {(v, base): ps[0].parted_at for _, _, v, base, ps in pairs(res)}
    assert found == {('ctrlz-rolling', 'baseline'): None, ('ctrlz-rolling:cap', 'baseline'): None,
                     ('ctrlz-rolling:cap', 'ctrlz-rolling'): 1}
    every = results([run('baseline', 0, [1, 1]), run('baseline', 1, [2, 2]),
                     run('ctrlz-mean', 0, [1, 5]), run('ctrlz-mean', 1, [2, 6])])
    assert paired_table(every)[-1] == ('| E | reinforce | ctrlz-mean | baseline | 2 | 0 | '
                                       '1 in every seed | +2.00 [+2.00, +2.00] | 0.500 | 0.500 '
                                       '| level |')


def test_the_paired_difference_resamples_seeds_and_a_constant_has_no_width():
    rng = np.random.default_rng(1)
    cmp = paired_comparison([2.0, 2.0, 2.0], 500, rng)
    assert (cmp.mean, cmp.low, cmp.high) == (2.0, 2.0, 2.0)
    # three seeds all one way: the exact sign-flip p is 2/2^3, never below 0.05
    assert cmp.p_sign_flip == 0.25 and cmp.verdict == 'level'
    cmp = paired_comparison([-1.0, 0.0, 4.0], 500, rng)
    assert cmp.mean == 1.0 and -1.0 <= cmp.low < cmp.mean < cmp.high <= 4.0


@given(st.lists(st.integers(1, 50), max_size=40), st.integers(0, 2000))
def test_a_run_cut_at_a_step_is_the_prefix_that_ended_by_then(lengths, cut):
    ep = episodes(list(range(len(lengths))))
    ep.env_step = np.cumsum(np.asarray(lengths, dtype=np.int64))
    ep.length = np.asarray(lengths, dtype=np.int64)
    short = ep.until(cut)
    k = len(short)
    assert first_difference(short, ep) == (None if k == len(ep) else k)  # a prefix of ep
    assert np.all(short.env_step <= cut)
    assert k == len(ep) or ep.env_step[k] > cut
