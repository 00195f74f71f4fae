"""The supervisor's configuration: every setting, one field each, the one source of truth.

The node declares one ROS parameter per :class:`SupervisorConfig` field, of the same name, with
the field's help as its description, its range and choices in the descriptor, and
``read_only`` for the fields that cannot change after start (:func:`iter_fields`). The launch
files, the shipped YAML, the experiment runner and the demo take their defaults from here,
and a test checks the README's table against it. Pure: no rclpy, no torch.

A field is either *applied* when set at run time (``runtime=True``: the node re-creates its
timers or uses the value from the next message or attempt on) or ``read_only``. The safety
fields (``test``, ``threshold``, ``max_reverts_per_checkpoint``) become read-only too with
``lock_safety_parameters``.

``preset`` names a row of :data:`PRESETS`: the defaults it gives the fields it names (``paper``:
the paper's protocol; ``recommended``: ours, pre-registered). A value given explicitly still
wins; :meth:`SupervisorConfig.from_dict` and the node apply it that way (a plain
``SupervisorConfig(preset=...)`` does not).
"""

from dataclasses import dataclass, fields
import math
from types import MappingProxyType
from typing import Any, Dict, Iterator, Mapping, Optional, Tuple

from ctrlz_msgs_py import names
from ctrlz_msgs_py.options import iter_options, option, preset_help, preset_row, with_preset

from .history import POLICIES
from .statistics import TESTS, TIES

#: The paper's and the design's significance threshold.
DEFAULT_THRESHOLD = 0.1

#: ``trainers`` entry meaning "discover every trainer on the graph". A real value, not an empty
#: list, because rclpy's GetParameters answers nothing at all when one requested parameter is
#: unset (so ``ros2 param dump`` printed ``{}``), and rcl's parameter-file parser refuses an
#: empty sequence (so ``trainers: []`` could never be read back). ``*`` is no valid namespace.
DISCOVER = '*'

_BIG = 2 ** 62  # int64-safe bound for sizes and counts with no natural maximum

#: The ``preset`` parameter's rows, as data: each sets the defaults of the fields it names
#: (explicit values win). ``none``: the defaults as they are. ``paper``: every setting that
#: changes a decision at the paper's value (Mann-Whitney at 0.1, eq. 1 counting ties as 0,
#: every checkpoint kept and always a target). ``recommended``: ours, chosen on the development
#: seeds and pre-registered before its confirmation (docs/results/PREREGISTRATION_recommended.md),
#: to pair with the trainer's row of that name; it pins every setting that changes a decision,
#: so that a later change of a default cannot move it. A later row is one more entry here.
PRESETS: Mapping[str, Mapping[str, Any]] = MappingProxyType({
    'none': MappingProxyType({}),
    'paper': MappingProxyType({
        'test': 'mann_whitney', 'threshold': 0.1, 'ties': 'zero', 'history': 'all',
        'max_history': 0, 'max_reverts_per_checkpoint': 0,
    }),
    'recommended': MappingProxyType({
        'test': 'mann_whitney', 'threshold': 0.05, 'ties': 'half', 'history': 'all',
        'max_history': 10_000, 'max_reverts_per_checkpoint': 0,
    }),
})
PRESET_WHAT = {'none': 'the defaults as they are', 'paper': "the paper's protocol",
               'recommended': "ours, pre-registered, to pair with the trainer's recommended"}


@dataclass(frozen=True)
class SupervisorConfig:
    """All settings of one supervisor. Build with keywords, check with :meth:`validate`."""

    preset: str = option('none', preset_help(PRESETS, PRESET_WHAT), choices=tuple(PRESETS))

    # --- what is supervised, and how it is judged -----------------------------------------
    trainers: Tuple[str, ...] = option(
        (DISCOVER,), 'Trainer namespaces to supervise, e.g. ["/robot1", "/robot2"]; ["*"] (the '
        'default; an empty list too) discovers every */ctrlz/evaluation topic on the graph, '
        'and keeps discovering.')
    test: str = option(
        'mann_whitney', 'Continual-improvement test: ' + ', '.join(TESTS) + '. Applied from '
        'the next evaluation on.', runtime=True, choices=TESTS)
    threshold: float = option(
        DEFAULT_THRESHOLD, 'Revert when min rho over the history is below this; 0 never '
        'reverts. Applied from the next evaluation on.', runtime=True, low=0.0, high=1.0)
    ties: str = option(
        'half', "How Mann-Whitney rho counts a tie between a current and an earlier return: "
        "half (the default, ours: identical evaluations give rho 0.5) or zero (the paper's "
        'eq. 1, rho = P(C > P): identical evaluations give rho 0 and a revert). The gaussian '
        'and mean tests ignore it.', choices=TIES)
    history: str = option(
        'all', 'Checkpoints kept: all, or best_k (the k best by mean return).', choices=POLICIES)
    k: int = option(10, 'Checkpoints kept when history is best_k; also the best checkpoints '
                         'whose weights max_weights_bytes never evicts.', low=1, high=1_000_000)
    max_history: int = option(
        10_000, 'Checkpoints held at most when history is all (ours): past it the one with the '
        'lowest mean return leaves the test, as with best_k, so that the cost of a decision '
        '(O(checkpoints x returns)) and the memory stay bounded. 0: no bound, the paper\'s '
        '"every checkpoint" (the cost grows with the run).', low=0, high=10_000_000)
    store_dir: str = option(
        '', 'Directory where the history (and decisions.csv) is persisted durably; empty keeps '
        'it in memory. A restarted supervisor reloads it and carries on.')

    # --- timers (ROS clock; see the README's "Clocks") -------------------------------------
    discovery_period_s: float = option(
        2.0, 'Seconds between graph scans for trainers (discovery mode). Applied at once: the '
        'timer is re-created.', runtime=True, low=0.001, high=1e6)
    diagnostics_period_s: float = option(
        1.0, 'Seconds between /diagnostics messages. Applied at once: the timer is re-created.',
        runtime=True, low=0.001, high=1e6)

    # --- reverts -----------------------------------------------------------------------------
    revert_attempts: int = option(
        5, 'Attempts of one revert call (service absent, refused, no response) before giving '
        'up. Applied from the next attempt on.', runtime=True, low=1, high=1_000_000)
    revert_backoff_s: float = option(
        0.5, 'First retry delay of a failed revert, doubled after each failure. Applied from '
        'the next failure on.', runtime=True, low=0.0, high=1e6)
    max_reverts_per_checkpoint: int = option(
        0, 'The revert cap (ours): a checkpoint reverted to this many times is retired, left '
        'out of every later test and never a target again; 0 (the default): no cap, the '
        "paper's rule. Applied from the next evaluation on.", runtime=True, low=0,
        high=1_000_000)
    revert_timeout_s: float = option(
        5.0, 'Seconds to wait for a revert response. Applied from the next check on.',
        runtime=True, low=0.001, high=1e6)

    # --- bounds on what arrives ------------------------------------------------------------
    max_checkpoint_bytes: int = option(
        256 * 1024 * 1024, 'Larger checkpoint messages are dropped. Applied from the next '
        'message on.', runtime=True, low=1, high=_BIG)
    max_returns: int = option(
        100_000, 'Evaluations with more returns are dropped. Applied from the next message on.',
        runtime=True, low=1, high=_BIG)
    stale_after_s: float = option(
        -1.0, 'Warn in diagnostics when a trainer has sent no evaluation for this long; -1: '
        'automatic, 3 x its evaluation period (at least 30 s; 10 min before its second '
        'evaluation); 0 disables. Applied from the next diagnostics message on.',
        runtime=True, low=-1.0, high=1e9)
    auth_key_file: str = option(
        '', 'Shared key file: sign revert requests and refuse evaluations and checkpoints '
        'without a valid hmac; empty: no authentication.')
    lock_safety_parameters: bool = option(
        False, 'Make test, threshold and max_reverts_per_checkpoint read-only after start (their '
        'descriptors say so: ros2 param describe).')
    freeze_heap: bool = option(
        True, 'After start-up and each diagnostics round, move the objects that survived to '
        "the garbage collector's permanent generation, so that no full collection walks the "
        'history (76-170 ms pauses with 1,000 trainers); false: CPython\'s default.')
    tune_malloc: bool = option(
        True, "At start, raise glibc's mmap threshold (32 MB) and trim threshold (16 MB), so "
        "that a checkpoint's megabyte copies reuse mapped pages instead of faulting fresh "
        'ones (publish -> held 8.7 -> 5.3 ms for 2 MB over shared memory, idle); costs up to '
        "16 MB of freed memory per malloc arena kept in RSS. false: glibc's defaults (or the "
        'MALLOC_* environment).')
    max_id_step: int = option(
        1000, 'Refuse an evaluation (or checkpoint) id more than this past the last one. '
        'Applied from the next message on.', runtime=True, low=1, high=_BIG)
    max_weights_bytes: int = option(
        1 << 30, 'Bound on the weights held per trainer run (memory without a store, disk with '
        'one); the oldest outside the best k go first, never a pending revert target. Applied '
        'from the next checkpoint on.', runtime=True, low=1, high=_BIG)
    max_runs: int = option(
        4, 'Trainer runs held per namespace (one history each); a new run evicts the least '
        'recently active one that is no longer active (not current, no pending revert, no '
        'evaluation for its stale time), and is refused while every held run is active.',
        low=1, high=1_000_000)

    # --- checks ------------------------------------------------------------------------------

    @property
    def namespaces(self) -> Tuple[str, ...]:
        """The explicit trainer namespaces, normalized; empty in discovery mode."""
        return tuple(names.normalize_namespace(ns) for ns in self.trainers if ns != DISCOVER)

    @property
    def discovery(self) -> bool:
        """Whether the supervisor discovers trainers (no explicit namespace given)."""
        return not self.namespaces

    def validate(self) -> 'SupervisorConfig':
        """
        Check every field.

        :return: ``self``.
        :raises ValueError: Naming every offending field and why.
        """
        problems = [p for p in (problem(f.name, getattr(self, f.name)) for f in fields(self))
                    if p]
        if problems:
            raise ValueError('invalid parameters: ' + '; '.join(problems))
        return self

    def to_dict(self) -> Dict[str, Any]:
        """:return: The fields by name (tuples as lists), as a parameter file holds them."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> 'SupervisorConfig':
        """
        :param values: Field values by name (ROS parameters, a parsed YAML file); absent ones
            keep their defaults, or ``values['preset']``'s; integers for doubles become doubles.
        :raises ValueError: On an unknown name or preset.
        """
        converted = {}
        for f, value in with_preset(cls, PRESETS, values, 'supervisor parameter'):
            name, kind = f.name, f.type
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            elif name == 'trainers':
                value = tuple(value) if isinstance(value, (list, tuple)) else value
            converted[name] = value
        return cls(**converted)


def problem(name: str, value) -> Optional[str]:
    """:return: What is wrong with one field's value, or None (the one validation rule)."""
    meta = _FIELDS[name].metadata
    kind = _FIELDS[name].type
    if kind is bool and not isinstance(value, bool):
        return f'{name} must be true or false, got {value!r}'
    if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
        return f'{name} must be an integer, got {value!r}'
    if kind is float and (isinstance(value, bool) or not isinstance(value, (int, float))
                          or not math.isfinite(value)):
        return f'{name} must be a finite number, got {value!r}'
    if kind is str and not isinstance(value, str):
        return f'{name} must be a string, got {value!r}'
    if meta['choices'] and value not in meta['choices']:
        return f'{name} must be one of {", ".join(meta["choices"])}, got {value!r}'
    low, high = meta['low'], meta['high']
    if low is not None and not low <= value <= high:
        return f'{name} must be in [{low:g}, {high:g}], got {value}'
    if name == 'stale_after_s' and value < 0 and value != -1:
        return f'{name} must be >= 0, or -1 (automatic), got {value}'
    if name == 'trainers':
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            return f'trainers must be a list of namespaces, got {value!r}'
        if DISCOVER in value and len(value) > 1:
            return f'trainers: "{DISCOVER}" (discovery) cannot be mixed with namespaces'
        for ns in value:
            if ns != DISCOVER:
                try:
                    names.normalize_namespace(ns)
                except ValueError as exc:
                    return str(exc)
    return None


_FIELDS = {f.name: f for f in fields(SupervisorConfig)}
#: Fields that change what gets reverted; read-only with lock_safety_parameters:=true.
SAFETY = ('test', 'threshold', 'max_reverts_per_checkpoint')


def iter_fields() -> Iterator[Tuple[str, Any, str, dict]]:
    """:return: ``(name, default, help, facts)`` per field, in declaration order
    (:func:`ctrlz_msgs_py.options.iter_options`)."""
    return iter_options(SupervisorConfig)


def defaults() -> Dict[str, Any]:
    """:return: Every parameter's default, as a parameter file holds it."""
    return SupervisorConfig().to_dict()


def preset_values(preset: str) -> Mapping[str, Any]:
    """:return: What ``preset`` sets, by field. :raises ValueError: On an unknown preset."""
    return preset_row(PRESETS, preset)
