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

pytestmark = pytest.mark.ros


@pytest.fixture
def ctrlz_domain_id(domain_id):
    return domain_id  # the kit's probe in this test's own domain


@pytest.mark.slow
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


def test_a_correct_stand_in_passes_every_check(ros_context, ctrlz_probe):
    BrokenTrainer(ros_context.node('standin'), '/ok', flaw=None)
    testing.check_trainer(ctrlz_probe('/ok', timeout=20))


EXPECTED = {
    'bad_label': 'invalid evaluation: bad label',
    'ids_not_increasing': 'ids must strictly increase',
    'corrupt_checkpoint': 'invalid checkpoint',
    'label_mismatch': 'carries ctrlz.checkpoint_id',
    'accepts_unknown': 'unknown checkpoint 1000001 was accepted',
    'ignores_sha256': 'with a wrong sha256 was accepted',
    'refuses_all': 'known checkpoint 1 was refused',
    'no_reason': 'refused without a reason',
    'never_restores': 'timed out after 5 s waiting for a re-evaluation of the restored',
    'cut_reevaluation': 'episodes cut or missing',
}


@pytest.mark.parametrize('flaw', FLAWS)
def test_each_flaw_fails_its_check(ros_context, ctrlz_probe, flaw):
    BrokenTrainer(ros_context.node('broken'), '/broken', flaw=flaw)
    with pytest.raises(ConformanceFailure, match=EXPECTED[flaw]):
        testing.check_trainer(ctrlz_probe('/broken', timeout=5))


@pytest.mark.slow
def test_the_own_loop_example_passes_the_checks_it_can_show(processes, ctrlz_domain_id,
                                                             ctrlz_probe):
    # examples/own_loop.py (TrainerLink) does not re-evaluate a restored checkpoint, so the
    # restore itself is not visible on the contract: every other check applies.
    example = Path(__file__).resolve().parents[1] / 'examples' / 'own_loop.py'
    loop = processes([sys.executable, example], ctrlz_domain_id, name='own_loop')
    testing.check_trainer(ctrlz_probe('/robot1', timeout=180), restore=False)
    assert loop.alive(), loop.output()


@pytest.mark.slow
def test_the_sb3_learner_passes_every_check(processes, ctrlz_domain_id, ctrlz_probe):
    pytest.importorskip('stable_baselines3', reason='the sb3 extra is not installed')
    # CtrlZCallback (SB3 TD3) in a process of its own, with the restored checkpoint
    # re-evaluated, so that the kit sees the restore too.
    script = Path(__file__).resolve().parent / 'sb3_trainer.py'
    learner = processes([sys.executable, script, '/sb3conform'], ctrlz_domain_id, name='sb3')
    testing.check_trainer(ctrlz_probe('/sb3conform', timeout=180))
    assert learner.alive(), learner.output()
    assert 'revert applied' in learner.output()
