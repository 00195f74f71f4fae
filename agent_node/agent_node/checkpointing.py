"""Learning state as named numpy arrays, and the trainer's local checkpoint history.

Both live in the contract package, so that any trainer (ours, or a user's through
:class:`ctrlz_msgs_py.client.TrainerLink` and the Stable-Baselines3 callback) flattens and keeps
checkpoints the same way: :mod:`ctrlz_msgs_py.torch_state` (names and the bitwise round trip)
and :mod:`ctrlz_msgs_py.retention`. Re-exported here for the learners.
"""

from ctrlz_msgs_py.retention import LocalCheckpoint, LocalCheckpoints
from ctrlz_msgs_py.torch_state import load_state_tensors, state_tensors, Tensors

__all__ = ['LocalCheckpoint', 'LocalCheckpoints', 'Tensors', 'load_state_tensors',
           'state_tensors']
