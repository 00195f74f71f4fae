"""The committed studies behind the demo's configurations: which study a demo run belongs to,
its median seed, the committed baseline of a seed, and the study's paired result over all its
seeds, computed from the committed runs as the study's report computes it."""

from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Tuple


REPO = Path(__file__).resolve().parent.parent
#: Study (a)'s setting (N and M are the committed runs' own, not whatever the defaults may
#: become).
STUDY = {'env': 'InvertedPendulum-v5', 'algo': 'reinforce', 'lr': 0.002, 'steps': 1_000_000,
         'train_episodes': 30, 'eval_episodes': 20, 'test': 'mann_whitney'}
#: The study's threshold where Ctrl-Z is significantly better per episode (the demo's default).
STUDY_THRESHOLD = 0.05


@dataclass(frozen=True)
class Study:
    """A committed study of study (a)'s setting that backs the demo's configuration."""

    title: str    #: how the summary names it
    runs: Path    #: its committed runs, the baselines included


#: By the demo's ``--preset``: without one (the paper's protocol at ``--threshold``), study (a)
#: with decisions awaited; with ``recommended``, its pre-registered confirmation on (a).
STUDIES = {
    None: Study('study (a)', REPO / 'docs' / 'results' / 'threshold_sync' / 'runs'),
    'recommended': Study('study (a) with preset:=recommended',
                         REPO / 'docs' / 'results' / 'threshold_rec' / 'runs'),
}


def in_study(args) -> bool:
    """:return: Whether the demo's settings are those of a committed study (:data:`STUDIES`),
    so that its runs apply."""
    return (args.preset in STUDIES and all(getattr(args, k) == v for k, v in STUDY.items())
            and args.hidden is None and args.start_steps is None)


def cell_variant(preset: Optional[str], rolling: bool, threshold: float) -> str:
    """:return: The name of the committed cell (the grid's variant) that the demo's run
    belongs to."""
    base = 'ctrlz-rolling' if rolling else 'ctrlz-mann_whitney'
    return base + (f':{preset}' if preset else '') + f'@{threshold:g}'


def study_results(study: Study) -> Optional[Dict]:
    """:return: The study's committed runs by (env, algo, variant), None when they are absent."""
    from experiments.report import load_runs
    if not study.runs.is_dir():
        return None
    runs, _ = load_runs(study.runs)
    by_key: Dict = {}
    for r in runs:
        by_key.setdefault(r.key, []).append(r)
    return by_key or None


def median_seed(res, variant: str) -> Optional[int]:
    """:return: The seed whose committed paired difference (mean lifetime return, the cell
    ``variant`` minus the baseline) is the median of the study's, the lower of the middle two
    for an even count: a typical seed, neither its best nor its worst."""
    diffs = _seed_differences(res, variant)
    if not diffs:
        return None
    ranked = sorted(diffs, key=lambda kv: (kv[1], kv[0]))
    return ranked[(len(ranked) - 1) // 2][0]


def _seed_differences(res, variant: str,
                      metric: str = 'lifetime') -> List[Tuple[int, float]]:
    key = (STUDY['env'], STUDY['algo'])
    base = {r.seed: getattr(r, metric) for r in res.get((*key, 'baseline'), [])}
    cell = res.get((*key, variant), [])
    return [(r.seed, getattr(r, metric) - base[r.seed]) for r in cell if r.seed in base]


def study_lines(res, study: Study, variant: str, seed: int) -> List[str]:
    """The committed study's paired result over all its seeds, and where this seed stands."""
    from experiments.stats import paired_comparison, rng_for
    # seed order and the report's generator key: the same CI as the committed results.md
    by_seed = sorted(_seed_differences(res, variant))
    if not by_seed:
        return [f'{study.title}: no committed runs of {variant}']
    cmp, per_step = (
        paired_comparison([d for _, d in sorted(_seed_differences(res, variant, metric))],
                          10000, rng_for(0, 'paired', metric, STUDY['env'], STUDY['algo'],
                                         variant, 'baseline'))
        for metric in ('lifetime', 'step_weighted'))
    diffs = sorted(d for _, d in by_seed)
    mine = dict(by_seed).get(seed)
    lines = [f'{study.title}, committed ({study.runs.relative_to(REPO)}): Ctrl-Z ({variant}) '
             f'minus the baseline, paired over {cmp.n} seeds: '
             f'{cmp.mean:+.1f} [{cmp.low:+.1f}, {cmp.high:+.1f}] mean lifetime return '
             f'(sign-flip p {_p(cmp.p_sign_flip)}: {cmp.verdict}); per env step '
             f'{per_step.mean:+.1f} [{per_step.low:+.1f}, {per_step.high:+.1f}] '
             f'(p {_p(per_step.p_sign_flip)}: {per_step.verdict}); '
             f'{sum(d > 0 for d in diffs)} of {len(diffs)} seeds ahead']
    if mine is not None:
        lines.append(f'  seed {seed} in the study: {mine:+.1f} (rank {diffs.index(mine) + 1} '
                     f'of {len(diffs)}, lowest first)')
    return lines


def _p(p: float) -> str:
    """:return: ``= 0.002`` or ``< 0.001``, as the report writes it."""
    from experiments.stats import format_p
    text = format_p(p)
    return f'< {text[1:]}' if text.startswith('<') else f'= {text}'


def committed_baseline(args) -> Optional[Path]:
    """:return: The committed baseline run of the demo's seed in its study, None without one."""
    path = (args.study.runs / STUDY['env'] / STUDY['algo'] / 'baseline' / f'seed{args.seed}'
            / 'episodes.csv')
    return path if path.is_file() else None
