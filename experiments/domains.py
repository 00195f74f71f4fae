"""ROS domain ids for the trainer/supervisor pairs that run at the same time on one machine.

A runner takes ids from :class:`DomainPool` (by default 140..229, one machine-wide ``flock`` per
id in use); the tests take 10..139 (``tests/conftest.py``), so that a test run beside a running
grid never sees the grid's trainers.
"""

import fcntl
import os
from pathlib import Path
import tempfile
import threading
from typing import Dict

#: Default range of ROS domain ids handed to trainer/supervisor pairs (Fast DDS: 0..232).
DOMAIN_RANGE = (140, 229)


class DomainPool:
    """
    ROS domain ids for pairs running at the same time; never one id to two live pairs, on the
    whole machine: each id in use holds an exclusive ``flock`` on
    ``<tempdir>/ctrlz-domains/<id>.lock``, so two runners (a grid and a test's tiny grid, the
    demo beside a grid) skip each other's ids; the kernel releases the lock if a runner dies.
    """

    def __init__(self, low: int = DOMAIN_RANGE[0], high: int = DOMAIN_RANGE[1]):
        if not 0 <= low <= high <= 232:
            raise ValueError(f'domain range {low}..{high} is not within 0..232')
        ids = list(range(low, high + 1))
        offset = os.getpid() % len(ids)  # spread the first choices of runners started at once
        self._free = ids[offset:] + ids[:offset]
        self._held: Dict[int, int] = {}  # domain -> fd of its lock file
        self._lock = threading.Lock()
        self._dir = Path(tempfile.gettempdir()) / 'ctrlz-domains'

    def __len__(self):
        return len(self._free)

    def acquire(self) -> int:
        with self._lock:
            self._dir.mkdir(exist_ok=True)
            for domain in list(self._free):
                fd = os.open(self._dir / f'{domain}.lock', os.O_CREAT | os.O_RDWR, 0o666)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:  # another runner on this machine has it
                    os.close(fd)
                    continue
                self._free.remove(domain)
                self._held[domain] = fd
                return domain
            raise RuntimeError('no free ROS domain id')

    def release(self, domain: int) -> None:
        with self._lock:
            fd = self._held.pop(domain, None)
            if fd is not None:
                os.close(fd)  # closing drops the flock
            self._free.append(domain)
