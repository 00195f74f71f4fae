"""What the training loop reports, as data: one frozen dataclass (or named tuple) per event.

:class:`~agent_node.loop.TrainingLoop` runs the protocol and hands every event, in the order it
happens, to each of its listeners (callables taking one event): the trainer node publishes
them, :mod:`agent_node.run_files` writes them to files, a test collects them. A listener that
cares about a few kinds of event checks ``isinstance`` and ignores the rest.

The order within a run::

    RunStarted
    (EpisodeRecord | CheckpointFrozen | EvaluationDone | ReevaluationDone | RevertApplied)*
    RunFinished

No torch, rclpy or Gymnasium here (``tests/unit/test_purity.py``): the experiment tooling reads
episodes.csv rows as :class:`EpisodeRecord` too.
"""

from dataclasses import dataclass, field
from typing import Callable, Dict, NamedTuple, Tuple, Union

from .config import TrainerConfig

TRAIN, EVAL = 'train', 'eval'


@dataclass(frozen=True)
class RunStarted:
    """The first step is about to be taken."""

    run_id: str
    config: TrainerConfig       #: the config in force (resolved, perturbed if asked)
    base_config: TrainerConfig  #: the config given, resolved
    perturb_seed: int           #: -1: not perturbed
    perturb_factors: Dict[str, float] = field(default_factory=dict)


class EpisodeRecord(NamedTuple):
    """One finished episode: a row of episodes.csv, whose columns are these field names
    (``return_`` is the ``return`` column: a trailing underscore because ``return`` is a Python
    keyword, PEP 8's rule). A named tuple, not a dataclass, because it is a row: the tooling
    zips thousands of them into columns."""

    env_step: int     #: environment steps (training and evaluation) at its end
    episode: int      #: its index among all episodes of the run, from 0
    phase: str        #: ``'train'`` or ``'eval'``
    return_: float    #: undiscounted return
    length: int       #: steps
    checkpoint: int   #: train: the checkpoint the policy derives from (-1 before the first);
    #:                   eval: the checkpoint being evaluated
    reverted: bool    #: a revert was applied just before this episode


#: The episodes.csv header: :class:`EpisodeRecord`'s field names.
EPISODE_COLUMNS: Tuple[str, ...] = tuple(name.rstrip('_') for name in EpisodeRecord._fields)


@dataclass(frozen=True)
class CheckpointFrozen:
    """The policy was frozen for evaluation and given the next checkpoint id."""

    checkpoint_id: int
    env_step: int
    updates: int      #: gradient steps of the frozen state


@dataclass(frozen=True)
class EvaluationDone:
    """The evaluation of a frozen checkpoint ended: its returns and the encoded checkpoint,
    which is now a local revert target."""

    checkpoint_id: int
    returns: Tuple[float, ...]
    blob: bytes = field(repr=False)  #: the checkpoint (ctrlz_msgs_py.codec), as published
    env_step: int = 0


@dataclass(frozen=True)
class ReevaluationDone:
    """The n-th re-evaluation of a restored checkpoint ended (``reevaluate_reverts``)."""

    checkpoint_id: int
    returns: Tuple[float, ...]
    n: int
    env_step: int


@dataclass(frozen=True)
class RevertApplied:
    """A checkpoint was restored, bitwise (its state hashes to ``sha256``), before the episode
    numbered ``episode`` begins."""

    checkpoint_id: int
    sha256: str
    episode: int
    env_step: int


@dataclass(frozen=True)
class RunFinished:
    """Training ended: the budget was reached or the loop was stopped."""

    env_step: int
    episodes: int
    reverts: int
    updates: int


Event = Union[RunStarted, EpisodeRecord, CheckpointFrozen, EvaluationDone, ReevaluationDone,
              RevertApplied, RunFinished]
#: What the loop calls with each event.
Listener = Callable[[Event], None]
