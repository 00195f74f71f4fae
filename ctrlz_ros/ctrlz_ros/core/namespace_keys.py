"""
Directory names for ROS namespaces in the supervisor's store: safe and reversible.

Pure standard library: no rclpy, no torch.
"""

import re
from typing import List

__all__ = ['namespace_key', 'namespace_from_key', 'ROOT_KEY']

#: The directory name of the root namespace ``'/'`` (and of ``''``).
ROOT_KEY = '_root'

_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*\Z')


def namespace_key(namespace: str) -> str:
    """
    Return a safe, reversible directory name for a ROS namespace.

    The tokens of the namespace are joined with ``'.'``, which ROS names cannot contain:
    ``'/robot1'`` gives ``'robot1'`` and ``'/a/b'`` gives ``'a.b'``. The root namespace
    (``''`` or ``'/'``) gives ``'_root'`` (:data:`ROOT_KEY`); the one namespace that would
    collide with it, ``'/_root'``, gives ``'_root-'`` (``'-'`` is not valid in ROS names
    either). A leading ``'/'`` is optional and one trailing ``'/'`` is ignored.
    :func:`namespace_from_key` is the inverse, returning the fully qualified form.

    :param namespace: A ROS namespace, e.g. ``'/robot1'``.
    :return: The directory name.
    :raises ValueError: If ``namespace`` is not a valid ROS namespace.
    """
    tokens = _tokens(namespace)
    if not tokens:
        return ROOT_KEY
    key = '.'.join(tokens)
    return key + '-' if key == ROOT_KEY else key


def namespace_from_key(key: str) -> str:
    """
    Return the fully qualified ROS namespace of a :func:`namespace_key` directory name.

    :raises ValueError: If ``key`` is not a name :func:`namespace_key` produces.
    """
    if not isinstance(key, str):
        raise ValueError(f'namespace key must be a string, got {key!r}')
    if key == ROOT_KEY:
        return '/'
    if key == ROOT_KEY + '-':
        return '/' + ROOT_KEY
    tokens = key.split('.')
    if key == '' or not all(_TOKEN.match(token) for token in tokens):
        raise ValueError(f'{key!r} is not a namespace key')
    return '/' + '/'.join(tokens)


def _tokens(namespace: str) -> List[str]:
    if not isinstance(namespace, str):
        raise ValueError(f'namespace must be a string, got {namespace!r}')
    if namespace in ('', '/'):
        return []
    body = namespace[1:] if namespace.startswith('/') else namespace
    if body.endswith('/'):
        body = body[:-1]
    tokens = body.split('/')
    for token in tokens:
        if not _TOKEN.match(token):
            raise ValueError(
                f'{namespace!r} is not a valid ROS namespace: token {token!r} must be letters, '
                'digits and underscores, not starting with a digit')
    return tokens
