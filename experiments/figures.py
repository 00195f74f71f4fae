"""The report's figures, one function each (they return ``(title, file name)``, or None when
there is nothing to draw), and the demo's plot of one run against its baseline.

matplotlib is imported inside each function, with the file-only Agg backend, so that importing
the experiment modules stays cheap.
"""

from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple
import warnings

import numpy as np

from experiments.episodes import Episodes, evaluation_points, revert_points, running_mean
from experiments.variants import parse_variant

Figure = Tuple[str, str]  # (title, file name)


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _colors(variants: Sequence[str]) -> Dict[str, str]:
    """:return: A colour per variant: baseline black, the others tab10 in order."""
    import matplotlib
    cmap = matplotlib.colormaps['tab10']
    others = [v for v in variants if v != 'baseline']
    out = {v: cmap(i % 10) for i, v in enumerate(others)}
    if 'baseline' in variants:
        out['baseline'] = 'black'
    return out


def _save(fig, dst: Path, name: str, title: str) -> Figure:
    """Write ``fig`` to ``dst/name`` and close it. :return: ``(title, name)``."""
    fig.tight_layout()
    fig.savefig(dst / name, dpi=120, bbox_inches='tight')
    _pyplot().close(fig)
    return title, name


def _safe(name: str) -> str:
    return ''.join(c if c.isalnum() or c in '-_.' else '_' for c in name)


def learning_curve(runs: Sequence, grid: np.ndarray, window: int) -> np.ndarray:
    """
    :return: ``(seeds, len(grid))``: each run's running mean (over ``window`` training
        episodes) of training returns, interpolated at ``grid`` (total env steps); NaN before
        a run's first training episode and past its budget.
    """
    curves = np.full((len(runs), len(grid)), np.nan)
    for i, run in enumerate(runs):
        if len(run.train_steps) == 0:
            continue
        smooth = running_mean(run.train_returns, window)
        y = np.interp(grid, run.train_steps, smooth, left=np.nan, right=smooth[-1])
        y[grid > max(run.total_steps, run.train_steps[-1])] = np.nan
        curves[i] = y
    return curves


def learning_curves(res, dst: Path, window: int) -> List[Figure]:
    """``curves_<env>_<algo>.png``: mean over seeds of the running-mean training return."""
    plt, colors, made = _pyplot(), _colors(res.variants), []
    for env in res.envs:
        for algo in res.algos:
            present = [v for v in res.variants if (env, algo, v) in res.by_key]
            if not present:
                continue
            top = max(r.total_steps for v in present for r in res.by_key[(env, algo, v)])
            grid = np.linspace(0, top, 250)
            fig, ax = plt.subplots(figsize=(7, 4.2))
            for v in present:
                _curve_band(ax, res.by_key[(env, algo, v)], grid, window, colors[v], v)
            ax.set_xlabel('total environment steps (evaluation steps included)')
            ax.set_ylabel(f'training episode return (running mean of {window})')
            ax.set_title(f'{env} — {algo}: mean over seeds ± 0.5 std')
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            made.append(_save(fig, dst, f'curves_{_safe(env)}_{_safe(algo)}.png',
                              f'Learning curves: {env}, {algo}'))
    return made


def _curve_band(ax, runs, grid, window, color, variant) -> None:
    curves = learning_curve(runs, grid, window)
    ok = np.isfinite(curves).any(axis=0)
    if not ok.any():
        return
    with warnings.catch_warnings():  # columns where only some seeds have data
        warnings.simplefilter('ignore', RuntimeWarning)
        mean = np.nanmean(curves[:, ok], axis=0)
        std = np.nanstd(curves[:, ok], axis=0)
    ax.plot(grid[ok], mean, color=color, lw=1.5, label=f'{variant} (n={len(curves)})')
    ax.fill_between(grid[ok], mean - 0.5 * std, mean + 0.5 * std, color=color, alpha=0.2,
                    lw=0)


def lifetime_return(res, dst: Path) -> Figure:
    """``lifetime_return.png``: mean lifetime return per env, algo and variant, with CIs."""
    plt, colors = _pyplot(), _colors(res.variants)
    envs, algos = res.envs, res.algos
    fig, axes = plt.subplots(len(algos), len(envs), squeeze=False,
                             figsize=(max(4.5, 3.2 * len(envs)), 3.4 * len(algos)))
    for i, algo in enumerate(algos):
        for j, env in enumerate(envs):
            ax = axes[i][j]
            present = [v for v in res.variants if (env, algo, v) in res.lifetime]
            for k, v in enumerate(present):
                point, lo, hi = res.lifetime[(env, algo, v)]
                ax.bar(k, point, color=colors[v], alpha=0.85)
                ax.errorbar(k, point, yerr=[[point - lo], [hi - point]], color='k', capsize=3)
            ax.set_xticks(range(len(present)))
            ax.set_xticklabels(present, rotation=40, ha='right', fontsize=7)
            ax.set_title(f'{env} — {algo}', fontsize=9)
            ax.grid(axis='y', alpha=0.3)
            if j == 0:
                ax.set_ylabel('mean lifetime return\n(every episode, 95% CI)')
    return _save(fig, dst, 'lifetime_return.png',
                 'Mean lifetime return (95% bootstrap CIs over seeds)')


def probability_of_improvement(res, dst: Path) -> Optional[Figure]:
    """``probability_of_improvement.png``: P(variant > baseline) per env and over envs."""
    if not res.poi:
        return None
    plt, colors, rows = _pyplot(), _colors(res.variants), []
    for algo in res.algos:
        for v in res.others:
            for env in res.envs:
                if (env, algo, v) in res.poi:
                    rows.append((f'{algo} {v} — {env}', res.poi[(env, algo, v)], colors[v], 'o'))
            aggregate = res.poi_aggregate.get((algo, v))
            if aggregate is not None and aggregate[3] > 1:
                rows.append((f'{algo} {v} — all envs', aggregate[:3], colors[v], 'D'))
    fig, ax = plt.subplots(figsize=(7, max(2.4, 0.35 * len(rows) + 1.4)))
    for k, (label, (point, lo, hi), color, marker) in enumerate(rows):
        y = len(rows) - 1 - k
        ax.plot([lo, hi], [y, y], color=color, lw=3, alpha=0.6)
        ax.plot(point, y, marker=marker, color=color)
    ax.axvline(0.5, color='grey', ls='--', lw=1)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([r[0] for r in reversed(rows)], fontsize=7)
    ax.set_xlim(-0.02, 1.02)
    ax.set_xlabel('P(variant > baseline), unpaired, seeds\' mean lifetime returns (95% CI)')
    return _save(fig, dst, 'probability_of_improvement.png',
                 'Probability of improvement over baseline (unpaired)')


def threshold_sensitivity(res, dst: Path) -> Optional[Figure]:
    """``threshold_sensitivity.png``: lifetime return against threshold, per family."""
    if not res.sweeps:
        return None
    plt = _pyplot()
    panels = [(env, algo) for env in res.envs for algo in res.algos
              if any((env, algo, v) in res.lifetime for vs in res.sweeps.values() for v in vs)]
    fig, axes = plt.subplots(1, len(panels), squeeze=False,
                             figsize=(max(5, 4.5 * len(panels)), 3.6))
    for ax, (env, algo) in zip(axes[0], panels):
        for fam, vs in res.sweeps.items():
            pts = sorted((parse_variant(v).threshold, res.lifetime[(env, algo, v)])
                         for v in vs if (env, algo, v) in res.lifetime)
            t, m = np.array([p[0] for p in pts]), np.array([p[1][0] for p in pts])
            lo, hi = np.array([p[1][1] for p in pts]), np.array([p[1][2] for p in pts])
            ax.errorbar(t, m, yerr=[m - lo, hi - m], marker='o', capsize=3, label=fam)
        if (env, algo, 'baseline') in res.lifetime:
            point, lo, hi = res.lifetime[(env, algo, 'baseline')]
            ax.axhline(point, color='k', ls='--', lw=1, label='baseline')
            ax.axhspan(lo, hi, color='k', alpha=0.08)
        ax.set_xlabel('threshold')
        ax.set_ylabel('mean lifetime return (95% CI)')
        ax.set_title(f'{env} — {algo}', fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _save(fig, dst, 'threshold_sensitivity.png', 'Threshold sensitivity')


def demo_plot(path: Path, title: str, ctrlz: Episodes, baseline: Optional[Episodes],
              window: int, baseline_label: str = 'baseline') -> None:
    """The demo's figure: training returns (and their running mean) of the Ctrl-Z run and the
    baseline against env steps, the Ctrl-Z evaluation means, a dashed line at each revert."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.8))
    series = [('Ctrl-Z', ctrlz, 'tab:blue')]
    if baseline is not None:
        series.append((baseline_label, baseline, 'black'))
    for name, ep, color in series:
        t = ep.train
        if t.any():
            ax.plot(ep.env_step[t], ep.return_[t], '.', color=color, alpha=0.25, ms=3)
            ax.plot(ep.env_step[t], running_mean(ep.return_[t], window), color=color, lw=1.6,
                    label=f'{name}: training returns (running mean of {window})')
    steps, means, _ = evaluation_points(ctrlz)
    if len(steps):
        ax.plot(steps, means, 'o', color='tab:orange', ms=5, mec='k', mew=0.5,
                label='Ctrl-Z: evaluation mean (training action selection, as Algorithm 1)')
    for k, (step, _) in enumerate(revert_points(ctrlz)):
        ax.axvline(step, color='tab:red', ls='--', lw=1, alpha=0.8,
                   label='revert' if k == 0 else None)
    ax.set_xlabel('total environment steps (evaluation steps included)')
    ax.set_ylabel('episode return')
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='best')
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
