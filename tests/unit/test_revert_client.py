"""The supervisor's readiness check of a trainer's revert service (``RevertClient.prepare``):
off the revert path, and at most once a second while the service is absent, not once per
evaluation (it is a graph query that walks every endpoint: 2 ms with 300 trainers).

A real supervisor node in this process (see ``inprocess_supervisor``), and a real service.
"""

import time

from ctrlz_msgs_py import names
from ctrlz_msgs_py.convert import evaluation_to_msg
from ctrlz_msgs_py.polling import poll
from ctrlz_msgs_py.records import Evaluation
from ctrlz_ros.revert_client import PREPARE_PERIOD_S
from rcl_interfaces.srv import SetParametersAtomically
import rclpy


def rising(i: int):
    return evaluation_to_msg(Evaluation(i, tuple(float(10 * i + j) for j in range(20))))


def test_an_absent_service_is_asked_about_once_a_second_and_a_present_one_found(
        inprocess_supervisor):
    node = inprocess_supervisor('/absent', threshold=0.0)
    reverts = node._reverts
    client = reverts._clients['/absent']
    asked = []
    real = client.service_is_ready

    def counted():
        asked.append(time.monotonic())
        return real()

    client.service_is_ready = counted
    callback = node._evaluation_callback('/absent')
    began = time.monotonic()
    for i in range(200):
        callback(rising(i))
    spent = time.monotonic() - began
    assert '/absent' not in reverts._ready
    assert 1 <= len(asked) <= 1 + int(spent / PREPARE_PERIOD_S) + 1, (len(asked), spent)

    # The trainer's service appears: the next check after the period finds it.
    server = rclpy.create_node('revert_server', context=node.context)
    try:
        server.create_service(SetParametersAtomically, names.revert_service('/absent'),
                              lambda request, response: response)
        assert poll(real, timeout=10.0)  # discovered
        # The check the absent answer scheduled is due (its period is over).
        assert poll(lambda: time.monotonic() >= reverts._next_check['/absent'],
                    timeout=PREPARE_PERIOD_S + 5.0)
        callback(rising(200))
        assert '/absent' in reverts._ready
        before = len(asked)
        for i in range(201, 230):
            callback(rising(i))
        assert len(asked) == before  # found ready: not asked again
    finally:
        server.destroy_node()
