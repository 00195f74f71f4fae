"""Randomized hyperparameters: U(0.5, 1.5) factors, same draws for every algorithm of a seed."""

import numpy as np
import pytest

from agent_node.config import TrainerConfig
from agent_node.perturb import PERTURBED, perturb, perturbation_factors


def test_factors_are_drawn_in_the_fixed_order_from_the_seed():
    # The order is part of the experiment's definition: changing it changes every seed's draws.
    assert PERTURBED == ('lr', 'batch_size', 'tau', 'discount', 'expl_noise', 'policy_noise',
                         'noise_clip', 'policy_freq', 'start_steps', 'hidden')
    factors = perturbation_factors(7)
    assert tuple(factors) == PERTURBED
    expected = np.random.default_rng(7).uniform(0.5, 1.5, size=len(PERTURBED))
    assert list(factors.values()) == pytest.approx(list(expected), abs=0)


def test_factors_within_bounds_and_differ_across_seeds():
    all_factors = [perturbation_factors(s) for s in range(200)]
    values = np.array([list(f.values()) for f in all_factors])
    assert values.min() >= 0.5 and values.max() <= 1.5
    assert values.min() < 0.55 and values.max() > 1.45  # the whole range is used
    assert all_factors[0] != all_factors[1]


def test_perturb_is_reproducible_and_resolves_first():
    base = TrainerConfig(env='Hopper-v5')
    a, b = perturb(base, 3), perturb(base, 3)
    assert a == b and a != perturb(base, 4)
    f = perturbation_factors(3)
    assert a.lr == pytest.approx(1e-3 * f['lr'])
    assert a.tau == pytest.approx(0.005 * f['tau'])
    assert a.start_steps == round(1000 * f['start_steps'])
    assert a.hidden == (round(400 * f['hidden']), round(300 * f['hidden']))
    assert a.perturb_seed == -1


def test_td3_and_ddpg_of_a_seed_share_the_draws():
    for seed in range(10):
        td3 = perturb(TrainerConfig(algo='td3', env='Hopper-v5'), seed)
        ddpg = perturb(TrainerConfig(algo='ddpg', env='Hopper-v5'), seed)
        for name in ('lr', 'batch_size', 'tau', 'discount', 'expl_noise', 'policy_noise',
                     'noise_clip', 'policy_freq', 'start_steps', 'hidden'):
            assert getattr(td3, name) == getattr(ddpg, name), name


def test_integers_stay_at_least_one_and_discount_below_one():
    base = TrainerConfig(batch_size=1, policy_freq=1, hidden=(1, 1), reinforce_hidden=(1,),
                         discount=0.999)
    for seed in range(100):
        p = perturb(base, seed)
        assert p.batch_size >= 1 and p.policy_freq >= 1 and min(p.hidden) >= 1
        assert min(p.reinforce_hidden) >= 1
        assert 0 <= p.discount < 1
        horizon = 1 / (1 - p.discount)
        assert horizon == pytest.approx(1000 * perturbation_factors(seed)['discount'], rel=1e-6)
        assert isinstance(p.batch_size, int) and all(isinstance(w, int) for w in p.hidden)
        p.validate()


def test_reinforce_keeps_no_warmup():
    assert perturb(TrainerConfig(algo='reinforce'), 1).start_steps == 0


def test_run_settings_are_settled_before_the_loop():
    from agent_node.perturb import RunSettings
    given = TrainerConfig(env='InvertedPendulum-v5', algo='td3', perturb_seed=3)
    settings = RunSettings.settle(given)
    assert settings.base == given.validate().resolved()
    assert settings.config == perturb(given, 3)
    assert settings.perturb_seed == 3 and settings.factors == perturbation_factors(3)
    plain = RunSettings.settle(TrainerConfig(env='InvertedPendulum-v5', algo='td3'))
    assert plain.config == plain.base and plain.factors == {} and plain.perturb_seed == -1
    with pytest.raises(ValueError):
        RunSettings.settle(TrainerConfig(env='InvertedPendulum-v5', algo='td3', total_steps=0))
