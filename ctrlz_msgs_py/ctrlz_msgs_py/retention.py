"""A trainer's bounded history of its own checkpoints: the revert targets it can restore.

Pure Python and numpy: used by the ctrlz trainer and by
:class:`ctrlz_msgs_py.client.TrainerLink`.
"""

import math
import threading
from typing import Dict, List, NamedTuple, Optional, Tuple

import numpy as np


class LocalCheckpoint(NamedTuple):
    """One of the trainer's own checkpoints."""

    checkpoint_id: int
    blob: bytes          #: the encoded checkpoint (safetensors)
    sha256: str          #: its content hash (``CheckpointMeta.sha256``)
    mean_return: float   #: mean of its evaluation returns
    env_step: int


class LocalCheckpoints:
    """
    The trainer's bounded history of its checkpoints, the possible revert targets.

    The paper: "where storage is a concern ... storing only a small number of the best previous
    networks". Over ``max_count``, the entry with the lowest mean evaluation return (the oldest
    among equals) is dropped, never the newest: it is the policy just evaluated, which the
    supervisor may not have judged yet. Not thread-safe by itself (the loop locks it).
    """

    def __init__(self, max_count: int):
        if max_count < 1:
            raise ValueError(f'max_count must be >= 1, got {max_count}')
        self.max_count = max_count
        self._entries: Dict[int, LocalCheckpoint] = {}
        self._newest: Optional[int] = None
        self._pinned: Optional[int] = None

    def add(self, entry: LocalCheckpoint, newest: bool = True) -> List[int]:
        """
        :param newest: The policy just evaluated (never evicted); False for a checkpoint sent
            back by the supervisor for a revert, which is kept (pinned) instead until the next
            one is sent back, so that the revert finds it (the bound may then be exceeded by
            one).
        :return: The ids evicted to stay within the bound.
        """
        self._entries[entry.checkpoint_id] = entry
        if newest or self._newest is None:
            self._newest = entry.checkpoint_id
        else:
            self._pinned = entry.checkpoint_id
        evicted = []
        while len(self._entries) > self.max_count:
            def rank(e: LocalCheckpoint):
                value = e.mean_return
                return (-math.inf if math.isnan(value) else value, e.checkpoint_id)
            candidates = [e for e in self._entries.values()
                          if e.checkpoint_id not in (self._newest, self._pinned)]
            if not candidates:
                break
            worst = min(candidates, key=rank)
            del self._entries[worst.checkpoint_id]
            evicted.append(worst.checkpoint_id)
        return evicted

    def get(self, checkpoint_id: int) -> Optional[LocalCheckpoint]:
        return self._entries.get(checkpoint_id)

    def __contains__(self, checkpoint_id) -> bool:
        return checkpoint_id in self._entries

    def __len__(self) -> int:
        return len(self._entries)

    def ids(self) -> List[int]:
        return sorted(self._entries)

    def describe_ids(self) -> str:
        """:return: The ids as ranges, e.g. ``'0-3, 5, 7-12'``, or ``'none'``."""
        ids = self.ids()
        if not ids:
            return 'none'
        parts, start, prev = [], ids[0], ids[0]
        for i in ids[1:] + [None]:
            if i is not None and i == prev + 1:
                prev = i
                continue
            parts.append(str(start) if start == prev else f'{start}-{prev}')
            if i is not None:
                start = prev = i
        return ', '.join(parts)


class RevertTargets:
    """
    The trainer side of a revert, shared by every trainer (ours and
    :class:`ctrlz_msgs_py.client.TrainerLink`): the local checkpoints, the one revert scheduled
    among them, and the rules for a request. Thread-safe: the revert service calls
    :meth:`request` from the executor while the learning loop calls the rest.

    Rules: an unknown id or a wrong sha256 is refused with a reason; a new request replaces a
    scheduled one; a repeated request for the checkpoint already scheduled, or for the one just
    restored with nothing newer kept since, or one whose ``trigger_id`` (the checkpoint whose
    evaluation led to it) is at or below the last accepted one, succeeds and changes nothing
    (idempotent), so a supervisor retrying after an outage causes at most one revert and a
    captured request replayed later none; after :meth:`close` every request is refused.

    :param max_count: Local checkpoints kept (see :class:`LocalCheckpoints`).
    """

    def __init__(self, max_count: int):
        self.checkpoints = LocalCheckpoints(max_count)
        self._lock = threading.Lock()
        self._pending: Optional[Tuple[LocalCheckpoint, str]] = None
        self._restored: Optional[int] = None
        self._closed = False
        self._last_trigger = -1
        #: Distinct requests accepted (scheduled); repeats are not counted.
        self.accepted = 0
        #: Reverts restored whose request named no trigger (``trigger_id`` < 0): not a
        #: supervisor's decision, but ``ctrlz revert`` or another client's. Trainers report
        #: it in every checkpoint's metadata (``manual_reverts``), and the supervisor adds it
        #: to the reverts it counts.
        self.manual_reverts = 0
        self._pending_manual = self._taken_manual = False

    def add(self, entry: LocalCheckpoint) -> List[int]:
        """Keep a new checkpoint. :return: The ids evicted to stay within the bound."""
        with self._lock:
            self._restored = None
            return self.checkpoints.add(entry)

    def adopt(self, entry: LocalCheckpoint) -> List[int]:
        """
        Keep a checkpoint the supervisor sent back (a revert target evicted here), so that the
        supervisor's retry of the revert finds it. It does not become the newest.

        :return: The ids evicted to stay within the bound.
        """
        with self._lock:
            if self._closed or entry.checkpoint_id in self.checkpoints:
                return []
            return self.checkpoints.add(entry, newest=False)

    def get(self, checkpoint_id: int) -> Optional[LocalCheckpoint]:
        with self._lock:
            return self.checkpoints.get(checkpoint_id)

    def handled_through(self, trigger_id: int) -> None:
        """
        Answer every request triggered by an evaluation up to ``trigger_id`` as done: a resumed
        run's process did not see them (the one before the restart did), so a captured one
        replayed now must not revert the resumed policy.
        """
        with self._lock:
            self._last_trigger = max(self._last_trigger, trigger_id)

    def __len__(self) -> int:
        return len(self.checkpoints)

    def request(self, checkpoint_id, sha256: str = '', reason: str = '',
                trigger_id: int = -1) -> Tuple[bool, str]:
        """
        Schedule a revert (never blocks on training).

        :return: ``(accepted, reason)``; accepted means scheduled (or already done).
        """
        if isinstance(checkpoint_id, bool) or not isinstance(checkpoint_id, (int, np.integer)):
            return False, f'checkpoint id must be an integer, got {checkpoint_id!r}'
        checkpoint_id = int(checkpoint_id)
        with self._lock:
            if self._closed:
                return False, 'training has finished'
            entry = self.checkpoints.get(checkpoint_id)
            if entry is None:
                return False, (f'unknown checkpoint {checkpoint_id}; local checkpoints: '
                               f'{self.checkpoints.describe_ids()}')
            if sha256 and sha256 != entry.sha256:
                return False, (f'checkpoint {checkpoint_id} sha256 mismatch: asked for '
                               f'{sha256[:12]}..., local is {entry.sha256[:12]}...')
            if 0 <= trigger_id <= self._last_trigger:
                return True, (f'the revert for evaluation {self._last_trigger} was already '
                              f'handled (this request is for {trigger_id}): nothing changed')
            self._last_trigger = max(self._last_trigger, trigger_id)
            if self._pending is not None and self._pending[0].checkpoint_id == checkpoint_id:
                return True, f'revert to checkpoint {checkpoint_id} is already scheduled'
            if self._pending is None and self._restored == checkpoint_id:
                return True, f'checkpoint {checkpoint_id} is already restored'
            replaced, self._pending = self._pending, (entry, reason)
            self._pending_manual = trigger_id < 0
            self.accepted += 1
        # Named with its reason: a manual `ctrlz revert` replaced by the supervisor's next
        # decision (or the other way round) is said, not lost without a word.
        note = '' if replaced is None else (
            f' (replaces the pending revert to {replaced[0].checkpoint_id}'
            + (f', requested because: {replaced[1]}' if replaced[1] else '') + ')')
        return True, (f'revert to checkpoint {checkpoint_id} scheduled for the next episode '
                      f'boundary{note}')

    @property
    def pending(self) -> Optional[int]:
        """The id of the revert scheduled and not yet taken, if any."""
        pending = self._pending
        return None if pending is None else pending[0].checkpoint_id

    def take(self) -> Optional[Tuple[LocalCheckpoint, str]]:
        """:return: The scheduled revert's checkpoint and reason (now unscheduled), or None."""
        with self._lock:
            pending, self._pending = self._pending, None
            self._taken_manual = pending is not None and self._pending_manual
            return pending

    def restored(self, checkpoint_id: int) -> None:
        """Record that a checkpoint was restored (a repeated request for it is then a no-op)."""
        with self._lock:
            self._restored = checkpoint_id
            if self._taken_manual:  # a revert taken by take(), not a resume
                self.manual_reverts += 1
                self._taken_manual = False

    def close(self) -> None:
        """Refuse every later request and drop the scheduled one."""
        with self._lock:
            self._closed = True
            self._pending = None
