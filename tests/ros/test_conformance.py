"""The conformance kit (ctrlz_msgs_py.testing): the real trainer passes, each flaw fails.

The kit's fixtures come in as users get them: ``pytest_plugins`` in tests/conftest.py.
"""

from pathlib import Path
import sys

from ctrlz_msgs_py import testing
from ctrlz_msgs_py.testing import ConformanceFailure
from experiments.launch import node_argv
import pytest

from broken_trainer import BrokenTrainer, FLAWS
from test_trainer_ros import params



@pytest.fixture
def ctrlz_domain_id(domain_id):
    return domain_id  # the kit's probe in this test's own domain


def test_agent_node_trainer_passes_every_check(processes, ctrlz_domain_id, ctrlz_probe):
    trainer = processes(node_argv('agent_node', 'trainer', '-r', '__ns:=/conform', *params(
        'env:=InvertedPendulum-v5', 'algo:=td3', 'hidden:=[16, 16]', 'start_steps:=100',
        'train_episodes:=3', 'eval_episodes:=3', 'batch_size:=16', 'total_steps:=10000000',
        # the contract shows a restore only through the re-evaluation of the restored checkpoint
        'reevaluate_reverts:=true')),
        ctrlz_domain_id, name='trainer')
    probe = ctrlz_probe('/conform', timeout=180)
    testing.check_trainer(probe)
    assert probe.episode_returns
    assert trainer.alive() and 'revert applied' in trainer.output()


@pytest.mark.parametrize('reevaluate', [True, False], ids=['reevaluates', 'no_reevaluation'])
def test_a_correct_stand_in_passes_every_check(ros_context, ctrlz_probe, reevaluate):
    # Without a re-evaluation the restore shows in the next checkpoint's derived_from.
    BrokenTrainer(ros_context.node('standin'), '/ok', flaw=None, reevaluate=reevaluate)
    probe = ctrlz_probe('/ok', timeout=20)
    testing.check_trainer(probe)
    shown = testing.check_revert_restores(probe)
    assert (isinstance(shown, testing.Evaluation) if reevaluate else
            shown.meta.extra['derived_from'] == str(probe.accepted.checkpoint_id))


EXPECTED = {
    'bad_label': 'invalid evaluation: bad label',
    'ids_not_increasing': 'ids must strictly increase',
    'corrupt_checkpoint': 'invalid checkpoint',
    'label_mismatch': 'carries ctrlz.checkpoint_id',
    'accepts_unknown': r'unknown checkpoint \d+ was accepted',
    'ignores_sha256': 'with a wrong sha256 was accepted',
    'refuses_all': r'known checkpoint \d+ was refused',
    'no_reason': 'refused without a reason',
    # accepts the revert and goes on as before (the issue: passed with restore=False)
    'never_restores': r'the revert to checkpoint \d+ was accepted, but the checkpoints '
                      r'published since \(\[\d+, \d+\]\) derive from \d+, \d+, not from '
                      r'\d+: it was not restored$',
    'cut_reevaluation': 'episodes cut or missing',
    'no_checkpoints': r'no checkpoint on /broken/ctrlz/checkpoint within 2.5 s of evaluation 0',
    'uncheckpointed': r'evaluations \[1, 3(, \d+)*\] came with no checkpoint of their id on '
                      r'/broken/ctrlz/checkpoint .*: evaluations for ids never checkpointed',
    'fake_reevaluation': r'not restored; its re-evaluation of \d+ notwithstanding, nothing was '
                         r'restored',
}


@pytest.mark.parametrize('flaw', FLAWS)
def test_each_flaw_fails_its_check(ros_context, ctrlz_probe, flaw):
    BrokenTrainer(ros_context.node('broken'), '/broken', flaw=flaw)
    with pytest.raises(ConformanceFailure, match=EXPECTED[flaw]):
        testing.check_trainer(ctrlz_probe('/broken', timeout=5))


@pytest.mark.parametrize('flaw', ['never_restores', 'fake_reevaluation'])
def test_an_unrestored_revert_fails_with_restore_false_too(ros_context, ctrlz_probe, flaw):
    # restore=False excuses a trainer that cannot show a restore, not one whose checkpoints
    # show that it did not restore.
    BrokenTrainer(ros_context.node('broken'), '/broken', flaw=flaw)
    with pytest.raises(ConformanceFailure, match='it was not restored'):
        testing.check_trainer(ctrlz_probe('/broken', timeout=5), restore=False)


def test_no_checkpoints_fails_within_the_grace_not_the_timeout(ros_context, ctrlz_probe):
    # The issue: caught only after a 137 s wait. Now within the grace of the first evaluation.
    import time
    BrokenTrainer(ros_context.node('broken'), '/broken', flaw='no_checkpoints')
    probe = ctrlz_probe('/broken', timeout=120)
    started = time.monotonic()
    with pytest.raises(ConformanceFailure, match='no checkpoint on /broken/ctrlz/checkpoint '
                       'within 5 s of evaluation 0'):
        testing.check_trainer(probe)
    assert time.monotonic() - started < 30


def test_the_own_loop_example_passes_every_check_without_reevaluating(
        processes, ctrlz_domain_id, ctrlz_probe):
    # examples/own_loop.py (TrainerLink) does not re-evaluate a restored checkpoint: its
    # restore shows in the next checkpoint's derived_from (the issue: it failed restore=True).
    example = Path(__file__).resolve().parents[2] / 'examples' / 'own_loop.py'
    loop = processes([sys.executable, example], ctrlz_domain_id, name='own_loop')
    probe = ctrlz_probe('/robot1', timeout=180)
    testing.check_trainer(probe)
    assert loop.alive(), loop.output()
    assert f'revert applied: checkpoint {probe.accepted.checkpoint_id}' in loop.output()


def test_the_sb3_learner_passes_every_check(processes, ctrlz_domain_id, ctrlz_probe):
    pytest.importorskip('stable_baselines3', reason='the sb3 extra is not installed')
    # CtrlZCallback (SB3 TD3) in a process of its own, with the restored checkpoint
    # re-evaluated, so that the kit sees the restore too.
    script = Path(__file__).resolve().parents[1] / 'sb3_trainer.py'
    learner = processes([sys.executable, script, '/sb3conform'], ctrlz_domain_id, name='sb3')
    testing.check_trainer(ctrlz_probe('/sb3conform', timeout=180))
    assert learner.alive(), learner.output()
    assert 'revert applied' in learner.output()
