"""Randomized hyperparameters: the paper's "randomly perturbing all hyperparameters between 50%
and 150% of their original values as given in [Fujimoto et al. 2018]".

Every name in :data:`PERTURBED` gets a factor from U(0.5, 1.5), drawn from
``np.random.default_rng(seed)`` in the order of that fixed list, whatever the algorithm. So
"the perturbed hyperparameters were kept constant across the different methods for each seed":
a TD3 and a DDPG run (or a Ctrl-Z and a baseline run) of the same seed get the same factor for
the same name, and hyperparameters an algorithm does not use (e.g. ``policy_freq`` for DDPG)
still take their draw so that the others do not shift.

The list is Fujimoto et al.'s table of hyperparameters plus TD3's own and the warm-up:

=================  =========================================================================
``lr``             learning rate (actor and critics alike, one factor)
``batch_size``     rounded, >= 1
``tau``            target update rate, capped at 1
``discount``       perturbs the horizon 1/(1 - gamma), so that gamma stays in [0, 1):
                   0.99 (horizon 100) becomes 1 - 1/(100 f), i.e. 0.980 to 0.9933
                   (floored at 0 for horizons under 2)
``expl_noise``     exploration noise std
``policy_noise``   TD3 target smoothing std
``noise_clip``     TD3 smoothing clip
``policy_freq``    TD3 policy delay, rounded, >= 1
``start_steps``    random warm-up steps, rounded, >= 0 (0 stays 0, as for REINFORCE)
``hidden``         every hidden layer width (both ``hidden`` and ``reinforce_hidden``), one
                   factor for all layers, rounded, >= 1
=================  =========================================================================

Not perturbed: the optimizer's own constants (PyTorch defaults), one update per environment step
(the protocol's ratio), the replay buffer size (a resource bound: with 1 M step runs and a 1 M
buffer only a shrink would act), REINFORCE's initial log-std (not in Fujimoto et al.), Ctrl-Z's
own N, M and threshold (the method under test, not the base learner), and the run settings.
"""

from dataclasses import dataclass, field, replace
from typing import Dict

import numpy as np

from .config import TrainerConfig

#: The perturbed hyperparameters, in the order their factors are drawn. Append only: changing
#: the order or inserting a name changes every later draw of every seed.
PERTURBED = (
    'lr', 'batch_size', 'tau', 'discount', 'expl_noise', 'policy_noise', 'noise_clip',
    'policy_freq', 'start_steps', 'hidden',
)
LOW, HIGH = 0.5, 1.5


def perturbation_factors(seed: int) -> Dict[str, float]:
    """
    :param seed: The perturbation seed (>= 0).
    :return: The factor of every name of :data:`PERTURBED`, in draw order.
    """
    if seed < 0:
        raise ValueError(f'perturbation seed must be >= 0, got {seed}')
    rng = np.random.default_rng(seed)
    return {name: float(rng.uniform(LOW, HIGH)) for name in PERTURBED}


def _scale_int(value: int, factor: float, minimum: int) -> int:
    return max(minimum, int(round(value * factor)))


def perturb(config: TrainerConfig, seed: int) -> TrainerConfig:
    """
    Scale every learning hyperparameter of a config by its factor for ``seed``.

    :param config: The base config; sentinels are resolved first, so the defaults get perturbed.
    :param seed: The perturbation seed; :func:`perturbation_factors` gives the factors used.
    :return: The config in force. Its ``perturb_seed`` is -1, so that running it again (e.g.
        from a checkpoint's metadata) does not perturb twice.
    """
    base = config.resolved()
    f = perturbation_factors(seed)
    horizon = 1.0 / (1.0 - base.discount)
    return replace(
        base,
        lr=base.lr * f['lr'],
        batch_size=_scale_int(base.batch_size, f['batch_size'], 1),
        tau=min(1.0, base.tau * f['tau']),
        discount=max(0.0, 1.0 - 1.0 / (horizon * f['discount'])),
        expl_noise=base.expl_noise * f['expl_noise'],
        policy_noise=base.policy_noise * f['policy_noise'],
        noise_clip=base.noise_clip * f['noise_clip'],
        policy_freq=_scale_int(base.policy_freq, f['policy_freq'], 1),
        start_steps=_scale_int(base.start_steps, f['start_steps'], 0),
        hidden=tuple(_scale_int(w, f['hidden'], 1) for w in base.hidden),
        reinforce_hidden=tuple(_scale_int(w, f['hidden'], 1) for w in base.reinforce_hidden),
        perturb_seed=-1,
    )


@dataclass(frozen=True)
class RunSettings:
    """
    A run's config, settled once before the loop is built: the config given (validated and
    resolved), the one in force (perturbed when ``perturb_seed`` >= 0) and the factors used.
    """

    base: TrainerConfig  #: the config given, validated and resolved
    config: TrainerConfig  #: the config in force
    perturb_seed: int = -1  #: the perturbation seed, or -1 (not perturbed)
    factors: Dict[str, float] = field(default_factory=dict)  #: name -> factor, in draw order

    @classmethod
    def settle(cls, config: TrainerConfig) -> 'RunSettings':
        """
        :return: The settings of a run of ``config``.
        :raises ValueError: On an invalid config.
        """
        base = config.validate().resolved()
        if base.perturb_seed < 0:
            return cls(base, base)
        return cls(base, perturb(base, base.perturb_seed).validate(), base.perturb_seed,
                   perturbation_factors(base.perturb_seed))
