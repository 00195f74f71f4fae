"""
The runs of one trainer namespace: one :class:`~.supervision.Supervision` (history) per run id.

Evaluations carry the trainer's run id (``run/<id>``), so a restarted trainer, whose ids
start at 0 again, starts a new history instead of being dropped as out of order; and a
forged evaluation under another run id cannot touch the real run's history. The current
run (the one diagnostics show and reverts go to) is the one that last had an evaluation
accepted. At most ``max_runs`` are held; a new run may evict only a run that is no longer
active (not current, no pending revert, and no evaluation for its stale time: 3 times its
median evaluation interval, at least 30 s; 10 minutes before its second one), the least
recently active first, and its weight files with it. When every held run is active the new
run is refused (its message dropped and counted): new run ids, forged or not, cannot push out
a run that is still evaluating.

Pure: no rclpy, no torch.
"""

import collections
import time
from typing import Callable, Dict, Optional

from .store import HistoryStore
from .supervision import Supervision


class TrainerRuns:
    """
    :param namespace: The trainer's namespace.
    :param make: ``make(run_id, store)`` returns a new Supervision for a run.
    :param store: The unscoped store, or None.
    :param max_runs: Runs held at once.
    """

    def __init__(self, namespace: str, make: Callable[[str, Optional[HistoryStore]], Supervision],
                 store: Optional[HistoryStore] = None, max_runs: int = 4):
        self.namespace = namespace
        self._make = make
        self._store = store
        self.max_runs = max_runs
        self._runs: 'collections.OrderedDict[str, Supervision]' = collections.OrderedDict()
        self.current_run: Optional[str] = None
        #: Monotonic time each run was opened: its activity before its first evaluation.
        self._opened: Dict[str, float] = {}
        if store is not None:
            self._load()

    def _load(self):
        found = {}
        legacy = self._store.namespace_dir(self.namespace)
        if (legacy / 'evaluations').is_dir() or (legacy / 'journal.jsonl').is_file():
            found[''] = self._open('')
        for run_id in self._store.runs(self.namespace):
            found[run_id] = self._open(run_id)
        # Most recently updated last, so it becomes current and the oldest go first.
        for run_id, supervision in sorted(found.items(),
                                          key=lambda kv: kv[1].state_updated):
            self._runs[run_id] = supervision
            self.current_run = run_id
        while len(self._runs) > self.max_runs:
            self._evict(idle_only=False)

    def _open(self, run_id: str) -> Supervision:
        store = None if self._store is None else self._store.for_run(run_id)
        return self._make(run_id, store)

    def __iter__(self):
        return iter(list(self._runs.values()))

    def __len__(self):
        return len(self._runs)

    def get(self, run_id: str, create: bool = True,
            now: Optional[float] = None) -> Optional[Supervision]:
        """
        :return: The run's supervision (created when new and ``create``).
        :raises ~.supervision.Dropped: When a new run would exceed ``max_runs`` and every
            held run is still active (counted in the current run).
        """
        supervision = self._runs.get(run_id)
        if supervision is None and create:
            now = time.monotonic() if now is None else now
            if len(self._runs) >= self.max_runs and not self._evict(now=now):
                raise self.current.drop(
                    f'new run {run_id[:64] or "(untagged)"} refused: {len(self._runs)} runs '
                    f'held (max_runs), each still active')
            supervision = self._runs[run_id] = self._open(run_id)
            self._opened[run_id] = now
        return supervision

    def activate(self, run_id: str) -> None:
        """Make a run current (it just had an evaluation accepted)."""
        if run_id in self._runs:
            self._runs.move_to_end(run_id)
            self.current_run = run_id

    @property
    def current(self) -> Supervision:
        """The current run's supervision (the legacy run '' if none yet)."""
        if self.current_run in self._runs:
            return self._runs[self.current_run]
        if '' not in self._runs and len(self._runs) >= self.max_runs:
            # Full of runs none of which has evaluated yet: the newest (never a new run here).
            return next(reversed(self._runs.values()))
        self.current_run = ''
        return self.get('')

    def for_checkpoint(self, run_id: str) -> Supervision:
        """
        :return: Where a checkpoint of ``run_id`` goes: its run, or the current run when that
            is the legacy one (a sender that tags no evaluation with its run).
        """
        if run_id in self._runs:
            return self._runs[run_id]
        legacy = self._runs.get('')
        if self.current_run == '' and legacy is not None and legacy.history.last_id is not None:
            return legacy
        return self.get(run_id)

    def _active(self, run_id: str, supervision: Supervision, now: float) -> bool:
        stamp = supervision.last_evaluation_stamp
        last = max(self._opened.get(run_id, -1e18), -1e18 if stamp is None else stamp)
        return now - last <= supervision.auto_stale_after_s()

    def _evict(self, now: float = 0.0, idle_only: bool = True) -> bool:
        # Least recently active first (activate() moves a run to the end).
        for run_id, supervision in self._runs.items():
            if run_id != self.current_run and supervision.plan is None and not (
                    idle_only and self._active(run_id, supervision, now)):
                del self._runs[run_id]
                self._opened.pop(run_id, None)
                supervision.release_weights()
                return True
        return False
