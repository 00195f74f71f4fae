"""
The stored form of an evaluation record: one JSON document, written by the journal (and by the
per-file layout of earlier versions), read back without trusting anything in it.

Pure standard library and numpy: no rclpy, no torch.
"""

import json
import math
from typing import Any, Dict, List

import numpy as np

from ctrlz_ros.core.checkpoint_record import Record
from ctrlz_ros.core.statistics import moments, ReturnsError, validate_returns

__all__ = ['FORMAT_VERSION', 'record_document', 'record_from_document', 'encode_record',
           'encode_document']

#: The ``format`` written into each evaluation document.
FORMAT_VERSION = 1


def record_document(record: Record) -> Dict[str, Any]:
    """:return: The JSON document of one evaluation record (as stored)."""
    return {
        'format': FORMAT_VERSION,
        'checkpoint_id': record.checkpoint_id,
        # repr-exact floats: the returns round-trip bit for bit.
        'returns': [float(value) for value in record.returns],
        'mean': record.mean,
        'env_step': record.env_step,
        'stamp': record.stamp,
        'reevaluations': record.reevaluations,
    }


def record_from_document(document, checkpoint_id, problems: List[str],
                         where: str = 'record') -> Record:
    """
    Check and read a stored evaluation document (nothing in it is trusted).

    :raises ValueError: If it is not a valid record of ``checkpoint_id``.
    """
    if not isinstance(document, dict):
        raise ValueError(f'a {type(document).__name__}, not an object')
    stored_id = document['checkpoint_id']
    if isinstance(stored_id, bool) or not isinstance(stored_id, int):
        raise ValueError(f'checkpoint_id {stored_id!r} is not an integer')
    if stored_id != checkpoint_id:
        raise ValueError(f'holds checkpoint {stored_id}, not {checkpoint_id} as named')
    try:
        returns = validate_returns(document['returns'])
    except ReturnsError as exc:
        raise ValueError(f'bad returns: {exc}') from None
    env_step = document.get('env_step')
    if env_step is not None and (isinstance(env_step, bool) or not isinstance(env_step, int)):
        raise ValueError(f'env_step {env_step!r} is not an integer')
    stamp = document.get('stamp', 0.0)
    if isinstance(stamp, bool) or not isinstance(stamp, (int, float)):
        raise ValueError(f'stamp {stamp!r} is not a number')
    reevaluations = document.get('reevaluations', 0)
    if isinstance(reevaluations, bool) or not isinstance(reevaluations, int) \
            or reevaluations < 0:
        raise ValueError(f'reevaluations {reevaluations!r} is not an integer >= 0')
    # The mean is recomputed, never trusted: the history ranks checkpoints by it.
    mean = moments(returns)[0]
    stored_mean = document.get('mean')
    if not (isinstance(stored_mean, (int, float)) and not isinstance(stored_mean, bool)
            and math.isclose(stored_mean, mean, rel_tol=1e-9, abs_tol=1e-9)):
        problems.append(
            f'{where}: stored mean {stored_mean!r} disagrees with the returns\' mean {mean!r}; '
            'using the latter')
    return Record(checkpoint_id, returns, mean, env_step, float(stamp), reevaluations)


def encode_record(record: Record) -> str:
    """:return: The JSON of a record, or raise ValueError (checked before memory changes)."""
    return json.dumps(record_document(record), allow_nan=False, separators=(',', ':'))


def encode_document(checkpoint_id: int, returns, mean: float, env_step, stamp: float) -> str:
    """:return: The JSON of a record not built yet (the same form as :func:`encode_record`)."""
    return json.dumps({
        'format': FORMAT_VERSION, 'checkpoint_id': int(checkpoint_id),
        # tolist: Python floats at once (repr-exact), not one numpy scalar at a time.
        'returns': np.asarray(returns, dtype=np.float64).tolist(), 'mean': float(mean),
        'env_step': None if env_step is None else int(env_step), 'stamp': float(stamp),
        'reevaluations': 0}, allow_nan=False, separators=(',', ':'))
