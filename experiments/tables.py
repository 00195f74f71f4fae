"""The report's tables, one function each: the two CSV files and the sections of results.md."""

import csv
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np

from experiments.collapse_tables import (baseline_collapse_counts, collapse_by_seed_table,
                                         collapse_table)
from experiments.paired import paired_table
from experiments.revert_effect import (around_reverts, below_baseline_by_reverts, REVERT_BINS,
                                       revert_timing)
from experiments.stats import format_p, holm, MIN_SEEDS_FOR_BOOTSTRAP, sign_test, verdict
from experiments.variants import parse_variant


def write_episodes_tidy(runs: Sequence, path: Path) -> None:
    """``episodes_tidy.csv``: every episode of every run, one row each."""
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(('env', 'algo', 'variant', 'seed', 'env_step', 'phase', 'return'))
        for r in runs:
            ep = r.episodes
            for s, ph, ret in zip(ep.env_step.tolist(), ep.phase.tolist(), ep.return_.tolist()):
                w.writerow((r.env, r.algo, r.variant, r.seed, s, ph, repr(ret)))


def write_runs_csv(runs: Sequence, path: Path) -> None:
    """``runs.csv``: one row per run."""
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(('env', 'algo', 'variant', 'seed', 'threshold', 'mean_lifetime_return',
                    'step_weighted_return', 'train_episodes', 'reverts', 'revert_requests',
                    'total_steps', 'eval_steps', 'wall_s', 'lr', 'after_warmup_return',
                    'train_lifetime_return', 'train_step_weighted_return', 'reverts_late',
                    'final_return'))
        for r in sorted(runs, key=lambda r: (r.env, r.algo, r.variant, r.seed)):
            w.writerow((r.env, r.algo, r.variant, r.seed,
                        '' if r.threshold is None else r.threshold, repr(r.lifetime),
                        repr(r.step_weighted), len(r.train_returns), r.reverts,
                        r.done.get('revert_requests', ''), r.total_steps, r.eval_steps,
                        r.wall_s, '' if r.lr is None else r.lr, repr(r.after_warmup),
                        repr(r.train_lifetime), repr(r.train_step_weighted),
                        revert_timing(r.episodes).late, repr(r.final)))


def write_results_md(res, made: List[Tuple[str, str]], src: Path, unfinished: List[str],
                     path: Path, until_step: Optional[int] = None,
                     holm_family: bool = False) -> None:
    """``results.md``: definitions, the tables below, and the figures ``made``; with
    ``holm_family``, the family table (:func:`family_table`) after the results."""
    cut = ([f'**Cut at env step {until_step:,}**: every run counts only the episodes that ended '
            'by then, as a budget of that many steps would have run it.', '']
           if until_step is not None else [])
    lines = ['# ctrlz experiment report', '',
             f'Runs: {len(res.runs)} finished under `{src}`'
             + (f'; {len(unfinished)} unfinished, left out: ' + ', '.join(
                 f'`{u}`' for u in unfinished) if unfinished else '') + '.', '', *cut,
             *definitions(res.reps), *results_table(res), *late_reverts_note(res),
             *(family_table(res) if holm_family else []),
             *poi_aggregate_table(res), *pooled_sign_table(res), *step_weighted_table(res),
             *train_only_tables(res), *after_warmup_table(res), *final_return_table(res),
             *threshold_table(res), *collapse_table(res), *collapse_by_seed_table(res),
             *revert_effect_tables(res), *paired_table(res), '',
             '## Figures', '']
    for title, name in made:
        lines += [f'### {title}', '', f'![{title}]({name})', '']
    lines += ['Tables: `runs.csv` (one row per run), `episodes_tidy.csv` (every episode).', '']
    path.write_text('\n'.join(lines))


def definitions(reps: int) -> List[str]:
    """The definitions of the quantities in the tables."""
    return [
        'Definitions:', '',
        '- **mean lifetime return** (the headline): the mean return over *every* episode the '
        'agent lived, training and evaluation. This is the paper\'s metric: it reports '
        '"training performance ... over 1 million timesteps, including evaluation steps" as '
        'mean lifetime reward, and its evaluation episodes repeat Algorithm 1\'s steps 6-7 '
        '(the current policy with exploration noise, transitions stored), so they are lived '
        'like any other. Mean over seeds with a 95% percentile-bootstrap CI over seeds '
        f'({reps} resamples, seeded). **Training episodes only** is a secondary table.',
        '- **paired difference**: each seed\'s value minus the same seed\'s baseline (or the '
        'run it is paired with), mean over the seeds both have, with a percentile-bootstrap CI '
        'that resamples seeds (pairs together). **sign-flip p**: the exact two-sided paired '
        'permutation test on that mean (all 2^n sign assignments; its smallest possible p is '
        '2/2^n, 0.0625 at n = 5); **Wilcoxon p**: the signed-rank test, beside it. '
        '**verdict**: higher or lower where the sign-flip p < 0.05, else level. Nothing is '
        f'called significant on a bootstrap CI alone: below {MIN_SEEDS_FOR_BOOTSTRAP} seeds '
        'the percentile bootstrap is too narrow.',
        '- **P(improvement)**: rliable\'s probability of improvement of the variant over '
        'the baseline, P(X > Y) + 0.5 P(X = Y) with X, Y the seeds\' mean lifetime '
        'returns; 95% CI from the stratified independent bootstrap (both sides resampled '
        'within each env); the aggregate averages it over envs. It is **unpaired**: it '
        'compares every run of one cell with every run of the other, not seed with seed.',
        '- **reverts / run**: reverts the trainer applied (episodes.csv `reverted`), mean '
        'over seeds; **late**: of all of them, those applied after one or more training '
        'episodes had followed the evaluation (an asynchronous trainer, `await_decision_s:=0` '
        'or a study run before decisions were awaited; Algorithm 1 reverts before the next '
        'step).',
        '- **extra eval steps / run**: env steps spent in evaluation episodes (the baseline '
        'spends none). The budget (total_steps) includes them; the share of the budget is in '
        'parentheses. Rolling evaluation uses the training episodes themselves: 0 extra steps.',
        '- **gain / extra 1k steps**: the paired difference divided by the extra eval steps '
        'in thousands; not defined for 0 extra steps (rolling).',
        '- **step-weighted lifetime return**: every episode\'s return weighted by its length, '
        'i.e. the mean over env steps of everything the agent lived (each step scored with its '
        'episode\'s return), closer to the paper\'s curves against timesteps. Where episode '
        'lengths vary (InvertedPendulum: a few steps while failing, 1,000 once balanced), the '
        'per-episode mean is dominated by the many short early episodes; the step-weighted '
        'mean is not.',
        '- **lifetime return after the warm-up**: the mean over the episodes that start after '
        'the random warm-up (td3/ddpg `start_steps` of the config in force; reinforce has '
        'none).',
        '- **final return**: the mean training-episode return over the last 30,000 env steps '
        'of the run.',
        '- **collapses**: the moving average over 30 training episodes falls below half of its '
        'running maximum after that maximum reached the environment\'s floor '
        '(InvertedPendulum 100, Hopper 500; no rule for other environments); **recovered**: '
        'back within 10% of the running maximum at the collapse, after that many env steps.',
        '- **around the reverts**: for each revert applied, the mean return of the N = 30 '
        'training episodes before it (the policy rejected) and of the 30 after it (training '
        'from the restored checkpoint), and the restored checkpoint\'s evaluation mean; '
        '**runs below their own seed\'s baseline, by reverts**: supervised runs whose mean '
        'lifetime return is below the baseline run of the same env, algo and seed, among those '
        'with no revert, 1-2 and 3 or more.', '']


def _paired_cells(cmp) -> str:
    """The paired columns of a row: difference [CI] | sign-flip p | Wilcoxon p | verdict."""
    if cmp is None:
        return '— | — | — | —'
    return (f'{cmp.mean:+.2f} [{cmp.low:+.2f}, {cmp.high:+.2f}] (n={cmp.n}) | '
            f'{format_p(cmp.p_sign_flip)} | {format_p(cmp.p_wilcoxon)} | {cmp.verdict}')


PAIRED_HEAD = ('paired difference over baseline [95% CI] | sign-flip p | Wilcoxon p | verdict')


def results_table(res) -> List[str]:
    """One row per (env, algo, variant): return, P(improvement), reverts, eval steps, the
    paired comparison with the baseline."""
    lines = ['## Results: mean lifetime return (every episode, training and evaluation)', '',
             '| env | algo | variant | n seeds | mean lifetime return [95% CI] | P(improvement, '
             'unpaired) [95% CI] | reverts / run (late, all runs) | extra eval steps / run '
             f'(share) | {PAIRED_HEAD} | gain / extra 1k steps |',
             '|---|---|---|---:|---|---|---:|---:|---|---:|---:|---|---:|']
    for env in res.envs:
        for algo in res.algos:
            base = res.by_key.get((env, algo, 'baseline'), [])
            base_eval = float(np.mean([r.eval_steps for r in base])) if base else 0.0
            for v in res.variants:
                lst = res.by_key.get((env, algo, v))
                if lst:
                    lines.append(_results_row(res, env, algo, v, lst, base_eval))
    return lines


def _results_row(res, env, algo, v, lst, base_eval: float) -> str:
    point, lo, hi = res.lifetime[(env, algo, v)]
    p = res.poi.get((env, algo, v))
    poi_text = '—' if p is None else f'{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]'
    reverts = np.mean([r.reverts for r in lst])
    late = sum(revert_timing(r.episodes).late for r in lst)
    extra = float(np.mean([r.eval_steps for r in lst])) - base_eval
    share = extra / np.mean([r.total_steps for r in lst])
    cmp = None if v == 'baseline' else res.paired(env, algo, v)
    per_k = '—'
    if cmp is not None:
        per_k = f'{cmp.mean / (extra / 1000):+.3f}' if extra > 0 else 'n/a (0 extra steps)'
    return (f'| {env} | {algo} | {v} | {len(lst)} | {point:.2f} [{lo:.2f}, {hi:.2f}] | '
            f'{poi_text} | {reverts:.2f} ({late}) | {extra:.0f} ({100 * share:.1f}%) | '
            f'{_paired_cells(cmp)} | {per_k} |')


def late_reverts_note(res) -> List[str]:
    """A warning when reverts landed late (an asynchronous trainer), with the count."""
    timing = [revert_timing(r.episodes) for r in res.runs if r.variant != 'baseline']
    late, total = sum(t.late for t in timing), sum(t.on_time + t.late for t in timing)
    if not late:
        return []
    return ['', f'**Late reverts: {late} of the {total} reverts placed by their evaluation '
            'phase were applied one or more training episodes after it** (the trainer did not '
            'await the decision), not at the boundary right after the evaluation as in '
            'Algorithm 1. These runs measure that asynchronous protocol; compare them with '
            'runs that awaited decisions over seeds only, never as the same protocol.']


def step_weighted_table(res) -> List[str]:
    """The step-weighted lifetime return per (env, algo, variant)."""
    return metric_table(res, 'step_weighted', 'Step-weighted lifetime return (every episode, '
                        'weighted by its length: the mean over env steps)', 'step-weighted')


def train_only_tables(res) -> List[str]:
    """The same two metrics over the training episodes only (secondary)."""
    if not any(r.eval_steps for r in res.runs):
        return ['', '## Training episodes only', '', 'No run has evaluation episodes: the '
                'training-only figures equal the ones above.']
    return (metric_table(res, 'train_lifetime', 'Training episodes only: mean return '
                         '(secondary; leaves out the evaluation episodes)', 'training-only')
            + metric_table(res, 'train_step_weighted', 'Training episodes only: '
                           'step-weighted return (secondary)', 'training-only step-weighted'))


def after_warmup_table(res) -> List[str]:
    """The same for the lifetime return after the random warm-up."""
    return metric_table(res, 'after_warmup', 'Lifetime return after the warm-up (episodes '
                        'that start after start_steps)', 'after warm-up')


def final_return_table(res) -> List[str]:
    """The mean training return over the last 30k steps."""
    return metric_table(res, 'final', 'Final return (training episodes of the last 30,000 '
                        'env steps)', 'final')


def metric_table(res, metric: str, heading: str, name: str) -> List[str]:
    """A metric of :data:`experiments.report.METRICS` per (env, algo, variant), with
    P(improvement) (unpaired) and the paired comparison with the baseline, and P(improvement)
    aggregated over envs."""
    lines = ['', f'## {heading}',
             '', f'| env | algo | variant | n seeds | {name} return [95% CI] | '
             f'P(improvement, unpaired) [95% CI] | {PAIRED_HEAD} |',
             '|---|---|---|---:|---|---|---|---:|---:|---|']
    for env in res.envs:
        for algo in res.algos:
            for v in res.variants:
                if (env, algo, v) not in res.by_key:
                    continue
                point, lo, hi = res.mean[metric][(env, algo, v)]
                p = res.poi_by[metric].get((env, algo, v))
                poi_text = '—' if p is None else f'{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]'
                cmp = None if v == 'baseline' else res.paired(env, algo, v, metric)
                lines.append(f'| {env} | {algo} | {v} | {len(res.by_key[(env, algo, v)])} | '
                             f'{point:.2f} [{lo:.2f}, {hi:.2f}] | {poi_text} | '
                             f'{_paired_cells(cmp)} |')
    aggregate = sorted(res.poi_aggregate_by[metric].items(),
                       key=lambda kv: (kv[0][0], res.variants.index(kv[0][1])))
    if aggregate:
        lines += ['', f'| algo | variant | n envs | P(improvement, unpaired), {name} '
                  '[95% CI] |', '|---|---|---:|---|']
        lines += [f'| {algo} | {v} | {n} | {p:.2f} [{lo:.2f}, {hi:.2f}] |'
                  for (algo, v), (p, lo, hi, n) in aggregate]
    return lines


def poi_aggregate_table(res) -> List[str]:
    """P(improvement) per algo and variant, aggregated over envs."""
    if not res.poi_aggregate:
        return []
    lines = ['', '## Probability of improvement over baseline (unpaired), aggregated over envs',
             '', '| algo | variant | n envs | P(improvement) [95% CI] |', '|---|---|---:|---|']
    rows = sorted(res.poi_aggregate.items(),
                  key=lambda kv: (kv[0][0], res.variants.index(kv[0][1])))
    for (algo, v), (p, lo, hi, n) in rows:
        lines.append(f'| {algo} | {v} | {n} | {p:.2f} [{lo:.2f}, {hi:.2f}] |')
    return lines


def family_table(res) -> List[str]:
    """Every supervised cell against the baseline in mean lifetime return, as one family:
    Holm's correction over all of them (for a study whose pre-registration names that family),
    with how many of the cell's baselines collapse where the environment has a floor."""
    keys = [(env, algo, v) for env in res.envs for algo in res.algos for v in res.others
            if (env, algo, v) in res.by_key and (env, algo, 'baseline') in res.by_key]
    cmps = [res.paired(*key) for key in keys]
    adjusted = holm([np.nan if c is None else c.p_sign_flip for c in cmps])
    collapsed = baseline_collapse_counts(res)
    rows = []
    for (env, algo, v), cmp, p_holm in zip(keys, cmps, adjusted):
        if cmp is None:
            continue
        k, n = collapsed.get((env, algo), (None, None))
        rows.append(f'| {env} | {algo} | {v} | {cmp.n} | {cmp.mean:+.2f} [{cmp.low:+.2f}, '
                    f'{cmp.high:+.2f}] | {format_p(cmp.p_sign_flip)} | {format_p(p_holm)} | '
                    f'{verdict(cmp.mean, p_holm)} | {"—" if k is None else f"{k} of {n}"} |')
    if not rows:
        return []
    return ['', f'## The family: every supervised cell against the baseline, Holm over all '
            f'{len(rows)}', '',
            'Mean lifetime return, each run minus the baseline run of the same seed; the exact '
            'sign-flip p of each comparison and its Holm-adjusted p over the whole family. '
            '**verdict (Holm)**: higher or lower where the adjusted p < 0.05. **baselines that '
            'collapse**: by the collapse rule below (environments with a floor).', '',
            '| env | algo | variant | pairs | paired difference [95% CI] | sign-flip p | '
            'Holm-adjusted p | verdict (Holm) | baselines that collapse |',
            '|---|---|---|---:|---|---:|---:|---|---:|', *rows]


def pooled_sign_table(res) -> List[str]:
    """Each variant against the baseline over every (env, algo) cell at once: the exact sign
    test on all its paired differences (only where a variant ran in two cells or more)."""
    rows = []
    for v in res.others:
        cells = sum((env, algo, v) in res.by_key and (env, algo, 'baseline') in res.by_key
                    for env in res.envs for algo in res.algos)
        if cells < 2:
            continue
        row = f'| {v} | {cells} |'
        for metric in ('lifetime', 'step_weighted'):
            d = res.pooled(v, metric)
            above, below, p = sign_test(d)
            row += (f' {len(d)} | {above} | {below} | {len(d) - above - below} | '
                    f'{format_p(p)} | {verdict(above - below, p)} |')
        rows.append(row)
    if not rows:
        return []
    return ['', '## Every cell at once: the sign test over all paired differences', '',
            'Each seed of each (env, algo) cell against the baseline of the same seed; the exact '
            'two-sided sign test on how many differences are above and below zero (ties, e.g. '
            'a rolling run that never reverted, left out). It uses only the signs, so cells of '
            'different units pool, and it can be significant where no 5-seed cell can be.', '',
            '| variant | cells | pairs | above | below | tied | sign test p | verdict | pairs '
            '(step-weighted) | above | below | tied | sign test p | verdict |',
            '|---|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---|', *rows]


def threshold_table(res) -> List[str]:
    """Mean lifetime return per threshold of each variant family that sweeps it, each paired
    with the baseline, Holm's correction over the family's thresholds."""
    if not res.sweeps:
        return []
    lines = ['', '## Threshold sensitivity (paired with the baseline; Holm over each family\'s '
             'thresholds)', '',
             '| env | algo | variant family | threshold | n seeds | mean lifetime return '
             '[95% CI] | paired difference [95% CI] | sign-flip p | Holm-adjusted p | verdict '
             '(Holm) |', '|---|---|---|---:|---:|---|---|---:|---:|---|']
    for env in res.envs:
        for algo in res.algos:
            for fam, vs in res.sweeps.items():
                present = [v for v in sorted(vs, key=lambda v: parse_variant(v).threshold)
                           if (env, algo, v) in res.lifetime]
                cmps = [res.paired(env, algo, v) for v in present]
                adjusted = holm([np.nan if c is None else c.p_sign_flip for c in cmps])
                for v, cmp, p_holm in zip(present, cmps, adjusted):
                    point, lo, hi = res.lifetime[(env, algo, v)]
                    diff, p_text, holm_text, word = '—', '—', '—', '—'
                    if cmp is not None:
                        diff = f'{cmp.mean:+.2f} [{cmp.low:+.2f}, {cmp.high:+.2f}]'
                        p_text, holm_text = format_p(cmp.p_sign_flip), format_p(p_holm)
                        word = verdict(cmp.mean, p_holm)
                    lines.append(f'| {env} | {algo} | {fam} | '
                                 f'{parse_variant(v).threshold:g} | '
                                 f'{len(res.by_key[(env, algo, v)])} | {point:.2f} '
                                 f'[{lo:.2f}, {hi:.2f}] | {diff} | {p_text} | {holm_text} | '
                                 f'{word} |')
    return lines


def revert_effect_tables(res) -> List[str]:
    """What the reverts did: around each revert, and the runs below their seed's baseline by
    their number of reverts (:mod:`experiments.revert_effect`)."""
    lines = []
    rows = []
    for env in res.envs:
        for algo in res.algos:
            for v in res.others:
                around = [a for r in res.by_key.get((env, algo, v), ())
                          for a in around_reverts(r.episodes)]
                if around:
                    rows.append((env, algo, v, around))
    if rows:
        lines += ['', "## Around the reverts (the paper's N training episodes on each side)", '',
                  '| env | algo | variant | reverts | the N after beat the N before | mean of '
                  'the N before | mean of the N after | the restored checkpoints\' evaluation '
                  'mean |', '|---|---|---|---:|---:|---:|---:|---:|']
        for env, algo, v, around in rows:
            won = sum(a.after > a.before for a in around)
            target = [a.target_eval for a in around if not np.isnan(a.target_eval)]
            lines.append(f'| {env} | {algo} | {v} | {len(around)} | {won} of {len(around)} | '
                         f'{np.mean([a.before for a in around]):.2f} | '
                         f'{np.mean([a.after for a in around]):.2f} | '
                         + (f'{np.mean(target):.2f}' if target else '—') + ' |')
    below = below_baseline_by_reverts(res.runs)
    if below:
        labels = [label for label, _, _ in REVERT_BINS]
        lines += ['', "## Runs below their own seed's baseline, by reverts", '',
                  '| variant | ' + ' | '.join(labels) + ' |',
                  '|---|' + '---:|' * len(labels)]
        for v in res.others:
            if v in below:
                lines.append(f'| {v} | ' + ' | '.join(
                    f'{b} of {n}' if n else '—' for b, n in (below[v][lb] for lb in labels))
                    + ' |')
    return lines
