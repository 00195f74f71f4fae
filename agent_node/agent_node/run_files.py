"""Listeners of the training loop that keep a run on disk or measure it, without ROS or torch.

- :class:`RunFiles`: a run's ``config.json`` (the config in force, the one given, the
  perturbation) and ``episodes.csv`` (one :class:`~agent_node.events.EpisodeRecord` a row),
  in ``output_dir``; a previous run's two files there are renamed aside first
  (:func:`set_aside`), never overwritten.
- :class:`EpisodeCSV`: the episodes.csv writer itself; :func:`parse_row` reads a row back
  (the experiment tooling reads every run through it).
- :class:`RateMeter`: environment steps per second for the progress report.

Wire them with :meth:`agent_node.loop.TrainingLoop.subscribe` (the trainer node does).
"""

import csv
import json
import os
import time
from typing import Callable, List, Optional, Sequence, Tuple

from .events import EPISODE_COLUMNS, EpisodeRecord, EVAL, Event, RunFinished, RunStarted, TRAIN


def format_row(record: EpisodeRecord) -> tuple:
    """:return: The CSV row of a record (``repr`` keeps the return exactly; 0/1 for the flag)."""
    return (record.env_step, record.episode, record.phase, repr(record.return_), record.length,
            record.checkpoint, int(record.reverted))


def parse_row(row: Sequence[str]) -> Optional[EpisodeRecord]:
    """:return: The record of a CSV row, or None for a malformed one (such as a partial last
    line of a file being written)."""
    if len(row) != len(EPISODE_COLUMNS) or row[2] not in (TRAIN, EVAL) or row[6] not in ('0', '1'):
        return None
    try:
        return EpisodeRecord(int(row[0]), int(row[1]), row[2], float(row[3]), int(row[4]),
                             int(row[5]), row[6] == '1')
    except ValueError:
        return None


class EpisodeCSV:
    """
    Episode records as CSV, one row each, flushed at once (a crash loses nothing).

    Columns: :data:`~agent_node.events.EPISODE_COLUMNS`
    (``env_step,episode,phase,return,length,checkpoint,reverted``).

    :param path: The file; its directory is created; an existing file is replaced.
    """

    def __init__(self, path: str):
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        self.path = path
        self._file = open(path, 'w', newline='')
        self._writer = csv.writer(self._file)
        self._writer.writerow(EPISODE_COLUMNS)
        self._file.flush()

    def write(self, record: EpisodeRecord) -> None:
        self._writer.writerow(format_row(record))
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


#: The files of one run in its ``output_dir``, as :class:`RunFiles` writes them.
RUN_FILES = ('config.json', 'episodes.csv')


def set_aside(output_dir: str) -> List[Tuple[str, str]]:
    """
    Rename a previous run's ``config.json`` and ``episodes.csv`` in ``output_dir`` to
    ``config.N.json`` and ``episodes.N.csv``, N the first number free for both (1, 2, ...), so
    that a second run into the same directory keeps the first one's rows.

    :return: (old, new) paths of the files renamed; empty when there were none.
    """
    present = [name for name in RUN_FILES if os.path.exists(os.path.join(output_dir, name))]
    if not present:
        return []

    def numbered(name: str, n: int) -> str:
        stem, ext = os.path.splitext(name)
        return os.path.join(output_dir, f'{stem}.{n}{ext}')

    n = 1
    while any(os.path.exists(numbered(name, n)) for name in RUN_FILES):
        n += 1
    moved = []
    for name in present:
        old = os.path.join(output_dir, name)
        os.replace(old, numbered(name, n))
        moved.append((old, numbered(name, n)))
    return moved


class RunFiles:
    """
    A listener that writes ``config.json`` when the run starts and ``episodes.csv`` as it goes,
    and closes the CSV when the run finishes. A previous run's files in the directory are
    renamed aside first (:func:`set_aside`), and ``notify`` is told which.

    :param output_dir: The run's directory (created).
    :param notify: Called with one line when files were set aside (the trainer logs it).
    """

    def __init__(self, output_dir: str, notify: Optional[Callable[[str], None]] = None):
        self.output_dir = output_dir
        self._notify = notify
        self._csv: Optional[EpisodeCSV] = None

    def __call__(self, event: Event) -> None:
        if isinstance(event, EpisodeRecord):
            if self._csv is not None:
                self._csv.write(event)
        elif isinstance(event, RunStarted):
            os.makedirs(self.output_dir, exist_ok=True)
            moved = set_aside(self.output_dir)
            if moved and self._notify is not None:
                self._notify(f'{self.output_dir} held an earlier run\'s files: kept as '
                             + ', '.join(f'{os.path.basename(new)} (was '
                                         f'{os.path.basename(old)})' for old, new in moved))
            with open(os.path.join(self.output_dir, 'config.json'), 'w') as f:
                json.dump({'run_id': event.run_id, 'config': event.config.to_dict(),
                           'base_config': event.base_config.to_dict(),
                           'perturb_seed': event.perturb_seed,
                           'perturb_factors': event.perturb_factors},
                          f, indent=2, sort_keys=True)
            self._csv = EpisodeCSV(os.path.join(self.output_dir, 'episodes.csv'))
        elif isinstance(event, RunFinished) and self._csv is not None:
            self._csv.close()
            self._csv = None


class RateMeter:
    """
    Environment steps per second, sampled by whoever reports progress: :meth:`sample` gives
    the rate since the previous sample (the trainer node samples every ``progress_period_s``,
    so that is the rate over its last period). Polled rather than fed a per-step event: the
    figure is read every few seconds, the loop steps hundreds of times a second.

    As a listener it starts its clock at :class:`~agent_node.events.RunStarted`, so that
    building the learner does not count.

    :param clock: Seconds, monotonic (tests pass their own).
    """

    def __init__(self, clock: Callable[[], float] = time.perf_counter):
        self._clock = clock
        self._t_mark = clock()
        self._step_mark = 0

    def __call__(self, event: Event) -> None:
        if isinstance(event, RunStarted):
            self._t_mark, self._step_mark = self._clock(), 0

    def sample(self, env_step: int) -> float:
        """:return: Steps per second since the previous sample (or the start); 0 if no time
        has passed."""
        now = self._clock()
        elapsed, steps = now - self._t_mark, env_step - self._step_mark
        self._t_mark, self._step_mark = now, env_step
        return steps / elapsed if elapsed > 0 else 0.0
