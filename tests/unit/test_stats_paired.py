"""The paired tests of the report (experiments.stats): the exact sign-flip test against a
brute-force oracle and scipy's permutation test, Wilcoxon against scipy, Holm against its
definition, and the verdict never taken from a bootstrap CI."""

import itertools

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from scipy import stats as scipy_stats

from experiments.stats import (holm, paired_comparison, sign_flip_test, sign_test, verdict,
                               wilcoxon_signed_rank)

differences = st.lists(st.floats(-100, 100, allow_nan=False).map(lambda x: round(x, 3)),
                       min_size=1, max_size=9)


def oracle_sign_flip(d):
    """Every assignment of signs, the plain way."""
    d = [x for x in d if x != 0]
    if not d:
        return 1.0
    observed = abs(sum(d))
    hits = sum(abs(sum(s * x for s, x in zip(signs, d))) >= observed - 1e-9 * max(
        1.0, sum(map(abs, d))) for signs in itertools.product((1, -1), repeat=len(d)))
    return hits / 2 ** len(d)


@settings(max_examples=80, deadline=None)
@given(differences)
def test_the_sign_flip_test_is_the_exact_permutation_test(d):
    assert sign_flip_test(d) == pytest.approx(oracle_sign_flip(d))


@settings(max_examples=80, deadline=None)
@given(st.lists(st.sampled_from((-2.5, -1.0, 0.0, 0.5, 3.0)), max_size=40))
def test_the_sign_test_is_scipys_exact_binomial_test_on_the_non_zero_differences(d):
    above, below, p = sign_test(d)
    assert (above, below) == (sum(x > 0 for x in d), sum(x < 0 for x in d))
    if above + below == 0:
        assert p == 1.0
    else:
        assert p == pytest.approx(scipy_stats.binomtest(above, above + below).pvalue)


def test_the_pooled_sign_test_reaches_significance_where_five_seeds_cannot():
    # six cells of five seeds, 24 of 30 differences below zero, of any size
    d = [-1.0] * 24 + [0.2] * 6
    assert sign_test(d)[2] < 0.01 and sign_flip_test(d[:5]) >= 0.0625


def test_the_sign_flip_test_agrees_with_scipys_exact_permutation_test():
    rng = np.random.default_rng(3)
    for n in (5, 8, 12):
        d = rng.normal(0.5, 1.0, n)
        ref = scipy_stats.permutation_test(
            (d,), np.mean, permutation_type='samples', n_resamples=np.inf,
            alternative='two-sided').pvalue
        assert sign_flip_test(d) == pytest.approx(ref)


def test_five_seeds_can_never_be_significant_by_the_sign_flip_test():
    # every seed 40 below: as one-sided as five seeds can be
    assert sign_flip_test([-40.0, -41.0, -39.0, -45.0, -38.0]) == pytest.approx(2 / 32)
    cmp = paired_comparison([-40.0, -41.0, -39.0, -45.0, -38.0], 2000,
                            np.random.default_rng(0))
    assert cmp.high < 0  # the bootstrap CI excludes 0 ...
    assert cmp.verdict == 'level'  # ... and that alone decides nothing


def test_ten_seeds_all_one_way_are_significant():
    d = np.arange(1.0, 11.0)
    assert sign_flip_test(d) == pytest.approx(2 / 1024)
    assert verdict(float(d.mean()), sign_flip_test(d)) == 'higher'
    assert verdict(-1.0, 0.01) == 'lower' and verdict(1.0, 0.2) == 'level'


def test_zero_differences_carry_no_sign():
    assert sign_flip_test([0.0, 0.0]) == 1.0
    assert sign_flip_test([0.0, 3.0]) == sign_flip_test([3.0]) == 1.0
    assert np.isnan(wilcoxon_signed_rank([0.0, 0.0]))


def test_many_seeds_are_sampled_with_a_seeded_generator():
    d = np.random.default_rng(5).normal(0.4, 1.0, 30)
    p1 = sign_flip_test(d, np.random.default_rng(1), samples=20000)
    p2 = sign_flip_test(d, np.random.default_rng(1), samples=20000)
    assert p1 == p2
    assert p1 == pytest.approx(scipy_stats.ttest_1samp(d, 0).pvalue, abs=0.02)


def test_wilcoxon_is_scipys():
    d = [3.1, -0.5, 2.2, 4.0, 1.7, -1.2, 2.9]
    assert wilcoxon_signed_rank(d) == pytest.approx(scipy_stats.wilcoxon(d).pvalue)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 1, allow_nan=False), min_size=1, max_size=8))
def test_holm_is_the_step_down_definition(p):
    adjusted = holm(p)
    order = sorted(range(len(p)), key=lambda i: p[i])
    m = len(p)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        assert adjusted[i] == pytest.approx(running)
        assert adjusted[i] >= p[i]


def test_holm_leaves_nan_out_of_the_family():
    adjusted = holm([0.01, float('nan'), 0.04])
    assert adjusted[0] == pytest.approx(0.02) and np.isnan(adjusted[1])
    assert adjusted[2] == pytest.approx(0.04)
