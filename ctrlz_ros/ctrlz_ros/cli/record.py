"""``ctrlz record OUT.mcap [NS...]``: record the contract's topics into an MCAP file.

As ``ros2 bag record`` with rosbag2's MCAP storage writes them: ``ros2msg`` schemas (the
``.msg`` text followed by each dependency's, under a line of ``=`` and ``MSG: pkg/Name``),
channels with ``cdr`` message encoding, and the messages as the serialized CDR bytes that
arrived (raw subscriptions: nothing is decoded and re-encoded). Foxglove opens the file;
``mcap_ros2.reader.read_ros2_messages`` decodes it.
"""

import importlib
from pathlib import Path
import sys
import time

from ctrlz_msgs_py import names
from ctrlz_msgs_py.qos import (
    CHECKPOINT_QOS, DECISION_QOS, DIAGNOSTICS_QOS, EPISODE_RETURN_QOS, EVALUATION_QOS,
)

from . import CliError, FAILED, help_text

PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
              'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
SEPARATOR = '=' * 80

#: Per-namespace contract topics: (topic of a namespace, type, QoS, recorded only on request).
NAMESPACE_TOPICS = (
    (names.evaluation_topic, names.EVALUATION_TYPE, EVALUATION_QOS, False),
    (names.decision_topic, names.DECISION_TYPE, DECISION_QOS, False),
    (names.episode_return_topic, names.EPISODE_RETURN_TYPE, EPISODE_RETURN_QOS, False),
    (names.checkpoint_topic, names.CHECKPOINT_TYPE, CHECKPOINT_QOS, True),
)
GLOBAL_TOPICS = ((names.DIAGNOSTICS_TOPIC, names.DIAGNOSTICS_TYPE, DIAGNOSTICS_QOS),)


def _msg_file(type_name: str) -> Path:
    from ament_index_python.packages import get_package_share_directory
    package, _, name = type_name.split('/')
    return Path(get_package_share_directory(package)) / 'msg' / f'{name}.msg'


def dependencies(package: str, text: str):
    """:return: The non-primitive field types of a .msg text, as ``pkg/msg/Name``, in order."""
    found = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        field_type = line.split()[0]
        base = field_type.split('[', 1)[0].split('<=', 1)[0]
        if base in PRIMITIVES:
            continue  # constants are always primitive, so they end here too
        if '/' in base:
            pkg, _, name = base.partition('/')
            name = name.split('/')[-1]
        else:
            pkg, name = package, base
        found.append(f'{pkg}/msg/{name}')
    return found


def message_definition(type_name: str, read=None) -> str:
    """
    :param type_name: e.g. ``std_msgs/msg/Float64MultiArray``.
    :param read: ``type_name -> .msg text`` (default: the installed ``share/<pkg>/msg`` file).
    :return: The ros2msg schema text, as rosbag2 writes it.
    """
    read = read or (lambda t: _msg_file(t).read_text())
    text = read(type_name)
    parts, seen = [text.rstrip('\n')], {type_name}
    pending = dependencies(type_name.split('/')[0], text)
    while pending:
        dep = pending.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        dep_text = read(dep)
        package, _, name = dep.split('/')
        parts.append(f'{SEPARATOR}\nMSG: {package}/{name}\n{dep_text.rstrip()}')
        pending.extend(dependencies(package, dep_text))
    return '\n'.join(parts) + '\n'


def _qos_yaml(qos) -> str:
    # rosbag2 keeps each channel's QoS in its metadata, as YAML.
    return (f'- history: {int(qos.history)}\n  depth: {qos.depth}\n'
            f'  reliability: {int(qos.reliability)}\n  durability: {int(qos.durability)}\n')


def _message_class(type_name: str):
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


class Recorder:
    """Raw subscriptions to the contract topics, each message written as it arrives."""

    def __init__(self, node, path: str, namespaces, checkpoints: bool):
        from mcap.writer import CompressionType, Writer
        self._node = node
        self._file = open(path, 'wb')
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile='ros2', library='ctrlz record')
        self._schemas, self._topics, self._subscriptions = {}, set(), []
        self._checkpoints = checkpoints
        self._fixed = list(namespaces)
        self.counts = {}
        for topic, type_name, qos in GLOBAL_TOPICS:
            self._add(topic, type_name, qos)
        self.refresh()

    def refresh(self, discovered=()):
        """Subscribe to the topics of the given namespaces (or, with none fixed, those found)."""
        for ns in self._fixed or discovered:
            for topic_of, type_name, qos, optional in NAMESPACE_TOPICS:
                if not optional or self._checkpoints:
                    self._add(topic_of(ns), type_name, qos)

    def _add(self, topic, type_name, qos):
        if topic in self._topics:
            return
        self._topics.add(topic)
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding='ros2msg', data=message_definition(type_name).encode())
        channel = self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[type_name],
            metadata={'offered_qos_profiles': _qos_yaml(qos)})
        self.counts[topic] = 0

        def on_raw(data: bytes, topic=topic, channel=channel):
            now = time.time_ns()
            self._writer.add_message(channel_id=channel, log_time=now, publish_time=now,
                                     data=bytes(data), sequence=self.counts[topic])
            self.counts[topic] += 1
            if self.counts[topic] == 1:  # the operator sees what is arriving, once per topic
                print(f'receiving {topic}', flush=True)

        self._subscriptions.append(self._node.create_subscription(
            _message_class(type_name), topic, on_raw, qos, raw=True))

    def close(self):
        """Finish the file (call once the node no longer spins)."""
        self._writer.finish()
        self._file.close()


def run(args) -> int:
    from .session import ctrl_c_sets, Session, where
    if not args.out.endswith('.mcap'):
        raise CliError(f'{args.out}: the output file must end in .mcap', FAILED)
    namespaces = [names.normalize_namespace(ns) for ns in args.namespaces]
    recorder = None
    try:
        with Session('ctrlz_record') as session:
            recorder = Recorder(session.node, args.out, namespaces, args.checkpoints)
            which = ', '.join(n or '/' for n in namespaces) or 'every trainer found'
            print(f'recording to {args.out} ({which}); Ctrl-C stops', flush=True)
            started, warned = time.monotonic(), False
            with ctrl_c_sets() as stop:
                while not stop.is_set() and (args.duration <= 0
                                             or time.monotonic() - started < args.duration):
                    recorder.refresh(session.namespaces())
                    if not warned and time.monotonic() - started > args.timeout \
                            and not sum(recorder.counts.values()):
                        # Like ros2 bag record, keep waiting; but say why the file stays empty.
                        print(f'ctrlz record: nothing received in {args.timeout:g} s ({where()}); '
                              'still recording', file=sys.stderr, flush=True)
                        warned = True
                    stop.wait(0.5)
    finally:
        if recorder is not None:
            recorder.close()
    total = sum(recorder.counts.values())
    print(f'{args.out}: {total} messages on {len(recorder.counts)} topics')
    for topic, count in sorted(recorder.counts.items()):
        print(f'  {topic}: {count}')
    return 0


def add_parser(sub):
    p = sub.add_parser('record', help='record the contract topics into an MCAP file',
                       description=help_text(__doc__))
    p.add_argument('out', metavar='OUT.mcap', help='the file to write')
    p.add_argument('namespaces', nargs='*', metavar='NS',
                   help='trainer namespaces (default: every trainer found, as they appear)')
    p.add_argument('--checkpoints', action='store_true',
                   help='record the checkpoint topic too (megabytes per message)')
    p.add_argument('--duration', type=float, default=0.0,
                   help='stop after this many seconds (default: until Ctrl-C)')
    p.add_argument('--timeout', type=float, default=10.0,
                   help='warn when nothing has arrived after this many seconds (default 10)')
    p.set_defaults(run=run)
