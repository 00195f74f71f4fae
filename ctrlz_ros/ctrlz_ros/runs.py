"""
The runs of one trainer namespace: one :class:`~.supervision.Supervision` (history) per run id.

Evaluations carry the trainer's run id (``run/<id>``), so a restarted trainer, whose ids
start at 0 again, starts a new history instead of being dropped as out of order; and a
forged evaluation under another run id cannot touch the real run's history. The current
run (the one diagnostics show and reverts go to) is the one that last had an evaluation
accepted. At most ``max_runs`` are held; the least recently active one without a pending
revert goes first, and its weight files with it (a trainer can only revert within its
current run, to its own local checkpoints).

Pure: no rclpy, no torch.
"""

import collections
from typing import Callable, Optional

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
            self._evict()

    def _open(self, run_id: str) -> Supervision:
        store = None if self._store is None else self._store.for_run(run_id)
        return self._make(run_id, store)

    def __iter__(self):
        return iter(list(self._runs.values()))

    def __len__(self):
        return len(self._runs)

    def get(self, run_id: str, create: bool = True) -> Optional[Supervision]:
        """:return: The run's supervision (created when new and ``create``)."""
        supervision = self._runs.get(run_id)
        if supervision is None and create:
            supervision = self._runs[run_id] = self._open(run_id)
            while len(self._runs) > self.max_runs:
                if not self._evict():
                    break
        return supervision

    def activate(self, run_id: str) -> None:
        """Make a run current (it just had an evaluation accepted)."""
        if run_id in self._runs:
            self._runs.move_to_end(run_id)
            self.current_run = run_id

    @property
    def current(self) -> Supervision:
        """The current run's supervision (the legacy run '' if none yet)."""
        if self.current_run is None or self.current_run not in self._runs:
            self.current_run = ''
            return self.get('')
        return self._runs[self.current_run]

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

    def _evict(self) -> bool:
        for run_id, supervision in self._runs.items():
            if run_id != self.current_run and supervision.plan is None:
                del self._runs[run_id]
                supervision.release_weights()
                return True
        return False
