"""SupervisorConfig, the one source of the supervisor's settings: its rules, and everything made
from it (the node's descriptors, the shipped YAML, the launch defaults, the runner's and the
demo's defaults, the generated parameter reference). Pure: no ROS graph."""

from dataclasses import fields
from pathlib import Path
import re

from ctrlz_msgs_py.launch_support import load_parameters
from ctrlz_ros.core.config import (
    DEFAULT_THRESHOLD, defaults, DISCOVER, iter_fields, PRESETS, problem, SupervisorConfig,
)
import pytest

REPO = Path(__file__).resolve().parents[2]


def test_every_field_has_help_a_valid_default_and_is_applied_or_read_only():
    config = SupervisorConfig().validate()
    assert config.discovery and config.namespaces == ()
    for name, default, help_text, facts in iter_fields():
        assert len(help_text) > 20, name
        assert facts['read_only'] != facts['runtime'], name
        assert problem(name, default) is None, name
    read_only = {n for n, _, _, f in iter_fields() if f['read_only']}
    assert read_only == {'preset', 'trainers', 'ties', 'history', 'k', 'max_history', 'store_dir',
                         'auth_key_file', 'lock_safety_parameters', 'max_runs', 'freeze_heap',
                         'tune_malloc'}


@pytest.mark.parametrize('name, value, words', [
    ('threshold', 1.5, 'threshold must be in [0, 1]'),
    ('threshold', float('nan'), 'finite number'),
    ('threshold', True, 'finite number'),
    ('test', 'median', 'test must be one of mann_whitney, gaussian, mean'),
    ('ties', 'one', 'ties must be one of half, zero'),
    ('preset', 'bogus', 'preset must be one of none, paper, recommended'),
    ('history', 'best', 'history must be one of all, best_k'),
    ('k', 0, 'k must be in [1,'),
    ('k', 2.0, 'k must be an integer'),
    ('diagnostics_period_s', 0.0, 'diagnostics_period_s must be in'),
    ('revert_backoff_s', -0.1, 'revert_backoff_s must be in [0,'),
    ('stale_after_s', -0.5, 'or -1 (automatic)'),
    ('lock_safety_parameters', 1, 'true or false'),
    ('trainers', ['robot 1'], 'invalid ROS namespace'),
    ('trainers', ['*', '/robot1'], 'cannot be mixed'),
])
def test_invalid_values_are_refused_naming_the_field(name, value, words):
    assert words in problem(name, value)
    with pytest.raises(ValueError, match=re.escape(words)):
        SupervisorConfig.from_dict({name: value}).validate()


def test_integers_for_doubles_lists_for_trainers_and_discovery_spellings():
    config = SupervisorConfig.from_dict({'threshold': 0, 'trainers': ['robot1', '/r2/']})
    assert config.threshold == 0.0 and isinstance(config.threshold, float)
    assert config.namespaces == ('/robot1', '/r2') and not config.discovery
    for trainers in ([], [DISCOVER]):
        assert SupervisorConfig.from_dict({'trainers': trainers}).validate().discovery
    with pytest.raises(ValueError, match='unknown supervisor parameter'):
        SupervisorConfig.from_dict({'treshold': 0.1})


#: The paper's protocol, as the paper states it: Mann-Whitney (its main variant) at rho 0.1,
#: eq. (1) counting only R_curr > R_prev, every checkpoint kept (with no bound), and Algorithm 1
#: reverting to the argmin however often it was reverted to before.
PAPER = {'test': 'mann_whitney', 'threshold': 0.1, 'ties': 'zero', 'history': 'all',
         'max_history': 0, 'max_reverts_per_checkpoint': 0}


def test_preset_paper_sets_the_papers_values_and_an_explicit_value_wins():
    config = SupervisorConfig.from_dict({'preset': 'paper'}).validate()
    assert {name: getattr(config, name) for name in PAPER} == PAPER
    assert dict(PRESETS['paper']) == PAPER
    assert config.preset == 'paper'
    given = SupervisorConfig.from_dict({'preset': 'paper', 'ties': 'half', 'threshold': 0})
    assert (given.ties, given.threshold, given.test) == ('half', 0.0, 'mann_whitney')
    assert SupervisorConfig.from_dict({'preset': 'none'}) == SupervisorConfig()
    with pytest.raises(ValueError, match='preset must be one of none, paper, recommended'):
        SupervisorConfig.from_dict({'preset': 'bogus'})


def test_every_field_a_preset_does_not_set_keeps_its_default():
    default = SupervisorConfig()
    for preset, sets in PRESETS.items():
        config = SupervisorConfig.from_dict({'preset': preset}).validate()
        for name, value, _, _ in iter_fields():
            if name not in sets and name != 'preset':
                assert getattr(config, name) == value, (preset, name)
        for name, value in sets.items():  # every row names real fields with valid values
            assert problem(name, value) is None, (preset, name)
    assert PRESETS['none'] == {} and default.preset == 'none'
    assert next(iter_fields())[0] == 'preset'  # declared first: the rest take its defaults


def test_shipped_yaml_is_the_config_defaults():
    from scripts.write_yaml import render_supervisor
    path = REPO / 'ctrlz_ros' / 'config' / 'supervisor.yaml'
    assert path.read_text() == render_supervisor(), 'regenerate: python scripts/write_yaml.py'
    assert load_parameters(path) == defaults()


def test_runner_and_demo_take_their_defaults_from_the_config():
    from experiments.params import SUPERVISOR_FLOATS
    from experiments.variants import parse_variant
    from scripts.demo import parse_args
    from scripts.demo_study import STUDY_THRESHOLD
    assert set(SUPERVISOR_FLOATS) == {f.name for f in fields(SupervisorConfig)
                                      if f.type is float}
    assert parse_variant('ctrlz-mann_whitney').threshold == DEFAULT_THRESHOLD
    args = parse_args([])
    # the demo's test is the supervisor's default; its threshold is study (a)'s best, on purpose
    assert (args.test, args.threshold) == (SupervisorConfig().test, STUDY_THRESHOLD)
    with pytest.raises(SystemExit):
        parse_args(['--threshold', '2'])


def test_the_demo_runs_the_recommended_preset_against_its_committed_confirmation():
    from scripts.demo import parse_args
    from scripts.demo_study import committed_baseline, STUDIES
    plain, ours = parse_args([]), parse_args(['--preset', 'recommended'])
    assert 'preset' not in plain.trainer and plain.trainer['rolling'] is False
    # the preset decides on both nodes: nothing explicit contradicts it
    assert ours.trainer['preset'] == 'recommended' and 'rolling' not in ours.trainer
    assert ours.rolling and (ours.test, ours.threshold) == ('mann_whitney', 0.05)
    assert ours.study is STUDIES['recommended'] and ours.baseline == 'committed'
    # its cell is the committed confirmation's, and its seed one of that cell's
    assert (ours.variant, ours.seed) == ('ctrlz-rolling:recommended@0.05', ours.seed)
    cell = ours.study_runs[('InvertedPendulum-v5', 'reinforce', ours.variant)]
    assert ours.seed in {r.seed for r in cell} and committed_baseline(ours) is not None
    # a flag still wins over the preset, and takes the run out of the committed study
    away = parse_args(['--preset', 'recommended', '--train-episodes', '40'])
    assert away.trainer['train_episodes'] == 40 and away.study is None
    assert away.baseline == 'run'
    with pytest.raises(SystemExit):  # rolling evaluation needs M <= N: a usage error
        parse_args(['--preset', 'recommended', '--train-episodes', '10'])


def test_the_parameter_reference_is_generated_from_both_configs():
    from scripts.write_yaml import render_parameters
    text = (REPO / 'docs' / 'parameters.md').read_text()
    assert text == render_parameters(), 'regenerate: python scripts/write_yaml.py'
    for name, _, _, _ in iter_fields():
        assert f'| `{name}` |' in text, name
