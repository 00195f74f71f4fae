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
episode end (for off-policy algorithms with ``train_freq=1`` that is right after the episode;
for PPO, at the end of the rollout, where the episode in progress goes on under the restored
policy), verifies the restore bitwise, and keeps the replay buffer, as in the paper. For
on-policy algorithms (PPO, A2C) there is no replay buffer: a revert restores the policy and
its optimizer, and the next rollout is collected by the restored policy.

Needs ``stable-baselines3`` (the optional extra ``requirements-sb3.txt``) and torch.
"""

from typing import Any, Dict, List, Optional

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
import torch

from .client import TrainerLink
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
    """

    def __init__(self, link: TrainerLink, eval_env, *, train_episodes: int = 30,
                 eval_episodes: int = 20, store_eval_transitions: bool = True,
                 warmup_checkpoints: bool = False, reevaluate_reverts: bool = False,
                 await_decision_s: float = 2.0, seed: Optional[int] = None,
                 verbose: int = 0):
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
        self._in_block = 0
        self._episode_ended = False
        self._episode_returns: Optional[np.ndarray] = None
        #: Evaluation steps taken (not counted in SB3's num_timesteps).
        self.eval_steps = 0
        #: (checkpoint id, returns) of every evaluation published.
        self.evaluations: List[tuple] = []

    # -- SB3 hooks ---------------------------------------------------------------------------

    def _on_training_start(self) -> None:
        self._episode_returns = np.zeros(self.training_env.num_envs)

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
                if self.warmup_checkpoints or getattr(self.model, '_n_updates', 1) > 0:
                    self._evaluate()
        return True

    def _on_rollout_end(self) -> None:
        # The paper: a revert is applied between episodes, so only at the end of a rollout in
        # which an episode ended (off-policy, train_freq=1: the step that ended it).
        ended, self._episode_ended = self._episode_ended, False
        if not ended or self.link.pending_revert is None:
            return
        revert = self.link.take_revert()
        if revert is not None:
            load_model_state_tensors(self.model, revert.tensors)
            self.link.confirm_restored(revert, model_state_tensors(self.model))
            if self.reevaluate_reverts:
                self.link.publish_reevaluation(revert.checkpoint_id, self._run_evaluation())

    # -- evaluation ----------------------------------------------------------------------------

    def _act(self, obs) -> tuple:
        """The training action selection: a policy sample plus the model's action noise."""
        action, _ = self.model.predict(obs, deterministic=False)
        policy = self.model.policy
        scaled = policy.scale_action(action) if hasattr(policy, 'scale_action') else action
        noise = getattr(self.model, 'action_noise', None)
        if noise is not None:
            scaled = np.clip(scaled + noise(), -1, 1)
            action = policy.unscale_action(scaled)
        return action, scaled

    def _evaluate(self) -> None:
        returns = self._run_evaluation()
        checkpoint_id = self.link.publish_evaluation(
            returns, model_state_tensors(self.model), env_step=int(self.num_timesteps),
            extra={'sb3_algorithm': type(self.model).__name__})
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
        """:return: Counters for progress lines and tests."""
        return {'evaluations': len(self.evaluations), 'eval_steps': self.eval_steps,
                'reverts': self.link.reverts, 'checkpoint_id': self.link.checkpoint_id}
