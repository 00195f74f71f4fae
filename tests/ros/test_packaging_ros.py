"""Packaging: what ``ros2 run``, ``rosdep`` and ``colcon`` see of the three packages.

The colcon test (the pure checks: ``tests/unit/test_packaging.py``) builds the packages in a
temporary workspace with colcon (``make colcon-venv`` installs it in a venv of its own, so the
build python differs from the run python, as in the issue's report) and starts the nodes from
``install/`` as ``ros2 run`` does.
"""

from pathlib import Path
import signal
import subprocess
import sys

import pytest

from conftest import NodeProcess, ros_env, wait_for

from colcon_workspace import colcon_build, sourced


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
    where = subprocess.run(sourced(install, f'{sys.executable} -c "'
                                    'from ament_index_python.packages import get_package_prefix;'
                                    'import ctrlz_ros; print(get_package_prefix(\'ctrlz_ros\'));'
                                    'print(ctrlz_ros.__file__)"'),
                           env=run_env, capture_output=True, text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    prefix, module = where.stdout.split()
    assert Path(prefix) == install / 'ctrlz_ros' and module.startswith(str(install))

    # ros2 run ctrlz_ros supervisor, from install/, with the shipped params file.
    params = install / 'ctrlz_ros' / 'share' / 'ctrlz_ros' / 'config' / 'supervisor.yaml'
    sup = NodeProcess(sourced(install, f'{install}/ctrlz_ros/lib/ctrlz_ros/supervisor --ros-args '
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
        sourced(install, f'{install}/agent_node/lib/agent_node/trainer --ros-args --params-file '
                          f'{install}/agent_node/share/agent_node/config/trainer.yaml '
                          '-p total_steps:=300 -p ctrlz:=false -p hidden:="[16]"'),
        env=run_env, capture_output=True, text=True, timeout=180)
    assert trainer.returncode == 0, trainer.stdout[-2000:] + trainer.stderr[-2000:]
    assert 'budget of 300 steps reached' in trainer.stdout + trainer.stderr
    # The console scripts run the python3 that sourced the workspace (the one with numpy and
    # rclpy), not the python colcon was installed with.
    assert_console_scripts_use_the_sourced_python(install)
    cli = subprocess.run(sourced(install, 'ctrlz --help'), env=run_env, capture_output=True,
                         text=True, timeout=60)
    assert cli.returncode == 0 and 'history' in cli.stdout, cli.stdout + cli.stderr


