"""The trainer protocol of TrainingLoop: schedule, update accounting, budget, reverts,
termination vs truncation, reproducibility, files."""

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from ctrlz_msgs_py.codec import decode_checkpoint

from agent_node.config import TrainerConfig
from agent_node.events import (
    CheckpointFrozen, EpisodeRecord, EvaluationDone, ReevaluationDone, RevertApplied,
    RunFinished, RunStarted,
)
from agent_node.loop import TrainingLoop
from agent_node.run_files import EpisodeCSV, parse_row, RateMeter, RunFiles, set_aside
from agent_node.perturb import perturb

torch.set_num_threads(1)

# Fixed-length episodes: Pendulum never terminates, so every episode is truncated at 5 steps.
PENDULUM5 = 'CtrlzTestPendulum5-v0'
# Episodes that alternate between terminating at step 3 and being truncated at step 5.
COUNTDOWN = 'CtrlzTestCountdown-v0'


class CountdownEnv(gym.Env):
    """obs = (t, parity of the episode); even episodes terminate at t = 3, odd ones run on."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self):
        self.episodes = -1

    def _obs(self):
        return np.array([self.t, self.episodes % 2], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episodes += 1
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), 1.0, self.episodes % 2 == 0 and self.t == 3, False, {}


if PENDULUM5 not in gym.registry:
    gym.register(PENDULUM5, entry_point='gymnasium.envs.classic_control:PendulumEnv',
                 max_episode_steps=5)
if COUNTDOWN not in gym.registry:
    gym.register(COUNTDOWN, entry_point=CountdownEnv, max_episode_steps=5)


#: The schedule's mechanics without the evidence issue's protocol changes (each has its own
#: tests below): a checkpoint during the warm-up, noise-free evaluation, no re-evaluation.
MECHANICS = dict(warmup_checkpoints=True, eval_actions='deterministic', learn_from_eval=False,
                 reevaluate_reverts=False)


def small(**changes):
    """Tiny TD3 on 5-step episodes: blocks of 2 training (10 steps) + 1 evaluation (5 steps)."""
    values = dict(env=PENDULUM5, algo='td3', hidden=(8, 8), batch_size=4, start_steps=10,
                  train_episodes=2, eval_episodes=1, total_steps=55, buffer_size=1000,
                  run_id='test', **MECHANICS)
    values.update(changes)
    return TrainerConfig(**values)


class Recorder:
    """A listener that keeps every event, and the episodes and evaluations by kind."""

    def __init__(self):
        self.events, self.episodes, self.evaluations, self.reevaluations = [], [], [], []

    def __call__(self, event):
        self.events.append(event)
        if isinstance(event, EpisodeRecord):
            self.episodes.append(event)
        elif isinstance(event, EvaluationDone):
            self.evaluations.append((event.checkpoint_id, list(event.returns), event.blob,
                                     event.env_step))
        elif isinstance(event, ReevaluationDone):
            self.reevaluations.append((event.checkpoint_id, list(event.returns), event.n,
                                       event.env_step))


def make(config):
    rec = Recorder()
    return TrainingLoop(config, [rec]), rec


def step_until(loop, condition):
    while not condition():
        assert loop.step(), 'loop finished before the condition held'


def agent_state(loop):
    return loop.learner.state_tensors()


def equal_states(a, b):
    return a.keys() == b.keys() and all(
        a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]) for k in a)


def test_schedule_and_one_update_per_step_accounting():
    loop, rec = make(small())
    agent = loop.learner.agent
    updates_per_step = []
    while True:
        phase, before = loop.phase, agent.n_updates
        if not loop.step():
            break
        updates_per_step.append((phase, agent.n_updates - before))
        assert loop.updates + loop.owed_updates == max(0, loop.env_step - 10)
    assert loop.env_step == 55 and loop.done
    # 3 blocks of (train, train, eval) then 2 training episodes
    assert [r.phase for r in rec.episodes] == ['train', 'train', 'eval'] * 3 + ['train'] * 2
    assert [r.episode for r in rec.episodes] == list(range(11))
    assert all(r.length == 5 for r in rec.episodes)
    assert [r.checkpoint for r in rec.episodes] == [-1, -1, 0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert [(e[0], len(e[1]), e[3]) for e in rec.evaluations] == [(0, 1, 15), (1, 1, 30),
                                                                   (2, 1, 45)]
    # no updates while evaluating or warming up, two per training step while owed
    assert all(n == 0 for phase, n in updates_per_step if phase == 'eval')
    assert [n for _, n in updates_per_step[:10]] == [0] * 10
    assert [n for _, n in updates_per_step[15:25]] == [2] * 5 + [1] * 5
    # the budget ends after a training phase that paid the debt: one update per step overall
    assert loop.owed_updates == 0 and loop.updates == agent.n_updates == 55 - 10
    assert loop.buffer.size == 55  # evaluation transitions are kept


def test_budget_cut_after_an_evaluation_leaves_updates_owed_and_cuts_episodes():
    loop, rec = make(small(total_steps=45))
    loop.run()
    assert loop.updates == 45 - 10 - 5 and loop.owed_updates == 5
    loop, rec = make(small(total_steps=13))  # cut in the first evaluation episode
    loop.run()
    assert loop.env_step == 13 and len(rec.episodes) == 2 and rec.evaluations == []
    assert not loop.step()


def test_checkpoint_blob_is_the_frozen_policy_with_metadata():
    loop, rec = make(small(total_steps=15))
    step_until(loop, lambda: loop.phase == 'eval')
    frozen = agent_state(loop)
    loop.run()
    checkpoint_id, returns, blob, env_step = rec.evaluations[0]
    ckpt = decode_checkpoint(blob)
    assert equal_states(ckpt.tensors, frozen) and equal_states(ckpt.tensors, agent_state(loop))
    meta = ckpt.meta
    assert (meta.checkpoint_id, meta.run_id, meta.env_step, meta.algorithm) == (0, 'test', 15,
                                                                               'td3')
    assert TrainerConfig.from_json(meta.extra['config']) == loop.config
    assert json.loads(meta.extra['eval_returns']) == returns == [rec.episodes[-1].return_]
    assert meta.extra['derived_from'] == '-1'
    assert loop.checkpoints.get(0).sha256 == meta.sha256
    # evaluation played the frozen actor without noise (transitions 10-14 are evaluation's)
    with torch.no_grad():
        greedy = loop.learner.agent.actor(torch.as_tensor(loop.buffer.obs[10:15])).numpy()
    assert np.allclose(loop.buffer.actions[10:15], greedy, atol=1e-6)


def test_baseline_has_no_evaluations():
    loop, rec = make(small(ctrlz=False))
    loop.run()
    assert [r.phase for r in rec.episodes] == ['train'] * 11
    assert rec.evaluations == [] and len(loop.checkpoints) == 0
    assert loop.updates == loop.learner.agent.n_updates == 45


def test_revert_is_applied_at_the_episode_boundary_and_restores_bitwise():
    loop, rec = make(small(total_steps=100))
    step_until(loop, lambda: loop.env_step == 17)  # mid training episode 3
    assert loop.request_revert(0) == (
        True, 'revert to checkpoint 0 scheduled for the next episode boundary')
    assert loop.pending_revert == 0
    loop.step()
    assert loop.env_step == 18 and loop.reverts == 0  # not mid-episode
    step_until(loop, lambda: loop.episode == 4)        # episode 3 ends at step 20
    assert loop.env_step == 20 and loop.reverts == 1 and loop.pending_revert is None
    saved = decode_checkpoint(rec.evaluations[0][2]).tensors
    assert equal_states(agent_state(loop), saved)
    assert loop.checkpoint_id == 0 and loop.buffer.size == 20
    step_until(loop, lambda: loop.episode == 6)
    assert [r.reverted for r in rec.episodes] == [False] * 4 + [True, False]
    assert [r.checkpoint for r in rec.episodes[3:6]] == [0, 0, 1]  # 5 evaluates checkpoint 1
    step_until(loop, lambda: len(rec.evaluations) == 2)
    assert decode_checkpoint(rec.evaluations[1][2]).meta.extra['derived_from'] == '0'


def test_revert_requested_between_episodes_applies_before_the_next_one():
    loop, rec = make(small(total_steps=100))
    step_until(loop, lambda: loop.episode == 4)  # checkpoint 0 exists; episode 3 just ended
    assert loop.request_revert(0)[0]
    saved = decode_checkpoint(rec.evaluations[0][2]).tensors
    loop.step()
    assert loop.reverts == 1
    # the first step of the new episode acted (and learned) from the restored state
    assert loop.learner.agent.n_updates == int(saved['td3/n_updates'][0]) + 1


def test_revert_during_evaluation_waits_for_the_phase_to_end():
    loop, rec = make(small(total_steps=100, eval_episodes=2))  # blocks of 10 + 10 steps
    step_until(loop, lambda: len(rec.evaluations) == 1)      # checkpoint 0 at step 20
    step_until(loop, lambda: loop.env_step == 28)             # the last training episode
    assert loop.request_revert(0)[0]
    step_until(loop, lambda: loop.env_step == 30)
    assert loop.phase == 'eval' and loop.reverts == 0         # the next episode evaluates
    before = agent_state(loop)
    step_until(loop, lambda: loop.env_step == 35)             # between evaluation episodes
    assert loop.phase == 'eval' and loop.reverts == 0
    step_until(loop, lambda: loop.env_step == 40)             # the phase ends: publish, revert
    assert loop.reverts == 1 and loop.phase == 'train' and loop.checkpoint_id == 0
    first, second = (decode_checkpoint(e[2]).tensors for e in rec.evaluations)
    assert rec.evaluations[1][0] == 1 and equal_states(second, before)  # nothing discarded
    assert not equal_states(second, first)
    assert equal_states(agent_state(loop), first)
    assert [r.reverted for r in rec.episodes] == [False] * 8
    step_until(loop, lambda: loop.episode == 9)
    assert rec.episodes[8].reverted and rec.episodes[8].phase == 'train'


def test_unknown_or_mismatched_reverts_are_refused():
    loop, rec = make(small())
    assert loop.request_revert(0) == (False, 'unknown checkpoint 0; local checkpoints: none')
    step_until(loop, lambda: len(rec.evaluations) == 3)
    assert loop.request_revert(17) == (False, 'unknown checkpoint 17; local checkpoints: 0-2')
    ok, reason = loop.request_revert(1, sha256='0' * 64)
    assert not ok and 'sha256 mismatch' in reason
    assert loop.request_revert(True)[0] is False
    assert loop.pending_revert is None
    ok, _ = loop.request_revert(1, sha256=decode_checkpoint(rec.evaluations[1][2]).meta.sha256)
    assert ok and loop.pending_revert == 1
    ok, reason = loop.request_revert(2)
    assert ok and 'replaces the pending revert to 1' in reason
    loop.run()
    assert loop.request_revert(2) == (False, 'training has finished')


def test_termination_stops_bootstrapping_and_truncation_does_not():
    loop, rec = make(small(env=COUNTDOWN, total_steps=40, start_steps=40))
    loop.run()
    assert [r.length for r in rec.episodes] == [3, 5] * 5
    buf = loop.buffer
    t, parity, not_done = buf.next_obs[:40, 0], buf.next_obs[:40, 1], buf.not_done[:40, 0]
    terminal = (t == 3) & (parity == 0)
    truncated = t == 5
    assert terminal.sum() == 5 and truncated.sum() == 5
    assert np.all(not_done[terminal] == 0) and np.all(not_done[~terminal] == 1)


def test_first_episodes_are_reproducible_for_a_seed():
    def returns(seed, algo='td3'):
        cfg = TrainerConfig(algo=algo, seed=seed, hidden=(16, 16), reinforce_hidden=(8,),
                            batch_size=16, start_steps=60, train_episodes=3, eval_episodes=2,
                            total_steps=300, buffer_size=1000, run_id='r')
        loop, rec = make(cfg)
        loop.run()
        # checkpoint content (the bytes' header order is not deterministic)
        return [(r.phase, r.return_) for r in rec.episodes], [
            (e[0], e[1], decode_checkpoint(e[2]).meta.sha256) for e in rec.evaluations]

    first, evaluations = returns(0)
    again, evaluations_again = returns(0)
    assert len(first) > 10 and first == again and evaluations == evaluations_again
    assert returns(1)[0] != first
    assert returns(0, 'reinforce') == returns(0, 'reinforce')


def test_reinforce_learns_after_training_episodes_only():
    cfg = TrainerConfig(algo='reinforce', reinforce_hidden=(8,), train_episodes=3,
                        eval_episodes=2, total_steps=300, **MECHANICS)
    loop, rec = make(cfg)
    loop.run()
    trained = sum(r.phase == 'train' for r in rec.episodes)
    assert loop.learner.n_updates == trained and loop.updates == 0 and loop.buffer is None
    assert sum(r.phase == 'eval' for r in rec.episodes) == 2 * len(rec.evaluations) > 0


def test_rolling_evaluation_uses_the_last_training_returns():
    loop, rec = make(small(rolling=True, train_episodes=3, eval_episodes=2, total_steps=30))
    loop.run()
    assert all(r.phase == 'train' for r in rec.episodes) and len(rec.episodes) == 6
    rets = [r.return_ for r in rec.episodes]
    assert [(e[0], e[1]) for e in rec.evaluations] == [(0, rets[1:3]), (1, rets[4:6])]
    assert loop.updates == 20


@pytest.mark.parametrize('algo', ['td3', 'reinforce'])
def test_rolling_without_a_revert_trains_exactly_as_the_baseline(algo):
    # Rolling evaluation takes no step of its own: until a revert, the supervised run is the
    # baseline, episode for episode and bit for bit (seen at 50k steps too: (c)'s Reacher DDPG
    # seed 0, rolling and baseline, the same mean lifetime return to the last digit).
    extra = dict(reinforce_hidden=(8,)) if algo == 'reinforce' else {}
    runs = {}
    for name, changes in {'baseline': dict(ctrlz=False), 'rolling': dict(rolling=True)}.items():
        loop, rec = make(small(algo=algo, total_steps=80, **extra, **changes))
        loop.run()
        runs[name] = ([(r.phase, r.return_, r.length, r.env_step) for r in rec.episodes],
                      agent_state(loop), len(rec.evaluations))
    (base_eps, base_state, base_evals), (roll_eps, roll_state, roll_evals) = runs.values()
    assert base_evals == 0 and roll_evals > 0
    assert roll_eps == base_eps
    assert base_state.keys() == roll_state.keys()
    assert all(np.array_equal(base_state[k], roll_state[k]) for k in base_state)


def test_rolling_window_restarts_after_a_revert():
    # A revert mid-block: the next rolling sample must hold only the restored policy's returns.
    loop, rec = make(small(rolling=True, train_episodes=3, eval_episodes=2, total_steps=40))
    while len(rec.episodes) < 4:
        loop.step()
    assert [e[0] for e in rec.evaluations] == [0]
    assert loop.request_revert(0)[0]
    loop.run()
    rets = [r.return_ for r in rec.episodes]
    assert rec.episodes[4].reverted
    assert [(e[0], e[1]) for e in rec.evaluations] == [(0, rets[1:3]), (1, rets[5:7])]


def test_perturbed_run_uses_the_perturbed_config():
    loop, rec = make(small(perturb_seed=3, total_steps=15))
    assert loop.config == perturb(small(total_steps=15), 3)
    assert loop.base_config == small(perturb_seed=3, total_steps=15).resolved()
    assert loop.learner.agent.config.batch_size == loop.config.batch_size
    loop.run()
    extra = decode_checkpoint(rec.evaluations[0][2]).meta.extra
    assert extra['perturb_seed'] == '3' and set(json.loads(extra['perturb_factors'])) >= {'lr'}


def test_output_dir_gets_episode_csv_and_config(tmp_path):
    loop, rec = make(small(output_dir=str(tmp_path / 'run'), total_steps=15))
    loop.subscribe(RunFiles(loop.config.output_dir))
    loop.run()
    lines = (tmp_path / 'run' / 'episodes.csv').read_text().splitlines()
    assert lines[0] == 'env_step,episode,phase,return,length,checkpoint,reverted'
    assert len(lines) == 4 and lines[3].startswith('15,2,eval,')
    assert json.loads((tmp_path / 'run' / 'config.json').read_text())['run_id'] == 'test'
    # The rows read back are the records the listeners heard.
    assert [parse_row(line.split(',')) for line in lines[1:]] == rec.episodes


def test_a_second_run_into_the_same_output_dir_sets_the_first_ones_files_aside(tmp_path):
    out = tmp_path / 'run'
    said = []
    first, _ = make(small(output_dir=str(out), total_steps=15))
    first.subscribe(RunFiles(str(out), said.append))
    first.run()
    kept = {name: (out / name).read_bytes() for name in ('episodes.csv', 'config.json')}
    assert not said  # nothing there to set aside
    rows = []
    for n in (1, 2):
        loop, rec = make(small(output_dir=str(out), total_steps=5))
        loop.subscribe(RunFiles(str(out), said.append))
        loop.run()
        assert said[-1] == (f"{out} held an earlier run's files: kept as config.{n}.json (was "
                            f'config.json), episodes.{n}.csv (was episodes.csv)')
        rows.append(1 + len(rec.episodes))
    # The first run's rows are whole in .1, the second's in .2, the third's in the plain names.
    assert (out / 'episodes.1.csv').read_bytes() == kept['episodes.csv']
    assert (out / 'config.1.json').read_bytes() == kept['config.json']
    assert len((out / 'episodes.2.csv').read_text().splitlines()) == rows[0]
    assert len((out / 'episodes.csv').read_text().splitlines()) == rows[1]


def test_set_aside_takes_a_number_free_for_both_files(tmp_path):
    (tmp_path / 'episodes.csv').write_text('new')
    (tmp_path / 'config.1.json').write_text('older')  # only one of the pair: 1 is taken
    assert set_aside(str(tmp_path)) == [(str(tmp_path / 'episodes.csv'),
                                         str(tmp_path / 'episodes.2.csv'))]
    assert (tmp_path / 'episodes.2.csv').read_text() == 'new'
    assert set_aside(str(tmp_path)) == []


def test_episode_csv_flushes_each_row(tmp_path):
    path = tmp_path / 'sub' / 'e.csv'
    with EpisodeCSV(str(path)) as out:
        out.write(EpisodeRecord(5, 0, 'train', -1.5, 5, -1, False))
        assert path.read_text().splitlines()[1] == '5,0,train,-1.5,5,-1,0'
        out.write(EpisodeRecord(10, 1, 'eval', 2.0, 5, 0, True))
        assert path.read_text().splitlines()[2] == '10,1,eval,2.0,5,0,1'


def test_malformed_rows_parse_as_none():
    assert parse_row(['5', '0', 'train', '-1.5', '5', '-1', '0']) == EpisodeRecord(
        5, 0, 'train', -1.5, 5, -1, False)
    for row in (['5', '0', 'train', '-1.5', '5', '-1'], ['5', '0', 'test', '1', '5', '-1', '0'],
                ['5', '0', 'eval', 'x', '5', '-1', '0'], ['5', '0', 'eval', '1', '5', '-1', '']):
        assert parse_row(row) is None


def test_events_come_in_protocol_order():
    # Blocks of 2 training + 1 evaluation episode; a revert to checkpoint 0 requested when
    # checkpoint 1's evaluation is reported, with the restored checkpoint re-evaluated.
    loop, rec = make(small(total_steps=40, reevaluate_reverts=True))
    loop.subscribe(lambda e: isinstance(e, EvaluationDone) and e.checkpoint_id == 1
                   and loop.request_revert(0))
    loop.run()
    kinds = [type(e).__name__ for e in rec.events]
    assert kinds == ['RunStarted', 'EpisodeRecord', 'EpisodeRecord', 'CheckpointFrozen',
                     'EpisodeRecord', 'EvaluationDone',
                     'EpisodeRecord', 'EpisodeRecord', 'CheckpointFrozen',
                     'EpisodeRecord', 'EvaluationDone', 'RevertApplied',
                     'EpisodeRecord', 'ReevaluationDone', 'EpisodeRecord', 'RunFinished']
    frozen = [e for e in rec.events if isinstance(e, CheckpointFrozen)]
    assert [(e.checkpoint_id, e.env_step) for e in frozen] == [(0, 10), (1, 25)]
    revert = next(e for e in rec.events if isinstance(e, RevertApplied))
    after = rec.episodes[revert.episode]
    assert (revert.checkpoint_id, revert.env_step) == (0, 30) and after.reverted
    assert revert.sha256 == decode_checkpoint(rec.evaluations[0][2]).meta.sha256
    assert rec.events[-1] == RunFinished(40, 8, 1, loop.updates)
    assert isinstance(rec.events[0], RunStarted) and rec.events[0].config == loop.config


#: episodes.csv and config.json of two runs written by the loop before it emitted events
#: (TD3 and REINFORCE on InvertedPendulum-v5, whose returns are episode lengths: integers,
#: the same on any CPU as long as the episodes are), each with a revert and a re-evaluation.
REFERENCE = Path(__file__).resolve().parents[1] / 'data' / 'reference_run'


@pytest.mark.parametrize('algo', ['td3', 'reinforce'])
def test_run_files_are_the_bytes_written_before_the_loop_emitted_events(tmp_path, monkeypatch,
                                                                         algo):
    monkeypatch.chdir(tmp_path)  # output_dir is relative, as when the reference was written
    out = tmp_path / algo
    config = TrainerConfig(
        env='InvertedPendulum-v5', algo=algo, seed=3, hidden=(16, 16), reinforce_hidden=(8,),
        batch_size=16, start_steps=100, train_episodes=3, eval_episodes=2, total_steps=1500,
        buffer_size=2000, run_id=f'ref-{algo}', reevaluate_reverts=True, output_dir=algo,
        **({'lr': 0.01} if algo == 'reinforce' else {}))
    loop = TrainingLoop(config, [RunFiles(config.output_dir)])
    loop.subscribe(lambda e: isinstance(e, EvaluationDone) and e.checkpoint_id == 2
                   and loop.request_revert(0))
    loop.run()
    loop.close()
    assert loop.reverts == 1
    for name in ('episodes.csv', 'config.json'):
        assert (out / name).read_bytes() == (REFERENCE / algo / name).read_bytes(), name


@pytest.mark.skipif(torch.cuda.is_available(), reason='CUDA is available here')
def test_unavailable_cuda_is_a_clear_error():
    with pytest.raises(ValueError, match='CUDA is not available'):
        TrainingLoop(small(device='cuda'))


def test_rate_meter_measures_steps_since_its_last_sample():
    now = [10.0]
    meter = RateMeter(clock=lambda: now[0])
    now[0] = 12.0
    assert meter.sample(100) == 50.0        # since it was made
    meter(RunStarted('r', small(), small(), -1))
    now[0] = 13.0
    assert meter.sample(30) == 30.0         # since the run started
    now[0] = 15.0
    assert meter.sample(130) == 50.0        # since the previous sample
    assert meter.sample(130) == 0.0         # no time passed
    loop, _ = make(small(total_steps=20))
    loop.subscribe(RateMeter())
    loop.run()
    assert loop.done and loop.env_step == 20 and math.isfinite(loop.last_return)


# --- the evidence issue's protocol: Algorithm 1's evaluation, no warm-up checkpoints,
# --- REINFORCE learning from evaluation episodes, re-evaluation of revert targets

def test_defaults_are_the_papers_evaluation_and_the_guards():
    c = TrainerConfig()
    assert (c.eval_actions, c.learn_from_eval, c.warmup_checkpoints, c.reevaluate_reverts,
            c.noise_scale) == ('explore', True, False, False, 'absolute')


def test_evaluation_explores_as_algorithm_1_and_keeps_its_transitions():
    loop, rec = make(small(total_steps=15, eval_actions='explore'))
    loop.run()
    assert [r.phase for r in rec.episodes] == ['train', 'train', 'eval']
    with torch.no_grad():
        greedy = loop.learner.agent.actor(torch.as_tensor(loop.buffer.obs[10:15])).numpy()
    # the evaluation's actions are the frozen actor's plus Gaussian noise, and are kept
    noise = loop.buffer.actions[10:15] - greedy
    assert loop.buffer.size == 15 and np.all(np.abs(noise) > 1e-6)
    assert np.all(np.abs(noise) < 0.1 * 6)  # absolute std 0.1, within 6 sigma


def test_no_checkpoint_before_the_first_gradient_step():
    # start_steps=10 = the first block of 2 episodes: nothing is learned by its end
    loop, rec = make(small(total_steps=40, warmup_checkpoints=False))
    loop.run()
    assert [r.phase for r in rec.episodes] == ['train'] * 4 + ['eval'] + ['train'] * 2 + ['eval']
    assert [(e[0], e[3]) for e in rec.evaluations] == [(0, 25), (1, 40)]
    assert decode_checkpoint(rec.evaluations[0][2]).tensors['td3/n_updates'][0] > 0
    loop, rec = make(small(total_steps=40, warmup_checkpoints=True))
    loop.run()
    assert [e[3] for e in rec.evaluations] == [15, 30]  # the first one frozen at step 10
    assert decode_checkpoint(rec.evaluations[0][2]).tensors['td3/n_updates'][0] == 0


def test_reinforce_learns_from_sampled_evaluation_episodes():
    base = dict(MECHANICS, algo='reinforce', reinforce_hidden=(8,), train_episodes=3,
                eval_episodes=2, total_steps=300, eval_actions='explore')
    loop, rec = make(TrainerConfig(**dict(base, learn_from_eval=True)))
    loop.run()
    counted = sum(r.phase == 'train' for r in rec.episodes) + 2 * len(rec.evaluations)
    assert len(rec.evaluations) > 0 and loop.learner.n_updates == counted
    # the checkpoint is the policy before those steps: they come after the phase
    first = decode_checkpoint(rec.evaluations[0][2]).tensors['reinforce/n_updates'][0]
    assert first == 3
    # noise-free evaluation episodes are not samples of the policy: never learned from
    loop, rec = make(TrainerConfig(**dict(base, learn_from_eval=True,
                                          eval_actions='deterministic')))
    loop.run()
    assert loop.learner.n_updates == sum(r.phase == 'train' for r in rec.episodes)


def test_a_revert_re_evaluates_the_restored_checkpoint():
    loop, rec = make(small(total_steps=200, reevaluate_reverts=True, eval_episodes=2))
    step_until(loop, lambda: len(rec.evaluations) == 1)   # checkpoint 0 at step 20
    assert loop.request_revert(0)[0]
    step_until(loop, lambda: loop.reverts == 1)
    saved = decode_checkpoint(rec.evaluations[0][2]).tensors
    assert loop.phase == 'eval' and equal_states(agent_state(loop), saved)
    step_until(loop, lambda: len(rec.reevaluations) == 1)
    checkpoint_id, returns, n, env_step = rec.reevaluations[0]
    assert (checkpoint_id, n, len(returns)) == (0, 1, 2)
    reeval = [r for r in rec.episodes if r.env_step > 20][:2]
    assert [(r.phase, r.checkpoint) for r in reeval] == [('eval', 0), ('eval', 0)]
    assert [r.return_ for r in reeval] == returns and reeval[0].reverted
    assert equal_states(agent_state(loop), saved)  # no updates while re-evaluating
    assert loop.phase == 'train' and loop.next_checkpoint_id == 1  # no new checkpoint id
    # asked again with nothing newer kept: already restored, nothing happens (idempotent)
    assert loop.request_revert(0) == (True, 'checkpoint 0 is already restored')
    # after the next checkpoint, a second revert to it is its second re-evaluation
    step_until(loop, lambda: len(rec.evaluations) == 2)
    assert loop.request_revert(0)[0]
    step_until(loop, lambda: len(rec.reevaluations) == 2)
    assert rec.reevaluations[1][:1] == (0,) and rec.reevaluations[1][2] == 2
    loop, rec = make(small(total_steps=200, reevaluate_reverts=False, eval_episodes=2))
    step_until(loop, lambda: len(rec.evaluations) == 1)
    loop.request_revert(0)
    step_until(loop, lambda: loop.reverts == 1)
    assert loop.phase == 'train'
    loop.run()
    assert rec.reevaluations == []


@pytest.mark.parametrize('algo', ['td3', 'reinforce'])
def test_revert_lr_factor_backs_the_learning_rate_off_after_each_revert(algo):
    loop, rec = make(small(total_steps=200, algo=algo, revert_lr_factor=0.5))
    optimizers = ([loop.learner.agent.actor_optimizer, loop.learner.agent.critic_optimizer]
                  if algo == 'td3' else [loop.learner.optimizer])

    def lrs():
        return {group['lr'] for opt in optimizers for group in opt.param_groups}

    base = loop.config.lr
    for k in (1, 2):
        # a checkpoint newer than the one restored, so the request is a new revert
        step_until(loop, lambda: len(rec.evaluations) == k)
        assert lrs() == {base * 0.5 ** (k - 1)}
        assert loop.request_revert(0)[0]
        step_until(loop, lambda: loop.reverts == k)  # the loop checks the restore is bitwise
        assert lrs() == {base * 0.5 ** k}


def test_revert_lr_factor_is_checked():
    with pytest.raises(ValueError, match='revert_lr_factor'):
        TrainerConfig(revert_lr_factor=0.0).resolved().validate()
    with pytest.raises(ValueError, match='revert_lr_factor'):
        TrainerConfig(revert_lr_factor=1.5).resolved().validate()
