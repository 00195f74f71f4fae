"""
The supervisor's journal and its writer thread: persistence off the callback path.

Each supervised history (one trainer run) appends one JSON line per change to
``<scope>/journal.jsonl``: the record it adds or replaces (``record``), the ids it evicts
(``delete``) and, always, the whole ``state`` after the change (counters, the last id, the
pending revert plan). A counter is therefore written in the same line, by the same append, as
the record it counts, and a reload takes the state of the last line: after SIGKILL the
counters equal the records, whatever the moment of the kill. A torn last line (killed while
appending) is dropped at load; the change it held was never acknowledged.

:class:`Writer` does the file work in a thread of its own, in batches: every line queued
while the previous batch was written goes out in one ``write`` and one ``fsync`` per file. It
hands out a ticket per job, and :attr:`Writer.durable` is the highest ticket whose fsync has
returned: the supervisor sends a revert only once the plan's line is durable.

Pure standard library: no rclpy, no torch.
"""

import collections
import json
import logging
import os
from pathlib import Path
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

from ctrlz_msgs_py.records import clip

from .documents import record_from_document
from .durable_files import atomic_write
from .checkpoint_record import Record

JOURNAL = 'journal.jsonl'


def encode_line(seq: int, state: Dict[str, Any], record_json: Optional[str] = None,
                delete: Optional[List[int]] = None) -> bytes:
    """:return: One journal line (newline-terminated)."""
    body = [f'"seq":{int(seq)}']
    if record_json is not None:
        body.append(f'"record":{record_json}')
    if delete:
        body.append('"delete":' + json.dumps([int(i) for i in delete]))
    body.append('"state":' + json.dumps(state, allow_nan=False, sort_keys=True,
                                        separators=(',', ':')))
    return ('{' + ','.join(body) + '}\n').encode()


def load_journal(directory: Path) -> Tuple[Dict[int, Record], Optional[Dict[str, Any]], int,
                                           List[str], int]:
    """
    Replay a scope's journal.

    :return: ``(records, state, seq, problems, lines)``: the live records by id, the state of
        the last good line (None without a journal), its seq, one sentence per problem and
        how many lines were read.
    """
    path = Path(directory) / JOURNAL
    records: Dict[int, Record] = {}
    problems: List[str] = []
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return records, None, 0, problems, 0
    except OSError as exc:
        return records, None, 0, [f'{path}: unreadable journal ({exc})'], 0
    lines = data.split(b'\n')
    torn = lines.pop() if lines else b''
    if torn:
        problems.append(f'{path}: torn last line ({len(torn)} bytes) dropped: a write was '
                        'interrupted')
    state, seq = None, 0
    for number, line in enumerate(lines, 1):
        try:
            entry = json.loads(line)
            if not isinstance(entry, dict) or not isinstance(entry.get('state'), dict):
                raise ValueError('not a journal entry')
            if 'record' in entry:
                document = entry['record']
                record = record_from_document(document, document.get('checkpoint_id'), [])
                records[record.checkpoint_id] = record
            for cid in entry.get('delete') or ():
                records.pop(cid, None)
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            problems.append(f'{path}: line {number} skipped ({clip(exc, 120)})')
            continue
        state, seq = entry['state'], int(entry.get('seq', seq))
    return records, state, seq, problems, len(lines)


class Writer:
    """
    Durable file writes in batches, in a thread (``threaded=False``: at once, in the caller).

    :param logger: Where write errors go; they are counted in :attr:`errors`, never raised.
    :param on_durable: Called (from the writer thread) after each batch is durable.
    """

    def __init__(self, logger=None, on_durable: Optional[Callable[[], None]] = None,
                 threaded: bool = True):
        self._log = logger or logging.getLogger('ctrlz_ros.core.journal')
        self.on_durable = on_durable
        self._jobs = collections.deque()
        self._cond = threading.Condition()
        self._ticket = 0
        #: The highest ticket whose write is durable (fsync returned) or failed.
        self.durable = 0
        self.errors = 0
        self.batches = 0
        self._closing = False
        self._idle = False
        self._urgent = False
        #: Seconds the thread waits after waking, to gather a burst into one batch.
        self.linger_s = 0.01
        self._thread = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name='ctrlz-writer', daemon=True)
            self._thread.start()

    # -- jobs -------------------------------------------------------------------------------

    def append(self, path: Path, line: bytes, urgent: bool = False) -> int:
        """
        Queue a line appended to ``path``; :return: its ticket.

        :param urgent: Someone waits for it (a revert plan): write the batch at once, without
            lingering to gather more; and it is a barrier: every job queued before it is
            written and fsynced before it is written (the plan's decision row before the
            plan), so no kill or power loss leaves it without what came first.
        """
        return self._submit(('append', path, line, urgent), urgent)

    def put(self, path: Path, data, urgent: bool = False) -> int:
        """Queue an atomic replace of ``path`` with ``data``; :return: its ticket."""
        return self._submit(('put', Path(path), data, False), urgent)

    def delete(self, path: Path) -> int:
        """Queue the removal of ``path`` (missing is fine); :return: its ticket."""
        return self._submit(('delete', Path(path), None, False))

    def _submit(self, job, urgent: bool = False) -> int:
        with self._cond:
            self._ticket += 1
            ticket = self._ticket
            self._jobs.append((ticket, job))
            self._urgent = self._urgent or urgent
            if self._thread is None:
                self._run_batch()
            elif self._idle or urgent:  # waking a busy writer costs the caller a switch
                self._cond.notify()
        return ticket

    @property
    def pending(self) -> int:
        """Jobs queued or being written, not yet durable."""
        return self._ticket - self.durable

    def wait_durable(self, ticket: int, timeout: float) -> bool:
        """:return: Whether the job of ``ticket`` became durable within ``timeout`` s."""
        with self._cond:
            return self._cond.wait_for(lambda: self.durable >= ticket, timeout)

    def flush(self, timeout: float = 30.0) -> bool:
        """Wait until everything queued so far is durable; :return: False on timeout."""
        with self._cond:
            target = self._ticket
            return self._cond.wait_for(lambda: self.durable >= target, timeout)

    def close(self, timeout: float = 30.0) -> None:
        """Write what is queued, then stop the thread."""
        self.flush(timeout)
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)

    # -- the thread -------------------------------------------------------------------------

    def _run(self):
        while True:
            with self._cond:
                self._idle = True
                self._cond.wait_for(lambda: self._jobs or self._closing)
                self._idle = False
                if self._closing and not self._jobs:
                    return
                urgent = self._urgent
            # Linger a moment so that a burst goes out as one batch (one fsync per file),
            # unless someone waits for this batch.
            if not urgent:
                time.sleep(self.linger_s)
            self._run_batch()

    def _run_batch(self):
        with self._cond:
            batch = list(self._jobs)
            self._jobs.clear()
            self._urgent = False
        if not batch:
            return
        handles: Dict[Path, Any] = {}

        def close(path, sync=True):
            stream = handles.pop(path)
            try:
                stream.flush()
                if sync:
                    os.fsync(stream.fileno())
            finally:
                stream.close()

        for _, (kind, path, data, barrier) in batch:
            try:
                if barrier:
                    for other in list(handles):
                        close(other)
                if kind == 'append':
                    stream = handles.get(path)
                    if stream is None:
                        path.parent.mkdir(parents=True, exist_ok=True)
                        stream = handles[path] = open(path, 'ab')
                    stream.write(data)
                    continue
                if path in handles:  # a replace or delete after appends in this batch
                    close(path)
                if kind == 'put':
                    path.parent.mkdir(parents=True, exist_ok=True)
                    atomic_write(path, data)
                else:
                    try:
                        path.unlink()
                    except FileNotFoundError:
                        pass
            except OSError as exc:
                self._fail(path, exc)
        for path in list(handles):
            try:
                close(path)
            except OSError as exc:
                self._fail(path, exc)
        with self._cond:
            self.durable = max(self.durable, batch[-1][0])
            self.batches += 1
            self._cond.notify_all()
        if self.on_durable is not None:
            try:
                self.on_durable()
            except Exception as exc:  # a callback must not stop the writer
                self._log.error(f'writer: on_durable failed: {exc}')

    def _fail(self, path, exc):
        self.errors += 1
        self._log.error(f'store: cannot write {path}: {clip(exc)}')


def load_scope(store, namespace: str):
    """
    Read one history scope as the supervisor does: the per-file layout of earlier versions,
    then the journal over it (for tools that read a store, e.g. ``ctrlz history``).

    :param store: A :class:`~.store.HistoryStore`, scoped to the run (``for_run``).
    :return: ``(records, ids_with_weights, problems, state)``: records in id order.
    """
    journaled, journal_state, _, more, _ = load_journal(store.namespace_dir(namespace))
    records, with_weights, problems = store.load(namespace, journaled)
    state = store.load_state(namespace)
    merged = {r.checkpoint_id: r for r in records}
    merged.update(journaled)
    if journal_state is not None:
        state = journal_state
    return ([merged[c] for c in sorted(merged)], set(with_weights), problems + more, state)


def latest_run(store, namespace: str) -> str:
    """:return: The run of a namespace whose journal changed last ('' for the untagged one)."""
    best, best_time = '', -1.0
    for run_id in [''] + store.runs(namespace):
        scoped = store.for_run(run_id)
        _, state, _, _, lines = load_journal(scoped.namespace_dir(namespace))
        updated = state.get('updated', 0.0) if state else (0.0 if run_id == '' else -1.0)
        if isinstance(updated, (int, float)) and updated > best_time and (lines or run_id == ''):
            best, best_time = run_id, float(updated)
    return best
