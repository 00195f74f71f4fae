"""A grid file, checked and expanded into its runs (envs x algos x seeds x variants).

A grid file (JSON)::

    {
      "name": "high_lr",                            # optional
      "envs": ["InvertedPendulum-v5", "Reacher-v5"],
      "algos": ["ddpg"],
      "seeds": [0, 1, 2, 3, 4],                     # or a count: 5 means 0..4
      "variants": ["baseline", "ctrlz-mann_whitney", "ctrlz-mean", "ctrlz-rolling",
                   "ctrlz-mann_whitney@0.05"],      # @t: threshold t (default 0.1)
      "perturb": false,                             # true: perturb_seed = seed
      "trainer": {"total_steps": 20000, "lr": 0.002, "train_episodes": 30,
                  "eval_episodes": 20},             # any TrainerConfig field
      "per_env": {"Reacher-v5": {"total_steps": 50000}},   # optional overrides
      "per_algo": {"reinforce": {"lr": 0.002}},            # optional overrides
      "per_variant": {"ctrlz-mann_whitney:paper": {         # optional overrides by variant
          "trainer": {"eval_actions": "deterministic"}, "supervisor": {}}},
      "supervisor": {"history": "all"},             # optional extra supervisor parameters
      "extends": "high_lr.json"                     # optional: a grid this one changes
    }

``extends`` names another grid file (relative to this one) whose keys this grid inherits,
except its ``name``, ``description`` and ``notes``. A key given here replaces the inherited
one, except the parameter objects (``trainer``, ``supervisor``, ``per_env``, ``per_algo``,
``per_variant``), which are merged key by key, this grid's keys winning. Inherited ``per_env``
and ``per_variant`` entries for an env or variant this grid does not keep are dropped (its own
must name one it keeps). A grid may extend one that extends another, up to
:data:`MAX_EXTENDS` deep, and never itself.

Variants: ``baseline`` (trainer ``ctrlz:=false``, no supervisor); ``ctrlz-mann_whitney``,
``ctrlz-gaussian``, ``ctrlz-mean`` (trainer + supervisor with that test); ``ctrlz-rolling``
(trainer ``rolling:=true`` + Mann-Whitney supervisor; ``ctrlz-rolling-<test>`` for another
test); any of them with ``:<label>`` (a configuration of its own, from ``per_variant``) and
``@<threshold>``.
"""

import json
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from experiments.params import check_supervisor_params, check_trainer_params, namespace_for
from experiments.variants import parse_variant, Variant

#: Trainer parameters the runner sets itself (from the grid's axes and the run directory).
RUNNER_TRAINER_KEYS = ('env', 'algo', 'seed', 'ctrlz', 'rolling', 'perturb_seed', 'output_dir')
#: Supervisor parameters the runner sets itself (from the variant and the run directory).
RUNNER_SUPERVISOR_KEYS = ('trainers', 'test', 'threshold', 'store_dir')
GRID_KEYS = ('name', 'description', 'envs', 'algos', 'seeds', 'variants', 'perturb', 'trainer',
             'per_env', 'per_algo', 'per_variant', 'supervisor', 'notes', 'extends')
#: Keys a grid does not inherit from the one it extends: they describe that grid only.
OWN_KEYS = ('name', 'description', 'notes', 'extends')
#: Parameter objects merged key by key when a grid extends another.
MERGED_KEYS = ('trainer', 'supervisor', 'per_env', 'per_algo', 'per_variant')
#: How many grids deep ``extends`` may go.
MAX_EXTENDS = 8


class GridError(ValueError):
    """A grid file that cannot be run, with the reason."""


class RunSpec:
    """One run of the grid: what to start, and where its files go."""

    def __init__(self, env: str, algo: str, variant: Variant, seed: int, trainer: Dict,
                 supervisor: Optional[Dict]):
        self.env, self.algo, self.variant, self.seed = env, algo, variant, seed
        self.trainer, self.supervisor = trainer, supervisor

    @property
    def rel_dir(self) -> Path:
        return Path(self.env.replace('/', '_')) / self.algo / self.variant.name / f'seed{self.seed}'

    @property
    def label(self) -> str:
        return str(self.rel_dir)

    @property
    def namespace(self) -> str:
        return namespace_for('ctrlz', self.env, self.algo, self.variant.name, f's{self.seed}')

    def to_dict(self) -> Dict:
        """:return: What identifies the run (paths excluded: a moved directory still resumes)."""
        return {'env': self.env, 'algo': self.algo, 'variant': self.variant.name,
                'seed': self.seed, 'threshold': self.variant.threshold,
                'test': self.variant.test, 'rolling': self.variant.rolling,
                'trainer': self.trainer, 'supervisor': self.supervisor}


def load_grid(path: Path, steps: Optional[int] = None) -> Tuple[Dict, List[RunSpec]]:
    """
    Read a grid file and expand it into runs, ordered seed-major (all methods of seed 0
    first), so that a partial grid already compares every method on the same seeds.

    :param steps: Overrides ``total_steps`` of every run (``--steps``).
    :raises GridError: On anything that would make a run fail to start.
    """
    grid = _read(path)
    envs, algos = _as_list(grid, 'envs'), _as_list(grid, 'algos')
    seeds, variants = _seeds(grid), _variants(grid)
    perturb = grid.get('perturb', False)
    if not isinstance(perturb, bool):
        raise GridError('"perturb" must be true or false')
    overrides = _overrides(grid, envs, algos, {v.name for v in variants})
    if steps is not None and steps < 1:
        raise GridError('--steps must be >= 1')
    checked: set = set()  # trainer parameter sets already validated (grids repeat them)
    runs = [_run(env, algo, variant, seed, overrides, perturb, steps, checked)
            for seed in seeds for env in envs for algo in algos for variant in variants]
    return grid, runs


def _read(path: Path, chain: Tuple[Path, ...] = ()) -> Dict:
    """:return: The grid in ``path``, with what it extends merged in (``chain``: the files
    that extend it, to refuse a cycle)."""
    path = Path(path)
    try:
        grid = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise GridError(f'cannot read grid {path}: {exc}') from None
    if not isinstance(grid, dict):
        raise GridError(f'a grid file is a JSON object: {path}')
    unknown = sorted(set(grid) - set(GRID_KEYS))
    if unknown:
        raise GridError(f'unknown grid key(s) in {path}: {", ".join(unknown)} '
                        f'(known: {", ".join(GRID_KEYS)})')
    if 'extends' not in grid:
        return grid
    base_name = grid['extends']
    if not isinstance(base_name, str) or not base_name:
        raise GridError(f'"extends" in {path} must be the path of a grid file')
    base_path = (path.parent / base_name).resolve()
    chain = (*chain, path.resolve())
    if base_path in chain:
        raise GridError(f'{path} extends {base_name}, which extends it: a cycle')
    if len(chain) > MAX_EXTENDS:
        raise GridError(f'{path}: grids extend each other more than {MAX_EXTENDS} deep')
    return _extend(_read(base_path, chain), grid)


def _extend(base: Dict, grid: Dict) -> Dict:
    """:return: ``grid`` over ``base`` (the rules in the module's docstring)."""
    merged = {k: v for k, v in base.items() if k not in OWN_KEYS}
    for key, value in grid.items():
        if key in MERGED_KEYS and isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    # Inherited entries for an env or variant this grid dropped go with it.
    for key, axis in (('per_env', 'envs'), ('per_variant', 'variants')):
        kept = merged.get(axis)
        inherited = base.get(key)
        if isinstance(merged.get(key), dict) and isinstance(inherited, dict) and isinstance(
                kept, (list, str)):
            kept = {name.strip() for name in ([kept] if isinstance(kept, str) else kept)
                    if isinstance(name, str)}  # the rest is refused when the axis is read
            own = grid.get(key) if isinstance(grid.get(key), dict) else {}
            merged[key] = {k: v for k, v in merged[key].items() if k in kept or k in own}
    return merged


def _as_list(grid: Dict, key: str) -> List:
    value = grid.get(key)
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise GridError(f'"{key}" must be a non-empty list')
    return value


def _seeds(grid: Dict) -> List[int]:
    seeds = grid.get('seeds')
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seeds = list(range(seeds))
    if not isinstance(seeds, list) or not seeds or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise GridError('"seeds" must be a count or a non-empty list of integers >= 0')
    if len(set(seeds)) != len(seeds):
        raise GridError('"seeds" has duplicates')
    return seeds


def _variants(grid: Dict) -> List[Variant]:
    try:
        variants = [parse_variant(v) for v in _as_list(grid, 'variants')]
    except ValueError as exc:
        raise GridError(str(exc)) from None
    if len({v.name for v in variants}) != len(variants):
        raise GridError('"variants" has duplicates')
    return variants


def _overrides(grid: Dict, envs: List, algos: List, variant_names: set) -> Dict:
    """:return: The grid's parameter objects, checked: ``trainer``, ``per_env``, ``per_algo``,
    ``supervisor``, and ``per_variant`` split into ``variant_trainer`` / ``variant_sup``."""
    out = {name: grid.get(name, {}) for name in ('trainer', 'per_env', 'per_algo',
                                                 'supervisor', 'per_variant')}
    for name, value in out.items():
        if not isinstance(value, dict):
            raise GridError(f'"{name}" must be an object')
    for name, axis in (('per_env', envs), ('per_algo', algos)):
        for key, value in out[name].items():
            if key not in axis:
                raise GridError(f'"{name}" names {key!r}, which is not in the grid')
            if not isinstance(value, dict):
                raise GridError(f'"{name}"[{key!r}] must be an object')
    for key, value in out['per_variant'].items():
        if key not in variant_names:
            raise GridError(f'"per_variant" names {key!r}, which is not in the grid')
        if not isinstance(value, dict) or set(value) - {'trainer', 'supervisor'} or not all(
                isinstance(part, dict) for part in value.values()):
            raise GridError(f'"per_variant"[{key!r}] must be an object with "trainer" and/or '
                            '"supervisor" objects')
    out['variant_trainer'] = {k: v.get('trainer', {}) for k, v in out['per_variant'].items()}
    out['variant_sup'] = {k: v.get('supervisor', {}) for k, v in out['per_variant'].items()}
    _check_not_runners(out)
    return out


def _check_not_runners(over: Dict) -> None:
    for params in [over['trainer'], *over['per_env'].values(), *over['per_algo'].values(),
                   *over['variant_trainer'].values()]:
        taken = sorted(set(params) & set(RUNNER_TRAINER_KEYS))
        if taken:
            raise GridError(f'trainer parameter(s) {", ".join(taken)} are set by the runner '
                            '(use the grid axes, "perturb" and --out)')
    taken = sorted(set(over['supervisor']).union(*over['variant_sup'].values())
                   & set(RUNNER_SUPERVISOR_KEYS))
    if taken:
        raise GridError(f'supervisor parameter(s) {", ".join(taken)} are set by the runner '
                        '(use the variant names)')


def _run(env: str, algo: str, variant: Variant, seed: int, over: Dict, perturb: bool,
         steps: Optional[int], checked: set) -> RunSpec:
    trainer = {'progress_period_s': 5.0, **over['trainer'], **over['per_env'].get(env, {}),
               **over['per_algo'].get(algo, {}), **over['variant_trainer'].get(variant.name, {})}
    if steps is not None:
        trainer['total_steps'] = steps
    trainer.update({'env': env, 'algo': algo, 'seed': seed,
                    'perturb_seed': seed if perturb else -1, **variant.trainer_params()})
    key = json.dumps(trainer, sort_keys=True)
    if key not in checked:
        try:
            check_trainer_params(trainer)
        except (ValueError, TypeError) as exc:
            raise GridError(f'{env}/{algo}/{variant.name}: {exc}') from None
        checked.add(key)
    sup = variant.supervisor_params()
    if sup is not None:
        sup = {**over['supervisor'], **over['variant_sup'].get(variant.name, {}), **sup}
        try:
            check_supervisor_params(sup)
        except (ValueError, TypeError) as exc:
            raise GridError(f'{env}/{algo}/{variant.name}: {exc}') from None
    return RunSpec(env, algo, variant, seed, trainer, sup)

