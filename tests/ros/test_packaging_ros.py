"""Packaging: what ``ros2 run``, ``rosdep`` and ``colcon`` see of the three packages.

The colcon test (the pure checks: ``tests/unit/test_packaging.py``) builds the packages in a
temporary workspace with colcon (``make colcon-venv`` installs it in a venv of its own, so the
build python differs from the run python, as in the issue's report) and starts the nodes from
``install/`` as ``ros2 run`` does.
"""

import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys

import pytest

from conftest import NodeProcess, ros_env, wait_for

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ('ctrlz_msgs_py', 'ctrlz_ros', 'agent_node')
EXECUTABLES = {'ctrlz_msgs_py': set(), 'ctrlz_ros': {'supervisor'}, 'agent_node': {'trainer'}}

# Dependency keys checked against rosdistro's rosdep/python.yaml (2026-08 snapshot) or Jazzy's
# package list. A key not here needs the same check (and, failing it, a README note and a
# comment in package.xml, like safetensors).
ROS_PACKAGES = {'rclpy', 'std_msgs', 'diagnostic_msgs', 'rcl_interfaces', 'ament_index_python',
                'ros2launch', 'ctrlz_msgs_py', 'ctrlz_ros'}
ROSDEP_KEYS = {'python3-numpy', 'python3-yaml', 'python3-torch', 'python3-gymnasium-pip',
               'python3-mujoco-pip', 'python3-pytest', 'mcap-ros2-support'}


def colcon() -> str:
    found = os.environ.get('CTRLZ_COLCON') or shutil.which('colcon')
    local = REPO / '.venv-colcon' / 'bin' / 'colcon'
    return found or (str(local) if local.exists() else '')






def _sourced(install: Path, command: str) -> list:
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


def assert_console_scripts_use_the_sourced_python(install: Path) -> None:
    for package, script in (('ctrlz_ros', 'ctrlz'), ('ctrlz_ros', 'ctrlz-supervisor'),
                            ('agent_node', 'ctrlz-trainer')):
        first = (install / package / 'bin' / script).read_text().splitlines()[0]
        assert first == '#!/usr/bin/env python3', f'{script}: {first}'




@pytest.mark.long  # a colcon build
def test_colcon_build_and_ros2_run_from_install(tmp_path, domain_id):
    install = colcon_build(tmp_path)
    assert (install / 'ctrlz_ros' / 'bin' / 'ctrlz-supervisor').is_file()
    assert (install / 'ctrlz_ros' / 'share' / 'ctrlz_ros' / 'config' / 'supervisor.yaml').is_file()
    assert (install / 'agent_node' / 'share' / 'agent_node' / 'launch'
            / 'supervised_training.launch.py').is_file()

    run_env = ros_env(domain_id)
    run_env.pop('AMENT_PREFIX_PATH', None)
    where = subprocess.run(_sourced(install, f'{sys.executable} -c "'
                                    'from ament_index_python.packages import get_package_prefix;'
                                    'import ctrlz_ros; print(get_package_prefix(\'ctrlz_ros\'));'
                                    'print(ctrlz_ros.__file__)"'),
                           env=run_env, capture_output=True, text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    prefix, module = where.stdout.split()
    assert Path(prefix) == install / 'ctrlz_ros' and module.startswith(str(install))

    # ros2 run ctrlz_ros supervisor, from install/, with the shipped params file.
    params = install / 'ctrlz_ros' / 'share' / 'ctrlz_ros' / 'config' / 'supervisor.yaml'
    sup = NodeProcess(_sourced(install, f'{install}/ctrlz_ros/lib/ctrlz_ros/supervisor --ros-args '
                                        f'--params-file {params} -p threshold:=0.2'),
                      domain_id, tmp_path / 'supervisor.log', env=run_env)
    try:
        wait_for(lambda: 'supervising every trainer found' in sup.output(), 60,
                 'the supervisor from install/', proc=sup)
        assert 'threshold=0.2' in sup.output()
    finally:
        code = sup.stop(signal.SIGINT)
    assert code == 0, sup.output()
    trainer = subprocess.run(
        _sourced(install, f'{install}/agent_node/lib/agent_node/trainer --ros-args --params-file '
                          f'{install}/agent_node/share/agent_node/config/trainer.yaml '
                          '-p total_steps:=300 -p ctrlz:=false -p hidden:="[16]"'),
        env=run_env, capture_output=True, text=True, timeout=180)
    assert trainer.returncode == 0, trainer.stdout[-2000:] + trainer.stderr[-2000:]
    assert 'budget of 300 steps reached' in trainer.stdout + trainer.stderr
    # The console scripts run the python3 that sourced the workspace (the one with numpy and
    # rclpy), not the python colcon was installed with.
    assert_console_scripts_use_the_sourced_python(install)
    cli = subprocess.run(_sourced(install, 'ctrlz --help'), env=run_env, capture_output=True,
                         text=True, timeout=60)
    assert cli.returncode == 0 and 'history' in cli.stdout, cli.stdout + cli.stderr


