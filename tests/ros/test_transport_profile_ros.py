"""The shipped shared-memory Fast DDS profile (share/ctrlz_msgs_py/config/fastdds_shm.xml):
a supervisor that uses it still works with a process that does not
(checkpoints of megabytes in, a revert out). Real processes over DDS."""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from ctrlz_msgs_py.convert import checkpoint_to_msg, evaluation_to_msg
from ctrlz_msgs_py.records import Evaluation
from experiments.launch import node_env

from conftest import wait_for
from standin import DiagnosticsListener, StandInTrainer, tiny_checkpoint
from test_supervisor_ros import feed, IMPROVING, supervisor_argv, until_status, weights

NS = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'


def profile() -> Path:
    return Path(get_package_share_directory('ctrlz_msgs_py')) / 'config' / 'fastdds_shm.xml'






def test_a_supervisor_on_the_profile_works_with_a_trainer_on_the_default_transports(
        processes, ros_context):
    domain = ros_context.domain_id
    sup = processes(supervisor_argv('diagnostics_period_s:=0.2', 'trainers:=["/shm"]',
                                    'threshold:=0.1'), domain, name='supervisor',
                    env=node_env(domain, {'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile())}))
    node = ros_context.node('standin')  # this process: Fast DDS's default transports
    trainer = StandInTrainer(node, '/shm')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    for i in range(3):
        feed(trainer, diag, sup, i, IMPROVING[i])
    # A checkpoint of 2 MB, cut into the default transports' 64 KB fragments on the way in.
    size = 2 * 2 ** 20 // 4
    blob = tiny_checkpoint(3, size, trainer.run_id or 'standin')
    trainer.checkpoint_pub.publish(checkpoint_to_msg(3, blob))
    trainer.evaluation_pub.publish(evaluation_to_msg(
        Evaluation(3, tuple(IMPROVING[3]), run_id=trainer.run_id)))
    until_status(diag, '/shm', lambda s: s.evaluations == 4 and weights(s) == 4, sup,
                 what='the 2 MB checkpoint held')
    # A collapse: the supervisor's revert request crosses back to this process.
    trainer.evaluate(4, [r - 200.0 for r in IMPROVING[0]])
    wait_for(lambda: trainer.reverts(), 30, 'a revert call', proc=sup)
    assert trainer.reverts()[0].checkpoint_id == 3
    assert sup.alive()

