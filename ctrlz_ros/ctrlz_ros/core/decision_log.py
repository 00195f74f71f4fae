"""The supervisor's decisions as a file: ``<store_dir>/decisions.csv``, one row per decision.

Rows are appended through the journal's :class:`~.journal.Writer` (one write and one fsync per
batch, off the callback path), so the file is as durable as the journal: after SIGKILL it
holds every decision whose batch was synced, and at most a torn last line, which
:func:`read_decisions` skips (as it skips any malformed row). Every field is composed by the
supervisor and bounded (:data:`MAX_FIELD_CHARS`). The columns are
:data:`~ctrlz_msgs_py.records.DECISION_FIELDS`, the same keys as the decision message.

Pure: no rclpy, no torch.
"""

import csv
import io
from pathlib import Path
from typing import Iterable, List, Union

from ctrlz_msgs_py.diagnostics import decision_from_values, decision_values
from ctrlz_msgs_py.records import clip, ContractError, DECISION_FIELDS, DecisionRecord

from .journal import Writer

DECISIONS = 'decisions.csv'
#: No field of a row is longer (the reason is the longest, composed by the supervisor).
MAX_FIELD_CHARS = 400
#: A row longer than this is not read (a file that was not written by us).
MAX_ROW_CHARS = 16 * MAX_FIELD_CHARS


def encode_row(values) -> bytes:
    """:return: One CSV line (newline-terminated) of ``values``, each cut to the bound."""
    out = io.StringIO()
    csv.writer(out, lineterminator='\n').writerow(
        [str(v).replace('\n', ' ')[:MAX_FIELD_CHARS] for v in values])
    return out.getvalue().encode()


class DecisionLog:
    """
    Append decisions to ``<directory>/decisions.csv``.

    :param directory: The store's directory.
    :param writer: The writer thread that does the appends (the journal's).
    """

    def __init__(self, directory: Union[str, Path], writer: Writer):
        self.path = Path(directory) / DECISIONS
        self._writer = writer
        self.path.parent.mkdir(parents=True, exist_ok=True)
        size, torn = 0, False
        try:
            with open(self.path, 'rb') as f:
                size = f.seek(0, 2)
                if size:
                    f.seek(size - 1)
                    torn = f.read(1) != b'\n'
        except FileNotFoundError:
            pass
        if torn:  # killed while appending: end the torn row, which the reader skips
            writer.append(self.path, b'\n')
        if size == 0:
            writer.append(self.path, encode_row(DECISION_FIELDS))

    def append(self, record: DecisionRecord, values=None) -> int:
        """
        Queue one row; :return: the writer's ticket.

        :param values: ``decision_values(record)``, when the caller has them already.
        """
        values = decision_values(record) if values is None else values
        return self._writer.append(self.path, encode_row(values[k] for k in DECISION_FIELDS))


def parse_lines(lines: Iterable[str]) -> List[DecisionRecord]:
    """
    :return: The decisions in CSV lines (one row each: no field holds a newline); the header,
        over-long lines and malformed rows (a torn last line) are skipped.
    """
    records = []
    for line in lines:
        if not line or len(line) > MAX_ROW_CHARS:
            continue
        try:
            row = next(csv.reader([line]))
        except (csv.Error, StopIteration):  # an unterminated quote in a torn row
            continue
        if len(row) != len(DECISION_FIELDS) or tuple(row) == DECISION_FIELDS:
            continue
        try:
            records.append(decision_from_values(dict(zip(DECISION_FIELDS, row))))
        except ContractError:
            continue
    return records


def read_decisions(path: Union[str, Path]) -> List[DecisionRecord]:
    """
    Read a decisions.csv, also one being written (see :func:`parse_lines`); a missing file
    reads as no decisions.

    :raises ValueError: If the header is not ours.
    """
    try:
        text = Path(path).read_text(errors='replace')
    except FileNotFoundError:
        return []
    lines = text.split('\n')
    if lines[0] and tuple(next(csv.reader([lines[0][:MAX_ROW_CHARS]]), ())) != DECISION_FIELDS:
        raise ValueError(f'{path}: not a decisions.csv (header {clip(lines[0])!r})')
    return parse_lines(lines[1:])
