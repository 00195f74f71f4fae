"""Integration: a user's own training loop (TrainerLink) and Stable-Baselines3 (CtrlZCallback)
supervised by the real supervisor process over DDS."""

from pathlib import Path
import signal
import sys

import numpy as np
import pytest

from ctrlz_msgs_py.client import TrainerLink
from ctrlz_msgs_py.codec import content_sha256

from conftest import call_until_answered, wait_for
from standin import DiagnosticsListener
from test_supervisor_ros import start, until_status



def state(value: float):
    return {'actor/w': np.full((4, 3), value, np.float32), 'steps': np.array([int(value)])}


def test_trainer_link_waits_for_the_supervisor_before_it_publishes(processes, ros_context):
    # A short run must not be over before discovery pairs it with its supervisor.
    node = ros_context.node('my_loop', namespace='/early')
    link = TrainerLink(node, run_id='early-run')
    assert link.wait_for_supervisor(0.3) is False  # nobody listens yet: False after the timeout
    sup = start(processes, ros_context.domain_id, 'trainers:=["/early"]', 'threshold:=0.0')
    assert link.wait_for_supervisor(60.0), sup.output()
    assert link._checkpoint_pub.get_subscription_count() > 0
    diag = DiagnosticsListener(node)
    assert link.publish_evaluation([1.0, 2.0], state(1), env_step=10) == 0
    until_status(diag, '/early', lambda s: s.evaluations == 1 and s.checkpoints == 1, sup)


def test_trainer_link_publishes_and_restores_a_revert_bitwise(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/user"]', 'threshold:=0.1')
    node = ros_context.node('my_loop', namespace='/user')
    link = TrainerLink(node, run_id='user-run', algorithm='cleanrl-ppo')
    diag = DiagnosticsListener(node)
    wait_for(lambda: link._evaluation_pub.get_subscription_count() > 0, 30,
             'supervisor subscribed', proc=sup)
    for i in range(4):  # improving
        assert link.publish_evaluation([10.0 * i + j for j in range(5)], state(i),
                                       env_step=100 * i) == i
        until_status(diag, '/user', lambda s, i=i: s.evaluations == i + 1, sup)
    link.publish_evaluation([-100.0] * 5, state(-1), env_step=500)  # collapse
    wait_for(lambda: link.pending_revert is not None, 30, 'a revert request', proc=sup)
    assert link.pending_revert == 3  # the best earlier checkpoint
    revert = link.take_revert()
    assert revert.checkpoint_id == 3 and link.pending_revert is None
    assert all(np.array_equal(revert.tensors[k], v) for k, v in state(3).items())
    assert revert.sha256 == content_sha256(state(3)) and 'rho' in revert.reason
    with pytest.raises(RuntimeError, match='not exact'):
        link.confirm_restored(revert, state(2))
    link.confirm_restored(revert, state(3))
    assert (link.reverts, link.checkpoint_id) == (1, 3)
    # a retried request is idempotent; unknown ids and wrong hashes are refused
    assert link.request_revert(3) == (True, 'checkpoint 3 is already restored')
    assert link.pending_revert is None
    assert not link.request_revert(99)[0]
    assert not link.request_revert(2, sha256='0' * 64)[0]
    status = until_status(diag, '/user', lambda s: s.reverts == 1, sup)
    assert status.last_revert_target == 3 and status.checkpoints == 5


@pytest.mark.long  # an SB3 run to a collapse
def test_sb3_td3_collapse_from_a_learning_rate_spike_is_caught_and_restored(
        processes, ros_context):
    gym = pytest.importorskip('gymnasium')
    sb3 = pytest.importorskip('stable_baselines3', reason='the sb3 extra is not installed')
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from ctrlz_msgs_py.sb3 import CtrlZCallback

    torch.set_num_threads(1)
    sup = start(processes, ros_context.domain_id, 'trainers:=["/sb3"]', 'threshold:=0.1')
    node = ros_context.node('sb3_loop', namespace='/sb3')
    link = TrainerLink(node, algorithm='sb3-td3')
    wait_for(lambda: link._evaluation_pub.get_subscription_count() > 0, 30,
             'supervisor subscribed', proc=sup)
    model = sb3.TD3('MlpPolicy', gym.make('InvertedPendulum-v5'), learning_starts=200,
                    batch_size=64, policy_kwargs=dict(net_arch=[64, 64]), seed=0,
                    action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)))
    # Past the early dip of learning first (every learner's returns fall to ~2 right after
    # learning starts here): supervised from there, Ctrl-Z would pin it to its warm-up policy.
    model.learn(1500)
    ctrlz = CtrlZCallback(link, gym.make('InvertedPendulum-v5'), train_episodes=10,
                          eval_episodes=5, seed=0)
    schedule = model.lr_schedule
    restored = []

    class Spike(BaseCallback):
        """Once the policy has learned (an evaluation mean >= 20), a learning-rate spike
        (0.05, 50x) until Ctrl-Z reverts; then the spike ends."""

        def _on_step(self):
            if model.lr_schedule is schedule and not restored and any(
                    np.mean(r) >= 20 for _, r in ctrlz.evaluations):
                self.spike_from = len(ctrlz.evaluations)
                model.lr_schedule = lambda _: 0.05
            if link.reverts and model.lr_schedule is not schedule:
                restored.append(link.checkpoint_id)  # the revert target, just restored
                model.lr_schedule = schedule
            return not (restored and len(ctrlz.evaluations) > self.spike_from + 1)

    spike = Spike()
    model.learn(6_000, callback=[ctrlz, spike], reset_num_timesteps=False)
    assert restored, f'no revert: evaluations {[(i, np.mean(r)) for i, r in ctrlz.evaluations]}'
    target = restored[0]
    means = {i: np.mean(r) for i, r in ctrlz.evaluations}
    collapsed = [i for i in means if i >= spike.spike_from and means[i] < 10]
    assert collapsed, f'the spike did not collapse the policy: {means}'
    # back to a good checkpoint from before the collapse (possibly frozen early in the spike)
    assert means[target] >= 10 and target < min(collapsed)
    assert ctrlz.eval_steps > 0 and model.replay_buffer.size() > model.num_timesteps
    assert all(decode_meta(link, i) > 1500 for i, _ in ctrlz.evaluations)


def test_sb3_learn_returning_says_the_run_finished_and_then_refuses_reverts(
        processes, ros_context):
    gym = pytest.importorskip('gymnasium')
    sb3 = pytest.importorskip('stable_baselines3', reason='the sb3 extra is not installed')
    import torch
    from ctrlz_msgs_py.records import LEVEL_OK
    from ctrlz_msgs_py.sb3 import CtrlZCallback

    torch.set_num_threads(1)
    sup = start(processes, ros_context.domain_id, 'trainers:=["/sb3f"]')
    diag = DiagnosticsListener(ros_context.node('sb3f_diag'))
    node = ros_context.node('sb3f_loop', namespace='/sb3f')
    link = TrainerLink(node, algorithm='sb3-td3')
    wait_for(lambda: link._evaluation_pub.get_subscription_count() > 0, 30,
             'supervisor subscribed', proc=sup)
    model = sb3.TD3('MlpPolicy', gym.make('InvertedPendulum-v5'), learning_starts=50,
                    batch_size=16, policy_kwargs=dict(net_arch=[8]), seed=0)
    ctrlz = CtrlZCallback(link, gym.make('InvertedPendulum-v5'), train_episodes=2,
                          eval_episodes=2, seed=0)
    model.learn(300, callback=ctrlz)
    assert ctrlz.evaluations, 'no evaluation published'
    ok, reason = link.request_revert(ctrlz.evaluations[0][0])
    assert not ok, reason  # finished: reverts are refused from then on
    link.close()  # its publishers leave the graph
    until_status(diag, '/sb3f', lambda s: s.level == LEVEL_OK and s.message.startswith(
        'finished: TD3.learn() returned at step'), sup, what='the run shown finished')


def decode_meta(link, checkpoint_id):
    from ctrlz_msgs_py.codec import decode_checkpoint_meta
    return decode_checkpoint_meta(link.targets.get(checkpoint_id).blob).env_step


def test_trainer_link_with_a_key_is_heard_signs_nothing_unsigned_and_resumes(
        processes, ros_context, tmp_path):
    from ctrlz_msgs_py import names
    from ctrlz_msgs_py.convert import revert_request_to_srv, revert_result_from_srv
    from ctrlz_msgs_py.records import RevertRequest
    from rcl_interfaces.srv import SetParametersAtomically

    key = tmp_path / 'key'
    key.write_bytes(b'a shared secret of 32 bytes.....\n')
    sup = start(processes, ros_context.domain_id, 'trainers:=["/signed", "/unsigned"]',
                'threshold:=0.1', f'auth_key_file:={key}', f'store_dir:={tmp_path / "store"}')
    node = ros_context.node('my_loop', namespace='/signed')
    diag = DiagnosticsListener(node)
    # Without the key: heard, and refused as unsigned.
    unsigned = TrainerLink(ros_context.node('other', namespace='/unsigned'), run_id='u-run')
    wait_for(lambda: unsigned._evaluation_pub.get_subscription_count() > 0, 30,
             'supervisor subscribed', proc=sup)
    unsigned.publish_evaluation([1.0, 2.0], state(1))
    until_status(diag, '/unsigned', lambda s: s.dropped_messages >= 2 and s.evaluations == 0,
                 sup, what='the unsigned evaluation and checkpoint refused')
    # With the key: every evaluation counted, the revert request signed and accepted.
    link = TrainerLink(node, run_id='signed-run', algorithm='mine', auth_key_file=str(key))
    wait_for(lambda: link._evaluation_pub.get_subscription_count() > 0, 30,
             'supervisor subscribed', proc=sup)
    for i in range(3):
        link.publish_evaluation([10.0 * i + j for j in range(5)], state(i))
        until_status(diag, '/signed', lambda s, i=i: s.evaluations == i + 1, sup)
    link.publish_evaluation([-100.0] * 5, state(-1))
    wait_for(lambda: link.pending_revert == 2, 30, 'a signed revert request', proc=sup)
    # An unsigned request to the same service is refused.
    client = node.create_client(SetParametersAtomically, names.revert_service('/signed'))
    future = call_until_answered(client, revert_request_to_srv(RevertRequest(1, reason='forged')),
                                 60, 'an answer')
    result = revert_result_from_srv(future.result())
    assert not result.successful and 'not signed' in result.reason
    assert link.pending_revert == 2
    until_status(diag, '/signed', lambda s: s.evaluations == 4, sup)
    link.close()

    # A restarted loop resumes from the supervisor (signed fetch, signed checkpoint back):
    # the best checkpoint, its run id, and the ids after the last one.
    again = TrainerLink(ros_context.node('my_loop_again', namespace='/signed'),
                        auth_key_file=str(key))
    revert = again.resume('best', timeout_s=30)
    assert revert.resumed and revert.checkpoint_id == 2 and again.run_id == 'signed-run'
    assert all(np.array_equal(revert.tensors[k], v) for k, v in state(2).items())
    again.confirm_restored(revert, state(2))
    assert (again.checkpoint_id, again.reverts, again.next_checkpoint_id) == (2, 0, 4)
    assert again.publish_evaluation([50.0] * 5, state(4)) == 4
    until_status(diag, '/signed', lambda s: s.evaluations == 5 and s.checkpoints == 5, sup)
    revert = again.resume('latest', timeout_s=30)
    assert revert.checkpoint_id == 4
    again.close()
    assert sup.alive()


LINK_LOOP = Path(__file__).resolve().parents[1] / 'link_loop.py'
NOT_CLEAN = ('Traceback', 'RCLError', 'ExternalShutdownException', 'ctrlz-link',
             'terminate called', 'Fatal Python error')


def _loop_stopped_by(processes, domain_id, sig, mode):
    loop = processes([sys.executable, str(LINK_LOOP), f'/sig{mode}', mode], domain_id,
                     name='loop')
    wait_for(lambda: 'checkpoint 2 published' in loop.output(), 90, 'the loop publishing',
             proc=loop)
    code = loop.stop(sig, timeout=30)
    return code, loop.output()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_link_of_its_own_stops_on_sigint_and_sigterm_as_on_ctrl_c(processes, domain_id, sig):
    # TrainerLink('/ns') initialized rclpy with rclpy's handlers: Ctrl-C and SIGTERM shut the
    # context down under the loop (its next publish: "publisher's context is invalid") and the
    # link's thread died with an ExternalShutdownException traceback.
    code, out = _loop_stopped_by(processes, domain_id, sig, 'own')
    name = signal.Signals(sig).name
    assert code == 0, f'{name}: exit {code}\n{out[-3000:]}'
    assert 'stopped by KeyboardInterrupt' in out, f'{name}\n{out[-3000:]}'
    for bad in NOT_CLEAN:
        assert bad not in out, f'{name}: {bad} in the output\n{out[-3000:]}'


def test_the_links_thread_ends_quietly_when_rclpys_handlers_shut_the_context_down(
        processes, domain_id):
    # The loop's own rclpy.init() installed rclpy's handlers: SIGINT shuts the context down,
    # the loop sees it; the link's spin thread must end without a traceback of its own.
    code, out = _loop_stopped_by(processes, domain_id, signal.SIGINT, 'user')
    assert code == 0, f'exit {code}\n{out[-3000:]}'
    assert 'stopped' in out, out[-3000:]
    for bad in NOT_CLEAN:
        assert bad not in out, f'{bad} in the output\n{out[-3000:]}'
