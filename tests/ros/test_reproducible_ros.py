"""Integration: a supervised run is the same run each time on one machine.

With ``await_decision_s`` (the default) the trainer waits after each evaluation for the
supervisor's decision, so a revert is applied at the boundary right after its evaluation
whatever the timing (Algorithm 1's synchronous test). Two runs of one seed, each with its own
supervisor process that reverts often, then write the same ``episodes.csv`` byte for byte,
reverts included. Real processes over DDS.
"""

import csv
import io

from experiments.launch import node_argv
import pytest

from conftest import wait_for
from test_supervisor_ros import start
from test_trainer_ros import params

pytestmark = pytest.mark.long  # two runs

# REINFORCE at the paper's high learning rate, short blocks: an evaluation every ~10 episodes,
# and at threshold 0.5 a revert after most of them.
RUN = ('env:=InvertedPendulum-v5', 'algo:=reinforce', 'lr:=0.002', 'train_episodes:=5',
       'eval_episodes:=5', 'total_steps:=15000', 'seed:=4', 'progress_period_s:=1.0',
       'wait_for_supervisor_s:=60')


def _supervised_run(processes, domain, tmp_path, name):
    ns, out = f'/{name}', tmp_path / name
    sup = start(processes, domain, f'trainers:=["{ns}"]', 'threshold:=0.5', name=f'sup-{name}')
    trainer = processes(node_argv('agent_node', 'trainer', '-r', f'__ns:={ns}',
                                  *params(*RUN, f'output_dir:={out}')),
                        domain, name=f'trainer-{name}')
    wait_for(lambda: trainer.poll() is not None, 240, f'run {name} to finish')
    assert trainer.poll() == 0, trainer.output()[-3000:]
    assert sup.alive()
    sup.stop()
    assert 'waiting for decisions' not in trainer.output()
    return (out / 'episodes.csv').read_text(), trainer.output()


def test_two_supervised_runs_of_one_seed_are_the_same_run(processes, ros_context, tmp_path):
    first, log = _supervised_run(processes, ros_context.domain_id, tmp_path, 'a')
    second, _ = _supervised_run(processes, ros_context.domain_id, tmp_path, 'b')
    rows = list(csv.DictReader(io.StringIO(first)))
    reverted = [r for r in rows if r['reverted'] == '1']
    # The reverts are what timing used to move: there must be several to compare.
    assert len(reverted) >= 3, f'{len(reverted)} reverts: nothing to compare'
    assert log.count('revert applied') == len(reverted)
    assert first == second
