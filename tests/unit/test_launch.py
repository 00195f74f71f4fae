"""The launch files' parameters and the shipped parameter YAML files.

``launch`` and ``launch_ros`` are not on PyPI, so the launch description itself is built only
where they are importable (a Jazzy install). Everywhere, the parameter dicts the launch files
hand to launch_ros (made by :mod:`ctrlz_msgs_py.launch_support`) are checked against Jazzy
launch_ros's rules for parameter dicts (normalize_parameter_dict / evaluate_parameter_dict,
restated in ``tests/launch_rules.py``). The real nodes starting with the shipped YAML
files: ``tests/ros/test_launch_ros.py``.
"""

import importlib.util
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from ctrlz_msgs_py.launch_support import load_parameters, parse_argument, typed_overrides
import pytest

from launch_rules import launch_ros_accepts, REPO, supervisor_defaults, TRAINER_YAML



def test_rule_checker_refuses_what_launch_ros_refuses():
    # The old launch file's default: trainers:='[]' evaluated to an empty list.
    with pytest.raises(TypeError, match='non-empty sequence'):
        launch_ros_accepts({'trainers': []})
    with pytest.raises(TypeError, match='uniform type'):
        launch_ros_accepts({'hidden': [1, 'a']})
    with pytest.raises(TypeError):
        launch_ros_accepts({'x': None})
    launch_ros_accepts({'a': [1, 2.5], 'b': ('x',), 'c': {'d': 1}})


def test_defaults_give_discovery_mode_and_a_dict_launch_ros_accepts():
    defaults = supervisor_defaults()
    given = {name: '' for name in defaults}  # every argument left at its default
    assert typed_overrides(given, defaults) == {}
    given['trainers'] = '[]'  # the old default, typed explicitly: still discovery
    assert typed_overrides(given, defaults) == {}


def test_explicit_arguments_are_typed_by_the_parameter_defaults():
    defaults = supervisor_defaults()
    out = typed_overrides({'trainers': '["/robot1", "robot2"]', 'threshold': '0', 'k': '3',
                           'test': 'mean', 'store_dir': '/tmp/s', 'revert_backoff_s': '1',
                           'history': 'best_k'}, defaults)
    launch_ros_accepts(out)
    assert out == {'trainers': ['/robot1', 'robot2'], 'threshold': 0.0, 'k': 3, 'test': 'mean',
                   'store_dir': '/tmp/s', 'revert_backoff_s': 1.0, 'history': 'best_k'}
    assert isinstance(out['threshold'], float) and isinstance(out['k'], int)
    for name, text in (('k', '3.5'), ('threshold', 'high'), ('trainers', '/robot1'),
                       ('revert_attempts', 'true')):
        with pytest.raises(ValueError, match=name):
            parse_argument(name, text, defaults[name])


def test_every_trainer_argument_types_and_launch_ros_accepts_them():
    defaults = load_parameters(TRAINER_YAML)
    out = typed_overrides({'hidden': '[64, 64]', 'lr': '1', 'ctrlz': 'false', 'seed': '4',
                           'env': 'Hopper-v5', 'output_dir': ''}, defaults)
    launch_ros_accepts(out)
    assert out == {'hidden': [64, 64], 'lr': 1.0, 'ctrlz': False, 'seed': 4, 'env': 'Hopper-v5'}
    launch_ros_accepts({k: v for k, v in defaults.items() if v != []})


def test_trainer_yaml_lists_every_trainer_parameter_with_its_default():
    from agent_node.config import iter_fields
    expected = {n: list(d) if isinstance(d, tuple) else d for n, d, _, _ in iter_fields()}
    assert load_parameters(TRAINER_YAML) == expected, \
        'regenerate it: python scripts/write_yaml.py'


def test_yaml_files_ship_in_share_config():
    for package, name in (('ctrlz_ros', 'supervisor.yaml'), ('agent_node', 'trainer.yaml')):
        shipped = Path(get_package_share_directory(package)) / 'config' / name
        assert shipped.read_text() == (REPO / package / 'config' / name).read_text()
    for package, name in (('ctrlz_ros', 'supervisor.launch.py'),
                          ('agent_node', 'supervised_training.launch.py')):
        assert (Path(get_package_share_directory(package)) / 'launch' / name).is_file()


def test_launch_files_compile():
    # Without launch_ros they cannot be imported here; they must at least be valid Python.
    for path in (REPO / 'ctrlz_ros' / 'launch' / 'supervisor.launch.py',
                 REPO / 'agent_node' / 'launch' / 'supervised_training.launch.py'):
        compile(path.read_text(), str(path), 'exec')










@pytest.mark.skipif(importlib.util.find_spec('launch_ros') is None,
                    reason='launch_ros is not installed (not on PyPI); a Jazzy install has it')
def test_launch_descriptions_build():  # pragma: no cover - runs only in a Jazzy install
    from launch import LaunchContext
    from launch.actions import DeclareLaunchArgument
    for package, name in (('ctrlz_ros', 'supervisor.launch.py'),
                          ('agent_node', 'supervised_training.launch.py')):
        path = Path(get_package_share_directory(package)) / 'launch' / name
        spec = importlib.util.spec_from_file_location(name.replace('.', '_'), path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        description = module.generate_launch_description()
        args = {a.name for a in description.entities if isinstance(a, DeclareLaunchArgument)}
        assert 'params_file' in args
        context = LaunchContext()
        for entity in description.entities:
            entity.visit(context)  # declares defaults; the OpaqueFunction builds the nodes
