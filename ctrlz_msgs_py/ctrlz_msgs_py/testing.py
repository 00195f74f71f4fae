"""A conformance kit: pytest checks that a trainer node, in any language, speaks the contract.

Start your trainer (as its own process) in a ROS domain, point a :class:`TrainerProbe` at its
namespace, and run the checks; each raises :class:`ConformanceFailure` (an AssertionError)
that says what the trainer did wrong::

    # conftest.py
    pytest_plugins = ['ctrlz_msgs_py.testing']

    # test_my_trainer.py
    from ctrlz_msgs_py import testing

    def test_my_trainer_speaks_ctrlz(ctrlz_probe):       # ROS_DOMAIN_ID from the environment
        proc = subprocess.Popen(['my_trainer', '--ros-args', '-r', '__ns:=/robot1'])
        try:
            testing.check_trainer(ctrlz_probe('/robot1'))
        finally:
            proc.send_signal(signal.SIGINT); proc.wait(30)

The checks, one function each (:func:`check_trainer` runs them in order):

- :func:`check_evaluations`: evaluations arrive with ``checkpoint/<id>`` labels, finite returns,
  and ids that strictly increase (re-evaluations, ``reevaluation/<n>``, aside);
- :func:`check_checkpoints`: checkpoints decode, verify (content sha256) and carry their
  label's id, and every evaluation has its checkpoint, there within a few seconds of it (skip
  it for a trainer that keeps its weights to itself: weights are optional);
- :func:`check_revert_refuses_unknown_id` and :func:`check_revert_refuses_wrong_sha256`: both
  refused, with a reason;
- :func:`check_revert_accepts_known_id`: an earlier checkpoint (the one before the newest),
  with its sha256, accepted;
- :func:`check_revert_restores`: after that, the trainer shows the restore: its next
  checkpoint derives from the restored one (metadata ``derived_from``), or it evaluates the
  restored checkpoint again (a ``reevaluation/<n>`` of it, as many whole episodes as its first
  evaluation), or both, and then both must agree. The phase in progress when the revert
  arrived may publish its own evaluation first, nothing more. A trainer that shows neither
  cannot show a restore through the contract (``restore=False``: what it does show is still
  checked, so an ignored revert fails wherever checkpoints carry ``derived_from``).
"""

import os
from typing import Dict, List, Optional, Union

from . import names
from .codec import Checkpoint
from .listening import DiagnosticsListener  # noqa: F401 (part of the kit)
from .probe import (  # noqa: F401 (part of the kit)
    Accepted, CHECKPOINT_GRACE_S, ConformanceFailure, DEFAULT_TIMEOUT, TrainerProbe, wait,
)
from .records import ContractError, Evaluation, RevertResult
from .spun import SpunContext


def check_evaluations(probe: TrainerProbe, count: int = 2,
                      timeout: Optional[float] = None) -> List[Evaluation]:
    """Wait for ``count`` evaluations; every one valid, ids strictly increasing."""
    def enough():
        evaluations = probe.snapshot()[0]
        bad = [e for e in evaluations if isinstance(e, ContractError)]
        if bad:
            raise ConformanceFailure(f'{probe.namespace or "/"}: invalid evaluation: {bad[0]}')
        return len([e for e in evaluations if not e.reevaluation]) >= count

    wait(enough, timeout or probe.timeout, f'{count} evaluations on '
          f'{names.evaluation_topic(probe.namespace)}', probe)
    firsts = probe.first_evaluations()
    ids = [e.checkpoint_id for e in firsts]
    for before, after in zip(ids, ids[1:]):
        if after <= before:
            raise ConformanceFailure(
                f'{probe.namespace or "/"}: evaluation ids must strictly increase, got {ids}')
    return firsts


def check_checkpoints(probe: TrainerProbe, count: int = 2,
                      timeout: Optional[float] = None) -> Dict[int, Checkpoint]:
    """
    Wait for ``count`` checkpoints; every one decodes, verifies and matches its label, and
    every evaluation seen has its checkpoint (from then on the probe's later waits check that
    too: :meth:`TrainerProbe.audit_checkpoints`).
    """
    probe.expect_weights = True

    def enough():
        entries = probe.snapshot()[1]
        bad = [e for e in entries if isinstance(e, ContractError)]
        if bad:
            raise ConformanceFailure(f'{probe.namespace or "/"}: invalid checkpoint: {bad[0]}')
        # Those still within the grace are waited for (an evaluation may overtake its
        # checkpoint); the audit judges those past it.
        waiting = set(probe.missing_checkpoints(overdue=False)) - set(
            probe.missing_checkpoints())
        return len(entries) >= count and not waiting

    wait(enough, timeout or probe.timeout, f'{count} checkpoints on '
          f'{names.checkpoint_topic(probe.namespace)}', probe)
    entries = probe.snapshot()[1]
    for label_id, checkpoint in entries:
        if checkpoint.meta.checkpoint_id != label_id:
            raise ConformanceFailure(
                f'{probe.namespace or "/"}: checkpoint labelled {label_id} carries '
                f'ctrlz.checkpoint_id {checkpoint.meta.checkpoint_id}')
    ids = [label_id for label_id, _ in entries]
    if any(after <= before for before, after in zip(ids, ids[1:])):
        raise ConformanceFailure(f'{probe.namespace or "/"}: checkpoint ids must strictly '
                                 f'increase, got {ids}')
    return dict(entries)


def _refused(probe, result: RevertResult, what: str):
    if result.successful:
        raise ConformanceFailure(f'{probe.namespace or "/"}: a revert to {what} was accepted; '
                                 'it must be refused')
    if not result.reason.strip():
        raise ConformanceFailure(f'{probe.namespace or "/"}: a revert to {what} was refused '
                                 'without a reason')
    return result


def check_revert_refuses_unknown_id(probe: TrainerProbe) -> RevertResult:
    """A revert to an id the trainer never published is refused, with a reason."""
    ids = [e.checkpoint_id for e in probe.first_evaluations()]
    unknown = (max(ids) if ids else 0) + 1_000_000
    return _refused(probe, probe.revert(unknown), f'the unknown checkpoint {unknown}')


def _newest(probe):
    firsts = probe.first_evaluations()
    if not firsts:
        raise ConformanceFailure('run check_evaluations first: no evaluation seen')
    return firsts[-1].checkpoint_id


def check_revert_refuses_wrong_sha256(probe: TrainerProbe) -> RevertResult:
    """A revert to a known id with a wrong sha256 is refused, with a reason."""
    target = _newest(probe)
    known = probe.known_checkpoints().get(target)
    right = known.meta.sha256 if known is not None else ''
    wrong = ('0' if right[:1] != '0' else '1') + right[1:] if right else 'f' * 64
    return _refused(probe, probe.revert(target, wrong),
                    f'checkpoint {target} with a wrong sha256')


def _earlier(probe):
    # The newest checkpoint is the one the policy derives from already: a trainer that did
    # nothing would look restored. The one before it is held by any trainer that keeps more
    # than one revert target, and its natural successor has arrived already.
    held = sorted(probe.known_checkpoints())
    if len(held) >= 2:
        return held[-2]
    ids = [e.checkpoint_id for e in probe.first_evaluations()]
    return ids[-2] if len(ids) >= 2 else _newest(probe)


def check_revert_accepts_known_id(probe: TrainerProbe) -> int:
    """
    A revert to an earlier checkpoint (the one before the newest, with its sha256 when seen)
    is accepted; its id.
    """
    target = _earlier(probe)
    known = probe.known_checkpoints().get(target)
    asked = [len(x) for x in probe.snapshot()]
    result = probe.revert(target, known.meta.sha256 if known is not None else '')
    if not result.successful:
        raise ConformanceFailure(f'{probe.namespace or "/"}: a revert to the known checkpoint '
                                 f'{target} was refused: {result.reason!r}')
    probe.accepted = Accepted(target, *asked, *[len(x) for x in probe.snapshot()])
    return target


def _derived_from(checkpoint: Checkpoint) -> Optional[str]:
    return checkpoint.meta.extra.get('derived_from')


def check_revert_restores(probe: TrainerProbe, timeout: Optional[float] = None, *,
                          required: bool = True) -> Union[Evaluation, Checkpoint, None]:
    """
    After the revert :func:`check_revert_accepts_known_id` had accepted, the trainer shows
    that it restored the checkpoint, with at most the phase in progress published before:

    - where its checkpoints carry ``derived_from`` (the checkpoint the evaluated policy derives
      from, as ``TrainerLink`` and our trainer write it), a new checkpoint derives from the
      restored one, at most one other new checkpoint before it; two new checkpoints from
      elsewhere fail, whatever else the trainer published (a re-evaluation included);
    - where it re-evaluates, the re-evaluation (``reevaluation/<n>``) has as many whole
      episodes as the checkpoint's first evaluation, at most one new evaluation before it.

    :param required: Fail a trainer that shows neither (no ``derived_from``, no
        re-evaluation); False: return None for it, what it does show is still checked.
    :return: The re-evaluation if one came, else the checkpoint derived from the restored one
        (None where nothing could show it and ``required`` is False).
    """
    if probe.accepted is None:
        raise ConformanceFailure('run check_revert_accepts_known_id first: no accepted revert')
    accepted = probe.accepted
    target, ns = accepted.checkpoint_id, probe.namespace or '/'
    first = {e.checkpoint_id: e for e in probe.first_evaluations()}.get(target)
    found = {}

    def new_evaluations(evaluations, end=None):
        return [x for x in evaluations[accepted.evaluations_answered:end]
                if isinstance(x, Evaluation) and not x.reevaluation]

    def reevaluated(evaluations):
        # From the request on: a fast trainer may restore before its answer arrives.
        for i in range(accepted.evaluations_asked, len(evaluations)):
            e = evaluations[i]
            if isinstance(e, Evaluation) and e.reevaluation and e.checkpoint_id == target:
                others = new_evaluations(evaluations, i)
                if len(others) > 1:
                    raise ConformanceFailure(
                        f'{ns}: {len(others)} new evaluations came before the re-evaluation '
                        f'of the restored checkpoint {target}: the restore waited more than '
                        'the phase in progress')
                return e
        return None

    def derived(checkpoints):
        for i in range(accepted.checkpoints_asked, len(checkpoints)):
            entry = checkpoints[i]
            if isinstance(entry, ContractError) or _derived_from(entry[1]) != str(target):
                continue
            others = checkpoints[accepted.checkpoints_answered:i]
            if len(others) > 1:
                raise ConformanceFailure(
                    f'{ns}: {len(others)} new checkpoints came before the first derived from '
                    f'the restored checkpoint {target}: the restore waited more than the phase '
                    'in progress')
            return entry[1]
        since = [e for e in checkpoints[accepted.checkpoints_answered:]
                 if not isinstance(e, ContractError)]
        if len(since) >= 2:
            sources = sorted({_derived_from(c) or '?' for _, c in since})
            fake = (f'; its re-evaluation of {target} notwithstanding, nothing was restored'
                    if found.get('reevaluation') is not None else '')
            raise ConformanceFailure(
                f'{ns}: the revert to checkpoint {target} was accepted, but the checkpoints '
                f'published since ({[i for i, _ in since]}) derive from {", ".join(sources)}, '
                f'not from {target}: it was not restored{fake}')
        return None

    def shown():
        evaluations, checkpoints = probe.snapshot()
        found['reevaluation'] = found.get('reevaluation') or reevaluated(evaluations)
        lineage = any(not isinstance(e, ContractError) and _derived_from(e[1]) is not None
                      for e in checkpoints)
        if lineage:
            found['checkpoint'] = derived(checkpoints)
            return found['checkpoint'] is not None
        if found['reevaluation'] is not None:
            return True
        if not required:
            return True  # nothing on the contract can show this trainer's restore
        if len(new_evaluations(evaluations)) > 1:
            raise ConformanceFailure(
                f'{ns}: no re-evaluation of the restored checkpoint {target} before two new '
                'evaluations, and no checkpoint of it carries derived_from: it was not '
                'restored, or it shows a restore neither way (check_trainer(restore=False))')
        return False

    wait(shown, timeout or probe.timeout,
          f'a re-evaluation of the restored checkpoint {target} or a checkpoint derived from it',
          probe)
    reevaluation = found.get('reevaluation')
    if reevaluation is not None and first is not None and \
            len(reevaluation.returns) != len(first.returns):
        raise ConformanceFailure(
            f'{ns}: the re-evaluation of checkpoint {target} has '
            f'{len(reevaluation.returns)} returns, its evaluation {len(first.returns)}: '
            'episodes cut or missing')
    return reevaluation if reevaluation is not None else found.get('checkpoint')


def check_trainer(probe: TrainerProbe, *, weights: bool = True, restore: bool = True) -> None:
    """
    Every check in order. ``weights=False`` skips those that need checkpoints (a trainer
    that keeps its weights to itself); ``restore=False`` passes a trainer that cannot show a
    restore on the contract (:func:`check_revert_restores` with ``required=False``).
    """
    # From the first evaluation on: a trainer that sends no checkpoints fails within the
    # grace, not after the whole timeout.
    probe.expect_weights = weights
    check_evaluations(probe)
    if weights:
        check_checkpoints(probe)
    check_revert_refuses_unknown_id(probe)
    check_revert_refuses_wrong_sha256(probe)
    check_revert_accepts_known_id(probe)
    check_revert_restores(probe, required=restore)


# -- pytest fixtures (``pytest_plugins = ['ctrlz_msgs_py.testing']``) --------------------------

try:
    import pytest
except ImportError:  # the checks work without pytest; only the fixtures need it
    pytest = None

if pytest is not None:
    @pytest.fixture
    def ctrlz_domain_id() -> int:
        """The ROS domain of the trainer under test; override it to choose another."""
        return int(os.environ.get('ROS_DOMAIN_ID', '0'))

    @pytest.fixture
    def ctrlz_probe(ctrlz_domain_id):
        """A factory ``ctrlz_probe(namespace)`` of probes on a node spun in the background."""
        with SpunContext(ctrlz_domain_id) as ros:
            node = ros.node('ctrlz_conformance_probe')
            yield lambda namespace, timeout=DEFAULT_TIMEOUT: TrainerProbe(node, namespace, timeout)
