"""Topic and service names of the contract, per trainer namespace.

Every trainer lives in a namespace ``<ns>`` (for example ``/robot1``, or the root ``''``) and
exposes ``<ns>/ctrlz/episode_return``, ``<ns>/ctrlz/evaluation``, ``<ns>/ctrlz/checkpoint`` and
the service ``<ns>/ctrlz/revert``. The supervisor publishes ``/diagnostics`` and each decision on
``<ns>/ctrlz/decision``; for trainers that resume or lack a revert target, it serves
``<ns>/ctrlz/fetch`` and sends the checkpoint on ``<ns>/ctrlz/restore``.
"""

import re

PREFIX = 'ctrlz'
EPISODE_RETURN = 'episode_return'
EVALUATION = 'evaluation'
CHECKPOINT = 'checkpoint'
REVERT = 'revert'
FETCH = 'fetch'
RESTORE = 'restore'
DECISION = 'decision'
FINISHED = 'finished'
DIAGNOSTICS_TOPIC = '/diagnostics'

EPISODE_RETURN_TYPE = 'std_msgs/msg/Float64'
EVALUATION_TYPE = 'std_msgs/msg/Float64MultiArray'
CHECKPOINT_TYPE = 'std_msgs/msg/UInt8MultiArray'
REVERT_TYPE = 'rcl_interfaces/srv/SetParametersAtomically'
DIAGNOSTICS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'
DECISION_TYPE = 'diagnostic_msgs/msg/DiagnosticStatus'

# ROS name tokens: letters, digits, underscores; a token must not start with a digit.
_TOKEN = r'[A-Za-z_][A-Za-z0-9_]*'
_NAMESPACE = re.compile(rf'^(/{_TOKEN})*$')
_EVALUATION_TOPIC = re.compile(rf'^((?:/{_TOKEN})*)/{PREFIX}/{EVALUATION}$')


def normalize_namespace(namespace: str) -> str:
    """
    Return the canonical form of a trainer namespace.

    ``'robot1'``, ``'/robot1'`` and ``'/robot1/'`` all become ``'/robot1'``; ``''`` and ``'/'``
    become ``''`` (the root namespace).

    :param namespace: A ROS namespace.
    :return: The namespace with one leading slash and no trailing slash, or ``''``.
    :raises ValueError: If the namespace is not a valid ROS namespace.
    """
    if not isinstance(namespace, str):
        raise ValueError(f'namespace must be a string, got {type(namespace).__name__}')
    ns = namespace.strip()
    if ns in ('', '/'):
        return ''
    ns = '/' + ns.strip('/')
    if not _NAMESPACE.match(ns):
        raise ValueError(
            f'invalid ROS namespace {namespace!r}: use tokens of letters, digits and '
            f'underscores separated by "/", e.g. "/robot1"')
    return ns


def _name(namespace: str, leaf: str) -> str:
    return f'{normalize_namespace(namespace)}/{PREFIX}/{leaf}'


def episode_return_topic(namespace: str) -> str:
    """:return: ``<ns>/ctrlz/episode_return``."""
    return _name(namespace, EPISODE_RETURN)


def evaluation_topic(namespace: str) -> str:
    """:return: ``<ns>/ctrlz/evaluation``."""
    return _name(namespace, EVALUATION)


def checkpoint_topic(namespace: str) -> str:
    """:return: ``<ns>/ctrlz/checkpoint``."""
    return _name(namespace, CHECKPOINT)


def revert_service(namespace: str) -> str:
    """:return: ``<ns>/ctrlz/revert``."""
    return _name(namespace, REVERT)


def fetch_service(namespace: str) -> str:
    """:return: ``<ns>/ctrlz/fetch`` (served by the supervisor)."""
    return _name(namespace, FETCH)


def restore_topic(namespace: str) -> str:
    """:return: ``<ns>/ctrlz/restore`` (published by the supervisor)."""
    return _name(namespace, RESTORE)


def decision_topic(namespace: str) -> str:
    """:return: ``<ns>/ctrlz/decision`` (the supervisor's decisions about that trainer)."""
    return _name(namespace, DECISION)


def finished_topic(namespace: str) -> str:
    """:return: ``<ns>/ctrlz/finished`` (the trainer says there that its run is over)."""
    return _name(namespace, FINISHED)


def namespace_of_evaluation_topic(topic: str):
    """
    Return the trainer namespace of an evaluation topic, for discovery.

    :param topic: A fully qualified topic name, e.g. ``/robot1/ctrlz/evaluation``.
    :return: The namespace (``'/robot1'``, or ``''`` for ``/ctrlz/evaluation``), or ``None`` if
        the topic is not a ctrlz evaluation topic.
    """
    match = _EVALUATION_TOPIC.match(topic)
    return match.group(1) if match else None
