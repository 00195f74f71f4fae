"""Named QoS profiles of the contract.

Publishers and subscribers of one topic must use the same profile (or compatible ones);
trainers in other languages should copy these settings.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Episode returns are a plot feed: reliable so plots have no holes, volatile.
EPISODE_RETURN_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

#: Evaluations drive the decision: reliable, and transient-local with a deep history so a
#: supervisor that starts (or restarts) late still receives the recent ones. The supervisor
#: drops ids it already holds, so the replay is harmless. The depth is sized for bursts: an
#: evaluation is a few hundred bytes, and a writer whose history fills overwrites samples not
#: yet acknowledged (the supervisor counts those as missed_evaluations, from id gaps).
EVALUATION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=4096,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Checkpoints are large: reliable, transient-local for the latest few, so a late joiner gets
#: the current weights without the trainer holding a long queue of megabyte messages.
CHECKPOINT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=4,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: /diagnostics as diagnostic_aggregator and rqt_robot_monitor expect it.
DIAGNOSTICS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

#: Decisions are events: reliable, so a recorder or a watcher misses none while it runs, and
#: transient-local for the last 100, so one that joins (or matches) a moment late still gets
#: the recent ones. The durable record of all of them is the store's decisions.csv.
DECISION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: A trainer's end of run (``<ns>/ctrlz/finished``): reliable, transient-local with depth 1, so
#: that a supervisor whose subscription matches a moment late still receives it (the trainer
#: waits, briefly, for it to be acknowledged before it leaves).
FINISHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: The revert service (trainer side): a deep request queue, so that a flood of requests
#: cannot push the supervisor's request out before the trainer takes it.
REVERT_SERVICE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

#: A checkpoint sent back by the supervisor (resume, or a revert target the trainer no longer
#: holds): reliable, and transient-local with depth 1, so that a trainer whose subscription
#: matches only after the send (discovery is asynchronous) still receives it.
RESTORE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
