"""A colcon workspace of the three packages, built as a user builds it: shared by the colcon
tests of both tiers (``tests/unit/test_packaging.py``, ``tests/ros/test_packaging_ros.py``)."""

import os
from pathlib import Path
import shutil
import subprocess

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ('ctrlz_msgs_py', 'ctrlz_ros', 'agent_node')
EXECUTABLES = {'ctrlz_msgs_py': set(), 'ctrlz_ros': {'supervisor'}, 'agent_node': {'trainer'}}


def colcon() -> str:
    found = os.environ.get('CTRLZ_COLCON') or shutil.which('colcon')
    local = REPO / '.venv-colcon' / 'bin' / 'colcon'
    return found or (str(local) if local.exists() else '')


def sourced(install: Path, command: str) -> list:
    # As a user does: source the workspace, with the python that has rclpy first on PATH.
    return ['bash', '-c', f'source {install}/setup.bash && exec {command}']


def colcon_build(tmp_path, *options) -> Path:
    """Build the three packages in a fresh workspace; check lib/<pkg>; return install/."""
    exe = colcon()
    if not exe:
        pytest.skip('colcon not found: run `make colcon-venv` (or set CTRLZ_COLCON, or put '
                    'colcon on PATH) to run the colcon build test')
    src = tmp_path / 'ws' / 'src'
    for package in PACKAGES:
        shutil.copytree(REPO / package, src / package,
                        ignore=shutil.ignore_patterns('build', '*.egg-info', '__pycache__'))
    env = dict(os.environ)
    env.pop('AMENT_PREFIX_PATH', None)  # only the workspace, not the venv's copy
    build = subprocess.run([exe, 'build', *options, '--event-handlers', 'console_cohesion-'],
                           cwd=tmp_path / 'ws', env=env, capture_output=True, text=True,
                           timeout=600)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    install = tmp_path / 'ws' / 'install'
    for package in PACKAGES:
        lib = install / package / 'lib' / package
        found = {p.name for p in lib.iterdir() if p.is_file()} if lib.is_dir() else set()
        assert found == EXECUTABLES[package], f'{package}: lib holds {sorted(found)}'
        assert (install / package / 'share' / package / 'package.xml').is_file()
    return install
