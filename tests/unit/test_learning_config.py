"""TrainerConfig: defaults, help texts, per-algorithm defaults, validation, JSON."""

import dataclasses
import math

import pytest

from agent_node.config import field_help, iter_fields, PRESETS, TrainerConfig


def test_defaults_are_the_papers():
    c = TrainerConfig()
    assert (c.env, c.algo, c.seed, c.ctrlz) == ('InvertedPendulum-v5', 'td3', 0, True)
    assert (c.train_episodes, c.eval_episodes) == (30, 20)
    assert (c.optimizer, c.batch_size, c.tau) == ('rmsprop', 100, 0.005)
    assert (c.expl_noise, c.policy_noise, c.noise_clip, c.policy_freq) == (0.1, 0.2, 0.5, 2)
    assert c.hidden == (400, 300) and c.reinforce_hidden == (32, 32)
    assert (c.buffer_size, c.device, c.perturb_seed, c.rolling) == (1_000_000, 'cpu', -1, False)


def test_every_field_has_help_text():
    names = [f.name for f in dataclasses.fields(TrainerConfig)]
    assert [n for n, _, _, _ in iter_fields()] == names
    for name in names:
        assert len(field_help(name)) > 10, name
    with pytest.raises(KeyError):
        field_help('no_such_field')


@pytest.mark.parametrize('algo,env,lr,discount,start', [
    ('td3', 'Hopper-v5', 1e-3, 0.99, 1000),
    ('ddpg', 'HalfCheetah-v5', 1e-3, 0.99, 10_000),
    ('td3', 'Ant-v5', 1e-3, 0.99, 10_000),
    ('reinforce', 'InvertedPendulum-v5', 1e-3, 0.95, 0),
])
def test_resolved_fills_per_algorithm_and_env_defaults(algo, env, lr, discount, start):
    r = TrainerConfig(algo=algo, env=env).resolved()
    assert (r.lr, r.discount, r.start_steps) == (lr, discount, start)
    assert r.resolved() == r


def test_resolved_keeps_explicit_values_and_lr_has_a_real_default():
    r = TrainerConfig(lr=0.002, discount=0.9, start_steps=5).resolved()
    assert (r.lr, r.discount, r.start_steps) == (0.002, 0.9, 5)
    assert TrainerConfig().lr == 1e-3
    for bad in (math.nan, 0.0, -1.0, math.inf):
        with pytest.raises(ValueError, match='lr'):
            TrainerConfig(lr=bad).validate()


@pytest.mark.parametrize('changes,word', [
    (dict(algo='ppo'), 'algo'), (dict(optimizer='sgd'), 'optimizer'),
    (dict(discount=1.0), 'discount'), (dict(tau=0.0), 'tau'), (dict(hidden=()), 'hidden'),
    (dict(hidden=(4, 0)), 'hidden'), (dict(batch_size=0), 'batch_size'),
    (dict(device='gpu'), 'device'), (dict(total_steps=0), 'total_steps'),
    (dict(rolling=True, eval_episodes=40), 'rolling'), (dict(seed=1.5), 'seed'),
    (dict(ctrlz=1), 'ctrlz'), (dict(max_local_checkpoints=0), 'max_local_checkpoints'),
    (dict(perturb_seed=-2), 'perturb_seed'), (dict(expl_noise=-0.1), 'expl_noise'),
    (dict(wait_for_supervisor_s=-1.0), 'wait_for_supervisor_s'),
    (dict(wait_for_supervisor_s=float('nan')), 'wait_for_supervisor_s'),
])
def test_validate_names_the_bad_field(changes, word):
    with pytest.raises(ValueError, match=word):
        TrainerConfig(**changes).validate()


def test_validate_accepts_defaults_and_sentinels():
    assert TrainerConfig().validate() == TrainerConfig()
    TrainerConfig(algo='reinforce', device='cuda:1', perturb_seed=3).validate()


def test_json_round_trip_keeps_types():
    c = TrainerConfig(algo='ddpg', hidden=(64, 32), lr=0.002, run_id='x', ctrlz=False)
    back = TrainerConfig.from_json(c.to_json())
    assert back == c and isinstance(back.hidden, tuple)
    assert TrainerConfig.from_dict({'hidden': [3, 4], 'tau': 1}).hidden == (3, 4)
    assert isinstance(TrainerConfig.from_dict({'tau': 1}).tau, float)
    with pytest.raises(ValueError, match='unknown'):
        TrainerConfig.from_dict({'learning_rate': 1e-3})


#: The paper's protocol where we offer a deviation: N = 30, M = 20, evaluation with the
#: training action selection (Algorithm 1, line 11), dedicated evaluation episodes, one
#: evaluation per checkpoint, noise in action units (sfujim/TD3, 2018), RMSProp, and the
#: decision awaited before the next step (lines 12-14).
PAPER = {'train_episodes': 30, 'eval_episodes': 20, 'eval_actions': 'explore',
         'rolling': False, 'reevaluate_reverts': False, 'noise_scale': 'absolute',
         'optimizer': 'rmsprop', 'await_decision_s': 2.0, 'revert_lr_factor': 1.0}


def test_preset_paper_sets_the_papers_values_and_an_explicit_value_wins():
    config = TrainerConfig.from_dict({'preset': 'paper'}).validate()
    assert {name: getattr(config, name) for name in PAPER} == PAPER
    assert dict(PRESETS['paper']) == PAPER and config.preset == 'paper'
    given = TrainerConfig.from_dict({'preset': 'paper', 'eval_episodes': 10,
                                     'eval_actions': 'deterministic'}).validate()
    assert (given.eval_episodes, given.eval_actions, given.train_episodes) == (
        10, 'deterministic', 30)
    assert TrainerConfig.from_json(config.to_json()) == config
    with pytest.raises(ValueError, match='preset must be one of none, paper, recommended'):
        TrainerConfig.from_dict({'preset': 'bogus'})
    with pytest.raises(ValueError, match='preset'):
        TrainerConfig(preset='bogus').validate()


def test_every_field_a_preset_does_not_set_keeps_its_default():
    for preset, sets in PRESETS.items():
        config = TrainerConfig.from_dict({'preset': preset}).validate()
        for name, value, _, _ in iter_fields():
            if name not in sets and name != 'preset':
                assert getattr(config, name) == value, (preset, name)
        TrainerConfig.from_dict(dict(sets)).validate()  # every row is valid on its own
    assert TrainerConfig.from_dict({'preset': 'none'}) == TrainerConfig()
    assert next(iter_fields())[0] == 'preset'  # declared first: the rest take its defaults
