"""Packaging: what ``ros2 run``, ``rosdep`` and ``colcon`` see of the three packages.

Here the layouts and the dependency keys; the colcon build that starts the nodes from
``install/``: ``tests/ros/test_packaging_ros.py``.
"""

import os
from pathlib import Path
import subprocess
import sys
import xml.etree.ElementTree as ET

from ament_index_python.packages import get_package_prefix
import pytest


from colcon_workspace import colcon_build, EXECUTABLES, PACKAGES, REPO, sourced

# Dependency keys checked against rosdistro's rosdep/python.yaml (2026-08 snapshot) or Jazzy's
# package list. A key not here needs the same check (and, failing it, a README note and a
# comment in package.xml, like safetensors).
ROS_PACKAGES = {'rclpy', 'std_msgs', 'diagnostic_msgs', 'rcl_interfaces', 'ament_index_python',
                'ros2launch', 'ctrlz_msgs_py', 'ctrlz_ros'}
ROSDEP_KEYS = {'python3-numpy', 'python3-yaml', 'python3-torch', 'python3-gymnasium-pip',
               'python3-mujoco-pip', 'python3-pytest', 'mcap-ros2-support'}


@pytest.mark.parametrize('package', PACKAGES)
def test_package_xml_dependencies_are_known_rosdep_keys(package):
    root = ET.parse(REPO / package / 'package.xml').getroot()
    keys = {e.text.strip() for e in root if e.tag.endswith('depend')}
    assert keys, 'no dependencies read'
    unknown = keys - ROS_PACKAGES - ROSDEP_KEYS
    assert not unknown, f'{package}: not a vetted rosdep key: {sorted(unknown)}'


@pytest.mark.parametrize('package', PACKAGES)
def test_pip_install_lays_out_only_the_ros2_run_executables(package):
    lib = Path(get_package_prefix(package)) / 'lib' / package
    found = {p.name for p in lib.iterdir()} if lib.is_dir() else set()
    assert found == EXECUTABLES[package]
    for name in found:
        assert os.access(lib / name, os.X_OK)
        assert (lib / name).read_text().startswith('#!/usr/bin/env python3')
    share = Path(get_package_prefix(package)) / 'share' / package
    assert (share / 'package.xml').is_file()


@pytest.mark.long  # a colcon build
def test_colcon_symlink_install_lays_out_the_same(tmp_path):
    install = colcon_build(tmp_path, '--symlink-install')
    assert (install / 'ctrlz_ros' / 'bin' / 'ctrlz').is_file()
    # setuptools' develop mode writes console scripts with the building python whatever
    # build_scripts says; the documented route is the module, with the sourced python3.
    cli = subprocess.run(sourced(install, 'python3 -m ctrlz_ros.cli.main --help'),
                         capture_output=True, text=True, timeout=60)
    assert cli.returncode == 0 and 'history' in cli.stdout, cli.stdout + cli.stderr




@pytest.mark.parametrize('missing', ['stable_baselines3', 'torch'])
def test_sb3_without_its_extra_names_make_sb3_deps(missing):
    """Importing ``ctrlz_msgs_py.sb3`` where the optional extra is not installed (the module
    hidden from this python: ``None`` in ``sys.modules`` makes its import fail as if absent)
    fails with a message that says how to install it, not a bare ModuleNotFoundError."""
    hide = f'import sys; sys.modules[{missing!r}] = None; import ctrlz_msgs_py.sb3'
    done = subprocess.run([sys.executable, '-c', hide], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode != 0
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith('ModuleNotFoundError:'), done.stderr
    assert 'make sb3-deps' in last and missing in last, done.stderr
