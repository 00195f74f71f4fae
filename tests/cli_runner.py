"""Runs the ``ctrlz`` console script as an operator does, in a test's own ROS domain: shared by
``tests/unit/test_cli.py`` and ``tests/ros/test_cli_ros.py``."""

import os
from pathlib import Path
import shutil
import subprocess
import sys

from conftest import ros_env

CTRLZ = str(Path(sys.executable).parent / 'ctrlz')
if not Path(CTRLZ).exists():
    CTRLZ = shutil.which('ctrlz') or CTRLZ


def ctrlz(domain, *args, timeout=60):
    return subprocess.run([CTRLZ, *map(str, args)], env=ros_env(domain), capture_output=True,
                          text=True, timeout=timeout)


def ctrlz_into_a_closed_pipe(domain, *args):
    """Run ``ctrlz args | head`` where head has already gone: every write fails (EPIPE)."""
    read, write = os.pipe()
    os.close(read)
    try:
        return subprocess.run([CTRLZ, *map(str, args)], env=ros_env(domain), stdout=write,
                              stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(write)


# -- pure parts -------------------------------------------------------------------------------
