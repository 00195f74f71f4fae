"""On-policy learners (SB3 PPO) under CtrlZCallback: a revert discards the rollout of the
reverted-away policy, checkpoints follow updates (no policy compared with itself), and the
callback's counters say reverts decided (accepted) against applied. And off-policy (TD3): a
revert pending at an evaluation's episode end is restored before it."""

import numpy as np
import pytest

from ctrlz_msgs_py.client import TrainerLink
from ctrlz_msgs_py.codec import content_sha256, decode_checkpoint


gym = pytest.importorskip('gymnasium')
sb3 = pytest.importorskip('stable_baselines3', reason='the sb3 extra is not installed')


def ppo(**kwargs):
    import torch
    torch.set_num_threads(1)
    args = dict(n_steps=256, batch_size=64, n_epochs=4, learning_rate=3e-3, seed=0,
                policy_kwargs=dict(net_arch=[16, 16]))
    return sb3.PPO('MlpPolicy', gym.make('CartPole-v1'), **{**args, **kwargs})


def policy_sha(tensors):
    return content_sha256({k: v for k, v in tensors.items() if k.startswith('policy/')})


def measure_updates(model, link):
    """Wrap ``model.train``: before each update, the mean |log ratio| of the current policy
    against the rollout's log probs (0 when the rollout was collected by this very policy),
    and how many reverts were applied by then."""
    import torch
    updates, train = [], model.train

    def measured():
        buffer = model.rollout_buffer
        with torch.no_grad():
            obs = torch.as_tensor(buffer.observations.reshape(-1, *buffer.obs_shape))
            actions = torch.as_tensor(buffer.actions.reshape(-1)).long()
            _, log_prob, _ = model.policy.evaluate_actions(obs, actions)
        old = torch.as_tensor(buffer.log_probs.reshape(-1))
        updates.append((link.reverts, float((log_prob - old).abs().mean())))
        train()

    model.train = measured
    return updates


def test_ppo_revert_discards_the_rollout_of_the_reverted_away_policy(ros_context):
    from stable_baselines3.common.callbacks import BaseCallback
    from ctrlz_msgs_py.sb3 import CtrlZCallback

    link = TrainerLink(ros_context.node('ppo', namespace='/ppo'), algorithm='sb3-ppo')
    model = ppo()
    ctrlz = CtrlZCallback(link, gym.make('CartPole-v1'), train_episodes=3, eval_episodes=2,
                          await_decision_s=0, seed=0)
    updates = measure_updates(model, link)
    forced = {}

    class Force(BaseCallback):
        """A revert to checkpoint 0 once the policy has moved on three updates past it."""

        def _on_step(self):
            if not forced and ctrlz.evaluations and model._n_updates >= 4 * 4:
                forced['before'] = policy_sha(sb3_state(model))
                forced['answer'] = link.request_revert(0, reason='forced by the test')
            return True

    model.learn(256 * 8, callback=[ctrlz, Force()])
    assert forced['answer'][0] and link.reverts == 1, forced
    first = [ratio for reverts, ratio in updates if reverts == 1][0]
    before = [ratio for reverts, ratio in updates if reverts == 0]
    # The restored policy's first update trains on its own samples only: ratio exactly 1 at
    # the first minibatch (today's bug: the old policy's rollout, |log ratio| ~0.1-0.5).
    assert first < 1e-6, (first, updates)
    assert all(r < 1e-6 for r in before), updates  # the measure itself: 0 for own rollouts
    restored = decode_checkpoint(link.targets.get(0).blob).tensors
    assert policy_sha(restored) != forced['before']  # the revert changed the weights


def sb3_state(model):
    from ctrlz_msgs_py.sb3 import model_state_tensors
    return model_state_tensors(model)


def test_ppo_checkpoints_only_after_an_update_and_never_twice_the_same_weights(ros_context):
    from ctrlz_msgs_py.sb3 import CtrlZCallback

    link = TrainerLink(ros_context.node('ppo', namespace='/ppo2'), algorithm='sb3-ppo')
    model = ppo()
    # 3 episodes per evaluation: several blocks end within one 256-step rollout (CartPole's
    # early episodes last ~20 steps), as the 5 episodes against 2,048 steps did.
    ctrlz = CtrlZCallback(link, gym.make('CartPole-v1'), train_episodes=3, eval_episodes=2,
                          await_decision_s=0, seed=0)
    model.learn(256 * 6, callback=ctrlz)
    ids = [cid for cid, _ in ctrlz.evaluations]
    assert len(ids) >= 4, ctrlz.state()
    states = [decode_checkpoint(link.targets.get(cid).blob).tensors for cid in ids]
    shas = [policy_sha(s) for s in states]
    assert len(set(shas)) == len(shas), 'two checkpoints hold the same weights'
    updates = [int(s['sb3/n_updates'][0]) for s in states]
    assert updates == sorted(set(updates)) and updates[0] > 0, updates
    assert ctrlz.state()['skipped_evaluations'] == 0


def test_a_policy_that_has_not_changed_is_not_checkpointed_again_and_the_callback_says_why(
        ros_context, capsys):
    from ctrlz_msgs_py.sb3 import CtrlZCallback

    link = TrainerLink(ros_context.node('ppo', namespace='/ppo3'), algorithm='sb3-ppo')
    model = ppo(learning_rate=0.0)  # updates that leave the weights as they are
    ctrlz = CtrlZCallback(link, gym.make('CartPole-v1'), train_episodes=3, eval_episodes=2,
                          await_decision_s=0, seed=0, verbose=1)
    model.learn(256 * 4, callback=ctrlz)
    state = ctrlz.state()
    assert state['evaluations'] == 1 and state['skipped_evaluations'] >= 2, state
    out = capsys.readouterr().out
    assert 'evaluation skipped: the policy weights have not changed since checkpoint 0' in out


def test_ppo_reverts_on_diagnostics_agree_with_the_callbacks_counters(processes, ros_context):
    # The issue: /diagnostics counted 18 reverts where the PPO callback applied 4 (requests
    # decided in mid-rollout replaced one another before the rollout's end took one).
    from conftest import wait_for
    from ctrlz_msgs_py.sb3 import CtrlZCallback
    from standin import DiagnosticsListener
    from test_supervisor_ros import start, until_status

    # A threshold this high reverts whenever an evaluation looks worse than an earlier one.
    sup = start(processes, ros_context.domain_id, 'trainers:=["/ppo4"]', 'threshold:=0.5')
    node = ros_context.node('ppo', namespace='/ppo4')
    link = TrainerLink(node, algorithm='sb3-ppo')
    diag = DiagnosticsListener(node)
    assert link.wait_for_supervisor(60.0, decisions=True), sup.output()
    model = ppo()
    ctrlz = CtrlZCallback(link, gym.make('CartPole-v1'), train_episodes=3, eval_episodes=3,
                          await_decision_s=10.0, seed=0)
    model.learn(256 * 14, callback=ctrlz)
    state = ctrlz.state()
    assert state['reverts'] >= 1, (state, sup.output()[-3000:])
    status = until_status(diag, '/ppo4', lambda s: s.evaluations == state['evaluations'], sup)
    wait_for(lambda: diag.get('/ppo4').reverts == state['reverts_accepted'], 30,
             f'diagnostics reverts == {state}', proc=sup)
    # Every decided revert was applied (one may still wait for the next rollout).
    pending = 0 if state['revert_pending'] is None else 1
    assert state['reverts_accepted'] == state['reverts'] + pending, state
    assert status.checkpoints == state['evaluations']


def test_td3_revert_pending_at_an_evaluation_boundary_is_restored_before_it(ros_context):
    # Off-policy, the kit's race (issue 25, 9): a revert arriving just before the episode end
    # at which an evaluation is due. Evaluated first, the reverted-away policy's evaluation
    # came between the request and the restore (with one already in flight, two: fail).
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from ctrlz_msgs_py.sb3 import CtrlZCallback
    import torch

    torch.set_num_threads(1)
    link = TrainerLink(ros_context.node('td3', namespace='/td3'), algorithm='sb3-td3')
    model = sb3.TD3('MlpPolicy', gym.make('InvertedPendulum-v5'), learning_starts=100,
                    batch_size=32, seed=0, policy_kwargs=dict(net_arch=[16, 16]),
                    action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)))
    ctrlz = CtrlZCallback(link, gym.make('InvertedPendulum-v5'), train_episodes=3,
                          eval_episodes=2, reevaluate_reverts=True, await_decision_s=0, seed=0)
    published = []
    for name in ('publish_evaluation', 'publish_reevaluation'):
        def wrapped(*args, _name=name, _real=getattr(link, name), **kwargs):
            published.append(_name)
            return _real(*args, **kwargs)
        setattr(link, name, wrapped)

    class Force(BaseCallback):
        """At the episode end that completes a block: a revert to the checkpoint before."""

        def _on_step(self):
            if ('request' not in published and len(ctrlz.evaluations) >= 2
                    and self.locals['dones'].any()
                    and ctrlz._in_block == ctrlz.train_episodes - 1):
                published.append('request')
                assert link.request_revert(ctrlz.evaluations[-2][0])[0]
            # Stop two publications after the request's restore.
            return not (link.reverts and len(published) > published.index('request') + 2)

    model.learn(20_000, callback=[Force(), ctrlz])  # Force first: its request comes first
    assert link.reverts == 1, published
    after = published[published.index('request') + 1:]
    assert after[0] == 'publish_reevaluation', published
