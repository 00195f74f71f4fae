"""The ctrlz trainer node: ``ros2 run agent_node trainer``.

It runs one :class:`~agent_node.loop.TrainingLoop` (TD3, DDPG or REINFORCE on a Gymnasium
MuJoCo task) in a worker thread and speaks the ctrlz contract: it publishes every episode's
return, and after every evaluation phase the evaluation and the checkpoint of the evaluated
policy; it serves ``<ns>/ctrlz/revert``, which schedules a restore at the next episode
boundary. The learning never waits for the supervisor. The contract's trainer side is
:class:`ctrlz_msgs_py.client.TrainerLink`, attached to this node and sharing the loop's revert
targets: one implementation for our trainer and every other. With ``resume:=true`` it first
asks the supervisor for its stored checkpoint and continues from it.

Every :class:`~agent_node.config.TrainerConfig` field is a ROS parameter of the same name::

    ros2 run agent_node trainer --ros-args -r __ns:=/robot1 \\
        -p env:=Hopper-v5 -p algo:=td3 -p total_steps:=100000 -p seed:=0
"""

import math
import threading
import time

from ctrlz_msgs_py.auth import load_key
from ctrlz_msgs_py.client import TrainerLink
from ctrlz_msgs_py.node_main import run_node
from ctrlz_msgs_py.node_parameters import describe, doubles_accept_integers
from ctrlz_msgs_py.records import ContractError
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
import torch

from .config import iter_fields, preset_values, TrainerConfig
from .events import EpisodeRecord, EvaluationDone, ReevaluationDone, RevertApplied
from .loop import TrainingLoop
from .perturb import RunSettings
from .run_files import RateMeter, RunFiles

#: Parameters that may change while training (``runtime`` in their field's facts); every other
#: one is fixed for the run.
MUTABLE = tuple(name for name, _, _, facts in iter_fields() if facts['runtime'])


#: Sentinel defaults (-1: the algorithm's or environment's value) that TrainerConfig.resolved
#: fills in: declared writable, set to the value in force, then made read-only, so that
#: ``ros2 param get``/``dump`` show what the run uses (and a dump restarts the same run).
RESOLVED = ('discount', 'start_steps')


class TrainerNode(Node):
    """Train, evaluate, publish checkpoints, and serve reverts."""

    def __init__(self, **kwargs):
        super().__init__('ctrlz_trainer', **kwargs)
        self._started = False
        # Registered before declaring, so that the initial values are validated too.
        self.add_on_set_parameters_callback(self._on_set_parameters)
        doubles_accept_integers(self, [n for n, d, _, _ in iter_fields() if isinstance(d, float)])
        # Fixed parameters are read_only: rclpy still applies their overrides at declaration
        # (it skips the read-only check there) and refuses every later set. preset comes
        # first; its values are the defaults of the rest, so an override still wins.
        preset = {}
        for name, default, help_text, facts in iter_fields():
            value = preset.get(name, default)
            # RESOLVED ones are made read-only once their value in force is set.
            facts = {**facts, 'read_only': facts['read_only'] and name not in RESOLVED}
            self.declare_parameter(name, list(value) if isinstance(value, tuple) else value,
                                   describe(default, help_text, facts))
            if name == 'preset':
                preset = preset_values(self.get_parameter(name).value)
        values = {name: self.get_parameter(name).value for name, _, _, _ in iter_fields()}
        if preset:
            kept = [f'{n}={values[n]}' for n in preset if values[n] != preset[n]]
            self.get_logger().info(
                f'preset {values["preset"]} in force: set '
                + ', '.join(f'{n}={v}' for n, v in preset.items())
                + (f'; given explicitly, kept: {", ".join(kept)}' if kept else ''))
        config = TrainerConfig.from_dict(values).validate()
        self._show_resolved(config.resolved())
        key = load_key(config.auth_key_file) if config.auth_key_file else None

        if config.torch_threads > 0:
            torch.set_num_threads(config.torch_threads)
        # The config in force is settled (resolved, perturbed) before the loop is built.
        settings = RunSettings.settle(config)
        self.loop = TrainingLoop(settings)
        self.config = settings.config
        # The publishers, the revert service (it schedules into the loop's targets) and the
        # fetch of checkpoints from the supervisor; the loop keeps its own ids and encoding.
        self.link = TrainerLink(self, run_id=self.loop.run_id,
                                algorithm=self.loop.learner.algorithm,
                                targets=self.loop.checkpoints, key=key)
        # The loop's listeners: the files first (a row is on disk before it is published),
        # then this node's publishers, then the progress meter.
        if self.config.output_dir:
            # A previous run's files there are renamed aside, with a warning: never replaced.
            self.loop.subscribe(RunFiles(self.config.output_dir, self.get_logger().warning))
        self.loop.subscribe(self._on_event)
        self._rate = RateMeter()
        self.loop.subscribe(self._rate)
        self.get_logger().info(
            f'training {self.config.algo} on {self.config.env} for {self.config.total_steps} '
            f'steps (run {self.loop.run_id}); '
            + (f'{self.config.train_episodes} train / {self.config.eval_episodes} eval episodes'
               + (' (rolling evaluation)' if self.config.rolling else '')
               if self.config.ctrlz else 'baseline: no evaluation phases'))
        self.get_logger().info(f'config in force: {self.config.to_json()}')
        if settings.factors:
            self.get_logger().info(
                f'hyperparameters perturbed with seed {settings.perturb_seed}: '
                + ', '.join(f'{k} x{v:.3f}' for k, v in settings.factors.items()))
        if self.config.output_dir:
            self.get_logger().info(
                f'episodes are recorded in {self.config.output_dir}/episodes.csv')

        #: Done when training ends; its result is the process exit code.
        self.finished = Future()
        # Wakes the executor when the worker finishes, so the process exits at once.
        self._wake = self.create_guard_condition(lambda: None)
        self._stop = threading.Event()
        self._progress_timer = self.create_timer(self.config.progress_period_s, self._progress)
        self._started = True
        self._worker = threading.Thread(target=self._train, name='training', daemon=True)
        self._worker.start()

    # -- parameters -------------------------------------------------------------------------

    def _show_resolved(self, resolved: TrainerConfig) -> None:
        # Before the executor spins, so no outside set can come between; set_descriptor then
        # applies read_only without the on-set checks. run_id stays as given ('' = a fresh id
        # per start): a dump is the next run's params file, and that run needs an id of its own
        # (the id in force is in the log, config.json and every checkpoint).
        fields_by_name = {name: (default, text, facts)
                          for name, default, text, facts in iter_fields()}
        self.set_parameters([Parameter(name, value=getattr(resolved, name)) for name in RESOLVED])
        for name in RESOLVED:
            descriptor = describe(*fields_by_name[name])
            descriptor.type = self.get_parameter(name).type_.value  # else refused as NOT_SET
            self.set_descriptor(name, descriptor)

    def _on_set_parameters(self, params) -> SetParametersResult:
        for param in params:
            if self._started and param.name not in MUTABLE:
                return SetParametersResult(
                    successful=False,
                    reason=f'{param.name} is fixed for the run; restart the trainer to change it')
            try:
                TrainerConfig.from_dict({param.name: param.value}).validate()
            except (ValueError, TypeError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if self._started:
            for param in params:
                if param.name == 'progress_period_s':
                    self._progress_timer.timer_period_ns = int(param.value * 1e9)
        return SetParametersResult(successful=True)

    # -- training (worker thread) -----------------------------------------------------------

    def _train(self):
        code = 0
        started = time.perf_counter()
        try:
            if self.config.ctrlz and self.config.wait_for_supervisor_s > 0:
                self._wait_for_supervisor()
            if self.config.resume and not self._resume():
                code = 1
                return
            while not self._stop.is_set() and not self.loop.done:
                self.loop.step()
            if self.loop.done:
                self._progress()
                elapsed = time.perf_counter() - started
                self.get_logger().info(
                    f'budget of {self.config.total_steps} steps reached: {self.loop.episode} '
                    f'episodes, {self.loop.reverts} reverts, {self.loop.env_step} steps in '
                    f'{elapsed:.1f} s ({self.loop.env_step / elapsed:.1f} steps/s)')
                # The supervisor then shows the run as finished, not as a trainer that left.
                self.link.finish(self.loop.env_step, f'budget of {self.config.total_steps} '
                                 f'steps reached after {self.loop.env_step} steps')
        except Exception as exc:  # a crash in learning must end the process, loudly
            if self._interrupted():
                # Ctrl-C shut the context down under a publish: a stop, not a failure.
                self.get_logger().debug(f'training stopped by shutdown ({exc})')
            else:
                self.get_logger().fatal(f'training failed: {type(exc).__name__}: {exc}')
                code = 1
        finally:
            self.loop.close()
            self.finished.set_result(code)
            try:
                self._wake.trigger()
            except Exception:  # the context is gone already: nobody is waiting
                pass

    def _wait_for_supervisor(self) -> None:
        # Only before the first step: once training runs, it never waits for anybody.
        timeout = self.config.wait_for_supervisor_s
        self.get_logger().info(f'waiting up to {timeout:g} s for a supervisor to subscribe')
        began = time.monotonic()
        if self.link.wait_for_supervisor(timeout, self._stop,
                                         decisions=self.config.await_decision_s > 0):
            self.get_logger().info(
                f'a supervisor subscribed after {time.monotonic() - began:.2f} s: training')
        elif not self._interrupted():
            self.get_logger().warning(
                f'no supervisor subscribed within {timeout:g} s; training without waiting '
                '(transient-local evaluations still reach one that joins later)')

    def _resume(self) -> bool:
        """:return: Whether the loop continues from the supervisor's stored checkpoint."""
        try:
            fetched = self.link.fetch_resume(self.config.resume_from,
                                             self.config.resume_timeout_s, self._stop)
        except ContractError as exc:
            if not self._interrupted():
                self.get_logger().fatal(f'cannot resume: {exc}')
            return False
        sha256 = self.loop.resume(fetched.blob, self.link.run_id, self.link.next_checkpoint_id)
        self.get_logger().info(
            f'resumed run {self.loop.run_id} from checkpoint {self.loop.checkpoint_id} at step '
            f'{self.loop.env_step} (restored state sha256 {sha256} verified); next checkpoint '
            f'id {self.loop.next_checkpoint_id}')
        return True

    def _interrupted(self) -> bool:
        """:return: Whether a stop or a shutdown (Ctrl-C) is under way."""
        return self._stop.is_set() or not self.context.ok()

    def _on_event(self, event):
        # The loop's events this node acts on (agent_node.events); the others it ignores.
        if isinstance(event, EpisodeRecord):
            self._on_episode(event)
        elif isinstance(event, EvaluationDone):
            self._on_evaluation(event.checkpoint_id, event.returns, event.blob, event.env_step)
        elif isinstance(event, ReevaluationDone):
            self._on_reevaluation(event.checkpoint_id, event.returns, event.n, event.env_step)
        elif isinstance(event, RevertApplied):
            self._on_revert_applied(event)

    def _on_episode(self, record):
        self.link.publish_episode_return(record.return_)

    def _on_revert_applied(self, event):
        self.get_logger().warning(
            f'revert applied: checkpoint {event.checkpoint_id} restored before episode '
            f'{event.episode} (state sha256 {event.sha256[:16]} verified)')

    def _on_evaluation(self, checkpoint_id, returns, blob, env_step):
        self.link.publish_encoded(checkpoint_id, returns, blob)
        mean = sum(returns) / len(returns)
        self.get_logger().info(
            f'checkpoint {checkpoint_id} at step {env_step}: evaluation mean {mean:.2f} over '
            f'{len(returns)} episodes ({len(blob) / 1e6:.2f} MB published)')
        # The learning thread (the loop emits synchronously): the next episode, where a
        # scheduled revert is applied, waits for the decision.
        self.link.await_decision(checkpoint_id, self.config.await_decision_s, self._stop)

    def _on_reevaluation(self, checkpoint_id, returns, n, env_step):
        self.link.publish_reevaluation(checkpoint_id, returns, n)
        mean = sum(returns) / len(returns)
        self.get_logger().info(
            f'restored checkpoint {checkpoint_id} re-evaluated at step {env_step} '
            f'(re-evaluation {n}): mean {mean:.2f} over {len(returns)} episodes')

    # -- progress ---------------------------------------------------------------------------

    def _progress(self):
        loop = self.loop
        last = '-' if math.isnan(loop.last_return) else f'{loop.last_return:.1f}'
        checkpoint = '-' if loop.checkpoint_id < 0 else loop.checkpoint_id
        rate = self._rate.sample(loop.env_step)
        self.get_logger().info(
            f'step {loop.env_step}/{self.config.total_steps} '
            f'({100.0 * loop.env_step / self.config.total_steps:.0f}%) | '
            f'{rate:.0f} steps/s | episode {loop.episode} ({loop.phase}) | '
            f'last return {last} | checkpoint {checkpoint} | reverts {loop.reverts}')

    def stop(self, timeout: float = 30.0):
        """Stop training at the next step and wait for the worker."""
        self._stop.set()
        self._worker.join(timeout)


def main(args=None):
    """Train until the budget is reached (exit 0), Ctrl-C (exit 0) or a failure (exit 1)."""
    def spin(node):
        rclpy.spin_until_future_complete(node, node.finished)
        return node.finished.result()

    return run_node('trainer', TrainerNode, spin, TrainerNode.stop, args=args)


if __name__ == '__main__':
    raise SystemExit(main())
