"""A run's ``episodes.csv`` (the trainer writes one row per finished episode), read whole or as
it grows, and what a run's episodes say: its evaluations, its reverts, its summary."""

import csv
from dataclasses import dataclass, field, fields
import math
from pathlib import Path
import time
from typing import Dict, List, Optional, Tuple

# The trainer's schema, in one place (agent_node.events: the record and its columns, read and
# written by agent_node.run_files; stdlib only, no torch).
from agent_node.events import EPISODE_COLUMNS, EpisodeRecord
from agent_node.run_files import parse_row
import numpy as np

from experiments.files import Tail


@dataclass
class Episodes:
    """A run's episodes.csv as arrays, one entry each, named as the fields of
    :class:`~agent_node.events.EpisodeRecord` (``reverted`` as 0/1)."""

    env_step: np.ndarray
    episode: np.ndarray
    phase: np.ndarray
    return_: np.ndarray
    length: np.ndarray
    checkpoint: np.ndarray
    reverted: np.ndarray

    def __len__(self):
        return len(self.env_step)

    @property
    def train(self) -> np.ndarray:
        return self.phase == 'train'

    @property
    def eval(self) -> np.ndarray:
        return self.phase == 'eval'

    def until(self, env_step: int) -> 'Episodes':
        """:return: The episodes that ended at or before ``env_step``: the run as a budget of
        ``env_step`` would have recorded it (the trainer's schedule does not depend on the
        budget, and the episode a budget cuts is not reported)."""
        keep = self.env_step <= env_step
        return Episodes(**{f.name: getattr(self, f.name)[keep] for f in fields(self)})


def read_episodes(path: Path) -> Episodes:
    """
    Read an episodes.csv, also one being written: a partial last line (or any malformed
    row) is skipped. A missing file reads as no episodes.

    :raises ValueError: If the header is not the trainer's.
    """
    rows = []
    try:
        with open(path, newline='') as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is not None and tuple(header) != EPISODE_COLUMNS:
                raise ValueError(f'{path}: unexpected header {header}')
            rows = [r for r in map(parse_row, reader) if r is not None]
    except FileNotFoundError:
        pass
    cols = list(zip(*rows)) if rows else [()] * len(EPISODE_COLUMNS)
    dtypes = (np.int64, np.int64, '<U5', float, np.int64, np.int64, np.int64)
    return Episodes(*(np.asarray(c, dtype=t) for c, t in zip(cols, dtypes)))


class EpisodeTail:
    """The episodes of a growing episodes.csv not returned before (the header is skipped)."""

    def __init__(self, path: Path):
        self._tail = Tail(path)

    def rows(self) -> List[EpisodeRecord]:
        rows = (parse_row(r) for r in csv.reader(self._tail.lines()))
        return [r for r in rows if r is not None]


class StepMeter:
    """
    A trainer's steps/s from its growing episodes.csv (no log text): each :meth:`poll` stamps
    the env step of the rows that appeared since the last one with the time it saw them.
    Poll often (every 0.05-0.1 s): a rate is only as exact as the polling.
    """

    def __init__(self, path: Path, clock=None):
        self._tail = EpisodeTail(path)
        self._clock = clock or time.monotonic
        #: ``(time seen, env step)``, one per poll that found new rows.
        self.samples: List[Tuple[float, int]] = []

    def poll(self) -> None:
        rows = self._tail.rows()
        if rows:
            self.samples.append((self._clock(), max(r.env_step for r in rows)))

    def rate(self, start: float = float('-inf'), end: float = float('inf')) -> float:
        """:return: Steps/s between the first and the last sample in ``[start, end]``
        (NaN with fewer than two)."""
        inside = [(t, s) for t, s in self.samples if start <= t <= end]
        if len(inside) < 2 or inside[-1][0] <= inside[0][0]:
            return math.nan
        return (inside[-1][1] - inside[0][1]) / (inside[-1][0] - inside[0][0])


def evaluation_points(ep: Episodes) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    :return: ``(env_step, mean return, checkpoint id)`` of every complete evaluation (its
        episodes grouped by checkpoint id; the step is that of its last episode).
    """
    steps, means, ids = [], [], []
    mask = ep.eval
    if not mask.any():
        return np.array([], dtype=np.int64), np.array([]), np.array([], dtype=np.int64)
    cps, st, rets = ep.checkpoint[mask], ep.env_step[mask], ep.return_[mask]
    # consecutive runs of one id: an evaluation phase
    boundaries = np.flatnonzero(np.diff(cps)) + 1
    for chunk in np.split(np.arange(len(cps)), boundaries):
        steps.append(st[chunk[-1]])
        means.append(rets[chunk].mean())
        ids.append(cps[chunk[0]])
    return np.asarray(steps), np.asarray(means), np.asarray(ids)


def evaluations_published(ep: Episodes, eval_episodes: int) -> int:
    """
    :return: How many evaluations the trainer published, from its episodes: the checkpoints
        with a complete first evaluation phase (``eval_episodes`` episodes; a phase cut by the
        budget was never published, a re-evaluation is not a new evaluation), or, for rolling
        evaluation (no evaluation episodes), the checkpoints trained from.
    """
    if not ep.eval.any():
        return int(np.unique(ep.checkpoint[ep.checkpoint >= 0]).size)
    ids, counts = np.unique(ep.checkpoint[ep.eval], return_counts=True)
    return int((counts >= max(1, int(eval_episodes))).sum())


def revert_points(ep: Episodes) -> List[Tuple[int, int]]:
    """:return: ``(env_step at which it was applied, checkpoint restored)`` of every revert."""
    idx = np.flatnonzero(ep.reverted == 1)
    return [(int(ep.env_step[i] - ep.length[i]), int(ep.checkpoint[i])) for i in idx]


def running_mean(values: np.ndarray, window: int) -> np.ndarray:
    """:return: The trailing mean over the last ``window`` values (fewer at the start)."""
    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return values
    window = max(1, int(window))
    csum = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(0, idx - window)
    return (csum[idx] - csum[lo]) / (idx - lo)


@dataclass
class Summary:
    """What a run's episodes say, in one place for the runner, the report and the demo.

    The headline is the paper's metric: "training performance ... over 1 million timesteps,
    including evaluation steps", reported as mean lifetime reward. Evaluation episodes repeat
    Algorithm 1's steps 6-7 (exploration noise, transitions stored), so they are episodes the
    agent lived: :attr:`lifetime` and :attr:`step_weighted` count every episode, training and
    evaluation. The training episodes alone are the secondary ``train_*`` figures.
    """

    episodes: int
    train_episodes: int
    eval_episodes: int
    env_steps: int             #: the last episode's env_step (0 without episodes)
    eval_steps: int            #: env steps spent in evaluation episodes
    reverts: List[Tuple[int, int]]  #: :func:`revert_points`
    #: mean return of every episode the agent lived, training and evaluation (NaN without any)
    lifetime: float
    #: every episode's return weighted by its length: the mean over env steps of everything the
    #: agent lived (each step scored with its episode's return; NaN without any)
    step_weighted: float = math.nan
    #: mean return of the training episodes only (NaN without any)
    train_lifetime: float = math.nan
    #: the training episodes' returns weighted by their lengths (NaN without any)
    train_step_weighted: float = math.nan
    #: mean return of the episodes (training and evaluation) that start after the random
    #: warm-up (the ``start_steps`` of td3/ddpg; every episode for reinforce); NaN without any
    after_warmup: float = math.nan
    evaluations: int = 0       #: evaluation phases (re-evaluations included)
    eval_means: Dict[int, float] = field(default_factory=dict)  #: checkpoint -> latest mean
    #: ``(checkpoint, mean, env_step)`` of the highest evaluation mean (ties: the newest id,
    #: as the supervisor breaks them), None without evaluations
    best: Optional[Tuple[int, float, int]] = None


def _length_weighted(returns: np.ndarray, lengths: np.ndarray) -> float:
    total = int(lengths.sum())
    return float((returns * lengths).sum() / total) if total > 0 else math.nan


def _mean(returns: np.ndarray) -> float:
    return float(returns.mean()) if returns.size else math.nan


def summarize(ep: Episodes, start_steps: int = 0) -> Summary:
    """
    :param start_steps: The run's random warm-up in env steps (its config in force), for
        :attr:`Summary.after_warmup`.
    :return: The :class:`Summary` of a run's episodes.
    """
    train = ep.train
    learned = ep.env_step - ep.length >= start_steps
    steps, means, ids = evaluation_points(ep)
    best = None
    if len(means):
        i = int(max(range(len(means)), key=lambda k: (means[k], ids[k])))
        best = (int(ids[i]), float(means[i]), int(steps[i]))
    return Summary(
        episodes=int(len(ep)), train_episodes=int(train.sum()),
        eval_episodes=int((~train).sum()),
        env_steps=int(ep.env_step[-1]) if len(ep) else 0,
        eval_steps=int(ep.length[~train].sum()), reverts=revert_points(ep),
        lifetime=_mean(ep.return_),
        step_weighted=_length_weighted(ep.return_, ep.length),
        train_lifetime=_mean(ep.return_[train]),
        train_step_weighted=_length_weighted(ep.return_[train], ep.length[train]),
        after_warmup=_mean(ep.return_[learned]),
        evaluations=len(means),
        eval_means=dict(zip(ids.tolist(), means.tolist())), best=best)
