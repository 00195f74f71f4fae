"""What the reverts did, from the runs' episodes: locally, around each revert, and per run,
against the same seed's baseline (two tables of the report).

- **Around a revert**: the mean return of the ``n`` training episodes before it (the policy
  the supervisor rejected, still learning) and of the ``n`` after it (training from the
  restored checkpoint), and the restored checkpoint's own evaluation mean. A revert "works
  locally" when the ``n`` after beat the ``n`` before.
- **Against the baseline, by reverts**: how many supervised runs ended below their own
  seed's baseline (mean lifetime return), among the runs with no revert, 1-2 and 3 or more.
  Where the runs that never revert end below too, the loss is the protocol's cost (the
  evaluation phases), not the reverts'.
"""

from dataclasses import dataclass
from typing import Dict, List, Sequence, Tuple

import numpy as np

from experiments.episodes import Episodes

#: Training episodes on each side of a revert: the paper's N.
BLOCK = 30
#: The report's bins of reverts per run: (label, lowest, highest).
REVERT_BINS = (('no revert', 0, 0), ('1-2 reverts', 1, 2), ('3+ reverts', 3, None))


@dataclass
class AroundRevert:
    """One revert: the training means on either side and the target's evaluation mean."""

    before: float
    after: float
    target_eval: float  #: NaN when the run has no evaluation of it (rolling)


def around_reverts(ep: Episodes, n: int = BLOCK) -> List[AroundRevert]:
    """
    :return: For every revert with training episodes on both sides (up to ``n`` each, fewer
        at the ends of the run), in the order applied. The episode that carries ``reverted``
        is the first after the restore: a training one, or with ``reevaluate_reverts`` the
        first episode of the restored checkpoint's re-evaluation.
    """
    train = ep.train
    returns = ep.return_[train]
    # Training episodes that come before each episode: where a revert splits them.
    train_before = np.cumsum(train) - train
    evaluated = ep.eval
    out = []
    for i in np.flatnonzero(ep.reverted == 1):
        split = int(train_before[i])
        before, after = returns[max(0, split - n):split], returns[split:split + n]
        if not (before.size and after.size):
            continue
        evals = ep.return_[evaluated & (ep.checkpoint == ep.checkpoint[i])]
        out.append(AroundRevert(float(before.mean()), float(after.mean()),
                                float(evals.mean()) if evals.size else float('nan')))
    return out


def revert_bin(reverts: int) -> str:
    """:return: The label of the bin of ``reverts`` (:data:`REVERT_BINS`)."""
    for label, low, high in REVERT_BINS:
        if reverts >= low and (high is None or reverts <= high):
            return label
    raise ValueError(f'negative revert count {reverts}')


def below_baseline_by_reverts(runs: Sequence) -> Dict[str, Dict[str, Tuple[int, int]]]:
    """
    :param runs: The report's runs (``env``, ``algo``, ``variant``, ``seed``, ``reverts``,
        ``lifetime``).
    :return: variant -> bin label -> (runs below their seed's baseline, runs with a baseline
        of the same env, algo and seed); supervised variants only.
    """
    base = {(r.env, r.algo, r.seed): r.lifetime for r in runs if r.variant == 'baseline'}
    counts: Dict[str, Dict[str, List[int]]] = {}
    for r in runs:
        ref = base.get((r.env, r.algo, r.seed))
        if r.variant == 'baseline' or ref is None:
            continue
        cell = counts.setdefault(r.variant, {label: [0, 0] for label, _, _ in REVERT_BINS})
        tally = cell[revert_bin(r.reverts)]
        tally[0] += r.lifetime < ref
        tally[1] += 1
    return {v: {label: (b, n) for label, (b, n) in bins.items()} for v, bins in counts.items()}


@dataclass(frozen=True)
class RevertTiming:
    """When a run's reverts were applied, against Algorithm 1's "revert before the next step"."""

    on_time: int       #: applied at the boundary right after an evaluation phase
    late: int          #: applied after one or more training episodes had followed it
    undetermined: int  #: rolling evaluation (no evaluation episodes to place it by)


def revert_timing(ep: Episodes) -> RevertTiming:
    """
    :return: How many reverts were on time, late or undetermined. The episode that carries
        ``reverted`` is the first after the restore; a revert is on time when the episode before
        it ended an evaluation phase (awaited decisions always are), late when a training
        episode came between (an asynchronous trainer applies it at the first boundary after the
        request arrives). A request that arrived only during the next evaluation phase reads as
        on time here, so ``late`` is a lower bound.
    """
    idx = np.flatnonzero(ep.reverted == 1)
    if not ep.eval.any():
        return RevertTiming(0, 0, int(idx.size))
    before = idx[idx > 0] - 1
    late = int((ep.phase[before] == 'train').sum())
    return RevertTiming(int(idx.size) - late, late, 0)
