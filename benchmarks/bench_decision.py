#!/usr/bin/env python3
"""
Time one Ctrl-Z decision against a long history, and check it against scipy.

Builds a History of ``--checkpoints`` evaluations of ``--returns`` returns each (timing each
add), then times :func:`ctrlz_ros.core.decision.decide` for each test (median, p95, p99 over
``--repeats`` decisions), beside :func:`ctrlz_ros.core.decision.rho_against_history` (rho against
every checkpoint) and a Python loop over ``scipy.stats.mannwhitneyu`` computing U / (n m), and
checks that they give the same rho and the same decision.

Each repeat decides on a fresh current evaluation: timing one evaluation over and over lets
the CPU's branch predictor learn the searches and flatters search-based code severalfold.

Run from the repository root with the venv's python: ``python -m benchmarks.bench_decision``.
"""

import argparse
import os
import sys
import time

import numpy as np

from ctrlz_ros.core.decision import decide, rho_against_history
from ctrlz_ros.core.history import History
from ctrlz_ros.core.statistics import TESTS


def timed(function, arguments):
    """Return the duration of ``function(a)`` for each ``a``, in microseconds."""
    durations = []
    for argument in arguments:
        start = time.perf_counter_ns()
        function(argument)
        durations.append((time.perf_counter_ns() - start) / 1e3)
    return np.array(durations)


# Long on purpose: one timing block per figure the script prints, in print order.
def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--checkpoints', type=int, default=1000, help='history size K')
    parser.add_argument('--returns', type=int, default=20, help='returns per evaluation M')
    parser.add_argument('--repeats', type=int, default=1000, help='timed decisions per test')
    parser.add_argument('--test', choices=TESTS + ('all',), default='all')
    parser.add_argument('--scipy-repeats', type=int, default=5,
                        help='timed runs of the (slow) scipy loop')
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)
    tests = TESTS if args.test == 'all' else (args.test,)

    rng = np.random.default_rng(args.seed)
    history = History()
    adds = []
    for checkpoint_id in range(args.checkpoints):
        # A noisy learning curve: means drift up, spread varies.
        level = 10.0 * np.sqrt(checkpoint_id) + rng.normal(0.0, 20.0)
        returns = rng.normal(level, rng.uniform(5.0, 40.0), args.returns)
        start = time.perf_counter_ns()
        history.add(checkpoint_id, returns)
        adds.append((time.perf_counter_ns() - start) / 1e3)
    currents = [rng.normal(rng.uniform(0.0, 10.0 * np.sqrt(args.checkpoints)), 20.0,
                           args.returns) for _ in range(args.repeats)]
    new_id = args.checkpoints
    ids = np.array(history.ids())
    counts = history.summary()[1]

    print(f'history: {args.checkpoints} checkpoints x {args.returns} returns, '
          f'{args.repeats} decisions per test')
    print(f'load average: {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    late = np.array(adds[-max(1, len(adds) // 10):])
    print(f'add a checkpoint: median {np.median(adds):.1f} us, last tenth median '
          f'{np.median(late):.1f} us, p99 {np.percentile(adds, 99):.1f} us')
    print(f'{"test":<14}{"decide median":>15}{"p95":>11}{"p99":>11}{"every rho median":>18}')
    medians = {}
    for test in tests:
        for current in currents[:3]:  # warm up
            decide(new_id, current, history, test=test)
        durations = timed(lambda c: decide(new_id, c, history, test=test), currents)
        every = timed(lambda c: rho_against_history(test, c, history), currents)
        medians[test] = np.median(durations)
        print(f'{test:<14}{np.median(durations):>12.1f} us{np.percentile(durations, 95):>8.1f} us'
              f'{np.percentile(durations, 99):>8.1f} us{np.median(every):>15.1f} us')
        # decide() (overlapping rows only, for Mann-Whitney) finds the minimum of every rho.
        for current in currents[:50]:
            full = rho_against_history(test, current, history)[1]
            assert decide(new_id, current, history, test=test).min_rho == full.min(), test

    if 'mann_whitney' not in tests:
        return 0
    try:
        from scipy.stats import mannwhitneyu
    except ImportError:
        print('scipy is not installed: no reference timing')
        return 0
    values = history.values()
    bounds = np.concatenate([[0], np.cumsum(counts)])
    rows = [values[bounds[k]:bounds[k + 1]] for k in range(ids.size)]

    def scipy_loop(current):
        return np.array([mannwhitneyu(current, row).statistic / (current.size * row.size)
                         for row in rows])

    reference = scipy_loop(currents[0])
    fast = rho_against_history('mann_whitney', currents[0], history)[1]
    same = bool(np.allclose(fast, reference, rtol=0.0, atol=1e-12))
    loop = timed(scipy_loop, currents[:args.scipy_repeats])
    print(f'{"scipy loop":<14}{np.median(loop):>12.1f} us  (mannwhitneyu per checkpoint, '
          f'median of {len(loop)})')
    print(f'same rho as scipy: {same}; max |difference| {np.max(np.abs(fast - reference)):.1e}')
    print(f'speed-up of decide(mann_whitney) over the scipy loop: '
          f'{np.median(loop) / medians["mann_whitney"]:.0f}x')
    return 0 if same else 1


if __name__ == '__main__':
    sys.exit(main())
