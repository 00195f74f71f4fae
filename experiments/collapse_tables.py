"""The report's sections on collapses (study (d)): per cell, and every collapse seed by seed,
by the rules of :mod:`experiments.collapses`."""

from typing import Dict, Iterator, List, Tuple

import numpy as np

from experiments import collapses as collapse_rules


def _with_floor(res) -> Iterator[Tuple[str, str, float]]:
    """:return: ``(env, algo, floor)`` for each cell whose environment has a floor."""
    for env in res.envs:
        floor = collapse_rules.floor_for(env)
        if floor is not None:
            for algo in res.algos:
                yield env, algo, floor


def baseline_collapse_counts(res) -> Dict[Tuple[str, str], Tuple[int, int]]:
    """:return: Per (env, algo) with a floor: how many baseline runs collapse, of how many."""
    counts = {}
    for env, algo, floor in _with_floor(res):
        base = res.by_key.get((env, algo, 'baseline'), [])
        if base:
            counts[(env, algo)] = (sum(bool(res.collapses(r, floor)) for r in base), len(base))
    return counts


def collapse_table(res) -> List[str]:
    """Per (env, algo, variant): runs with a collapse, collapses, recovered, steps to recover
    (:mod:`experiments.collapses`); environments without a floor are left out."""
    rows = []
    for env, algo, floor in _with_floor(res):
        for v in res.variants:
            lst = res.by_key.get((env, algo, v), [])
            if not lst:
                continue
            found = [res.collapses(r, floor) for r in lst]
            events = [c for cs in found for c in cs]
            steps = [c.recovered_after for c in events if c.recovered_after is not None]
            median = f'{np.median(steps):,.0f}' if steps else '—'
            rows.append(f'| {env} | {algo} | {v} | {sum(bool(cs) for cs in found)} of '
                        f'{len(lst)} | {len(events)} | {len(steps)} | {median} |')
    if not rows:
        return []
    return ['', '## Collapses (moving average of 30 training episodes below half its running '
            'maximum, once that reached the floor)', '',
            '| env | algo | variant | runs with a collapse | collapses | recovered | median '
            'env steps to recover |', '|---|---|---|---:|---:|---:|---:|', *rows]


def _collapses_text(cs) -> str:
    """One run's collapses: where each began and whether, and how fast, it recovered."""
    if not cs:
        return 'none'
    each = [f'{c.step / 1000:.0f}k: ' + ('not recovered' if c.recovered_after is None
                                         else f'recovered in {c.recovered_after / 1000:.1f}k')
            for c in cs]
    return f'{len(cs)} ({"; ".join(each)})'


def collapse_by_seed_table(res) -> List[str]:
    """Seed by seed, every collapse of every run (env steps in thousands): where it began and
    whether the run recovered, so each baseline collapse can be read beside the same seed's
    supervised runs."""
    rows = []
    for env, algo, floor in _with_floor(res):
        runs = {v: {r.seed: r for r in res.by_key.get((env, algo, v), [])}
                for v in res.variants}
        for seed in sorted({seed for by_seed in runs.values() for seed in by_seed}):
            cells = [_collapses_text(res.collapses(runs[v][seed], floor))
                     if seed in runs[v] else '—' for v in res.variants]
            rows.append(f'| {env} | {algo} | {seed} | ' + ' | '.join(cells) + ' |')
    if not rows:
        return []
    return ['', '## Every collapse, seed by seed (where it began, in env steps, and whether the '
            'run recovered: back within 10% of its level before the collapse)', '',
            '| env | algo | seed | ' + ' | '.join(res.variants) + ' |',
            '|---|---|---:|' + '---|' * len(res.variants), *rows]
