"""The pre-registered judgement of ``preset:=recommended``: ``python -m experiments judge``.

``docs/results/PREREGISTRATION_recommended.md`` fixed, before any confirmation run, how the
recommended configuration is judged against the baseline of the same seed, in mean lifetime
return (every episode the agent lived):

- **not worse anywhere**: no primary comparison ((a); (c) pooled; (d) per environment) is lower
  with a p-value below 0.05 *before* any correction;
- **better where collapses happen**: in each (d) environment where at least 5 of the 10
  baselines collapse, the recommended cell is higher with a Holm-adjusted p below 0.05 (Holm
  over (d)'s four comparisons: the paper's cell and this one, in both environments);
- the default stays the paper's unless both hold.

The outcome is known before a study is whole in two cases: a complete comparison that is
lower, and a (d) environment that requires "better" where even the best case cannot reach it
(each missing pair far above its baseline still leaves the sign-flip p at 0.05 or more; Holm
only raises it). Both are what the rule gives at ten seeds whatever the missing seeds show.

The tests are those of the pre-registration: (a) the exact sign-flip test on 20 differences,
(c) the exact sign test over the 30 differences of six cells pooled, (d) the exact sign-flip
test on 10 differences per environment. This module reads the committed runs of the three
studies and applies exactly that, so the decision is a command rather than a reading of
tables; while a study still lacks seeds it says what is missing and what the data say so far.
:func:`judge` is the rule on numbers alone; :func:`load` gathers them from the runs.
"""

from dataclasses import asdict, dataclass, field
import json
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from experiments.collapses import collapses, floor_for
from experiments.report import group, load_runs, seed_differences
from experiments.stats import format_p, holm, sign_flip_test, sign_test

RECOMMENDED = 'ctrlz-rolling:recommended@0.05'
PAPER = 'ctrlz-mann_whitney:paper'
ALPHA = 0.05
#: (d): the baselines (of 10) that must collapse before an environment requires "better".
MIN_COLLAPSING = 5
#: The pairs each study was pre-registered with.
PLANNED = {'a': 20, 'c': 30, 'd': 10}
#: Where each study's committed runs are, under the results directory.
STUDY_DIRS = {'a': 'threshold_rec', 'c': 'randomized_rec', 'd': 'collapse'}


@dataclass(frozen=True)
class Collapsing:
    """(d), one environment: the per-seed differences and how many baselines collapse."""

    recommended: Tuple[float, ...]  #: the recommended cell minus its seed's baseline
    paper: Tuple[float, ...]        #: the paper's cell minus its seed's baseline
    collapsed: int                  #: baselines with at least one collapse
    baselines: int                  #: baselines finished


@dataclass
class Comparison:
    """One primary comparison of the recommended cell against the baseline."""

    study: str
    pairs: int
    planned: int
    effect: str           #: the mean difference, or the signs for the pooled sign test
    p: float              #: uncorrected two-sided p
    direction: float      #: > 0 above the baseline, < 0 below
    p_holm: Optional[float] = None  #: (d) only, once the whole family is in
    #: (d) only: the smallest p the missing pairs can give (:func:`best_case_p`; with none
    #: missing, the p itself)
    p_best: Optional[float] = None

    @property
    def complete(self) -> bool:
        return self.pairs >= self.planned

    @property
    def lower(self) -> bool:
        return self.direction < 0 and self.p < ALPHA


@dataclass
class Judgement:
    comparisons: List[Comparison]
    #: per (d) environment: 'required' (>= 5 collapsing), 'not required' or 'pending'
    better_needed: Dict[str, str]
    #: per (d) environment where it is required: met or not (None: pending)
    better_met: Dict[str, Optional[bool]]
    not_worse: Optional[bool]   #: None while a comparison is incomplete and none is lower
    better: Optional[bool]
    outcome: str                #: 'recommended', 'paper' or 'pending'
    missing: List[str] = field(default_factory=list)


def best_case_p(differences: Sequence[float], planned: int) -> float:
    """
    :return: The sign-flip p of ``differences`` completed to ``planned`` pairs with each
        missing one far above its baseline (larger than the sum of every |difference| so far,
        so that only the assignments giving all of them one sign can be as extreme): the
        smallest p the missing pairs can bring, 2 / 2^k times the one-sided p so far.
    """
    missing = max(0, planned - len(differences))
    far = 1.0 + float(np.abs(np.asarray(differences, float)).sum())
    return sign_flip_test(list(differences) + [far] * missing)


def judge(a: Sequence[float], c: Sequence[float],
          d: Mapping[str, Collapsing]) -> Judgement:
    """
    Apply the pre-registered rule to the per-seed differences (recommended minus baseline).

    A complete comparison that is lower decides for the paper's default at once (both criteria
    must hold); otherwise the outcome is 'pending' until every study has its planned pairs.
    """
    comparisons = []
    p_a = sign_flip_test(a) if len(a) else float('nan')
    comparisons.append(Comparison('(a) REINFORCE, InvertedPendulum, 1M steps', len(a),
                                  PLANNED['a'], f'{np.mean(a):+.1f}' if len(a) else '—', p_a,
                                  float(np.mean(a)) if len(a) else 0.0))
    above, below, p_c = sign_test(c)
    comparisons.append(Comparison('(c) DDPG and TD3, randomized, pooled', len(c), PLANNED['c'],
                                  f'{above} above, {below} below, {len(c) - above - below} tied',
                                  p_c, float(above - below)))
    family = []  # (d)'s four comparisons, the recommended ones first
    for variant in ('recommended', 'paper'):
        for env, cell in sorted(d.items()):
            diffs = getattr(cell, variant)
            family.append((variant, env, diffs,
                           sign_flip_test(diffs) if diffs else float('nan')))
    whole = all(len(diffs) >= PLANNED['d'] for _, _, diffs, _ in family) and len(family) == 4
    adjusted = holm([p for *_, p in family]) if whole else [None] * len(family)
    rec_by_env = {}
    for (variant, env, diffs, p), p_holm in zip(family, adjusted):
        if variant == 'recommended':
            rec_by_env[env] = Comparison(
                f'(d) DDPG, {env}, 300k steps', len(diffs), PLANNED['d'],
                f'{np.mean(diffs):+.1f}' if diffs else '—', p,
                float(np.mean(diffs)) if diffs else 0.0, p_holm,
                best_case_p(diffs, PLANNED['d']))
    comparisons += rec_by_env.values()

    missing = [f'{cmp.study}: {cmp.pairs} of {cmp.planned} pairs'
               for cmp in comparisons if not cmp.complete]
    missing += [f'(d) the paper\'s cell, {env}: {len(diffs)} of {PLANNED["d"]} pairs'
                for variant, env, diffs, _ in family
                if variant == 'paper' and len(diffs) < PLANNED['d']]
    lower = [cmp for cmp in comparisons if cmp.lower]
    not_worse = False if any(cmp.complete for cmp in lower) else (
        None if missing or lower else True)

    better_needed, better_met = {}, {}
    for env, cell in sorted(d.items()):
        rec = rec_by_env[env]
        if cell.baselines < PLANNED['d'] and cell.collapsed < MIN_COLLAPSING:
            better_needed[env] = 'pending'
            continue
        better_needed[env] = 'required' if cell.collapsed >= MIN_COLLAPSING else 'not required'
        if better_needed[env] == 'required':
            if rec.p_holm is not None:
                better_met[env] = bool(rec.direction > 0 and rec.p_holm < ALPHA)
            else:  # out of reach already (Holm only raises p), or still open
                better_met[env] = False if rec.p_best >= ALPHA else None
    if any(v is False for v in better_met.values()):
        better = False
    elif 'pending' in better_needed.values() or any(v is None for v in better_met.values()):
        better = None
    else:
        better = True

    if not_worse is False or better is False:
        outcome = 'paper'
    elif not_worse and better:
        outcome = 'recommended'
    else:
        outcome = 'pending'
    return Judgement(comparisons, better_needed, better_met, not_worse, better, outcome,
                     missing)


def _differences(runs, variant: str, env: Optional[str] = None) -> List[float]:
    """:return: ``variant`` minus the baseline of the same (env, algo, seed), in mean lifetime
    return, cell by cell (:func:`experiments.report.seed_differences`); with ``env``, that
    environment's cells only."""
    by_key = group(runs)
    return [d for e, algo in sorted({(r.env, r.algo) for r in runs}) if env in (None, e)
            for d in seed_differences(by_key, e, algo, variant)]


def load(results: Path) -> Tuple[List[float], List[float], Dict[str, Collapsing]]:
    """:return: (a)'s and (c)'s differences and (d) per environment, from the committed runs
    under ``results`` (``docs/results``: each study's ``runs/`` snapshot)."""
    loaded = {}
    for study, name in STUDY_DIRS.items():
        runs_dir = results / name / 'runs'
        if not runs_dir.is_dir():
            raise FileNotFoundError(f'no runs of study ({study}) in {runs_dir}')
        loaded[study], _ = load_runs(runs_dir)
    d = {}
    for env in sorted({r.env for r in loaded['d']}):
        base = [r for r in loaded['d'] if r.env == env and r.variant == 'baseline']
        floor = floor_for(env)
        d[env] = Collapsing(tuple(_differences(loaded['d'], RECOMMENDED, env)),
                            tuple(_differences(loaded['d'], PAPER, env)),
                            sum(bool(collapses(r.episodes, floor)) for r in base), len(base))
    return _differences(loaded['a'], RECOMMENDED), _differences(loaded['c'], RECOMMENDED), d


def render(j: Judgement, d: Mapping[str, Collapsing]) -> List[str]:
    """:return: The judgement as lines of text, criterion by criterion."""
    lines = ['The recommended configuration (preset:=recommended) against the baseline of the '
             'same seed, in mean lifetime return, as docs/results/PREREGISTRATION_recommended.md '
             'fixes the judgement.', '']
    for cmp in j.comparisons:
        holm_text = '' if cmp.p_holm is None else f', Holm-adjusted p {format_p(cmp.p_holm)}'
        if cmp.p_best is not None and not cmp.complete:
            holm_text += (f' (the best case, each missing pair far above its baseline: '
                          f'p {format_p(cmp.p_best)})')
        lines.append(f'  {cmp.study}: {cmp.pairs} of {cmp.planned} pairs, {cmp.effect}, '
                     f'p {format_p(cmp.p)}{holm_text}' + ('  LOWER' if cmp.lower else ''))
    for env, cell in sorted(d.items()):
        lines.append(f'  (d) {env}: {cell.collapsed} of {cell.baselines} baselines collapse '
                     f'(>= {MIN_COLLAPSING} of 10 make "better" required): '
                     f'{j.better_needed[env]}'
                     + (', and out of reach' if j.better_met.get(env) is False
                        and j.missing else ''))
    yes = {True: 'yes', False: 'NO', None: 'pending'}
    lines += ['', f'Not worse anywhere (no comparison lower at uncorrected p < {ALPHA}): '
              f'{yes[j.not_worse]}',
              f'Better where collapses happen (Holm-adjusted p < {ALPHA} where required): '
              f'{yes[j.better]}']
    if j.missing:
        lines.append('Missing: ' + '; '.join(j.missing))
    early = (' (known before every pair is in: the missing pairs cannot change it)'
             if j.missing else '')
    lines.append({'recommended': 'Outcome: preset:=recommended becomes the default.',
                  'paper': f"Outcome: the default stays the paper's{early}.",
                  'pending': "Outcome: pending; until then the default stays the paper's."}
                 [j.outcome])
    return lines


def main(results: Path, as_json: bool = False) -> int:
    """The ``judge`` command. :return: 0, or 1 when a study's runs are not there."""
    try:
        a, c, d = load(results)
    except FileNotFoundError as exc:
        print(f'judge: {exc}')
        return 1
    j = judge(a, c, d)
    if as_json:
        print(json.dumps(asdict(j), indent=1, default=str))
    else:
        print('\n'.join(render(j, d)))
    return 0
