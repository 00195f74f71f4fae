"""Tests of the continual-improvement statistics (pure: no ROS)."""

from fractions import Fraction
import math

import numpy as np
import pytest
from scipy import stats

from ctrlz_ros.core.statistics import (
    moments, ReturnsError, rho_gaussian_from_moments, rho_mann_whitney_rows,
    rho_mean_from_means, TESTS, TIES, validate_returns)
# The reference (NaN-padded) forms: the oracles of the production kernels above.
from oracles import padded, rho, rho_gaussian, rho_mann_whitney, rho_mean, rho_pair


def scipy_rho(current, rows):
    return np.array([stats.mannwhitneyu(current, row).statistic / (len(current) * len(row))
                     for row in rows])


def samples(rng, kind, k=40):
    """Return (current, rows) of random evaluations of unequal sizes."""
    sizes = rng.integers(1, 25, size=k)
    if kind == 'normal':
        rows = [rng.normal(rng.normal(0, 2), 1 + rng.random(), size=m) for m in sizes]
        current = rng.normal(0, 1.5, size=20)
    elif kind == 'tied':
        rows = [rng.integers(0, 4, size=m).astype(float) for m in sizes]
        current = rng.integers(0, 4, size=17).astype(float)
    else:  # every return equal, as in a solved InvertedPendulum
        rows = [np.full(m, 1000.0) for m in sizes]
        current = np.full(20, 1000.0)
    return current, rows


# -- Mann-Whitney -----------------------------------------------------------------------------

@pytest.mark.parametrize('kind', ['normal', 'tied', 'equal'])
def test_mann_whitney_matches_scipy_u_over_nm(kind):
    rng = np.random.default_rng(1)
    current, rows = samples(rng, kind)
    expected = scipy_rho(current, rows)
    matrix, counts = padded(rows)
    np.testing.assert_allclose(rho_mann_whitney(current, matrix, counts), expected,
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(rho('mann_whitney', current, matrix, counts), expected,
                               rtol=0, atol=1e-15)
    # The production kernel, from each row's returns in any order, is bit-equal.
    np.testing.assert_array_equal(
        rho_mann_whitney_rows(current, np.concatenate(rows), counts),
        rho_mann_whitney(current, matrix, counts))
    np.testing.assert_array_equal(
        rho_mann_whitney_rows(current, np.concatenate([np.sort(r) for r in rows]), counts),
        rho_mann_whitney(current, matrix, counts))
    if kind == 'equal':
        np.testing.assert_array_equal(expected, 0.5)


def test_mann_whitney_ties_count_half_not_zero():
    # The paper's eq. (1) would give 0 here; ties count one half.
    assert rho_pair('mann_whitney', [1000.0] * 20, [1000.0] * 20) == 0.5
    # 1 > 0 and 1 == 1 against [0, 1]; 0 == 0 and 0 < 1: (1 + 0.5 + 0.5 + 0) / 4.
    assert rho_pair('mann_whitney', [0.0, 1.0], [0.0, 1.0]) == 0.5
    assert rho_pair('mann_whitney', [1.0, 1.0], [0.0, 1.0]) == 0.75
    assert rho_pair('mann_whitney', [5.0], [1.0, 2.0, 9.0]) == pytest.approx(2 / 3)


def paper_rho(current, rows, ties):
    """The paper's eq. (1) as written, (1/nm) sum_i sum_j 1(c_i > p_j), in exact fractions;
    ``ties='half'`` adds one half per tie (ours)."""
    result = []
    for row in rows:
        greater = sum(1 for c in current for p in row if c > p)
        equal = sum(1 for c in current for p in row if c == p)
        count = Fraction(greater) + (Fraction(equal, 2) if ties == 'half' else 0)
        result.append(float(count / (len(current) * len(row))))
    return np.array(result)


@pytest.mark.parametrize('ties', TIES)
def test_mann_whitney_ties_setting_is_the_double_sum_exactly(ties):
    # Integer returns from a few levels: most pairs tie. The kernel, the oracle and the
    # literal double sum agree bit for bit (integer counts over n m, correctly rounded once).
    rng = np.random.default_rng(12)
    for trial in range(60):
        levels = int(rng.integers(1, 5))
        rows = [rng.integers(0, levels, size=int(rng.integers(1, 12))).astype(float)
                for _ in range(int(rng.integers(1, 20)))]
        current = rng.integers(0, levels, size=int(rng.integers(1, 15))).astype(float)
        expected = paper_rho(current, rows, ties)
        matrix, counts = padded(rows)
        np.testing.assert_array_equal(
            rho_mann_whitney_rows(current, np.concatenate(rows), counts, ties), expected)
        np.testing.assert_array_equal(rho_mann_whitney(current, matrix, counts, ties=ties),
                                      expected)
        np.testing.assert_array_equal(rho('mann_whitney', current, matrix, counts, ties=ties),
                                      expected)
        if ties == 'half':  # unchanged: the default is the U statistic over n m
            np.testing.assert_array_equal(
                rho_mann_whitney_rows(current, np.concatenate(rows), counts), expected)
            np.testing.assert_allclose(expected, scipy_rho(current, rows), rtol=0,
                                       atol=1e-15)


def test_mann_whitney_ties_zero_is_the_papers_eq_1():
    assert rho_pair('mann_whitney', [1000.0] * 20, [1000.0] * 20, ties='zero') == 0.0
    assert rho_pair('mann_whitney', [0.0, 1.0], [0.0, 1.0], ties='zero') == 0.25
    assert rho_pair('mann_whitney', [1.0, 1.0], [0.0, 1.0], ties='zero') == 0.5
    assert rho_pair('mann_whitney', [2.0], [1.0], ties='zero') == 1.0
    with pytest.raises(ValueError, match='unknown ties'):
        rho_mann_whitney_rows([1.0], np.array([1.0]), [1], 'third')


@pytest.mark.parametrize('test', ['gaussian', 'mean'])
def test_ties_setting_leaves_the_gaussian_and_mean_tests_alone(test):
    rng = np.random.default_rng(13)
    current, rows = samples(rng, 'tied')
    rows = [row for row in rows if len(row) >= 2]
    matrix, counts = padded(rows)
    np.testing.assert_array_equal(rho(test, current, matrix, counts, ties='zero'),
                                  rho(test, current, matrix, counts))


def test_mann_whitney_saturates_and_is_order_invariant():
    rng = np.random.default_rng(2)
    rows = [rng.normal(100, 1, size=20), rng.normal(50, 1, size=7)]
    matrix, counts = padded(rows)
    np.testing.assert_array_equal(rho_mann_whitney(rng.normal(0, 1, 20), matrix, counts), 0.0)
    np.testing.assert_array_equal(rho_mann_whitney(rng.normal(200, 1, 20), matrix, counts), 1.0)
    current = rng.normal(75, 30, 20)
    shuffled = matrix.copy()
    shuffled[0] = rng.permutation(shuffled[0])
    np.testing.assert_array_equal(rho_mann_whitney(current[::-1], shuffled, counts),
                                  rho_mann_whitney(current, matrix, counts))


def test_empty_history_gives_empty_rho():
    for test in TESTS:
        result = rho(test, [1.0, 2.0], np.zeros((0, 0)), np.zeros(0, dtype=np.int64))
        assert result.shape == (0,)
    empty = rho_mann_whitney_rows([1.0], np.zeros(0), np.zeros(0, dtype=np.int64))
    assert empty.shape == (0,)


# -- Gaussian ---------------------------------------------------------------------------------

def test_gaussian_matches_closed_form_with_scipy_norm():
    rng = np.random.default_rng(3)
    current, rows = samples(rng, 'normal')
    rows = [row for row in rows if len(row) >= 2]
    matrix, counts = padded(rows)
    mu = current.mean() - np.array([row.mean() for row in rows])
    sigma = np.sqrt(current.var(ddof=1) + np.array([row.var(ddof=1) for row in rows]))
    expected = 1.0 - stats.norm.cdf(-mu / sigma)
    result = rho_gaussian(current, matrix, counts)
    np.testing.assert_allclose(result, expected, rtol=1e-10, atol=1e-14)
    assert 0.0 < result.min() < 0.5 < result.max() < 1.0

    means = np.array([moments(row)[0] for row in rows])
    variances = np.array([moments(row)[1] for row in rows])
    mean, variance = moments(current)
    np.testing.assert_allclose(rho_gaussian_from_moments(mean, variance, means, variances),
                               expected, rtol=1e-10, atol=1e-14)


def test_gaussian_lower_tail_is_accurate():
    # rho far below the threshold must not round to 0 early: relative accuracy in the tail.
    current = np.array([0.0, 1.0])
    previous = np.array([[12.0, 13.0]])
    mu, sigma = -12.0, 1.0  # both variances are 0.5
    result = rho_gaussian(current, previous, np.array([2]))[0]
    assert result == pytest.approx(stats.norm.cdf(mu / sigma), rel=1e-12)
    assert 0.0 < result < 1e-30


def test_gaussian_sigma_zero_cases():
    constant = np.array([[5.0, 5.0, 5.0], [7.0, 7.0, 7.0], [9.0, 9.0, 9.0]])
    counts = np.array([3, 3, 3])
    np.testing.assert_array_equal(rho_gaussian([7.0, 7.0], constant, counts), [1.0, 0.5, 0.0])
    # A constant that is not exactly representable still gives sigma == 0 exactly.
    assert rho_pair('gaussian', [0.1] * 20, [0.1] * 7) == 0.5
    np.testing.assert_array_equal(
        rho_gaussian_from_moments(7.0, 0.0, [5.0, 7.0, 9.0], [0.0, 0.0, 0.0]), [1.0, 0.5, 0.0])
    # One constant side, one spread: the ordinary formula.
    assert rho_pair('gaussian', [1.0, 1.0], [0.0, 2.0]) == 0.5
    # mu = 1, sigma^2 = 0 + 2.
    expected = stats.norm.cdf(1 / 2 ** 0.5)
    assert rho_pair('gaussian', [2.0, 2.0], [0.0, 2.0]) == pytest.approx(expected, rel=1e-12)


def test_gaussian_needs_two_returns():
    with pytest.raises(ReturnsError, match='at least 2 returns.*current has 1'):
        rho_gaussian([1.0], np.array([[1.0, 2.0]]), np.array([2]))
    with pytest.raises(ReturnsError, match='at least 2 returns.*previous row 1 has 1'):
        rho_gaussian([1.0, 2.0], np.array([[1.0, 2.0], [3.0, np.nan]]), np.array([2, 1]))
    with pytest.raises(ReturnsError, match='at least 2 returns'):
        rho_gaussian_from_moments(1.0, math.nan, [1.0], [1.0])
    with pytest.raises(ReturnsError, match='row 0'):
        rho_gaussian_from_moments(1.0, 1.0, [1.0], [math.nan])


# -- mean -------------------------------------------------------------------------------------

def test_mean_test_compares_means():
    matrix, counts = padded([[1.0, 3.0], [2.0, 2.0, 2.0], [0.0, 5.0, 10.0]])
    # current mean 2: above 2 (row 0)? equal; row 1 equal; row 2 (mean 5) lower.
    np.testing.assert_array_equal(rho_mean([1.0, 3.0], matrix, counts), [0.5, 0.5, 0.0])
    np.testing.assert_array_equal(rho_mean([10.0], matrix, counts), [1.0, 1.0, 1.0])
    np.testing.assert_array_equal(rho_mean_from_means(2.0, [1.0, 2.0, 5.0]), [1.0, 0.5, 0.0])


def test_mean_test_same_returns_in_another_order_are_equal():
    rng = np.random.default_rng(4)
    current = rng.normal(812.3, 50.0, size=20)
    rows = [rng.permutation(current) for _ in range(30)]
    matrix, counts = padded(rows)
    np.testing.assert_array_equal(rho_mean(current, matrix, counts), 0.5)
    # moments() is exactly order-invariant, so the from-means form needs no tolerance.
    means = np.array([moments(row)[0] for row in rows])
    np.testing.assert_array_equal(rho_mean_from_means(moments(current)[0], means), 0.5)
    # A real difference, however small relative to the returns, is not rounded away.
    assert rho_pair('mean', current + 1e-9, current) == 1.0
    assert rho_pair('mean', current - 1e-9, current) == 0.0


# -- validation -------------------------------------------------------------------------------

def test_validate_returns_accepts_and_copies():
    source = np.array([1, 2, 3], dtype=np.int32)
    result = validate_returns(source)
    assert result.dtype == np.float64 and result.tolist() == [1.0, 2.0, 3.0]
    result[0] = 99.0
    assert source[0] == 1
    floats = np.array([0.5, 1.5])
    assert validate_returns(floats) is not floats


@pytest.mark.parametrize('returns, message', [
    ([], 'is empty'),
    ([[1.0, 2.0]], r'must be 1-D, got shape \(1, 2\)'),
    (3.0, r'must be 1-D, got shape \(\)'),
    ([1.0, 2.0, 3.0, float('nan')], 'NaN at index 3'),
    ([1.0, float('inf')], 'inf at index 1'),
    ([float('-inf')], '-inf at index 0'),
    (['1.0', '2.0'], 'real numbers'),
    ([1.0, None], 'real numbers'),
    ([1 + 2j], 'real numbers'),
])
def test_validate_returns_rejects(returns, message):
    with pytest.raises(ReturnsError, match=message):
        validate_returns(returns)


def test_validate_returns_names_and_min_size():
    with pytest.raises(ReturnsError, match='current has 1 value.*at least 2'):
        validate_returns([1.0], name='current', min_size=2)
    assert isinstance(ReturnsError('x'), ValueError)


def test_nan_returns_rejected_by_every_test():
    matrix, counts = padded([[1.0, 2.0]])
    for test in TESTS:
        with pytest.raises(ReturnsError, match='current holds NaN at index 1'):
            rho(test, [1.0, np.nan], matrix, counts)


@pytest.mark.parametrize('previous, counts, message', [
    (np.array([[1.0, np.nan]]), [2], 'row 0 holds NaN at index 1'),
    (np.array([[1.0, 0.0]]), [1], 'NaN-padded after 1'),
    (np.array([[1.0, np.inf]]), [2], 'row 0 holds inf at index 1'),
    (np.array([[1.0, 2.0]]), [3], r'counts\[0\] = 3 is outside'),
    (np.array([[1.0, 2.0]]), [0], r'counts\[0\] = 0 is outside'),
    (np.array([1.0, 2.0]), [2], 'must be a'),
    (np.array([[1.0, 2.0]]), [2, 2], 'counts must have shape'),
    (np.array([[1.0, 2.0]]), [2.0], 'integers'),
])
def test_bad_previous_matrix_rejected(previous, counts, message):
    for test in TESTS:
        with pytest.raises(ReturnsError, match=message):
            rho(test, [1.0, 2.0], previous, np.asarray(counts))


def test_unknown_test_lists_the_tests():
    with pytest.raises(ValueError, match='mann_whitney, gaussian, mean') as info:
        rho('t_test', [1.0], np.array([[1.0]]), np.array([1]))
    assert not isinstance(info.value, ReturnsError)
    with pytest.raises(ValueError, match="unknown test 'MEAN'"):
        rho_pair('MEAN', [1.0], [1.0])
    assert TESTS == ('mann_whitney', 'gaussian', 'mean')


# -- moments ----------------------------------------------------------------------------------

def test_moments_are_exact_for_constants_and_order_invariant():
    assert moments([0.1] * 20) == (0.1, 0.0)
    assert math.isnan(moments([3.0])[1]) and moments([3.0])[0] == 3.0
    rng = np.random.default_rng(5)
    values = rng.normal(1e3, 7.0, size=33)
    mean, variance = moments(values)
    assert mean == pytest.approx(values.mean(), rel=1e-15)
    assert variance == pytest.approx(values.var(ddof=1), rel=1e-12)
    for _ in range(5):
        assert moments(rng.permutation(values)) == (mean, variance)
