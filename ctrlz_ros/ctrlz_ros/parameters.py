"""The supervisor's ROS parameters: names, defaults, descriptions, checks.

Kept apart from the node so that the table (the README's) is in one place.
"""

from ctrlz_msgs_py import names
from rcl_interfaces.msg import FloatingPointRange, IntegerRange
from rclpy.parameter import Parameter

from .history import RETENTIONS
from .statistics import TESTS

#: Parameters read once at start: changing them would invalidate the kept history, or
#: weaken the node's defences.
READ_ONLY = ('history', 'k', 'store_dir', 'trainers', 'auth_key_file', 'lock_safety_parameters',
             'max_runs')
#: Parameters that change what gets reverted; read-only with lock_safety_parameters:=true.
SAFETY = ('test', 'threshold')

#: (name, default, description, descriptor fields), in declaration order.
PARAMETERS = []


def declare(name, default, description, **extra):
    """Add one parameter to :data:`PARAMETERS`."""
    PARAMETERS.append((name, default, description, extra))


declare('trainers', Parameter.Type.STRING_ARRAY, 'trainer namespaces to supervise, e.g. '
        '["/robot1"]; empty: discover every */ctrlz/evaluation topic and keep discovering',
        read_only=True)
declare('test', 'mann_whitney', 'continual-improvement test: ' + ', '.join(TESTS))
declare('threshold', 0.1, 'revert when min rho over the history is below this',
        floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1.0)])
declare('history', 'all', 'checkpoints kept: all, or best_k by mean return',
        read_only=True)
declare('k', 10, 'checkpoints kept when history is best_k', read_only=True,
        integer_range=[IntegerRange(from_value=1, to_value=1_000_000, step=1)])
declare('store_dir', '', 'directory where the history is persisted (atomically); '
        'empty keeps it in memory', read_only=True)
declare('discovery_period_s', 2.0, 'seconds between graph scans for trainers')
declare('diagnostics_period_s', 1.0, 'seconds between /diagnostics messages')
declare('revert_attempts', 5, 'attempts of one revert call before giving up')
declare('revert_backoff_s', 0.5, 'first retry delay of a failed revert, doubled '
        'after each failure')
declare('revert_timeout_s', 5.0, 'seconds to wait for a revert response')
declare('max_checkpoint_bytes', 256 * 1024 * 1024,
        'larger checkpoint messages are dropped')
declare('max_returns', 100_000, 'evaluations with more returns are dropped')
declare('stale_after_s', -1.0, 'warn in diagnostics when a trainer has sent no '
        'evaluation for this long; -1: 3 x its evaluation period (10 min before '
        'its second evaluation); 0 disables')
declare('auth_key_file', '', 'shared key file: sign revert requests and refuse '
        'evaluations and checkpoints without a valid hmac; empty: no '
        'authentication', read_only=True)
declare('lock_safety_parameters', False, 'make test and threshold read-only '
        'after start', read_only=True)
declare('max_id_step', 1000, 'refuse an evaluation id more than this past the '
        'last one')
declare('max_weights_bytes', 1 << 30, 'bound on the weights held per trainer run '
        '(memory without a store, disk with one); the oldest outside the best k '
        'go first')
declare('max_runs', 4, 'trainer runs held per namespace', read_only=True)


def problem(name, value):
    """:return: What is wrong with a parameter value, or None."""
    positive = ('discovery_period_s', 'diagnostics_period_s', 'revert_timeout_s')
    if name == 'test' and value not in TESTS:
        return f'test must be one of {", ".join(TESTS)}, got {value!r}'
    if name == 'threshold' and not 0.0 <= value <= 1.0:
        return f'threshold must be in [0, 1], got {value}'
    if name == 'history' and value not in RETENTIONS:
        return f'history must be one of {", ".join(RETENTIONS)}, got {value!r}'
    if name in ('k', 'revert_attempts', 'max_checkpoint_bytes', 'max_returns',
                'max_id_step', 'max_weights_bytes', 'max_runs') and value < 1:
        return f'{name} must be >= 1, got {value}'
    if name in positive and not value > 0:
        return f'{name} must be > 0, got {value}'
    if name == 'revert_backoff_s' and value < 0:
        return f'{name} must be >= 0, got {value}'
    if name == 'stale_after_s' and value < 0 and value != -1:
        return f'{name} must be >= 0, or -1 (automatic), got {value}'
    if name == 'trainers':
        for ns in value:
            try:
                names.normalize_namespace(ns)
            except ValueError as exc:
                return str(exc)
    return None

