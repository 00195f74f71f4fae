"""The trainer side of the ctrlz contract, for any training loop: :class:`TrainerLink`.

A learner that is not ours (a CleanRL-style loop, Stable-Baselines3 through
:mod:`ctrlz_msgs_py.sb3`, a robot's own code) becomes supervisable with three calls::

    link = TrainerLink('/robot1')                        # or TrainerLink(node) to share one
    ...
    link.publish_evaluation(returns, state_tensors)      # after each evaluation of M episodes
    ...
    revert = link.take_revert()                          # at an episode boundary
    if revert is not None:
        load_my_state(revert.tensors)
        link.confirm_restored(revert, my_state_tensors())  # checks the restore is bitwise

It owns the publishers, the revert service and their QoS, the checkpoint ids, the run id, the
encoding (safetensors with the content sha256) and the local retention of revert targets. The
revert service runs on the node's executor and only schedules: the learning loop is never
blocked and decides itself when to restore (the paper: never mid-episode). Requests are
checked against the local checkpoints (and the sha256 when given); a repeated request for the
checkpoint already scheduled, or just restored with nothing newer published, succeeds and
changes nothing, so a supervisor that retries after an outage causes at most one revert.
That revert half (the service, taking and confirming a revert, fetching a target, resuming)
is :class:`~ctrlz_msgs_py.link_reverts.LinkReverts`, a part of the link.

It imports rclpy and the message types, and never torch: state arrives as numpy arrays (see
:mod:`ctrlz_msgs_py.torch_state` to flatten torch modules and optimizers).

Signals. A link that initializes rclpy itself (``TrainerLink('/robot1')`` with rclpy not yet
initialized) does so without rclpy's signal handlers, which shut the context down under the
running loop (its next publish failed with "publisher's context is invalid"): Ctrl-C stays
Python's KeyboardInterrupt in the main thread, and the first SIGTERM raises the same
KeyboardInterrupt (a stop like Ctrl-C; a second SIGTERM terminates, as by default), so a loop
that ends on Ctrl-C ends on SIGTERM the same way. The link's own node is closed at exit if the
loop did not :meth:`~TrainerLink.close` it. The link's spin thread ends quietly when the
context is shut down by someone else's handlers.
"""

import atexit
import json
import secrets
import signal
import threading
import time
from typing import Any, Dict, Mapping, Optional, Sequence, Union

import numpy as np

from . import names
from .auth import load_key
from .awaiting import DecisionWaiter
from .codec import CheckpointMeta, decode_checkpoint_meta, encode_checkpoint
from .convert import checkpoint_to_msg, episode_return_to_msg, evaluation_to_msg
from .fetching import CheckpointFetcher, DEFAULT_MAX_BYTES
from .link_reverts import LinkReverts, Revert
from .records import clip, EpisodeReturn, Evaluation
from .retention import LocalCheckpoint, RevertTargets

__all__ = ['AUDIENCE_GRACE_S', 'Revert', 'TrainerLink']

#: Seconds from the link's start before it judges who hears its evaluations: DDS discovery,
#: and a supervisor's discovery scan (every 2 s by default), must have had their time.
AUDIENCE_GRACE_S = 5.0

class TrainerLink(LinkReverts):
    """
    The contract's publishers and revert service for one trainer namespace.

    :param node_or_namespace: An rclpy Node to attach to (the caller spins it), or a namespace
        such as ``'/robot1'``: the link then creates its own node (initializing rclpy if
        needed) and spins it in a daemon thread.
    :param run_id: The run's id in every checkpoint; empty = ``<algorithm>-<random hex>``.
    :param algorithm: The checkpoint metadata's ``algorithm``.
    :param max_local_checkpoints: Revert targets kept (the lowest mean evaluation goes first,
        never the newest).
    :param targets: Share these :class:`RevertTargets` (a trainer that keeps and restores its
        checkpoints itself, as ours does) instead of making new ones.
    :param auth_key_file: A key file shared with the supervisor: evaluations and checkpoints
        are signed (``hmac/<hex>``) and unsigned revert requests refused
        (:mod:`ctrlz_msgs_py.auth`).
    :param key: The key itself (instead of ``auth_key_file``).
    :param fetch_missing: Ask the supervisor for a revert target not held here (evicted, or
        from before a resume) instead of only refusing it (:mod:`ctrlz_msgs_py.fetching`).
    :param max_fetch_bytes: Larger checkpoints sent back are refused unread.
    :param audience_grace_s: From then on, an evaluation published while no supervisor
        watches this namespace (no decision publisher matched) is said in a warning, once per
        change (:data:`AUDIENCE_GRACE_S`).
    """

    # Long on purpose: the contract's wiring in one place (publishers, service, QoS, fetch).
    def __init__(self, node_or_namespace: Union[Any, str], *, run_id: str = '',
                 algorithm: str = 'custom', max_local_checkpoints: int = 100,
                 targets: Optional[RevertTargets] = None, auth_key_file: str = '',
                 key: Optional[bytes] = None, fetch_missing: bool = True,
                 max_fetch_bytes: int = DEFAULT_MAX_BYTES,
                 audience_grace_s: float = AUDIENCE_GRACE_S):
        import rclpy
        from rcl_interfaces.srv import SetParametersAtomically
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64, Float64MultiArray, UInt8MultiArray

        from diagnostic_msgs.msg import DiagnosticStatus

        from .qos import (
            CHECKPOINT_QOS, EPISODE_RETURN_QOS, EVALUATION_QOS, FINISHED_QOS, REVERT_SERVICE_QOS,
        )

        #: The shared HMAC key, or None (unsigned).
        self.key = key if key is not None else (load_key(auth_key_file) if auth_key_file
                                                 else None)

        self._executor = self._thread = None
        self._owns_init = self._closed = False
        if isinstance(node_or_namespace, str):
            if not rclpy.ok():
                from rclpy.signals import SignalHandlerOptions
                rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
                self._owns_init = True
                _sigterm_as_ctrl_c()
            self.node = rclpy.create_node('ctrlz_trainer_link',
                                          namespace=names.normalize_namespace(node_or_namespace)
                                          or '/')
            self._executor = SingleThreadedExecutor()
            self._executor.add_node(self.node)
            self._thread = threading.Thread(target=self._spin, name='ctrlz-link', daemon=True)
            atexit.register(self.close)
        else:
            self.node = node_or_namespace
        ns = self.node.get_namespace()
        self.namespace = '' if ns == '/' else ns
        self.algorithm = algorithm
        self.run_id = run_id or f'{algorithm}-{secrets.token_hex(4)}'
        self._log = self.node.get_logger()
        #: The local checkpoints and the scheduled revert, with the rules every trainer shares.
        self.targets = targets if targets is not None else RevertTargets(max_local_checkpoints)
        self._reevaluations: Dict[int, int] = {}
        self.next_checkpoint_id = 0
        #: The checkpoint the current policy derives from (-1 before the first).
        self.checkpoint_id = -1
        #: Reverts restored (confirmed) so far.
        self.reverts = 0

        self._episode_pub = self.node.create_publisher(
            Float64, names.episode_return_topic(self.namespace), EPISODE_RETURN_QOS)
        self._evaluation_pub = self.node.create_publisher(
            Float64MultiArray, names.evaluation_topic(self.namespace), EVALUATION_QOS)
        self._checkpoint_pub = self.node.create_publisher(
            UInt8MultiArray, names.checkpoint_topic(self.namespace), CHECKPOINT_QOS)
        self._finished_pub = self.node.create_publisher(
            DiagnosticStatus, names.finished_topic(self.namespace), FINISHED_QOS)
        # A deep request queue: a flood cannot push the supervisor's request out.
        self._service = self.node.create_service(
            SetParametersAtomically, names.revert_service(self.namespace), self._on_revert,
            qos_profile=REVERT_SERVICE_QOS)
        self.fetcher = CheckpointFetcher(self.node, key=self.key, max_bytes=max_fetch_bytes) \
            if fetch_missing else None
        #: The supervisor's decisions, for :meth:`await_decision`.
        self.decisions = DecisionWaiter(self.node, self.namespace,
                                        lambda: self.targets.pending is not None,
                                        signed=self.key is not None)
        self._judge_after = time.monotonic() + audience_grace_s
        #: Who heard the last evaluation judged: 'watched', 'unwatched', 'nobody' (or None).
        self.audience: Optional[str] = None
        if self._thread is not None:
            self._thread.start()

    # -- publishing (the learning loop's thread) ----------------------------------------------

    def publish_episode_return(self, value: float) -> None:
        """Publish one finished episode's return (for plots and operators)."""
        self._episode_pub.publish(episode_return_to_msg(EpisodeReturn(float(value))))

    def publish_evaluation(self, returns: Sequence[float], state_tensors: Mapping[str, Any], *,
                           env_step: int = 0, extra: Optional[Mapping[str, str]] = None) -> int:
        """
        Publish an evaluation of the frozen policy and its checkpoint (weights first, so that
        the supervisor holds them when it judges the evaluation), and keep it as a revert target.

        :param returns: The M evaluation episodes' returns (finite).
        :param state_tensors: The learning state evaluated, by name (numpy arrays).
        :param env_step: The trainer's environment steps so far.
        :param extra: More string metadata for the checkpoint.
        :return: The new checkpoint's id.
        :raises ContractError: On non-finite returns or state the codec cannot hold.
        """
        returns = tuple(float(r) for r in returns)
        checkpoint_id = self.next_checkpoint_id
        # Validates before anything is kept; the run tag scopes the supervisor's history.
        evaluation = Evaluation(checkpoint_id, returns, run_id=self.run_id)
        mean = float(np.mean(returns))
        meta = CheckpointMeta(checkpoint_id, self.run_id, int(env_step), self.algorithm, extra={
            **dict(extra or {}), 'eval_returns': json.dumps(list(returns)),
            'mean_return': repr(mean), 'derived_from': str(self.checkpoint_id),
            'manual_reverts': str(self.targets.manual_reverts)})
        blob = encode_checkpoint(state_tensors, meta)
        entry = LocalCheckpoint(checkpoint_id, blob, decode_checkpoint_meta(blob).sha256, mean,
                                int(env_step))
        self.targets.add(entry)
        self.next_checkpoint_id = checkpoint_id + 1
        self.checkpoint_id = checkpoint_id
        self._publish_pair(checkpoint_id, blob, evaluation)
        return checkpoint_id

    def _publish_pair(self, checkpoint_id: int, blob: bytes, evaluation: Evaluation) -> None:
        # Weights first, so the supervisor holds them when it judges the evaluation.
        self._checkpoint_pub.publish(checkpoint_to_msg(checkpoint_id, blob, key=self.key,
                                                       namespace=self.namespace))
        self._evaluation_pub.publish(evaluation_to_msg(evaluation, key=self.key,
                                                       namespace=self.namespace))
        self._judge_audience(checkpoint_id)

    def _judge_audience(self, checkpoint_id: int) -> None:
        # Without this, evaluations to no supervisor (none running, another domain, another
        # namespace watched) go out without a word for a whole run. Said once per change.
        if time.monotonic() < self._judge_after:
            return
        subscribers = self._evaluation_pub.get_subscription_count()
        audience = 'watched' if self.decisions.supervised else \
            'unwatched' if subscribers else 'nobody'
        if audience == self.audience:
            return
        before, self.audience = self.audience, audience
        ns, topic = self.namespace or '/', names.evaluation_topic(self.namespace)
        if audience == 'nobody':
            self._log.warning(
                f'checkpoint {checkpoint_id}: evaluation published to nobody: no supervisor '
                f'subscribes to {topic} (none running in this ROS_DOMAIN_ID, or it watches '
                f'other namespaces than {ns}); training goes on unsupervised')
        elif audience == 'unwatched':
            self._log.warning(
                f'checkpoint {checkpoint_id}: {subscribers} subscriber(s) to {topic} but no '
                f'decision publisher on {names.decision_topic(self.namespace)} is matched: no '
                f'supervisor watches {ns} (its trainers parameter names other namespaces?)')
        elif before is not None:
            self._log.info(f'checkpoint {checkpoint_id}: a supervisor watches {ns} now')

    def publish_encoded(self, checkpoint_id: int, returns: Sequence[float], blob: bytes) -> None:
        """
        Publish a checkpoint the trainer encoded and keeps itself (in the shared
        :attr:`targets`), then its evaluation: for trainers with their own metadata and ids.
        """
        evaluation = Evaluation(checkpoint_id, tuple(float(r) for r in returns),
                                run_id=self.run_id)
        self.checkpoint_id = checkpoint_id
        self.next_checkpoint_id = max(self.next_checkpoint_id, checkpoint_id + 1)
        self._publish_pair(checkpoint_id, blob, evaluation)

    def publish_reevaluation(self, checkpoint_id: int, returns: Sequence[float],
                             n: Optional[int] = None) -> int:
        """
        Publish a re-evaluation of a restored checkpoint (the supervisor pools it into that
        checkpoint's record).

        :param n: The re-evaluation's number, for trainers that count them; default: the next.
        :return: n, this checkpoint's re-evaluation count.
        """
        n = self._reevaluations.get(checkpoint_id, 0) + 1 if n is None else int(n)
        self._evaluation_pub.publish(evaluation_to_msg(
            Evaluation(checkpoint_id, tuple(float(r) for r in returns), reevaluation=n,
                       run_id=self.run_id), key=self.key, namespace=self.namespace))
        self._reevaluations[checkpoint_id] = n
        return n

    def await_decision(self, checkpoint_id: int, timeout_s: float,
                       stop: Optional[threading.Event] = None) -> str:
        """
        Wait, at most ``timeout_s``, for the supervisor's decision on the evaluation of
        ``checkpoint_id`` just published, and for its revert request when it reverts: the
        paper's synchronous test (:mod:`ctrlz_msgs_py.awaiting`). Call it from the learning
        loop's thread; then take the revert, if any, at the next episode boundary.

        :return: ``'kept'``, ``'revert'``, ``'timeout'`` or ``'skipped'`` (no supervisor).
        """
        return self.decisions.wait(self.run_id, checkpoint_id, timeout_s, stop)

    def finish(self, env_step: int = 0, message: str = 'training finished',
               timeout_s: float = 2.0) -> bool:
        """
        Say that this run is over (its budget reached) on ``<ns>/ctrlz/finished``, so that the
        supervisor shows it as finished (OK) once the trainer leaves the graph, not as a
        trainer that left (WARN). Call it once, after the last evaluation, before closing.
        Refuses revert requests from then on.

        :param timeout_s: Wait at most this long for the subscribers to acknowledge it.
        :return: Whether every matched subscriber acknowledged it in time.
        """
        from rclpy.duration import Duration

        from .diagnostics import finished_to_msg, RunFinished
        self.targets.close()
        self._finished_pub.publish(finished_to_msg(RunFinished(
            self.namespace, self.run_id, int(env_step), self.checkpoint_id, clip(message)),
            key=self.key))
        return self._finished_pub.wait_for_all_acked(Duration(seconds=timeout_s))

    def wait_for_supervisor(self, timeout_s: float,
                            stop: Optional[threading.Event] = None, *,
                            decisions: bool = False) -> bool:
        """
        Wait until the evaluation and checkpoint publishers each have a matched subscriber
        (a supervisor, as far as the graph can tell), at most ``timeout_s`` seconds. Call it
        from the learning loop's thread before training; the executor goes on meanwhile.

        :param decisions: Also wait for a matched decision publisher (a trainer that awaits
            decisions: its first evaluation is then awaited too).
        :return: True once all are matched; False when ``timeout_s`` passed or ``stop`` was
            set first.
        """
        deadline = time.monotonic() + timeout_s
        stop = stop or threading.Event()
        while not (self._evaluation_pub.get_subscription_count() > 0
                   and self._checkpoint_pub.get_subscription_count() > 0
                   and (not decisions or self.decisions.supervised)):
            if time.monotonic() >= deadline or stop.wait(0.05):
                return False
        return True

    # -- shutdown -------------------------------------------------------------------------------

    def _spin(self) -> None:
        # The link's own thread. A context shut down by rclpy's signal handlers (installed by
        # whoever initialized rclpy) ends it: quietly, since the main thread has the
        # KeyboardInterrupt to tell, and a second traceback from here says nothing more.
        from rclpy.executors import ExternalShutdownException, ShutdownException
        try:
            self._executor.spin()
        except (ExternalShutdownException, ShutdownException, KeyboardInterrupt):
            pass
        except Exception:
            if self.node.context.ok():
                raise

    def close(self) -> None:
        """Remove the service and publishers (and the own node, executor and rclpy init).
        Closing twice does nothing."""
        import rclpy

        if self._closed:
            return
        self._closed = True
        if self._executor is not None:
            atexit.unregister(self.close)
            self._executor.shutdown(timeout_sec=1.0)
            self._thread.join(timeout=2.0)
            self.node.destroy_node()
            if self._owns_init:
                rclpy.try_shutdown()
        else:
            if self.fetcher is not None:
                self.fetcher.close()
            for entity in (self._service,):
                self.node.destroy_service(entity)
            for pub in (self._episode_pub, self._evaluation_pub, self._checkpoint_pub,
                        self._finished_pub):
                self.node.destroy_publisher(pub)

    def __enter__(self) -> 'TrainerLink':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _sigterm_as_ctrl_c() -> None:
    """
    Make the first SIGTERM raise KeyboardInterrupt in the main thread, as Ctrl-C does; the
    next one terminates (the default again). Only where SIGTERM has its default action and
    this is the main thread: a program's own handler is left alone.
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL):
        return

    def on_sigterm(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        raise KeyboardInterrupt('SIGTERM')

    signal.signal(signal.SIGTERM, on_sigterm)
