"""Small file helpers of the experiment tooling: reading logs (whole, the tail, or new lines as
they are written) and writing JSON atomically."""

import json
from pathlib import Path
from typing import List

from ctrlz_ros.core.store import atomic_write


def read_text(path: Path) -> str:
    """:return: The file's text ('' if it cannot be read)."""
    try:
        return Path(path).read_text(errors='replace')
    except OSError:
        return ''


def log_tail(path: Path, lines: int = 30) -> str:
    """:return: The last ``lines`` lines of a log file ('' if there is none)."""
    return '\n'.join(read_text(path).rstrip('\n').splitlines()[-lines:])


class Tail:
    """The new complete lines of a growing file, each call (a partial last line waits)."""

    def __init__(self, path: Path):
        self.path, self.offset, self.partial = Path(path), 0, b''

    def lines(self) -> List[str]:
        try:
            with open(self.path, 'rb') as f:
                f.seek(self.offset)
                data = f.read()
        except OSError:
            return []
        self.offset += len(data)
        data = self.partial + data
        *complete, self.partial = data.split(b'\n')
        return [line.decode(errors='replace') for line in complete]


def atomic_write_json(path: Path, obj) -> None:
    """Write ``obj`` as JSON to ``path`` atomically (the supervisor store's writer: temporary
    file, fsync, rename, directory fsync; the temporary file goes on failure)."""
    text = json.dumps(obj, indent=2, sort_keys=True) + '\n'
    atomic_write(Path(path), text.encode())
