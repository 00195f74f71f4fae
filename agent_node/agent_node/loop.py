"""The trainer's protocol driver: the Ctrl-Z schedule around a learner, without ROS.

:class:`TrainingLoop` owns the Gymnasium environment, the learner (and through it the replay
buffer) and every random stream. The node drives it one environment step at a time
(:meth:`TrainingLoop.step`), from a thread or a timer, and hears of it through its listeners:
every episode, frozen checkpoint, evaluation, re-evaluation and revert is an event
(:mod:`agent_node.events`) handed to each listener in turn. The loop writes no file and keeps
no clock: :mod:`agent_node.run_files` has the listeners that do.

**Schedule.** With ``ctrlz`` (the paper's protocol): N = ``train_episodes`` training episodes
(exploration noise; during the first ``start_steps`` environment steps, uniformly random
actions for TD3/DDPG), then M = ``eval_episodes`` evaluation episodes of the policy frozen at
the end of the N-th, with no updates; then again. Evaluation acts as Algorithm 1 says ("Evaluate
pi by repeating steps 6-7 for M episodes", step 6 being "select action with exploration
noise"): TD3/DDPG add exploration noise, REINFORCE samples (``eval_actions='explore'``);
``'deterministic'`` plays the actor without noise or the mean action. The frozen policy gets
the next checkpoint id (0, 1, 2, ...) when its evaluation begins; when the M-th evaluation
episode ends its checkpoint is encoded, kept locally and reported (``EvaluationDone``), and the
learner hears of the phase's end (:meth:`Learner.end_evaluation`: REINFORCE learns from the
sampled episodes there). Unless ``warmup_checkpoints``, a block of N training episodes that
ends before the learner's first gradient step (the TD3/DDPG random warm-up) freezes nothing:
a policy that has not learned is no revert target. Without ``ctrlz`` (the unaugmented baseline)
there are training episodes only: no evaluations, no checkpoints. With ``rolling`` there are
no evaluation episodes either: every N training episodes the current state is checkpointed
with the returns of the last M training episodes as its evaluation sample.

**One update per environment step.** Every environment step numbered past ``start_steps``,
training or evaluation, owes one gradient step. Evaluation steps make none ("no updates while
evaluating"); each training step makes two while more than one is owed, else one (the paper:
"the networks are trained twice as often for every timestep spent in evaluation"). So after an
evaluation phase of E steps, the next E training steps make 2 E updates, and at every moment
``updates + owed_updates == max(0, env_step - start_steps)``. Evaluation transitions go into the
replay buffer ("in order to not waste experience"). REINFORCE owes no per-step updates (its
``updates`` stay 0): it makes one gradient step after each training episode.

**Budget.** ``total_steps`` counts every environment step, evaluation included. When it is
reached the episode in progress is cut: it is not reported (a partial return would bias the
curve), an evaluation phase in progress publishes no checkpoint, and the updates still owed
are not made.

**Reverts.** :meth:`TrainingLoop.request_revert` (thread-safe) checks the id (and the content
sha256 when given) against the local checkpoints and schedules the restore; a later request
replaces a pending one. The restore is applied at the first episode boundary that is followed
by a training episode, never mid-episode: a request arriving during an evaluation phase waits
for the phase to end (its evaluation, of the policy before the revert, is published, nothing is
discarded). It loads networks, targets, optimizer state and the update counter bitwise and
keeps the replay buffer; the random streams go on. The policy then derives from that
checkpoint (:attr:`TrainingLoop.checkpoint_id`), the loop reports ``RevertApplied``, and the
next episode's record carries ``reverted``. The block of N training episodes is not restarted
by a revert. With ``reevaluate_reverts`` (the winner's-curse guard) the restored policy is
first evaluated again, M episodes like any evaluation, and the returns are reported as its
n-th re-evaluation (``ReevaluationDone``); the supervisor pools them into its record, so that
a checkpoint that won by a lucky evaluation is not reverted to again and again on that luck.

**Reproducibility.** Same seed and config, same episodes: the environment is reset with the
seed on its first reset, its action space (the warm-up actions) is seeded, and the learner's
streams are spawned from the seed (see :func:`agent_node.learner.make_learner`).
"""

import json
import math
import secrets
from collections import deque
from typing import Dict, Iterable, List, Optional, Tuple, Union

import gymnasium as gym
import numpy as np

from ctrlz_msgs_py.codec import (
    CheckpointMeta, content_sha256, decode_checkpoint, decode_checkpoint_meta,
    encode_checkpoint,
)

from ctrlz_msgs_py.retention import RevertTargets

from .checkpointing import LocalCheckpoint, Tensors
from .config import TrainerConfig
from .events import (
    CheckpointFrozen, EpisodeRecord, EVAL, EvaluationDone, Event, Listener, ReevaluationDone,
    RevertApplied, RunFinished, RunStarted, TRAIN,
)
from .learner import make_learner
from .networks import resolve_device
from .perturb import RunSettings


class TrainingLoop:
    """
    :param settings: The run's settings, perturbed config included, built before the loop
        (:meth:`RunSettings.settle`); a plain config is settled here, as a convenience.
        :attr:`config` is the config in force, :attr:`base_config` the one given.
    :param listeners: Called with every event (:mod:`agent_node.events`), in this order;
        more with :meth:`subscribe`. An exception from a listener propagates out of
        :meth:`step`.
    :raises ValueError: On an invalid config or an unavailable device.
    """

    def __init__(self, settings: Union[RunSettings, TrainerConfig],
                 listeners: Iterable[Listener] = ()):
        if isinstance(settings, TrainerConfig):
            settings = RunSettings.settle(settings)
        self.base_config = settings.base
        self.config = settings.config
        self.perturb_seed = settings.perturb_seed
        self.perturb_factors: Dict[str, float] = dict(settings.factors)
        cfg = self.config
        self.run_id = cfg.run_id or f'{cfg.algo}-{cfg.env}-s{cfg.seed}-{secrets.token_hex(4)}'
        self._listeners: List[Listener] = list(listeners)

        self.device = resolve_device(cfg.device)
        self.env = gym.make(cfg.env)
        self.env.action_space.seed(cfg.seed)
        self._low, self._high = self.env.action_space.low, self.env.action_space.high
        self.learner = make_learner(cfg, self.env.observation_space, self.env.action_space,
                                    self.device)
        #: The replay buffer (None for REINFORCE); kept across reverts.
        self.buffer = getattr(self.learner, 'buffer', None)
        #: The local checkpoints and the scheduled revert (thread-safe, shared rules with
        #: every trainer: :class:`ctrlz_msgs_py.retention.RevertTargets`).
        self.checkpoints = RevertTargets(cfg.max_local_checkpoints)

        self.env_step = 0          #: environment steps so far, evaluation included
        self.episode = 0           #: finished (reported) episodes
        self.updates = 0           #: update steps made under the one-per-step accounting
        self.owed_updates = 0      #: update steps owed for steps already taken
        self.reverts = 0           #: reverts applied
        self.checkpoint_id = -1    #: the checkpoint the current policy derives from
        self.next_checkpoint_id = 0
        self.phase = TRAIN         #: the phase of the episode in progress (or next)
        self.last_return = math.nan
        self.last_metrics: Dict = {}
        self.started = False       #: the first step was taken (RunStarted reported)
        self.done = False

        self._train_in_block = 0
        self._recent_train_returns = deque(maxlen=cfg.eval_episodes)
        self._eval_returns: List[float] = []
        self._frozen: Optional[Tensors] = None
        self._frozen_id = -1
        #: The evaluation in progress is a re-evaluation of a restored checkpoint.
        self._reevaluating = False
        self._reevaluations: Dict[int, int] = {}  #: re-evaluations made, by checkpoint id
        self._explore_eval = cfg.eval_actions == 'explore'
        self._reverted_before = False
        #: After a resume, no updates until the (empty) replay buffer refills past this step.
        self._refill_until = 0
        self._stop_requested = False
        self._obs = None
        self._first_reset = True
        self._ep_return = 0.0
        self._ep_length = 0

    def subscribe(self, listener: Listener) -> None:
        """Add a listener; it hears the events from now on (subscribe before the first step
        to hear ``RunStarted``)."""
        self._listeners.append(listener)

    def _emit(self, event: Event) -> None:
        for listener in self._listeners:
            listener(event)

    # --- driving -------------------------------------------------------------------------

    def step(self) -> bool:
        """
        Advance one environment step (and the updates, episode ends and evaluations it brings).

        :return: False once training is done (budget reached or :meth:`stop` called).
        """
        if self.done:
            return False
        if not self.started:
            self.started = True
            self._emit(RunStarted(self.run_id, self.config, self.base_config, self.perturb_seed,
                                  dict(self.perturb_factors)))
        if self._stop_requested or self.env_step >= self.config.total_steps:
            self._finish()
            return False
        if self._obs is None:
            self._begin_episode()

        training = self.phase == TRAIN
        if training and self.env_step < self.learner.start_steps:
            action = self.env.action_space.sample()
        else:
            action = self.learner.act(self._obs, explore=training or self._explore_eval)
        next_obs, reward, terminated, truncated, _ = self.env.step(
            np.clip(action, self._low, self._high))
        self.env_step += 1
        self.learner.observe(self._obs, action, reward, next_obs, terminated, truncated)
        self._ep_return += float(reward)
        self._ep_length += 1

        # One update per environment step overall; evaluation steps are made up later, two
        # updates per training step while more than one is owed.
        if self.learner.learns_per_step and self.env_step > self.learner.start_steps:
            self.owed_updates += 1
        if training and self.owed_updates > 0 and self.env_step > self._refill_until:
            n = min(2, self.owed_updates)
            self.last_metrics = self.learner.update(n) or self.last_metrics
            self.updates += n
            self.owed_updates -= n

        self._obs = next_obs
        if terminated or truncated:
            self._end_episode()
        if self.env_step >= self.config.total_steps:
            self._finish()
        return not self.done

    def run(self) -> None:
        """Step until done."""
        while self.step():
            pass

    def stop(self) -> None:
        """Ask the loop to finish at its next step (thread-safe); the episode in progress is cut."""
        self._stop_requested = True

    def close(self) -> None:
        """Finish and release the environment."""
        self._finish()
        self.env.close()

    # --- reverts -------------------------------------------------------------------------

    def request_revert(self, checkpoint_id: int, sha256: str = '',
                       trigger_id: int = -1) -> Tuple[bool, str]:
        """
        Schedule a revert to a local checkpoint (thread-safe, never blocks on training).

        :param checkpoint_id: The checkpoint to restore.
        :param sha256: Its content hash (``CheckpointMeta.sha256``), checked when not empty.
        :param trigger_id: The checkpoint whose evaluation led to the request (-1: manual); a
            repeat of an accepted trigger changes nothing (see ``RevertTargets.request``).
        :return: ``(accepted, reason)``; accepted means scheduled for the next episode
            boundary followed by a training episode, not yet applied.
        """
        return self.checkpoints.request(checkpoint_id, sha256, trigger_id=trigger_id)

    @property
    def reverts_accepted(self) -> int:
        """Distinct revert requests accepted (repeats not counted)."""
        return self.checkpoints.accepted

    @property
    def pending_revert(self) -> Optional[int]:
        """The id of the revert scheduled and not yet applied, if any."""
        return self.checkpoints.pending

    def resume(self, blob: bytes, run_id: str, next_checkpoint_id: int) -> str:
        """
        Continue from a checkpoint the supervisor kept (before the first step): the learning
        state is restored bitwise, the run id, environment steps and update count continue from
        the checkpoint, and ids from ``next_checkpoint_id``. The replay buffer is not in a
        checkpoint: it refills for ``batch_size`` steps before updates resume (the updates owed
        meanwhile are made up as after an evaluation). Steps made after the checkpoint and before
        the restart are not counted.

        :return: The restored state's sha256 (equal to the checkpoint's).
        :raises RuntimeError: If the restore is not exact.
        """
        checkpoint = decode_checkpoint(blob)
        meta = checkpoint.meta
        self.learner.load_state_tensors(checkpoint.tensors)
        restored = content_sha256(self.learner.state_tensors())
        if restored != meta.sha256:
            raise RuntimeError(f'resume from checkpoint {meta.checkpoint_id} is not exact: '
                               f'sha256 {restored[:12]}... != {meta.sha256[:12]}...')
        self.run_id = run_id or meta.run_id
        self.env_step = meta.env_step
        updates = meta.extra.get('updates', '0')
        self.updates = int(updates) if updates.isdigit() and len(updates) < 19 else 0
        if self.learner.learns_per_step:
            self.owed_updates = max(0, max(0, self.env_step - self.learner.start_steps)
                                    - self.updates)
            if self.buffer is not None:
                self._refill_until = self.env_step + self.config.batch_size
        self.checkpoint_id = meta.checkpoint_id
        self.next_checkpoint_id = max(next_checkpoint_id, meta.checkpoint_id + 1)
        self.checkpoints.restored(meta.checkpoint_id)
        return restored

    def _apply_pending_revert(self) -> None:
        # Only between episodes (callers), and only before a training episode.
        if self.phase != TRAIN or self.checkpoints.pending is None:
            return
        taken = self.checkpoints.take()
        if taken is None:
            return
        entry = taken[0]
        self.learner.load_state_tensors(decode_checkpoint(entry.blob).tensors)
        # Check the restore is bitwise: the learner's state must hash to the checkpoint's.
        restored = content_sha256(self.learner.state_tensors())
        if restored != entry.sha256:
            raise RuntimeError(f'restore of checkpoint {entry.checkpoint_id} is not exact: '
                               f'sha256 {restored[:12]}... != {entry.sha256[:12]}...')
        self.checkpoints.restored(entry.checkpoint_id)
        self.checkpoint_id = entry.checkpoint_id
        if self.config.rolling:
            # The rolling sample must come from the restored policy's window only.
            self._recent_train_returns.clear()
            self._train_in_block = 0
        self.reverts += 1
        if self.config.revert_lr_factor != 1.0:
            # After the bitwise check: the restored state is the checkpoint's, then the backoff.
            self.learner.set_lr(self.config.lr * self.config.revert_lr_factor ** self.reverts)
        self._reverted_before = True
        self._emit(RevertApplied(entry.checkpoint_id, restored, self.episode, self.env_step))
        if self.config.reevaluate_reverts and self.config.ctrlz and not self.config.rolling:
            self._frozen_id = entry.checkpoint_id
            self._reevaluating = True
            self.phase = EVAL

    # --- episodes and evaluations --------------------------------------------------------

    def _begin_episode(self) -> None:
        self._apply_pending_revert()
        if self._first_reset:
            obs, _ = self.env.reset(seed=self.config.seed)
            self._first_reset = False
        else:
            obs, _ = self.env.reset()
        self._obs = obs
        self._ep_return = 0.0
        self._ep_length = 0

    def _end_episode(self) -> None:
        phase = self.phase
        record = EpisodeRecord(
            env_step=self.env_step, episode=self.episode, phase=phase, return_=self._ep_return,
            length=self._ep_length,
            checkpoint=self._frozen_id if phase == EVAL else self.checkpoint_id,
            reverted=self._reverted_before)
        self.episode += 1
        self.last_return = self._ep_return
        self._reverted_before = False
        self._obs = None
        metrics = self.learner.end_episode(train=phase == TRAIN)
        if metrics:
            self.last_metrics = metrics
        self._emit(record)

        cfg = self.config
        if phase == TRAIN:
            self._recent_train_returns.append(record.return_)
            self._train_in_block += 1
            if cfg.ctrlz and self._train_in_block == cfg.train_episodes:
                self._train_in_block = 0
                # Before the first gradient step nothing has been learned: no checkpoint.
                if cfg.warmup_checkpoints or self.learner.n_updates > 0:
                    self._freeze()
                    if cfg.rolling:
                        self._publish(list(self._recent_train_returns))
                    else:
                        self.phase = EVAL
        else:
            self._eval_returns.append(record.return_)
            if len(self._eval_returns) == cfg.eval_episodes:
                returns, self._eval_returns = self._eval_returns, []
                if self._reevaluating:
                    self._publish_reevaluation(returns)
                else:
                    self._publish(returns)
                metrics = self.learner.end_evaluation()
                if metrics:
                    self.last_metrics = metrics
                self.phase = TRAIN
        self._apply_pending_revert()

    def _freeze(self) -> None:
        """Take the policy to evaluate: its learning state and the next id."""
        self._frozen = self.learner.state_tensors()
        self._frozen_id = self.next_checkpoint_id
        self.next_checkpoint_id += 1
        self._emit(CheckpointFrozen(self._frozen_id, self.env_step, self.learner.n_updates))

    def _publish(self, returns: List[float]) -> None:
        """Encode the frozen checkpoint with its evaluation, keep it, and report it."""
        checkpoint_id, returns = self._frozen_id, [float(r) for r in returns]
        mean_return = float(np.mean(returns))
        meta = CheckpointMeta(
            checkpoint_id=checkpoint_id, run_id=self.run_id, env_step=self.env_step,
            algorithm=self.learner.algorithm,
            extra={
                'config': self.config.to_json(),
                'perturb_seed': str(self.perturb_seed),
                'perturb_factors': json.dumps(self.perturb_factors, sort_keys=True),
                'eval_returns': json.dumps(returns),
                'mean_return': repr(mean_return),
                'derived_from': str(self.checkpoint_id),
                'updates': str(self.updates),
                'manual_reverts': str(self.checkpoints.manual_reverts),
            })
        blob = encode_checkpoint(self._frozen, meta)
        entry = LocalCheckpoint(checkpoint_id, blob, decode_checkpoint_meta(blob).sha256,
                                mean_return, self.env_step)
        self.checkpoints.add(entry)
        self._frozen = None
        self.checkpoint_id = checkpoint_id
        self._emit(EvaluationDone(checkpoint_id, tuple(returns), blob, self.env_step))

    def _publish_reevaluation(self, returns: List[float]) -> None:
        """Report the returns of a restored checkpoint's re-evaluation."""
        checkpoint_id, returns = self._frozen_id, [float(r) for r in returns]
        self._reevaluating = False
        n = self._reevaluations[checkpoint_id] = self._reevaluations.get(checkpoint_id, 0) + 1
        self._emit(ReevaluationDone(checkpoint_id, tuple(returns), n, self.env_step))

    def _finish(self) -> None:
        if self.done:
            return
        self.done = True
        self.checkpoints.close()
        if self.started:
            self._emit(RunFinished(self.env_step, self.episode, self.reverts, self.updates))
