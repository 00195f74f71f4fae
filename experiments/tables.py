"""The report's tables, one function each: the two CSV files and the sections of results.md."""

import csv
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np

from experiments.paired import paired_table
from experiments.revert_effect import around_reverts, below_baseline_by_reverts, REVERT_BINS
from experiments.stats import bootstrap_difference, rng_for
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
                    'total_steps', 'eval_steps', 'wall_s', 'lr', 'after_warmup_return'))
        for r in sorted(runs, key=lambda r: (r.env, r.algo, r.variant, r.seed)):
            w.writerow((r.env, r.algo, r.variant, r.seed,
                        '' if r.threshold is None else r.threshold, repr(r.lifetime),
                        repr(r.step_weighted), len(r.train_returns), r.reverts,
                        r.done.get('revert_requests', ''), r.total_steps, r.eval_steps,
                        r.wall_s, '' if r.lr is None else r.lr, repr(r.after_warmup)))


def write_results_md(res, made: List[Tuple[str, str]], src: Path, unfinished: List[str],
                     path: Path, until_step: Optional[int] = None) -> None:
    """``results.md``: definitions, the tables below, and the figures ``made``."""
    cut = ([f'**Cut at env step {until_step:,}**: every run counts only the episodes that ended '
            'by then, as a budget of that many steps would have run it.', '']
           if until_step is not None else [])
    lines = ['# ctrlz experiment report', '',
             f'Runs: {len(res.runs)} finished under `{src}`'
             + (f'; {len(unfinished)} unfinished, left out: ' + ', '.join(
                 f'`{u}`' for u in unfinished) if unfinished else '') + '.', '', *cut,
             *definitions(res.reps), *results_table(res), *poi_aggregate_table(res),
             *step_weighted_table(res), *after_warmup_table(res), *threshold_table(res),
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
        '- **mean lifetime return**: the mean return over all of a run\'s *training* '
        'episodes (with exploration noise; evaluation episodes, of frozen and often '
        'reverted-to policies, are left out, as in the paper); mean over seeds with a 95% '
        f'percentile-bootstrap CI over seeds ({reps} resamples, seeded).',
        '- **P(improvement)**: rliable\'s probability of improvement of the variant over '
        'the baseline, P(X > Y) + 0.5 P(X = Y) with X, Y the seeds\' mean lifetime '
        'returns; 95% CI from the stratified independent bootstrap (both sides resampled '
        'within each env); the aggregate averages it over envs.',
        '- **reverts / run**: reverts the trainer applied (episodes.csv `reverted`), mean '
        'over seeds.',
        '- **extra eval steps / run**: env steps spent in evaluation episodes (the baseline '
        'spends none). The budget (total_steps) includes them, so they are steps taken away '
        'from training; the share of the budget is in parentheses. Rolling evaluation uses '
        'the training episodes themselves: 0 extra steps.',
        '- **gain**: mean lifetime return of the variant minus the baseline\'s (95% '
        'bootstrap CI); **gain / extra 1k steps**: gain divided by the extra eval steps in '
        'thousands; not defined for 0 extra steps (rolling), so gain and extra steps are '
        'reported separately.',
        '- **step-weighted lifetime return**: the training episodes\' returns weighted by '
        'their lengths, i.e. the mean over env steps of the training curve (each step scored '
        'with its episode\'s return), closer to the paper\'s curves against timesteps. Where '
        'episode lengths vary (InvertedPendulum: a few steps while failing, 1,000 once '
        'balanced), the per-episode mean is dominated by the many short early episodes, and '
        'a run that spends its later steps evaluating has fewer long training episodes to '
        'offset them; the step-weighted mean is not. Same CIs and P(improvement), computed '
        'on it.',
        '- **lifetime return after the warm-up**: the mean lifetime return over the training '
        'episodes that start after the random warm-up (td3/ddpg `start_steps` of the config in '
        'force; reinforce has none, so it equals the mean lifetime return). Every method '
        'plays the same warm-up episodes, but a Ctrl-Z run has fewer training episodes after '
        'it (its evaluation episodes are not counted), so the warm-up weighs more in its '
        'per-episode mean; this one leaves it out. Same CIs and P(improvement).',
        '- **around the reverts**: for each revert applied, the mean return of the N = 30 '
        'training episodes before it (the policy rejected) and of the 30 after it (training '
        'from the restored checkpoint), and the restored checkpoint\'s evaluation mean; '
        '**runs below their own seed\'s baseline, by reverts**: supervised runs whose mean '
        'lifetime return is below the baseline run of the same env, algo and seed, among those '
        'with no revert, 1-2 and 3 or more (where the runs that never revert lose too, the '
        'loss is the evaluation phases\' cost, not the reverts\').', '']


def results_table(res) -> List[str]:
    """One row per (env, algo, variant): return, P(improvement), reverts, eval steps, gain."""
    lines = ['## Results', '',
             '| env | algo | variant | n seeds | mean lifetime return [95% CI] | P(improvement '
             'over baseline) [95% CI] | reverts / run | extra eval steps / run (share) | gain '
             'over baseline [95% CI] | gain / extra 1k steps |',
             '|---|---|---|---:|---|---|---:|---:|---|---:|']
    for env in res.envs:
        for algo in res.algos:
            base = res.by_key.get((env, algo, 'baseline'), [])
            base_eval = float(np.mean([r.eval_steps for r in base])) if base else 0.0
            for v in res.variants:
                lst = res.by_key.get((env, algo, v))
                if lst:
                    lines.append(_results_row(res, env, algo, v, lst, bool(base), base_eval))
    return lines


def _results_row(res, env, algo, v, lst, has_base: bool, base_eval: float) -> str:
    point, lo, hi = res.lifetime[(env, algo, v)]
    p = res.poi.get((env, algo, v))
    poi_text = '—' if p is None else f'{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]'
    reverts = np.mean([r.reverts for r in lst])
    extra = float(np.mean([r.eval_steps for r in lst])) - base_eval
    share = extra / np.mean([r.total_steps for r in lst])
    if v == 'baseline' or not has_base:
        gain_text, per_k = '—', '—'
    else:
        g = bootstrap_difference(res.scores(env, algo, v), res.scores(env, algo, 'baseline'),
                                 res.reps, rng_for(res.seed, 'gain', env, algo, v))
        gain_text = f'{g[0]:+.2f} [{g[1]:+.2f}, {g[2]:+.2f}]'
        per_k = f'{g[0] / (extra / 1000):+.3f}' if extra > 0 else 'n/a (0 extra steps)'
    return (f'| {env} | {algo} | {v} | {len(lst)} | {point:.2f} [{lo:.2f}, {hi:.2f}] | '
            f'{poi_text} | {reverts:.2f} | {extra:.0f} ({100 * share:.1f}%) | {gain_text} | '
            f'{per_k} |')


def step_weighted_table(res) -> List[str]:
    """The step-weighted lifetime return per (env, algo, variant), with P(improvement) and the
    gain over the baseline, and P(improvement) aggregated over envs."""
    return metric_table(res, 'step_weighted', 'Step-weighted lifetime return (the training '
                        "curve's mean over env steps)", 'step-weighted', 'gain-step-weighted')


def after_warmup_table(res) -> List[str]:
    """The same for the lifetime return after the random warm-up."""
    return metric_table(res, 'after_warmup', 'Lifetime return after the warm-up (training '
                        'episodes that start after start_steps)', 'after warm-up',
                        'gain-after-warmup')


def metric_table(res, metric: str, heading: str, name: str, gain_tag: str) -> List[str]:
    """A metric of :data:`experiments.report.METRICS` per (env, algo, variant), with
    P(improvement) and the gain over the baseline, and P(improvement) aggregated over envs."""
    lines = ['', f'## {heading}',
             '', f'| env | algo | variant | n seeds | {name} return [95% CI] | '
             'P(improvement over baseline) [95% CI] | gain over baseline [95% CI] |',
             '|---|---|---|---:|---|---|---|']
    for env in res.envs:
        for algo in res.algos:
            has_base = (env, algo, 'baseline') in res.by_key
            for v in res.variants:
                if (env, algo, v) not in res.by_key:
                    continue
                point, lo, hi = res.mean[metric][(env, algo, v)]
                p = res.poi_by[metric].get((env, algo, v))
                poi_text = '—' if p is None else f'{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]'
                gain_text = '—'
                if v != 'baseline' and has_base:
                    g = bootstrap_difference(
                        res.scores(env, algo, v, metric),
                        res.scores(env, algo, 'baseline', metric), res.reps,
                        rng_for(res.seed, gain_tag, env, algo, v))
                    gain_text = f'{g[0]:+.2f} [{g[1]:+.2f}, {g[2]:+.2f}]'
                lines.append(f'| {env} | {algo} | {v} | {len(res.by_key[(env, algo, v)])} | '
                             f'{point:.2f} [{lo:.2f}, {hi:.2f}] | {poi_text} | {gain_text} |')
    aggregate = sorted(res.poi_aggregate_by[metric].items(),
                       key=lambda kv: (kv[0][0], res.variants.index(kv[0][1])))
    if aggregate:
        lines += ['', f'| algo | variant | n envs | P(improvement), {name} [95% CI] |',
                  '|---|---|---:|---|']
        lines += [f'| {algo} | {v} | {n} | {p:.2f} [{lo:.2f}, {hi:.2f}] |'
                  for (algo, v), (p, lo, hi, n) in aggregate]
    return lines


def poi_aggregate_table(res) -> List[str]:
    """P(improvement) per algo and variant, aggregated over envs."""
    if not res.poi_aggregate:
        return []
    lines = ['', '## Probability of improvement over baseline, aggregated over envs', '',
             '| algo | variant | n envs | P(improvement) [95% CI] |', '|---|---|---:|---|']
    rows = sorted(res.poi_aggregate.items(),
                  key=lambda kv: (kv[0][0], res.variants.index(kv[0][1])))
    for (algo, v), (p, lo, hi, n) in rows:
        lines.append(f'| {algo} | {v} | {n} | {p:.2f} [{lo:.2f}, {hi:.2f}] |')
    return lines


def threshold_table(res) -> List[str]:
    """Mean lifetime return per threshold of each variant family that sweeps it."""
    if not res.sweeps:
        return []
    lines = ['', '## Threshold sensitivity', '',
             '| env | algo | variant family | threshold | n seeds | mean lifetime return '
             '[95% CI] |', '|---|---|---|---:|---:|---|']
    for env in res.envs:
        for algo in res.algos:
            for fam, vs in res.sweeps.items():
                for v in sorted(vs, key=lambda v: parse_variant(v).threshold):
                    if (env, algo, v) in res.lifetime:
                        point, lo, hi = res.lifetime[(env, algo, v)]
                        lines.append(f'| {env} | {algo} | {fam} | '
                                     f'{parse_variant(v).threshold:g} | '
                                     f'{len(res.by_key[(env, algo, v)])} | {point:.2f} '
                                     f'[{lo:.2f}, {hi:.2f}] |')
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
