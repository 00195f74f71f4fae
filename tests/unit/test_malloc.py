"""tune_malloc: a checkpoint's megabyte copies reuse mapped pages instead of faulting new ones.

The oracle is the kernel's count of minor page faults (``getrusage``) while a process makes the
copies a checkpoint makes in the supervisor (three live 2 MB buffers at once, every page
written), each side in a fresh process so that neither inherits the other's heap.
"""

import platform
import subprocess
import sys

import pytest

COPIES = """
import os, resource, sys
from ctrlz_ros.core.malloc import tune_malloc
tuned = tune_malloc() if sys.argv[1] == 'tuned' else None
body = os.urandom(2_000_000)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):
    a = body + b'x'; b = a + b'y'; c = b + b'z'
    del a, b, c
print(tuned, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def faults(mode: str):
    out = subprocess.run([sys.executable, '-c', COPIES, mode], capture_output=True, text=True,
                         timeout=60, check=True).stdout.split()
    return out[0], int(out[1])


GLIBC = platform.libc_ver()[0] == 'glibc'


@pytest.mark.skipif(not GLIBC, reason="glibc's mallopt, and Linux's fault counts")
def test_tuned_malloc_reuses_pages_for_megabyte_copies():
    tuned, with_tuning = faults('tuned')
    _, without = faults('glibc')
    assert tuned == 'True'
    # 50 x 3 x 2 MB written: ~73,000 pages if every copy is fresh, a few warm-up ones if not.
    assert without > 30_000, without
    assert with_tuning * 10 < without, (with_tuning, without)


def test_tune_malloc_reports_whether_it_took_effect():
    # In a process of its own: the thresholds are process-wide, and the pytest process (and
    # every test after this one) keeps glibc's defaults.
    code = 'from ctrlz_ros.core.malloc import tune_malloc; print(tune_malloc(), tune_malloc())'
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.split()
    assert out == (['True', 'True'] if GLIBC else ['False', 'False'])  # both mallopt calls
