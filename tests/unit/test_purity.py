"""The pure modules stay pure: importing one pulls in no rclpy (and, for the supervisor core and
the contract, no torch), whatever another module's import happened to load first.

Each package's modules are imported one after the other in a fresh interpreter, and
``sys.modules`` is checked after each import, so the first module that pulls in a forbidden
package is the one named.
"""

import json
from pathlib import Path
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[2]
#: The supervisor's pure core: nothing in this folder may import rclpy or torch.
CORE = REPO / 'ctrlz_ros' / 'ctrlz_ros' / 'core'

#: package -> (its pure modules, the packages none of them may import)
PURE = {
    'ctrlz_msgs_py': (('ctrlz_msgs_py', 'ctrlz_msgs_py.names', 'ctrlz_msgs_py.options',
                       'ctrlz_msgs_py.protocol',
                       'ctrlz_msgs_py.records', 'ctrlz_msgs_py.codec', 'ctrlz_msgs_py.convert',
                       'ctrlz_msgs_py.auth',
                       'ctrlz_msgs_py.fetching', 'ctrlz_msgs_py.launch_support',
                       'ctrlz_msgs_py.polling', 'ctrlz_msgs_py.diagnostics'),  # not qos: rclpy's
                      ('rclpy', 'torch')),
    # a folder rule: every module of the supervisor's core/, and the store-reading subcommands
    # (they work without a ROS graph)
    'ctrlz_ros': (tuple(f'ctrlz_ros.core.{path.stem}' for path in sorted(CORE.glob('*.py')))
                  + ('ctrlz_ros.cli.history', 'ctrlz_ros.cli.export'),
                  ('rclpy', 'torch')),
    'agent_node': (('agent_node.config', 'agent_node.perturb', 'agent_node.networks',
                    'agent_node.buffer', 'agent_node.checkpointing', 'agent_node.td3',
                    'agent_node.reinforce', 'agent_node.learner', 'agent_node.loop'),
                   ('rclpy',)),
    # the loop's events and the run files: the tooling reads episodes.csv through them
    'agent_node.events': (('agent_node.events', 'agent_node.run_files'),
                          ('rclpy', 'torch', 'gymnasium')),
    # the tooling imports rclpy only to look at the graph, inside the launcher's probe
    'experiments': (('experiments.cli', 'experiments.report', 'experiments.live',
                     'scripts.demo'),
                    ('rclpy', 'torch')),
}

PROBE = """
import importlib, json, sys
modules, forbidden = json.loads(sys.argv[1])
for name in modules:
    importlib.import_module(name)
    loaded = [f for f in forbidden if f in sys.modules]
    if loaded:
        print(json.dumps([name, loaded]))
        break
"""


@pytest.mark.parametrize('package', sorted(PURE))
def test_pure_modules_import_no_rclpy_or_torch(package):
    modules, forbidden = PURE[package]
    assert modules, f'no modules found for {package}'
    proc = subprocess.run([sys.executable, '-c', PROBE, json.dumps([modules, forbidden])],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    if proc.stdout.strip():
        name, loaded = json.loads(proc.stdout)
        pytest.fail(f'importing {name} loads {", ".join(loaded)}')


def _imported_packages(path: Path) -> set:
    import ast
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name.split('.')[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split('.')[0])
    return found


@pytest.mark.parametrize('package, other', [('agent_node', 'ctrlz_ros'),
                                            ('ctrlz_ros', 'agent_node')])
def test_the_trainer_and_the_supervisor_never_import_each_other(package, other):
    # Every Python file of the package, its launch files included: they talk only over ROS 2.
    root = Path(__file__).resolve().parents[2] / package
    offenders = [str(p.relative_to(root)) for p in sorted(root.rglob('*.py'))
                 if 'build' not in p.parts and other in _imported_packages(p)]
    assert offenders == [], f'{package} imports {other} in {offenders}'
