"""No silent failure (issue 25, item 10): a trainer whose evaluations reach no supervisor, one on
a namespace no supervisor watches, a key on the supervisor only, and a keyless supervisor that
receives signed input each say so, within the first evaluation period."""

import numpy as np

from ctrlz_msgs_py import names
from ctrlz_msgs_py.awaiting import TIMEOUT
from ctrlz_msgs_py.client import TrainerLink
from ctrlz_msgs_py.qos import DECISION_QOS, EVALUATION_QOS
from diagnostic_msgs.msg import DiagnosticStatus
from std_msgs.msg import Float64MultiArray

from conftest import wait_for
from test_supervisor_ros import start
from test_trainer_lifecycle import start_trainer


KEY = b'a shared secret of 32 bytes.....\n'


class Lines:
    """Stands in for a node's logger: keeps what is said, by severity."""

    def __init__(self):
        self.lines = []

    def info(self, text, **_):
        self.lines.append(('info', text))

    def warning(self, text, **_):
        self.lines.append(('warning', text))

    def error(self, text, **_):
        self.lines.append(('error', text))

    def said(self, level: str) -> str:
        return '\n'.join(text for severity, text in self.lines if severity == level)


def state(value: float):
    return {'actor/w': np.full((4, 3), value, np.float32)}


def _link(node, **kwargs):
    # No grace: each test waits for the matching it needs itself.
    link = TrainerLink(node, run_id='quiet-run', audience_grace_s=0.0, **kwargs)
    link._log = link.decisions._log = Lines()
    return link


def test_evaluations_to_nobody_are_said_once(ros_context):
    link = _link(ros_context.node('my_loop', namespace='/lonely'))
    link.publish_evaluation([1.0, 2.0], state(0))
    assert link.audience == 'nobody'
    warned = link._log.said('warning')
    assert 'checkpoint 0: evaluation published to nobody' in warned
    assert '/lonely/ctrlz/evaluation' in warned
    link.publish_evaluation([1.0, 2.0], state(1))
    assert len(link._log.lines) == 1  # said once, not per evaluation


def test_a_namespace_no_supervisor_watches_is_said_then_its_supervisor(ros_context):
    # Somebody hears the evaluations (ros2 topic echo, ctrlz record), no supervisor decides.
    link = _link(ros_context.node('my_loop', namespace='/unwatched'))
    observer = ros_context.node('observer')
    observer.create_subscription(Float64MultiArray, names.evaluation_topic('/unwatched'),
                                 lambda msg: None, EVALUATION_QOS)
    wait_for(lambda: link._evaluation_pub.get_subscription_count() > 0, 30, 'the echo matched')
    link.publish_evaluation([1.0, 2.0], state(0))
    assert link.audience == 'unwatched'
    warned = link._log.said('warning')
    assert 'no decision publisher on /unwatched/ctrlz/decision is matched' in warned
    assert 'no supervisor watches /unwatched' in warned
    # A supervisor for the namespace (its decision publisher) appears: said too.
    observer.create_publisher(DiagnosticStatus, names.decision_topic('/unwatched'),
                              DECISION_QOS)
    wait_for(lambda: link.decisions.supervised, 30, 'the decision publisher matched')
    link.publish_evaluation([1.0, 2.0], state(1))
    assert link.audience == 'watched'
    assert 'checkpoint 1: a supervisor watches /unwatched now' in link._log.said('info')


def test_a_real_supervisor_on_another_namespace_leaves_the_trainer_saying_so(processes,
                                                                            ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]')
    link = _link(ros_context.node('my_loop', namespace='/r2'))
    wait_for(lambda: 'supervising' in sup.output(), 60, 'the supervisor up', proc=sup)
    link.publish_evaluation([1.0, 2.0], state(0))
    assert link.audience == 'nobody'
    assert 'other namespaces than /r2' in link._log.said('warning')


def test_a_key_on_the_supervisor_only_names_the_refused_signature(processes, ros_context,
                                                                  tmp_path):
    key = tmp_path / 'key'
    key.write_bytes(KEY)
    sup = start(processes, ros_context.domain_id, 'trainers:=["/keyless"]',
                f'auth_key_file:={key}')
    link = _link(ros_context.node('my_loop', namespace='/keyless'))
    wait_for(lambda: link.decisions.supervised, 30, 'the supervisor matched', proc=sup)
    link.publish_evaluation([1.0, 2.0], state(0))
    assert link.await_decision(0, 1.0) == TIMEOUT
    warned = link._log.said('warning')
    assert 'no decision for checkpoint 0 within 1 s' in warned
    assert 'signature refused' in warned and 'this trainer signs nothing' in warned
    wait_for(lambda: 'unauthenticated evaluation dropped' in sup.output(), 30,
             "the supervisor's side of it", proc=sup)


def test_a_keyless_supervisor_says_it_is_not_checking_signed_input(processes, ros_context,
                                                                   tmp_path):
    key = tmp_path / 'key'
    key.write_bytes(KEY)
    sup = start(processes, ros_context.domain_id, 'trainers:=["/signed"]')
    link = _link(ros_context.node('my_loop', namespace='/signed'), auth_key_file=str(key))
    wait_for(lambda: link.decisions.supervised, 30, 'the supervisor matched', proc=sup)
    for i in range(2):
        link.publish_evaluation([1.0, 2.0], state(i))
    wait_for(lambda: 'checkpoint 1 evaluated' in sup.output(), 30, 'both evaluations', proc=sup)
    out = sup.output()
    assert out.count('this supervisor has no auth_key_file: it is not checking them') == 1, out


def test_the_trainer_node_says_its_evaluations_reach_nobody(processes, domain_id):
    trainer = start_trainer(processes, domain_id, 'eval_episodes:=5', ns='/alone')
    wait_for(lambda: 'evaluation published to nobody' in trainer.output(), 120,
             'the warning', proc=trainer)
