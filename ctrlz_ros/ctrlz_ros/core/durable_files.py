"""
Durable file writes: a crash leaves either the old file or the new one, never a partial file
under the final name.

Pure standard library: no rclpy, no torch.
"""

import os
from pathlib import Path
import tempfile
from typing import Union

__all__ = ['atomic_write', 'fsync_directory', 'TEMP_SUFFIX', 'PathLike']

#: The suffix of :func:`atomic_write`'s temporary files (``.<name>.*.tmp``).
TEMP_SUFFIX = '.tmp'

PathLike = Union[str, os.PathLike]


def atomic_write(path: PathLike, data: bytes) -> None:
    """
    Write ``data`` to ``path`` atomically and durably.

    The bytes go to a temporary file in the same directory (named ``.<name>.*.tmp``), which
    is flushed and fsynced, then renamed over ``path`` with :func:`os.replace`, and the
    directory is fsynced so that the rename itself survives a power cut. On any error the
    temporary file is removed and ``path`` is untouched.

    :param path: The final file name; its directory must exist.
    :param data: The bytes (or any buffer, e.g. a memoryview) to write.
    :raises OSError: If writing fails.
    """
    path = Path(path)
    fd, temp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix=TEMP_SUFFIX, dir=path.parent)
    try:
        with os.fdopen(fd, 'wb') as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, path)
    except BaseException:
        try:
            os.unlink(temp)
        except FileNotFoundError:
            pass
        raise
    fsync_directory(path.parent)


def fsync_directory(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # platforms that cannot open a directory (Windows): nothing to sync
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
