"""
Persistence of the supervisor's history, so that a restarted supervisor can resume.

Layout, one directory per supervised trainer namespace::

    <directory>/<namespace_key>/evaluations/<checkpoint_id:010d>.json
    <directory>/<namespace_key>/checkpoints/<checkpoint_id:010d>.safetensors
    <directory>/<namespace_key>/state.json

Every file is written by :func:`atomic_write`, so a crash leaves either the old file or the new
one, never a partial file under the final name. Loading never raises for one bad file: it is
skipped and described, and the rest loads.

Checkpoint blobs are stored as given; the store never parses them (they come from the network,
and parsing is the trainer's business).

Pure standard library and numpy: no rclpy, no torch.
"""

import json
from pathlib import Path
import re
from typing import Any, Dict, Iterable, List, Optional, Set, Tuple

import numpy as np

from ctrlz_msgs_py.records import RUN_ID_PATTERN
from ctrlz_ros.core.documents import FORMAT_VERSION, record_document, record_from_document
from ctrlz_ros.core.durable_files import atomic_write, fsync_directory, PathLike, TEMP_SUFFIX
from ctrlz_ros.core.namespace_keys import namespace_from_key, namespace_key, ROOT_KEY
from ctrlz_ros.core.checkpoint_record import Record

__all__ = [
    'atomic_write',
    'namespace_key',
    'namespace_from_key',
    'HistoryStore',
    'ROOT_KEY',
    'FORMAT_VERSION',
]

_RUN = re.compile(RUN_ID_PATTERN)
#: The directory of a namespace's runs.
RUNS = 'runs'



class _Pattern:
    """A file-name pattern and the suffix of its canonical form."""

    def __init__(self, suffix: str):
        self.suffix = suffix
        self._regex = re.compile(r'(\d{10,})' + re.escape(suffix) + r'\Z')

    def match(self, name: str):
        return self._regex.match(name)


_EVALUATION = _Pattern('.json')
_CHECKPOINT = _Pattern('.safetensors')


class HistoryStore:
    """
    Files holding each supervised trainer's evaluations, checkpoints and state.

    :param directory: The store's root directory; created on the first write.
    :param run_id: Scope every namespace to this trainer run: its files live in
        ``<namespace_key>/runs/<run_id>/`` (empty: directly in ``<namespace_key>/``, the layout
        of senders that give no run id).
    """

    def __init__(self, directory: PathLike, run_id: str = ''):
        self._directory = Path(directory)
        if run_id and not _RUN.fullmatch(run_id):
            raise ValueError(f'bad run id {run_id[:64]!r}')
        self.run_id = run_id

    def for_run(self, run_id: str) -> 'HistoryStore':
        """:return: The same store, scoped to one trainer run."""
        return HistoryStore(self._directory, run_id)

    def runs(self, namespace: str) -> List[str]:
        """:return: The run ids that have a directory under a namespace, sorted."""
        base = self._directory / namespace_key(namespace) / RUNS
        if not base.is_dir():
            return []
        return sorted(e.name for e in base.iterdir() if e.is_dir() and _RUN.fullmatch(e.name))

    @property
    def directory(self) -> Path:
        """The store's root directory."""
        return self._directory

    def __repr__(self) -> str:
        return f'HistoryStore({str(self._directory)!r})'

    # -- paths -------------------------------------------------------------------------------

    def namespace_dir(self, namespace: str) -> Path:
        """Return the directory of one namespace (of this store's run; may not exist yet)."""
        base = self._directory / namespace_key(namespace)
        return base / RUNS / self.run_id if self.run_id else base

    def evaluation_path(self, namespace: str, checkpoint_id: int) -> Path:
        """Return where a checkpoint's evaluation is (or would be) stored."""
        return self.namespace_dir(namespace) / 'evaluations' / f'{_id(checkpoint_id):010d}.json'

    def checkpoint_path(self, namespace: str, checkpoint_id: int) -> Path:
        """Return where a checkpoint's blob is (or would be) stored."""
        return (self.namespace_dir(namespace) / 'checkpoints'
                / f'{_id(checkpoint_id):010d}.safetensors')

    def state_path(self, namespace: str) -> Path:
        """Return where a namespace's state is (or would be) stored."""
        return self.namespace_dir(namespace) / 'state.json'

    def has_checkpoint(self, namespace: str, checkpoint_id: int) -> bool:
        """Return True if a blob is stored for the checkpoint."""
        return self.checkpoint_path(namespace, checkpoint_id).is_file()

    # -- writing -----------------------------------------------------------------------------

    def save_evaluation(self, namespace: str, record: Record) -> Path:
        """
        Store one checkpoint's evaluation (id, returns, mean, env step, stamp).

        :return: The file written.
        """
        path = self.evaluation_path(namespace, record.checkpoint_id)
        self._write(path, json.dumps(record_document(record), allow_nan=False).encode())
        return path

    def save_checkpoint(self, namespace: str, checkpoint_id: int, blob: bytes) -> Path:
        """
        Store a checkpoint's bytes (a safetensors file, not parsed here).

        :param blob: The bytes, or any buffer (bytearray, memoryview).
        :return: The file written.
        """
        path = self.checkpoint_path(namespace, checkpoint_id)
        self._write(path, blob)
        return path

    def save_state(self, namespace: str, state: Dict[str, Any]) -> Path:
        """
        Store a namespace's state, a JSON-serialisable dict (e.g. revert counters, last id).

        :return: The file written.
        :raises TypeError: If ``state`` is not a dict or not JSON-serialisable.
        :raises ValueError: If ``state`` holds NaN or inf.
        """
        if not isinstance(state, dict):
            raise TypeError(f'state must be a dict, got {type(state).__name__}')
        path = self.state_path(namespace)
        self._write(path, json.dumps(state, allow_nan=False, sort_keys=True).encode())
        return path

    def delete(self, namespace: str, checkpoint_id: int) -> bool:
        """
        Remove a checkpoint's evaluation and blob (e.g. on best_k eviction).

        :return: True if anything was removed.
        """
        removed = False
        for path in (self.evaluation_path(namespace, checkpoint_id),
                     self.checkpoint_path(namespace, checkpoint_id)):
            try:
                path.unlink()
                removed = True
            except FileNotFoundError:
                pass
            else:
                fsync_directory(path.parent)
        return removed

    def _write(self, path: Path, data: bytes) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, data)

    # -- reading -----------------------------------------------------------------------------

    def namespaces(self) -> List[str]:
        """Return the namespaces that have a directory in the store, sorted."""
        if not self._directory.is_dir():
            return []
        found = []
        for entry in self._directory.iterdir():
            if not entry.is_dir():
                continue
            try:
                found.append(namespace_from_key(entry.name))
            except ValueError:
                continue  # not ours
        return sorted(found)

    def load_state(self, namespace: str) -> Dict[str, Any]:
        """
        Return a namespace's state, or ``{}`` if none is stored or it cannot be read.

        A state that cannot be read is described in :meth:`load`'s problems.
        """
        state, _ = self._read_state(namespace)
        return state

    def _read_state(self, namespace: str) -> Tuple[Dict[str, Any], Optional[str]]:
        path = self.state_path(namespace)
        try:
            state = json.loads(path.read_bytes())
        except FileNotFoundError:
            return {}, None
        except (OSError, ValueError) as exc:  # JSONDecodeError and UnicodeDecodeError
            return {}, f'{path}: unreadable state ({exc}); using an empty state'
        if not isinstance(state, dict):
            return {}, f'{path}: state is a {type(state).__name__}, not an object; ignored'
        return state, None

    def load(self, namespace: str, evaluated: Iterable[int] = ()
             ) -> Tuple[List[Record], Set[int], List[str]]:
        """
        Load a namespace's evaluations and the ids of its stored checkpoints.

        :param evaluated: Ids whose evaluation is held elsewhere (the journal's records): a
            blob of one of them is no problem to report.

        Files that are corrupt, truncated, inconsistent or unexpected are skipped and described
        in the returned problems; temporary files of interrupted writes are ignored. A missing
        namespace directory loads as empty.

        :return: ``(records, ids_with_checkpoint, problems)``: the evaluations in ascending id
            order, the ids that have a non-empty blob, and one sentence per problem.
        """
        problems: List[str] = []
        records: List[Record] = []
        base = self.namespace_dir(namespace)
        self._remove_temporaries(base, problems)
        for path, checkpoint_id in self._listing(base / 'evaluations', _EVALUATION, problems):
            try:
                records.append(self._read_evaluation(path, checkpoint_id, problems))
            except (OSError, ValueError, TypeError, KeyError) as exc:
                problems.append(f'{path}: skipped, {exc}')
        records.sort(key=lambda record: record.checkpoint_id)

        with_checkpoint: Set[int] = set()
        for path, checkpoint_id in self._listing(base / 'checkpoints', _CHECKPOINT, problems):
            try:
                size = path.stat().st_size
            except OSError as exc:
                problems.append(f'{path}: skipped, {exc}')
                continue
            if size == 0:
                problems.append(f'{path}: skipped, empty checkpoint file')
                continue
            with_checkpoint.add(checkpoint_id)
        evaluated = {record.checkpoint_id for record in records} | set(evaluated)
        for checkpoint_id in sorted(with_checkpoint - evaluated):
            problems.append(f'checkpoint {checkpoint_id} has a blob but no evaluation')

        _, state_problem = self._read_state(namespace)
        if state_problem:
            problems.append(state_problem)
        return records, with_checkpoint, problems

    @staticmethod
    def _remove_temporaries(base: Path, problems: List[str]) -> None:
        # Left by a write that was killed; nothing else writes while the store loads.
        for directory in (base, base / 'evaluations', base / 'checkpoints'):
            if not directory.is_dir():
                continue
            for path in directory.iterdir():
                if path.name.startswith('.') and path.name.endswith(TEMP_SUFFIX) \
                        and path.is_file():
                    try:
                        path.unlink()
                        problems.append(f'{path}: removed, left by an interrupted write')
                    except OSError as exc:
                        problems.append(f'{path}: cannot remove ({exc})')

    @staticmethod
    def _listing(directory: Path, pattern: '_Pattern',
                 problems: List[str]) -> List[Tuple[Path, int]]:
        if not directory.is_dir():
            return []
        found = []
        for path in sorted(directory.iterdir()):
            name = path.name
            if name.startswith('.') or name.endswith(TEMP_SUFFIX):
                continue  # an interrupted atomic_write
            match = pattern.match(name)
            # Only the canonical name: '1.json' or '00000000001.json' would alias id 1.
            if (match is None or name != f'{int(match.group(1)):010d}{pattern.suffix}'
                    or not path.is_file()):
                problems.append(f'{path}: unexpected entry, ignored')
                continue
            found.append((path, int(match.group(1))))
        return found

    @staticmethod
    def _read_evaluation(path: Path, checkpoint_id: int, problems: List[str]) -> Record:
        try:
            document = json.loads(path.read_bytes())
        except ValueError as exc:
            raise ValueError(f'not valid JSON ({exc})') from None
        return record_from_document(document, checkpoint_id, problems, str(path))


def _id(checkpoint_id) -> int:
    # bool is an int subclass; a True id is a bug upstream, not checkpoint 1.
    if isinstance(checkpoint_id, (bool, np.bool_)) or not isinstance(
            checkpoint_id, (int, np.integer)):
        raise TypeError(f'checkpoint_id must be an integer, got {checkpoint_id!r}')
    if checkpoint_id < 0:
        raise ValueError(f'checkpoint_id must be >= 0, got {checkpoint_id}')
    return int(checkpoint_id)
