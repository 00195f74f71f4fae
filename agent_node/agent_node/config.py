"""The trainer's configuration: every hyperparameter and run setting, one field each.

The trainer node maps every field one-to-one onto a ROS parameter of the same name, with
:func:`field_help` as its description, so each field carries its help text in
``metadata['help']``. Several fields default to a sentinel meaning "the algorithm's (or the
environment's) default", filled in by :meth:`TrainerConfig.resolved`:

=================  ========  ==========================================================
field              sentinel  resolved to
=================  ========  ==========================================================
``discount``       < 0       0.99 for td3/ddpg; 0.95 for reinforce (the paper)
``start_steps``    < 0       10,000 on HalfCheetah and Ant, 1,000 elsewhere; 0 for reinforce
=================  ========  ==========================================================

``lr`` has a plain default, 1e-3 for every algorithm: Fujimoto et al.'s for TD3/DDPG.
REINFORCE's learning rate is not given in the paper (its threshold study "uses the same learning
rate perturbations" as the high-learning-rate experiment, i.e. twice the default, set explicitly
with ``lr=0.002``). 1e-3 with RMSProp is a sensible default: RMSProp normalizes the gradient's
scale, so a step moves each parameter by about ``lr`` whatever the size of the returns.

``preset`` names a row of :data:`PRESETS`: the defaults it gives the fields it names (``paper``:
the paper's protocol; ``recommended``: ours, pre-registered). A value given explicitly still
wins; :meth:`TrainerConfig.from_dict` and the node apply it that way (a plain
``TrainerConfig(preset=...)`` does not).
"""

from dataclasses import asdict, dataclass, fields, replace
import json
import math
import re
from types import MappingProxyType
from typing import Any, Dict, Iterator, Mapping, Tuple

from ctrlz_msgs_py.options import iter_options, option, preset_help, preset_row, with_preset
from ctrlz_msgs_py.protocol import EVAL_EPISODES, TRAIN_EPISODES
from ctrlz_msgs_py.records import RUN_ID_PATTERN

ALGORITHMS = ('td3', 'ddpg', 'reinforce')
OPTIMIZERS = ('rmsprop', 'adam')
#: How evaluation episodes act: the training action selection (Algorithm 1) or noise-free.
EVAL_ACTIONS = ('explore', 'deterministic')
#: The unit of the td3/ddpg noise sizes.
NOISE_SCALES = ('absolute', 'scaled')
#: Which of the supervisor's stored checkpoints a resumed trainer continues from.
RESUME_FROM = ('best', 'latest')
#: The upper bound of counts that have no natural maximum (int64-safe, for the descriptors).
_BIG = 2 ** 62

#: Environments where Fujimoto et al. (2018) take 10,000 random steps before learning.
LONG_WARMUP_ENVS = ('HalfCheetah', 'Ant')

#: The ``preset`` parameter's rows, as data: each sets the defaults of the fields it names
#: (explicit values win). ``none``: the defaults as they are. ``paper``: the paper's protocol,
#: every setting where we offer a deviation at the paper's value (N = 30, M = 20, sampled
#: evaluation, dedicated evaluation episodes, one evaluation per checkpoint, action-unit noise,
#: RMSProp, the decision awaited as in Algorithm 1). learn_from_eval and warmup_checkpoints
#: stay ours: the paper says nothing of either. ``recommended``: ours, chosen on the development
#: seeds and pre-registered before its confirmation (docs/results/PREREGISTRATION_recommended.md),
#: to pair with the supervisor's row of that name: rolling evaluation (each checkpoint's sample is
#: its last M training episodes, so no evaluation episodes), the rest pinned at the values it was
#: chosen with. A later row is one more entry here.
PRESETS: Mapping[str, Mapping[str, Any]] = MappingProxyType({
    'none': MappingProxyType({}),
    'paper': MappingProxyType({
        'train_episodes': TRAIN_EPISODES, 'eval_episodes': EVAL_EPISODES,
        'eval_actions': 'explore',
        'rolling': False, 'reevaluate_reverts': False, 'noise_scale': 'absolute',
        'optimizer': 'rmsprop', 'await_decision_s': 2.0, 'revert_lr_factor': 1.0,
    }),
    'recommended': MappingProxyType({
        'train_episodes': TRAIN_EPISODES, 'eval_episodes': EVAL_EPISODES,
        'rolling': True, 'reevaluate_reverts': False, 'noise_scale': 'absolute',
        'optimizer': 'rmsprop', 'await_decision_s': 2.0, 'revert_lr_factor': 1.0,
        'warmup_checkpoints': False,
    }),
})
PRESET_WHAT = {'none': 'the defaults as they are', 'paper': "the paper's protocol",
               'recommended': "ours, pre-registered, to pair with the supervisor's recommended"}


@dataclass(frozen=True)
class TrainerConfig:
    """All settings of one training run. Build with keywords, check with :meth:`validate`."""

    preset: str = option('none', preset_help(PRESETS, PRESET_WHAT), choices=tuple(PRESETS))

    # --- the run -------------------------------------------------------------------------
    env: str = option(
        'InvertedPendulum-v5',
        'Gymnasium environment id (MuJoCo v5: HalfCheetah, Ant, Reacher, Hopper, Walker2d, '
        'Humanoid, InvertedPendulum); created with gymnasium.make(env).')
    algo: str = option(
        'td3', "Learning algorithm: 'td3', 'ddpg' (Fujimoto et al.'s \"our DDPG\": TD3 with one "
        "critic, no target smoothing, no delay) or 'reinforce' (baseline-free).",
        choices=ALGORITHMS)
    seed: int = option(
        0, 'Seed of everything random in the run: network init, exploration, replay sampling, '
        'the environment (first reset) and its action space.')
    total_steps: int = option(
        1_000_000, 'Budget of environment steps, evaluation steps included (the paper reports '
        '1 million). The episode in progress when it is reached is cut and not reported.',
        low=1, high=_BIG)
    ctrlz: bool = option(
        True, 'Ctrl-Z protocol: alternate train_episodes training and eval_episodes evaluation '
        'episodes and publish a checkpoint after each evaluation. False = the unaugmented '
        'baseline: training episodes only, no evaluations, no checkpoints.')
    train_episodes: int = option(
        TRAIN_EPISODES, 'N: training episodes between two evaluations (the paper: 30).',
        low=1, high=_BIG)
    eval_episodes: int = option(
        EVAL_EPISODES,
        'M: evaluation episodes of each frozen policy, without updates (the paper: 20).',
        low=1, high=_BIG)
    eval_actions: str = option(
        'explore', "How evaluation episodes act. 'explore' (the paper's Algorithm 1, line 11: "
        '"repeating steps 6-7", i.e. the training action selection): td3/ddpg add Gaussian '
        "exploration noise, reinforce samples from its policy. 'deterministic' (our earlier "
        'deviation): the actor without noise, the mean action of reinforce.',
        choices=EVAL_ACTIONS)
    learn_from_eval: bool = option(
        True, "reinforce only, with eval_actions='explore': after an evaluation phase, one "
        'gradient step on each of its episodes in the order played (they are on-policy samples '
        'of the frozen policy, the on-policy counterpart of keeping evaluation transitions in '
        'the replay buffer). False = evaluation episodes are not learned from.')
    warmup_checkpoints: bool = option(
        False, 'Freeze, evaluate and offer as revert targets checkpoints taken before the '
        'first gradient step (during the start_steps random warm-up of td3/ddpg). False: the '
        'first checkpoint is the first block of train_episodes that ends after learning began.')
    reevaluate_reverts: bool = option(
        False, "Winner's-curse guard: right after a revert is applied, evaluate the restored "
        'checkpoint again (eval_episodes episodes) and publish it as a re-evaluation of the '
        'same id; the supervisor pools the returns into that checkpoint record. False (the '
        "default, and the paper's rule): a checkpoint keeps the returns of its one evaluation; "
        'the ablation (docs/results/ablation) found no gain from the guard once evaluation is '
        'sampled.')
    revert_lr_factor: float = option(
        1.0, 'Learning-rate backoff on revert (ours): after the k-th revert every optimizer '
        'runs at lr * revert_lr_factor**k, the usual answer to a diverging run. 1.0 (the '
        "default, and the paper's rule): a revert restores the checkpoint's learning state and "
        'nothing else. In (0, 1].',
        low=1e-9, high=1.0)
    rolling: bool = option(
        False, 'Rolling evaluation: no evaluation episodes; every train_episodes training '
        'episodes, freeze a checkpoint whose evaluation sample is the returns of the last '
        'eval_episodes training episodes (exploration noise and updates included). '
        'Needs eval_episodes <= train_episodes.')

    # --- learning hyperparameters (perturbed by perturb.py) ------------------------------
    lr: float = option(
        1e-3, 'Learning rate of every optimizer (Fujimoto et al. 2018: 1e-3 for td3/ddpg; the '
        'same for reinforce; lr:=0.002 for the high-learning-rate experiment).')
    optimizer: str = option(
        'rmsprop', "Optimizer: 'rmsprop' (the paper: no momentum) or 'adam' (Fujimoto et al.), "
        'PyTorch defaults otherwise.',
        choices=OPTIMIZERS)
    batch_size: int = option(100, 'Minibatch size of off-policy updates (td3/ddpg).',
        low=1, high=_BIG)
    tau: float = option(0.005, 'Target network update rate: target <- (1-tau) target + tau net.',
        low=0.0, high=1.0)
    discount: float = option(
        -1.0, 'Discount factor gamma; negative = algorithm default (0.99 for td3/ddpg, 0.95 for '
        'reinforce as in the paper). The running node holds the value in force (param get, '
        'dump).')
    expl_noise: float = option(
        0.1, 'Std of the Gaussian exploration noise of td3/ddpg (unit: noise_scale).',
        low=0.0, high=1e9)
    policy_noise: float = option(
        0.2, 'TD3 target policy smoothing noise std (unit: noise_scale; not used by ddpg).',
        low=0.0, high=1e9)
    noise_clip: float = option(
        0.5, 'TD3 clip of the smoothing noise (unit: noise_scale; not used by ddpg).',
        low=0.0, high=1e9)
    noise_scale: str = option(
        'absolute', "Unit of expl_noise, policy_noise and noise_clip: 'absolute' = action "
        "units, as in the paper-era reference code (sfujim/TD3, 2018); 'scaled' = fractions "
        "of each action dimension's half-width (the later reference code).",
        choices=NOISE_SCALES)
    policy_freq: int = option(
        2, 'TD3 policy delay: one actor and target update every policy_freq critic updates '
        '(ddpg: always 1).',
        low=1, high=_BIG)
    start_steps: int = option(
        -1, 'Random-action warm-up of td3/ddpg, in environment steps, before which no update is '
        'made; negative = 10,000 on HalfCheetah and Ant, 1,000 elsewhere (Fujimoto et al.). '
        'Ignored by reinforce (on-policy: 0). The running node holds the value in force.')
    hidden: Tuple[int, ...] = option(
        (400, 300), 'Hidden layer widths of the td3/ddpg actor and critics (ReLU).')
    reinforce_hidden: Tuple[int, ...] = option(
        (32, 32), "Hidden layer widths of REINFORCE's Gaussian policy (the paper: 32 per layer).")
    reinforce_log_std: float = option(
        0.0, "Initial log standard deviation of REINFORCE's Gaussian policy (learned, "
        'state-independent), in action units.')
    buffer_size: int = option(
        1_000_000, 'Replay buffer capacity in transitions (td3/ddpg); oldest overwritten first.',
        low=1, high=_BIG)

    # --- machinery -----------------------------------------------------------------------
    device: str = option(
        'cpu', "Torch device: 'cpu', 'cuda' or 'cuda:<index>'; a CUDA device that is not "
        'available is an error, not a silent fallback.')
    perturb_seed: int = option(
        -1, 'Randomized-hyperparameters experiment: scale every learning hyperparameter by '
        'U(0.5, 1.5) drawn from this seed (same draws for every algorithm); -1 = none.',
        low=-1, high=_BIG)
    max_local_checkpoints: int = option(
        100, "Bound on the trainer's own checkpoint history (revert targets); over it, the one "
        'with the lowest mean evaluation return is dropped, never the newest.',
        low=1, high=_BIG)
    output_dir: str = option(
        '', 'Directory for episodes.csv and config.json of the run (an earlier run\'s two files '
        'there are renamed to episodes.N.csv and config.N.json first); empty = write no files.')
    run_id: str = option(
        '', 'Id of this run, written into every checkpoint; empty = <algo>-<env>-s<seed>-<random '
        'hex>, and the parameter stays empty (a dump is the next run\'s params file, and that run '
        'needs an id of its own); the id in force is in the log, config.json and every '
        'checkpoint.')
    auth_key_file: str = option(
        '', 'Shared key file (the supervisor\'s auth_key_file): sign evaluations and checkpoints '
        'and refuse revert requests without a valid hmac; empty = no authentication.')
    resume: bool = option(
        False, "Continue from the supervisor's stored checkpoint of this namespace's current run "
        '(resume_from) instead of from scratch: the run id and the checkpoint ids continue; '
        'needs a supervisor with the weights (README "Resuming from the supervisor").')
    resume_from: str = option(
        'best', "The stored checkpoint resume takes: 'best' (highest mean evaluation return) or "
        "'latest'.",
        choices=RESUME_FROM)
    resume_timeout_s: float = option(
        60.0, 'How long resume waits for the supervisor and the checkpoint, in seconds; then '
        'the trainer exits 1.',
        low=0.001, high=1e9)
    wait_for_supervisor_s: float = option(
        0.0, 'Before the first step, wait up to this many seconds until the evaluation and '
        'checkpoint topics each have a matched subscriber (a supervisor that DDS discovery has '
        'paired with this trainer) and, when await_decision_s > 0, the decision topic a matched '
        'publisher (so that the first evaluation is awaited too), then train. 0 = start at '
        'once: the learning never waits for the supervisor to appear. The grid runner sets it '
        'for supervised runs, so that a short run on a fast machine is not over before '
        'discovery.',
        low=0.0, high=1e9)
    await_decision_s: float = option(
        2.0, "After publishing an evaluation, wait up to this many seconds for the supervisor's "
        'decision on it (and, for a revert, its request) before the next episode: the test and '
        'the revert happen in the loop, as in Algorithm 1 (lines 12-14), so a revert is applied '
        'at the boundary right after its evaluation whatever the timing, and a supervised run '
        'is reproducible on one machine. Skipped while no supervisor is matched, and after 3 '
        'waits in a row that timed out, until a decision arrives. 0 = never wait (asynchronous: '
        'a revert is applied at the first episode boundary after it arrives).',
        low=0.0, high=1e9)
    progress_period_s: float = option(
        5.0, 'Period of progress reports and the window of the steps-per-second measurement, '
        'in seconds.',
        runtime=True, low=0.001, high=1e9)
    torch_threads: int = option(
        1, 'CPU threads of torch in the trainer process; 1 by default: 400-300 networks at batch '
        '100 gain little from more, and parallel runs must not oversubscribe the cores. '
        '0 = torch default.',
        low=0, high=1024)
    fused_update: bool = option(
        True, 'td3/ddpg on a CPU: update without autograd, on one flat parameter buffer per '
        'network (agent_node/fused.py; the same arithmetic, tested against autograd and the '
        'recorded reference). False = the autograd update. Ignored on a CUDA device.')

    # --- defaults, checks, serialization -------------------------------------------------

    def resolved(self) -> 'TrainerConfig':
        """
        Fill in the per-algorithm and per-environment defaults of sentinel fields.

        :return: A copy whose ``discount`` and ``start_steps`` are actual values;
            resolving twice changes nothing.
        """
        off_policy = self.algo in ('td3', 'ddpg')
        changes: Dict[str, Any] = {}
        if self.discount < 0:
            changes['discount'] = 0.99 if off_policy else 0.95
        if not off_policy:
            changes['start_steps'] = 0
        elif self.start_steps < 0:
            base = self.env.split('/')[-1].split('-v')[0]
            changes['start_steps'] = 10_000 if base in LONG_WARMUP_ENVS else 1_000
        return replace(self, **changes)

    # Long on purpose: one rule per field, in field order, so a rule is found by its field.
    def validate(self) -> 'TrainerConfig':
        """
        Check every field.

        :return: ``self``, to allow ``TrainerConfig(...).validate()``.
        :raises ValueError: Naming the first offending field and why.
        """
        def need(ok: bool, message: str):
            if not ok:
                raise ValueError(f'invalid trainer config: {message}')

        for f in fields(self):
            value = getattr(self, f.name)
            if f.type is bool:
                need(isinstance(value, bool), f'{f.name} must be a bool, got {value!r}')
            elif f.type is int:
                need(isinstance(value, int) and not isinstance(value, bool),
                     f'{f.name} must be an integer, got {value!r}')
            elif f.type is float:
                need(isinstance(value, (int, float)) and not isinstance(value, bool),
                     f'{f.name} must be a number, got {value!r}')
            elif f.type is str:
                need(isinstance(value, str), f'{f.name} must be a string, got {value!r}')
        need(self.preset in PRESETS,
             f'preset must be one of {", ".join(PRESETS)}, got {self.preset!r}')
        need(bool(self.env), 'env must name a Gymnasium environment')
        need(self.algo in ALGORITHMS, f'algo must be one of {ALGORITHMS}, got {self.algo!r}')
        need(self.eval_actions in EVAL_ACTIONS,
             f'eval_actions must be one of {EVAL_ACTIONS}, got {self.eval_actions!r}')
        need(self.noise_scale in NOISE_SCALES,
             f'noise_scale must be one of {NOISE_SCALES}, got {self.noise_scale!r}')
        need(self.optimizer in OPTIMIZERS,
             f'optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}')
        need(self.total_steps >= 1, f'total_steps must be >= 1, got {self.total_steps}')
        need(self.train_episodes >= 1, f'train_episodes must be >= 1, got {self.train_episodes}')
        need(self.eval_episodes >= 1, f'eval_episodes must be >= 1, got {self.eval_episodes}')
        if self.rolling:
            need(self.ctrlz, 'rolling evaluation needs ctrlz=True')
            need(self.eval_episodes <= self.train_episodes,
                 f'rolling evaluation needs eval_episodes ({self.eval_episodes}) <= '
                 f'train_episodes ({self.train_episodes})')
        need(math.isfinite(self.lr) and self.lr > 0, f'lr must be > 0 and finite, got {self.lr}')
        need(0.0 < self.revert_lr_factor <= 1.0,
             f'revert_lr_factor must be in (0, 1], got {self.revert_lr_factor}')
        need(self.batch_size >= 1, f'batch_size must be >= 1, got {self.batch_size}')
        need(0.0 < self.tau <= 1.0, f'tau must be in (0, 1], got {self.tau}')
        need(self.discount < 1.0 and math.isfinite(self.discount),
             f'discount must be in [0, 1) (or negative for the default), got {self.discount}')
        for name in ('expl_noise', 'policy_noise', 'noise_clip'):
            value = getattr(self, name)
            need(math.isfinite(value) and value >= 0, f'{name} must be >= 0, got {value}')
        need(self.policy_freq >= 1, f'policy_freq must be >= 1, got {self.policy_freq}')
        for name in ('hidden', 'reinforce_hidden'):
            value = getattr(self, name)
            need(isinstance(value, tuple) and len(value) >= 1
                 and all(isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in value),
                 f'{name} must be a non-empty tuple of integers >= 1, got {value!r}')
        need(math.isfinite(self.reinforce_log_std),
             f'reinforce_log_std must be finite, got {self.reinforce_log_std}')
        need(self.buffer_size >= 1, f'buffer_size must be >= 1, got {self.buffer_size}')
        need(self.device == 'cpu' or self.device == 'cuda'
             or (self.device.startswith('cuda:') and self.device[5:].isdigit()),
             f"device must be 'cpu', 'cuda' or 'cuda:<index>', got {self.device!r}")
        need(self.perturb_seed >= -1, f'perturb_seed must be >= 0 or -1 (none), got '
             f'{self.perturb_seed}')
        need(self.max_local_checkpoints >= 1,
             f'max_local_checkpoints must be >= 1, got {self.max_local_checkpoints}')
        need(math.isfinite(self.wait_for_supervisor_s) and self.wait_for_supervisor_s >= 0,
             f'wait_for_supervisor_s must be >= 0, got {self.wait_for_supervisor_s}')
        need(math.isfinite(self.await_decision_s) and self.await_decision_s >= 0,
             f'await_decision_s must be >= 0, got {self.await_decision_s}')
        need(self.progress_period_s > 0,
             f'progress_period_s must be > 0, got {self.progress_period_s}')
        need(self.resume_from in RESUME_FROM,
             f"resume_from must be one of {', '.join(RESUME_FROM)}, got {self.resume_from!r}")
        need(self.resume_timeout_s > 0,
             f'resume_timeout_s must be > 0, got {self.resume_timeout_s}')
        need(self.torch_threads >= 0, f'torch_threads must be >= 0, got {self.torch_threads}')
        # The run id travels in every evaluation (run/<id>) and names a supervisor directory.
        need(not self.run_id or re.fullmatch(RUN_ID_PATTERN, self.run_id) is not None,
             f'run_id must match {RUN_ID_PATTERN}, got {self.run_id!r}')
        return self

    def to_dict(self) -> Dict[str, Any]:
        """:return: The fields by name (tuples as lists, JSON-ready)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def to_json(self) -> str:
        """:return: The config as a JSON object, keys sorted."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> 'TrainerConfig':
        """
        Build a config from field values (e.g. ROS parameters or parsed JSON).

        :param values: Field values by name; absent fields keep their defaults, or
            ``values['preset']``'s.
        :raises ValueError: On an unknown field name or preset.
        """
        converted = {}
        for f, value in with_preset(cls, PRESETS, values, 'trainer config field',
                                    'invalid trainer config: '):
            name, kind = f.name, f.type
            if kind == Tuple[int, ...]:
                try:
                    value = tuple(int(w) for w in value)
                except (TypeError, ValueError):
                    raise ValueError(f'{name} must be a list of integers, got {value!r}') from None
            elif kind is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            converted[name] = value
        return cls(**converted)

    @classmethod
    def from_json(cls, text: str) -> 'TrainerConfig':
        """:return: The config written by :meth:`to_json`."""
        values = json.loads(text)
        if not isinstance(values, dict):
            raise ValueError('trainer config JSON must be an object')
        return cls.from_dict(values)


def field_help(name: str) -> str:
    """
    :param name: A :class:`TrainerConfig` field name.
    :return: Its help text (the ROS parameter description).
    :raises KeyError: On an unknown field.
    """
    for f in fields(TrainerConfig):
        if f.name == name:
            return f.metadata['help']
    raise KeyError(f'no trainer config field {name!r}')


def preset_values(preset: str) -> Mapping[str, Any]:
    """:return: What ``preset`` sets, by field. :raises ValueError: On an unknown preset."""
    return preset_row(PRESETS, preset, 'invalid trainer config: ')


def iter_fields() -> Iterator[Tuple[str, Any, str, dict]]:
    """:return: ``(name, default, help, facts)`` of every field, in declaration order
    (:func:`ctrlz_msgs_py.options.iter_options`: ranges and choices as ``ros2 param describe``
    shows them, mirroring the hard rules of :meth:`TrainerConfig.validate`, which stays the
    authority, e.g. it also refuses tau = 0)."""
    return iter_options(TrainerConfig)
