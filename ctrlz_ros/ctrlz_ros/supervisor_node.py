"""The ctrlz supervisor node: ``ros2 run ctrlz_ros supervisor``.

It watches one or more trainers over the ctrlz contract (see :mod:`ctrlz_msgs_py`), keeps each
one's history of checkpoints, runs the continual-improvement test on every evaluation and,
when the test rejects continued improvement, calls the trainer's revert service. The
decisions themselves live in the ROS-free :mod:`.supervision`; this module only wires them.
Every decision is also published on ``<ns>/ctrlz/decision`` and, with a store, appended to
``decisions.csv`` (:mod:`.decision_log`). The parameters are the fields of
:class:`~.core.config.SupervisorConfig`.

Clocks: every timer runs on the steady clock, and every deadline (revert retry and timeout,
stale trainer) is measured on the monotonic clock, the same clock, whatever ``use_sim_time``
says. They are deadlines of processes and DDS, which wall time governs; a simulated clock
that is paused or absent must not stop diagnostics, discovery or reverts. ``use_sim_time``
applies to the message stamps (``/diagnostics`` headers), as ROS tools expect.
"""

from dataclasses import replace
import inspect
import time

from ctrlz_msgs_py import names
from ctrlz_msgs_py.auth import AuthError, load_key
from ctrlz_msgs_py.codec import CheckpointError, verify_checkpoint
from ctrlz_msgs_py.convert import checkpoint_from_msg, evaluation_from_msg, is_signed
from ctrlz_msgs_py.diagnostics import decision_to_msg, decision_values, finished_from_msg
from ctrlz_msgs_py.entry import interrupt_once, phase, stop_on_interrupt
from ctrlz_msgs_py.node_main import run_node
from ctrlz_msgs_py.qos import CHECKPOINT_QOS, DECISION_QOS, EVALUATION_QOS, FINISHED_QOS
from ctrlz_msgs_py.records import clip, ContractError, DecisionRecord, MAX_DECISION_REASON
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray, UInt8MultiArray

from .core.config import problem, SAFETY, SupervisorConfig
from .core.decision_log import DecisionLog
from .diagnostics_rounds import DiagnosticsRounds
from .core.heap import freeze_survivors
from .core.journal import Writer
from .core.line_budget import LineBudget
from .core.malloc import tune_malloc
from .parameters import declare_all
from .revert_client import RevertClient
from .core.trainer_runs import TrainerRuns
from .serving import CheckpointServer
from .core.store import HistoryStore
from .core.supervision import Dropped, Supervision

class SupervisorNode(Node):
    """Supervise trainers: record evaluations and checkpoints, test, revert, diagnose."""

    def __init__(self, **kwargs):
        super().__init__('ctrlz_supervisor', **kwargs)
        config = SupervisorConfig.from_dict(declare_all(self)).validate()
        p = config.to_dict()
        #: The settings in force: every run's Supervision gets it; a runtime parameter set
        #: replaces it (and theirs).
        self._config = config
        self._key = load_key(p['auth_key_file']) if p['auth_key_file'] else None
        self._store = HistoryStore(p['store_dir']) if p['store_dir'] else None
        # Deadlines are steady time whatever use_sim_time says (the module docstring).
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # Persistence leaves the callback path: the writer thread batches fsyncs (a revert
        # plan waits for its line, which the writer writes at once).
        self._writer = Writer(self.get_logger()) if self._store is not None else None
        self._decision_log = DecisionLog(self._store.directory, self._writer) \
            if self._store is not None else None
        self._decision_pubs = {}
        self._decision_msgs = {}
        # Per-evaluation info lines: 10 per second per trainer, the rest summed up (every
        # decision is on <ns>/ctrlz/decision and in decisions.csv all the same).
        self._lines = LineBudget(per_s=10)
        self._trainers = {}
        # A revert goes out the moment it is decided (or its plan durable); no polling.
        self._reverts = RevertClient(self, lambda ns: self._trainers[ns].current,
                                     lambda: self._param('revert_timeout_s'), self._key,
                                     clock=self._steady)
        self._watched_since = {}
        self._publisher_seen = set()
        self._unchecked_said = set()  # namespaces told that their signatures go unchecked
        self._subscriptions_by_ns = {}
        self._explicit = list(config.namespaces)
        # Stored weights go back to trainers that resume or lack a revert target.
        self._serving = CheckpointServer(self, self._key)

        self._diagnostics = DiagnosticsRounds(self, self._status, self._steady)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        # Trainers to watch: the explicit list, or every one found on the graph (and every
        # one already in the store, so a restarted supervisor resumes them at once).
        start = list(self._explicit)
        self._discovery_timer = None
        if not self._explicit:
            if self._store is not None:
                start += self._store.namespaces()
            self._discovery_timer = self.create_timer(p['discovery_period_s'], self._discover,
                                                      clock=self._steady)
        for ns in start:
            self._watch(ns)
        self._diagnostics_timer = self.create_timer(
            p['diagnostics_period_s'], self._publish_diagnostics, clock=self._steady)
        if p['tune_malloc'] and not tune_malloc():
            self.get_logger().info('tune_malloc: this C library has no mallopt; left as it is')
        # A full collection would walk everything made so far (freeze_heap, ctrlz_ros.core.heap).
        self._freeze_heap = p['freeze_heap']
        if self._freeze_heap:
            freeze_survivors()
        self.get_logger().info(
            f'supervising {", ".join(self._explicit) if self._explicit else "every trainer found"}'
            f' with preset={p["preset"]} test={config.test} threshold={config.threshold}'
            f' ties={p["ties"]}'
            f' history={p["history"]}'
            + (f' k={p["k"]}' if p['history'] == 'best_k' else '')
            + (f' store_dir={p["store_dir"]}' if p['store_dir'] else ' (history in memory)')
            + (' authenticated (hmac)' if self._key is not None else '')
            + (' safety parameters locked' if p['lock_safety_parameters'] else ''))

    # -- parameters -------------------------------------------------------------------------

    _problem = staticmethod(problem)

    def _on_set_parameters(self, params) -> SetParametersResult:
        try:
            return self._set_parameters(params)
        except Exception as exc:  # a parameter request must not stop the node
            return SetParametersResult(successful=False, reason=f'refused: {clip(exc)}')

    def _set_parameters(self, params) -> SetParametersResult:
        # Validation only: rclpy refuses read_only parameters itself; this adds the lock
        # and the rules a descriptor cannot say. Applied in _apply_parameters.
        locked = self._param('lock_safety_parameters')
        for param in params:
            if locked and param.name in SAFETY:
                return SetParametersResult(successful=False,
                                           reason=f'{param.name} is read-only after start '
                                                  '(lock_safety_parameters)')
            if param.name not in SupervisorConfig.__dataclass_fields__:
                continue  # use_sim_time and other rclpy parameters
            problem = self._problem(param.name, param.value)
            if problem:
                return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params):
        # Every parameter that is not read_only takes effect here or where it is read (the
        # bounds and revert_timeout_s are read per message or per check).
        try:
            for param in params:
                self._apply(param.name, param.value)
        except Exception as exc:  # a parameter change must not stop the node
            self.get_logger().error(f'applying parameters: {type(exc).__name__}: {clip(exc)}')

    def _apply(self, name: str, value):
        field = SupervisorConfig.__dataclass_fields__.get(name)
        if field is None or not field.metadata['runtime']:
            return
        # Each run's Supervision reads its config per message; the node reads the rest per
        # message or per check, and re-creates the timers here.
        self._config = replace(self._config, **{name: value})
        for supervision in self._all_supervisions():
            supervision.config = replace(supervision.config, **{name: value})
        if name == 'diagnostics_period_s':
            self._diagnostics_timer = self._replace_timer(
                self._diagnostics_timer, value, self._publish_diagnostics)
        elif name == 'discovery_period_s' and self._discovery_timer is not None:
            self._discovery_timer = self._replace_timer(self._discovery_timer, value,
                                                        self._discover)
        self.get_logger().info(f'{name} set to {value}')

    def _replace_timer(self, timer, period_s: float, callback):
        # Re-created rather than re-periodized: the new period starts now.
        self.destroy_timer(timer)
        return self.create_timer(period_s, callback, clock=self._steady)

    def _param(self, name):
        return self.get_parameter(name).value

    # -- trainers ---------------------------------------------------------------------------

    def _all_supervisions(self):
        return [s for runs in self._trainers.values() for s in runs]

    def _discover(self):
        for topic, types in self.get_topic_names_and_types():
            ns = names.namespace_of_evaluation_topic(topic)
            if ns is not None and ns not in self._trainers:
                if names.EVALUATION_TYPE not in types:
                    self.get_logger().warning(
                        f'ignoring {clip(topic)}: type {clip(types)}, expected '
                        f'{names.EVALUATION_TYPE}', throttle_duration_sec=60.0)
                    continue
                self.get_logger().info(f'discovered trainer {ns or "/"}')
                self._watch(ns)

    def _make_supervision(self, ns: str, run_id: str, store) -> Supervision:
        return Supervision(ns, self._config, store=store, writer=self._writer, run_id=run_id,
                           logger=self.get_logger())

    def _watch(self, ns: str):
        if ns in self._trainers:
            return
        self._trainers[ns] = TrainerRuns(
            ns, lambda run_id, store, ns=ns: self._make_supervision(ns, run_id, store),
            self._store, max_runs=self._param('max_runs'))
        self._watched_since[ns] = time.monotonic()
        self._subscriptions_by_ns[ns] = (
            self.create_subscription(Float64MultiArray, names.evaluation_topic(ns),
                                     self._evaluation_callback(ns), EVALUATION_QOS),
            self.create_subscription(UInt8MultiArray, names.checkpoint_topic(ns),
                                     lambda msg, ns=ns: self._guarded(ns, 'checkpoint',
                                                                      self._on_checkpoint, msg),
                                     CHECKPOINT_QOS),
            self.create_subscription(DiagnosticStatus, names.finished_topic(ns),
                                     lambda msg, ns=ns: self._guarded(ns, 'end of run',
                                                                      self._on_finished, msg),
                                     FINISHED_QOS),
        )
        self._decision_pubs[ns] = self.create_publisher(DiagnosticStatus,
                                                        names.decision_topic(ns), DECISION_QOS)
        self._reverts.watch(ns)
        self._serving.watch(ns, self._trainers[ns])

    def _evaluation_callback(self, ns: str):
        """:return: What the evaluation subscription of ``ns`` calls (bench_ingest too)."""
        return lambda msg: self._guarded(ns, 'evaluation', self._on_evaluation, msg)

    def _guarded(self, ns: str, what: str, handler, msg):
        # The net under every input callback: whatever a message does to the handler, it is
        # logged, counted and dropped, and the node goes on for every other trainer.
        try:
            handler(ns, msg)
        except Exception as exc:  # the whole point: nothing received stops the node
            supervision = self._trainers[ns].current
            supervision.drop(f'{what} dropped: unexpected {type(exc).__name__}: {clip(exc)}')
            self.get_logger().error(
                f'{ns or "/"}: {what} dropped: unexpected {type(exc).__name__}: {clip(exc)}')

    def _report(self, ns: str, dropped: Dropped):
        if dropped.replay:
            self.get_logger().debug(f'{ns or "/"}: {clip(dropped, 400)}')
        else:
            self.get_logger().warning(f'{ns or "/"}: {clip(dropped, 400)}')

    def _on_evaluation(self, ns: str, msg: Float64MultiArray):
        phase('evaluation')  # a test's Ctrl-C inside this callback (CTRLZ_PAUSE_AT)
        runs = self._trainers[ns]
        try:
            evaluation = evaluation_from_msg(msg, max_returns=self._param('max_returns'),
                                             key=self._key, namespace=ns)
            if self._key is None and ns not in self._unchecked_said and is_signed(msg.layout):
                self._unchecked_said.add(ns)
                self.get_logger().warning(
                    f'{ns or "/"}: evaluations arrive signed (hmac), but this supervisor has '
                    'no auth_key_file: it is not checking them (give it the trainer\'s key to '
                    'authenticate them and refuse the unsigned)')
            supervision = runs.get(evaluation.run_id)
            if evaluation.reevaluation:
                record = supervision.on_reevaluation(evaluation)
                self.get_logger().info(
                    f'{ns or "/"}: re-evaluation {evaluation.reevaluation} of checkpoint '
                    f'{record.checkpoint_id} pooled: mean {record.mean:.2f} over '
                    f'{record.returns.size} returns')
                return
            # The decision row is queued before the journal line of the plan it may cause.
            recorded = []
            decision = supervision.on_evaluation(
                evaluation, stamp=time.monotonic(),
                record_decision=lambda d: recorded.append(self._record_decision(ns, evaluation,
                                                                                d)))
        except ContractError as exc:
            word = 'unauthenticated ' if isinstance(exc, AuthError) else ''
            self._report(ns, runs.current.drop(f'{word}evaluation dropped: {exc}'))
            return
        except Dropped as dropped:
            self._report(ns, dropped)
            return
        if runs.current_run != evaluation.run_id:
            self.get_logger().info(f'{ns or "/"}: run {evaluation.run_id or "(untagged)"} is '
                                   f'now the current run')
        runs.activate(evaluation.run_id)
        if decision.revert:
            # Sent first (once its journal line is durable when there is a store): the log line
            # and the decision message cost ~1.5 ms, which the request need not wait for.
            self._reverts.dispatch(ns)
        # A revert always has its line; the others have a budget (a burst must not pay a line
        # each), and the text is built only for a line written.
        skipped = 0 if decision.revert else self._lines.take(ns, time.monotonic())
        if skipped >= 0:
            text = (f'{ns or "/"}: checkpoint {decision.checkpoint_id} evaluated '
                    f'(mean {decision.current_mean:.2f}, {len(evaluation.returns)} returns): '
                    f'{decision.reason}')
            # rclpy fixes a severity per call site, so each severity has its own call.
            if decision.revert:
                self.get_logger().warning(f'{text} -> revert to checkpoint {decision.target_id}')
            else:
                self.get_logger().info(text + (f' ({skipped} evaluation lines left out before '
                                               f'this one: see {names.decision_topic(ns)})'
                                               if skipped else ''))
        self._publish_decision(ns, *(recorded[0] if recorded else
                                     self._record_decision(ns, evaluation, decision)))
        if not decision.revert:
            self._reverts.prepare(ns)

    def _record_decision(self, ns: str, evaluation, decision):
        """:return: The decision's record and values, its row queued (with a store)."""
        record = DecisionRecord(
            namespace=ns, checkpoint=decision.checkpoint_id, revert=decision.revert,
            target=decision.target_id, argmin=decision.argmin_id, min_rho=decision.min_rho,
            compared=decision.compared, test=decision.test, threshold=decision.threshold,
            mean=float(decision.current_mean), returns=len(evaluation.returns),
            reason=decision.reason[:MAX_DECISION_REASON], run_id=evaluation.run_id,
            stamp=time.time())
        values = decision_values(record)  # once, for the row and the message
        if self._decision_log is not None:
            self._decision_log.append(record, values)
        return record, values

    def _publish_decision(self, ns: str, record, values):
        # One message per trainer, refilled: publish serializes it before it returns.
        msg = self._decision_msgs[ns] = decision_to_msg(record, values,
                                                        into=self._decision_msgs.get(ns))
        self._decision_pubs[ns].publish(msg)

    def _on_checkpoint(self, ns: str, msg: UInt8MultiArray):
        began = time.perf_counter()
        runs = self._trainers[ns]
        try:
            label_id, blob = checkpoint_from_msg(
                msg, max_bytes=self._param('max_checkpoint_bytes'), key=self._key, namespace=ns)
            # Verified once, here: the header is parsed once (the metadata names the run;
            # hashing is most of the cost). A bad one is dropped by the run its metadata names,
            # if it could be read (the error carries it), else by the current run.
            try:
                meta = verify_checkpoint(blob)
            except CheckpointError as exc:
                run_id = exc.meta.run_id if exc.meta is not None else runs.current_run or ''
                supervision = runs.get(run_id, create=False) or runs.current
                raise Dropped(str(supervision.drop(f'checkpoint dropped: {exc}'))) from None
            cid = runs.for_checkpoint(meta.run_id).on_checkpoint(label_id, blob, verified=meta)
        except ContractError as exc:
            word = 'unauthenticated ' if isinstance(exc, AuthError) else ''
            self._report(ns, runs.current.drop(f'{word}checkpoint dropped: {exc}'))
            return
        except Dropped as dropped:
            self._report(ns, dropped)
            return
        # Verified and held (in memory, or queued for the writer thread, which makes it
        # durable off the executor); the line's stamp times the ingest (bench_transport).
        self.get_logger().debug(f'{ns or "/"}: checkpoint {cid} held ({len(blob)} bytes, '
                                f'{(time.perf_counter() - began) * 1e3:.2f} ms in the callback)')

    def _on_finished(self, ns: str, msg: DiagnosticStatus):
        # The trainer's word that its run is over: once it leaves, it is shown as finished.
        runs = self._trainers[ns]
        try:
            finished = finished_from_msg(msg, ns, key=self._key)
        except ContractError as exc:
            word = 'unauthenticated ' if isinstance(exc, AuthError) else ''
            self._report(ns, runs.current.drop(f'{word}end of run dropped: {exc}'))
            return
        supervision = runs.get(finished.run_id, create=False)
        if supervision is None:
            self.get_logger().info(f'{ns or "/"}: run {finished.run_id} finished (a run not '
                                   f'supervised here): {finished.message}')
            return
        supervision.finish(finished.message, finished.last_checkpoint)
        self.get_logger().info(f'{ns or "/"}: run {finished.run_id} finished: '
                               f'{finished.message} (last checkpoint '
                               f'{finished.last_checkpoint})')

    # -- diagnostics ------------------------------------------------------------------------

    def _publish_diagnostics(self):
        self._stale_after_s = self._param('stale_after_s')  # once per round, not per trainer
        if self._freeze_heap:
            freeze_survivors()
        self._diagnostics.start(self._trainers)

    def _status(self, ns: str, now: float):
        """:return: The status of the trainer in ``ns`` for /diagnostics."""
        runs = self._trainers[ns]
        skipped = self._lines.left_out(ns, now)
        if skipped:  # the end of a burst: no later line will say it
            self.get_logger().info(f'{ns or "/"}: {skipped} evaluation lines left out '
                                   f'(see {names.decision_topic(ns)})')
        # The evaluation subscription's matched publishers: O(1), where a graph query
        # (count_publishers) walks every endpoint, O(trainers^2) per round: 1.6 s with 1,000
        # trainers, during which no evaluation was processed (bench_scale).
        publishers = self._subscriptions_by_ns[ns][0].get_publisher_count()
        if publishers:
            self._publisher_seen.add(ns)
        gone = ns in self._publisher_seen and publishers == 0
        return runs.current.status(
            now, self._stale_after_s, watched_since=self._watched_since[ns],
            publisher_gone=gone,
            extra=(('pending_writes', str(0 if self._writer is None else self._writer.pending)),
                   ('runs', str(len(runs))),
                   ('checkpoints_sent', str(self._serving.sent.get(ns, 0))),
                   ('fetches_refused', str(self._serving.refused.get(ns, 0)))))

    def destroy_node(self):
        if self._writer is not None:
            self._writer.close()
        return super().destroy_node()


def main(args=None):
    """Run the supervisor until Ctrl-C (exit 0) or shutdown; bad parameters exit 2."""
    # SIGINT stays Python's (ours: the first one only), SIGTERM is rclpy's. Once spinning, a
    # Ctrl-C sets an event the loop checks: rclpy's own SIGINT handler would shut the context
    # down under a callback halfway through (its next log line or publish fails, and the
    # executor logs that as FATAL), and a KeyboardInterrupt would land in the callback.
    interrupt_once(honour_ignored=True)
    executors = []

    def spin(node):
        # rclpy's logger finds each enabled line's caller with inspect, whose first lookup
        # scans every loaded module from disk: 60 ms, in the first revert's callback when the
        # log level hides the start-up lines (bench_scale). Paid here instead.
        inspect.getmodule(inspect.currentframe())
        # The events executor dispatches each message as it comes; the default one rebuilds
        # a wait set over every entity per wake, ~20 ms with 100 trainers (bench_scale).
        # Its spin() did not return here, and neither, once in a full test run, did
        # spin_until_future_complete(timeout) after SIGINT; so: spin_once until shutdown (it
        # walks every entity of the node in Python for each event, ~5% of the CPU with 1,000
        # trainers, but it stops).
        executor = EventsExecutor()
        executors.append(executor)
        executor.add_node(node)
        stop = stop_on_interrupt()
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=0.5)

    def close(node):
        # The executor first: an events executor destroyed while it still holds the node's
        # callbacks (a Ctrl-C that shut the context down inside spin_once) aborts the
        # process ("Destroying callback manager with callbacks remaining").
        while executors:
            executors.pop().shutdown()

    return run_node('supervisor', SupervisorNode, spin, close, args=args,
                    signals=SignalHandlerOptions.SIGTERM)


if __name__ == '__main__':
    raise SystemExit(main())
