"""Paired cells, seed by seed (a table of the report): every supervised variant against the
baseline, and a labelled variant (``ctrlz-<test>:<label>@t``) against the same grid's unlabelled
one (``ctrlz-<test>@t``).

A trainer that awaits each decision (``await_decision_s``, the default) runs the same run each
time on one machine, supervisor included. Two cells that differ in one setting (the revert cap,
say) then agree episode for episode until that setting first changes something, and every
difference between them comes from it; a supervised run and its seed's baseline agree until the
first evaluation phase (rolling: until the first revert). The table says in how many seeds the
two runs never part, at which episode they part where they do, and the mean paired difference of
the mean lifetime return over seeds, with a bootstrap CI that resamples the seeds (pairs stay
together), the exact sign-flip test that decides and the Wilcoxon signed-rank test beside it.
The pairing is valid whatever the runs share (seeds are the units); it narrows the CI
only as far as the two runs of a seed are alike, so where they part at once (a baseline run on
another CPU) it gains little over the unpaired comparison.
"""

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

from experiments.episodes import Episodes
from experiments.stats import format_p, paired_comparison, rng_for

#: The columns of episodes.csv that two runs must share, episode by episode, to be the same run.
FIELDS = ('env_step', 'phase', 'return_', 'length', 'checkpoint', 'reverted')
#: Against the baseline, which freezes no checkpoint (its column is -1 throughout), the same run
#: is the same episodes without it.
BASELINE_FIELDS = tuple(f for f in FIELDS if f != 'checkpoint')


@dataclass(frozen=True)
class Pair:
    """One seed's two runs."""

    seed: int
    #: The index of the first episode where they differ (None: the same run throughout).
    parted_at: Optional[int]
    episodes: int  #: the episodes of the run it is paired with
    difference: float  #: its mean lifetime return minus that of the run it is paired with


def unlabelled(variant: str) -> Optional[str]:
    """:return: ``variant`` without its ``:<label>`` (None when it has none)."""
    head, colon, rest = variant.partition(':')
    if not colon:
        return None
    _, at, threshold = rest.partition('@')
    return head + at + threshold


def first_difference(a: Episodes, b: Episodes,
                     fields: Sequence[str] = FIELDS) -> Optional[int]:
    """:return: The index of the first episode where ``a`` and ``b`` differ in any of ``fields``
    (the shorter one's length when one is a prefix of the other), or None."""
    n = min(len(a), len(b))
    differs = np.zeros(n, dtype=bool)
    for name in fields:
        differs |= getattr(a, name)[:n] != getattr(b, name)[:n]
    where = np.flatnonzero(differs)
    if len(where):
        return int(where[0])
    return None if len(a) == len(b) else n


def pairs(res) -> List[Tuple[str, str, str, str, List[Pair]]]:
    """:return: ``(env, algo, variant, against, pairs by seed)`` for every supervised variant of
    ``res`` against the baseline, and for every labelled one against its unlabelled one, where
    that ran too, over the seeds both have."""
    found = []
    for env in res.envs:
        for algo in res.algos:
            for v in res.others:
                for base in ('baseline', unlabelled(v)):
                    if base is None or (env, algo, base) not in res.by_key:
                        continue
                    theirs = {r.seed: r for r in res.by_key[(env, algo, base)]}
                    seeds = [(r, theirs[r.seed]) for r in res.by_key.get((env, algo, v), ())
                             if r.seed in theirs]
                    fields = BASELINE_FIELDS if base == 'baseline' else FIELDS
                    if seeds:
                        found.append((env, algo, v, base, [
                            Pair(r.seed, first_difference(r.episodes, u.episodes, fields),
                                 len(u.episodes), float(r.lifetime - u.lifetime))
                            for r, u in seeds]))
    return found


def paired_table(res) -> List[str]:
    """The report's section on paired cells (empty when the grid has none)."""
    found = pairs(res)
    if not found:
        return []
    lines = ['', '## Paired cells, seed by seed: each variant against the baseline, and a '
             'labelled variant against its unlabelled one', '',
             'With decisions awaited, the two runs of a seed on one machine are the same run '
             "until the label's setting first changes something, or, against the baseline, "
             'until the first evaluation phase (rolling: the first revert); the difference is '
             "then theirs alone. A baseline from another CPU parts at once: the pairing (by "
             'seed) is still valid, but gains little over the unpaired comparison.', '',
             'The mean lifetime return counts every episode, training and evaluation. '
             'sign-flip p: the exact two-sided paired permutation test over seeds (it decides '
             'the verdict at 0.05); Wilcoxon p: the signed-rank test, beside it.', '',
             '| env | algo | variant | against | seeds | the same run | parted at episode '
             '(of the run it is paired with) | paired difference [95% CI] | sign-flip p | '
             'Wilcoxon p | verdict |',
             '|---|---|---|---|---:|---:|---|---:|---:|---:|---|']
    for env, algo, v, base, ps in found:
        at = {p.parted_at for p in ps}
        if len(ps) > 1 and len(at) == 1 and None not in at:  # e.g. all at the first evaluation
            parted = [f'{at.pop()} in every seed']
        else:
            parted = [f'{p.parted_at} of {p.episodes} (seed {p.seed})' for p in ps
                      if p.parted_at is not None]
        cmp = paired_comparison([p.difference for p in ps], res.reps,
                                rng_for(res.seed, 'paired', env, algo, v))
        lines.append(f'| {env} | {algo} | {v} | {base} | {len(ps)} | '
                     f'{sum(p.parted_at is None for p in ps)} | {"; ".join(parted) or "—"} | '
                     f'{cmp.mean:+.2f} [{cmp.low:+.2f}, {cmp.high:+.2f}] | '
                     f'{format_p(cmp.p_sign_flip)} | {format_p(cmp.p_wilcoxon)} | '
                     f'{cmp.verdict} |')
    return lines
