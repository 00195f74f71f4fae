"""Ctrl-Z for any Stable-Baselines3 algorithm: :class:`CtrlZCallback`.

::

    link = TrainerLink('/robot1', algorithm='sb3-td3')
    model = TD3('MlpPolicy', env, ...)
    model.learn(100_000, callback=CtrlZCallback(link, gym.make(env_id)))

Every N training episodes (counted on the training env's episode ends; none before the first
gradient step, unless ``warmup_checkpoints``) the callback evaluates the current policy for M
episodes, as the paper's Algorithm 1 does, with the training action
selection: ``predict(deterministic=False)`` (a sample for SAC/PPO/A2C) plus the model's
``action_noise`` where it has one (TD3/DDPG), in the policy's scaled action space as SB3 does.
It evaluates on a **separate evaluation env**, not on the training env between episodes:
SB3 keeps the training env's last observation and episode counters inside the algorithm, and
stepping that env behind its back would corrupt them. For off-policy algorithms the
evaluation transitions go into the replay buffer (step 7 of Algorithm 1; SB3's one update per
training step is kept, so unlike our trainer the evaluation steps are not made up by extra
updates). Then it publishes the evaluation and a checkpoint through the
:class:`~ctrlz_msgs_py.client.TrainerLink`: the policy's state dict (actor, critics and their
targets), every optimizer's state, SAC's entropy coefficient and the update counter, as
safetensors.

On a revert it restores all of that in place at the next rollout boundary that follows an
episode end (for off-policy algorithms with ``train_freq=1`` that is right after the episode),
verifies the restore bitwise, and keeps the replay buffer, as in the paper.

On-policy algorithms (PPO, A2C) update once per rollout, so two things differ. Their
evaluation, due after N episodes, is made at the start of the next rollout, right after SB3's
update: each checkpoint holds weights no earlier one had (an evaluation in mid-rollout would
judge the same weights again and again, and the supervisor would compare a policy with
itself). A revert is restored at the start of a rollout too, after the update and after SB3 has
reset the rollout buffer: the rollout collected by the reverted-away policy only ever trained
that policy, which the restore overwrites, and the restored policy's first update trains on
samples of its own (restored at the rollout's end, SB3's next update would train it on the old
policy's rollout). The episode in progress goes on under the restored policy.

Whatever the algorithm, an evaluation of weights that have not changed since the last
checkpoint (published or restored) is skipped, and said (``skipped_evaluations``).

Needs ``stable-baselines3`` (the optional extra ``requirements-sb3.txt``) and torch.
"""

from typing import Any, Dict, List, Optional

import numpy as np

try:
    from gymnasium import spaces
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
    import torch
except ModuleNotFoundError as _missing:
    raise ModuleNotFoundError(
        f'ctrlz_msgs_py.sb3 needs the optional Stable-Baselines3 extra, and {_missing.name!r} '
        'is not installed: run `make sb3-deps` in the ctrlz checkout (or pip install -r '
        'requirements-sb3.txt -c constraints.txt into this python)',
        name=_missing.name) from _missing

from .client import TrainerLink
from .codec import content_sha256
from .protocol import EVAL_EPISODES, TRAIN_EPISODES
from .torch_state import load_state_tensors, state_tensors

_ENT_COEF = 'sb3/log_ent_coef'
_COUNTER = 'sb3/n_updates'


def _optimizers(model) -> Dict[str, torch.optim.Optimizer]:
    """Every optimizer of an SB3 model, by a stable name."""
    found = {}
    for name, owner in (('policy_optimizer', model.policy), ('actor_optimizer',
                        getattr(model, 'actor', None)), ('critic_optimizer',
                        getattr(model, 'critic', None))):
        optimizer = getattr(owner, 'optimizer', None) if owner is not None else None
        # TD3/SAC's policy has no optimizer of its own; PPO's actor/critic attributes don't exist.
        if isinstance(optimizer, torch.optim.Optimizer) and optimizer not in found.values():
            found[name] = optimizer
    ent = getattr(model, 'ent_coef_optimizer', None)
    if isinstance(ent, torch.optim.Optimizer):
        found['ent_coef_optimizer'] = ent
    return found


def model_state_tensors(model) -> Dict[str, np.ndarray]:
    """:return: All learning state of an SB3 model as named arrays (a checkpoint's tensors)."""
    tensors = state_tensors({'policy': model.policy}, _optimizers(model),
                            {_COUNTER: int(getattr(model, '_n_updates', 0))})
    log_ent_coef = getattr(model, 'log_ent_coef', None)
    if isinstance(log_ent_coef, torch.Tensor):
        tensors[_ENT_COEF] = log_ent_coef.detach().cpu().clone().numpy()
    return tensors


def _policy_sha256(tensors: Dict[str, np.ndarray]) -> str:
    # The weights alone: an update with a zero step still moves the optimizer's moments.
    return content_sha256({k: v for k, v in tensors.items() if k.startswith('policy/')})


def load_model_state_tensors(model, tensors: Dict[str, np.ndarray]) -> None:
    """Restore :func:`model_state_tensors` into ``model`` in place, bitwise."""
    tensors = dict(tensors)
    log_ent_coef = tensors.pop(_ENT_COEF, None)
    counters = load_state_tensors(tensors, {'policy': model.policy}, _optimizers(model),
                                  (_COUNTER,))
    model._n_updates = counters[_COUNTER]
    if log_ent_coef is not None:
        with torch.no_grad():  # the optimizer holds this very tensor: copy into it
            model.log_ent_coef.copy_(torch.from_numpy(np.array(log_ent_coef)))


class CtrlZCallback(BaseCallback):
    """
    :param link: The trainer's :class:`TrainerLink`.
    :param eval_env: A separate Gymnasium env of the same task for the evaluation episodes.
    :param train_episodes: N, training episodes between evaluations (the paper: 30).
    :param eval_episodes: M, evaluation episodes (the paper: 20).
    :param store_eval_transitions: Put the evaluation transitions into an off-policy model's
        replay buffer (Algorithm 1, step 7).
    :param warmup_checkpoints: Also evaluate (and offer as revert targets) blocks that end
        before the model's first gradient step (SB3's ``learning_starts`` warm-up); off by
        default, as in our trainer: a policy that has not learned is no revert target.
    :param reevaluate_reverts: After a revert, evaluate the restored checkpoint again (M
        episodes) and publish it as its re-evaluation (the winner's-curse guard of our trainer;
        the supervisor pools the returns into that checkpoint's record).
    :param await_decision_s: After publishing an evaluation, wait up to this long for the
        supervisor's decision (and a revert's request), as our trainer's ``await_decision_s``
        (:meth:`TrainerLink.await_decision`); 0 = go straight on.
    :param seed: Seeds the evaluation env's first reset.
    :param finish_at_end: When ``learn()`` returns, say that the run is over
        (:meth:`TrainerLink.finish`), so that the supervisor shows it finished (OK) rather than
        gone (WARN), and refuse reverts from then on. False when ``learn()`` is called again to
        continue the same run: then call ``callback.link.finish(env_step)`` after the last.
    """

    def __init__(self, link: TrainerLink, eval_env, *, train_episodes: int = TRAIN_EPISODES,
                 eval_episodes: int = EVAL_EPISODES, store_eval_transitions: bool = True,
                 warmup_checkpoints: bool = False, reevaluate_reverts: bool = False,
                 await_decision_s: float = 2.0, seed: Optional[int] = None,
                 finish_at_end: bool = True, verbose: int = 0):
        super().__init__(verbose)
        if train_episodes < 1 or eval_episodes < 1:
            raise ValueError('train_episodes and eval_episodes must be >= 1')
        self.link = link
        self.eval_env = eval_env
        self.train_episodes = train_episodes
        self.eval_episodes = eval_episodes
        self.store_eval_transitions = store_eval_transitions
        self.warmup_checkpoints = warmup_checkpoints
        self.reevaluate_reverts = reevaluate_reverts
        self.await_decision_s = float(await_decision_s)
        self._seed = seed
        self.finish_at_end = finish_at_end
        self._in_block = 0
        self._episode_ended = False
        self._episode_returns: Optional[np.ndarray] = None
        #: Evaluation steps taken (not counted in SB3's num_timesteps).
        self.eval_steps = 0
        #: (checkpoint id, returns) of every evaluation published.
        self.evaluations: List[tuple] = []
        #: Evaluations due but skipped: the weights had not changed since the last checkpoint.
        self.skipped_evaluations = 0
        self._weights_sha: Optional[str] = None  # of the last checkpoint published or restored
        self._on_policy = False
        self._due = False  # on-policy: an evaluation waits for the next update

    # -- SB3 hooks ---------------------------------------------------------------------------

    def _on_training_start(self) -> None:
        self._episode_returns = np.zeros(self.training_env.num_envs)
        self._on_policy = isinstance(self.model, OnPolicyAlgorithm)

    def _on_training_end(self) -> None:
        if self.finish_at_end:
            self.link.finish(env_step=int(self.num_timesteps),
                             message=f'{type(self.model).__name__}.learn() returned at step '
                                     f'{self.num_timesteps}')

    def _on_step(self) -> bool:
        rewards, dones = self.locals['rewards'], self.locals['dones']
        self._episode_returns += rewards
        for i in np.flatnonzero(dones):
            self.link.publish_episode_return(float(self._episode_returns[i]))
            self._episode_returns[i] = 0.0
            self._episode_ended = True
            self._in_block += 1
            if self._in_block >= self.train_episodes:
                self._in_block = 0
                if self._on_policy:
                    self._due = True  # these weights were judged already, or are about to be
                elif self.warmup_checkpoints or getattr(self.model, '_n_updates', 1) > 0:
                    # A revert taken at this episode end goes first: evaluated after it, the
                    # reverted-away policy's evaluation came between the request and the
                    # restore (the kit's race: one already in flight, and this one).
                    self._restore_pending(True)
                    self._evaluate()
        return True

    def _on_rollout_start(self) -> None:
        # On-policy: SB3 has just updated (train() runs between rollouts) and reset the
        # rollout buffer. A revert still pending goes first (an evaluation of the policy it
        # replaces would be judged for nothing), then the due evaluation, then the revert it
        # may have brought (awaited): the whole rollout is collected by the policy kept.
        if not self._on_policy:
            return
        ended = self._episode_ended
        self._restore_pending(ended)
        if self._due and (self.warmup_checkpoints or self.model._n_updates > 0):
            self._due = False
            self._evaluate()
        self._restore_pending(ended)
        self._episode_ended = False

    def _on_rollout_end(self) -> None:
        # The paper: a revert is applied between episodes, so only at the end of a rollout in
        # which an episode ended (off-policy, train_freq=1: the step that ended it). On-policy
        # ones wait for the next rollout's start: restored here, the update that follows
        # would train the restored policy on the reverted-away policy's rollout.
        if self._on_policy:
            return
        ended, self._episode_ended = self._episode_ended, False
        self._restore_pending(ended)

    def _restore_pending(self, episode_ended: bool) -> None:
        if not episode_ended or self.link.pending_revert is None:
            return
        revert = self.link.take_revert()
        if revert is None:
            return
        load_model_state_tensors(self.model, revert.tensors)
        restored = model_state_tensors(self.model)
        self.link.confirm_restored(revert, restored)
        self._weights_sha = _policy_sha256(restored)
        if getattr(self.model, 'use_sde', False):  # the noise was drawn for the old policy
            self.model.policy.reset_noise(self.training_env.num_envs)
        if self.reevaluate_reverts:
            self.link.publish_reevaluation(revert.checkpoint_id, self._run_evaluation())

    # -- evaluation ----------------------------------------------------------------------------

    def _act(self, obs) -> tuple:
        """The training action selection: a policy sample plus the model's action noise."""
        action, _ = self.model.predict(obs, deterministic=False)
        policy = self.model.policy
        # Discrete actions (PPO on CartPole) have no scaled space: stored as taken.
        boxed = isinstance(policy.action_space, spaces.Box) and hasattr(policy, 'scale_action')
        scaled = policy.scale_action(action) if boxed else action
        noise = getattr(self.model, 'action_noise', None)
        if noise is not None and boxed:
            scaled = np.clip(scaled + noise(), -1, 1)
            action = policy.unscale_action(scaled)
        return action, scaled

    def _evaluate(self) -> None:
        tensors = model_state_tensors(self.model)
        weights = _policy_sha256(tensors)
        if weights == self._weights_sha:
            # The same weights again: the supervisor would compare a policy with itself, and
            # a revert to this checkpoint would change nothing.
            self.skipped_evaluations += 1
            why = (f'ctrlz: evaluation skipped: the policy weights have not changed since '
                   f'checkpoint {self.link.checkpoint_id} (step {self.num_timesteps}, '
                   f'{getattr(self.model, "_n_updates", 0)} updates)')
            self.link.node.get_logger().info(why)
            if self.verbose:
                print(why)
            return
        returns = self._run_evaluation()
        checkpoint_id = self.link.publish_evaluation(
            returns, tensors, env_step=int(self.num_timesteps),
            extra={'sb3_algorithm': type(self.model).__name__})
        self._weights_sha = weights
        self.evaluations.append((checkpoint_id, returns))
        self.link.await_decision(checkpoint_id, self.await_decision_s)
        if self.verbose:
            print(f'ctrlz: checkpoint {checkpoint_id} at step {self.num_timesteps}: evaluation '
                  f'mean {np.mean(returns):.2f} over {len(returns)} episodes')

    def _run_evaluation(self) -> List[float]:
        """:return: The returns of M evaluation episodes of the current policy."""
        buffer = getattr(self.model, 'replay_buffer', None) if self.store_eval_transitions \
            else None
        returns = []
        for episode in range(self.eval_episodes):
            seed = self._seed if (episode == 0 and not self.evaluations) else None
            obs, _ = self.eval_env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                action, scaled = self._act(obs)
                next_obs, reward, terminated, truncated, _ = self.eval_env.step(action)
                self.eval_steps += 1
                total += float(reward)
                done = terminated or truncated
                if buffer is not None:
                    buffer.add(obs[None], next_obs[None], np.asarray(scaled)[None],
                               np.array([reward]), np.array([terminated]),
                               [{'TimeLimit.truncated': truncated and not terminated}])
                obs = next_obs
            returns.append(total)
        return returns

    def state(self) -> Dict[str, Any]:
        """
        :return: Counters for progress lines and tests. ``reverts`` were applied (restored);
            ``reverts_accepted`` were decided and accepted, what the supervisor's
            ``/diagnostics`` counts: the two differ only by a revert still pending, or one a
            newer request replaced before it was taken.
        """
        return {'evaluations': len(self.evaluations), 'eval_steps': self.eval_steps,
                'reverts': self.link.reverts, 'reverts_accepted': self.link.targets.accepted,
                'revert_pending': self.link.pending_revert,
                'skipped_evaluations': self.skipped_evaluations,
                'checkpoint_id': self.link.checkpoint_id}
