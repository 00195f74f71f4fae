"""Shared fixtures: an isolated ROS domain per test, real node processes, their cleanup.

Two tiers, one folder each: ``tests/unit`` (pure: no ROS graph, fast, many) and ``tests/ros``
(integration: real nodes in separate processes, each test in its own domain). The folder sets the
``ros`` marker (:func:`pytest_collection_modifyitems`), so ``-m "not ros"`` and ``tests/unit``
select the same tests.

Every test that touches ROS gets a ROS_DOMAIN_ID of its own (so concurrent test runs on one
machine do not see each other) and keeps DDS discovery on localhost. Node processes are
started by the tooling's launcher (:class:`experiments.launch.NodeProcess`), as the runner and
the demo start theirs, and stopped by the fixture whatever the test's outcome.
"""

import os
from pathlib import Path
import sys

import pytest

from experiments.domains import DomainPool
from experiments.launch import node_env, NodeProcess  # tests import NodeProcess too
from ctrlz_msgs_py.polling import poll

# The conformance kit's fixtures (ctrlz_probe, ctrlz_domain_id), as its users load them.
pytest_plugins = ['ctrlz_msgs_py.testing']

# Never multicast off this machine, whatever the caller's shell says.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# The venv is the ament prefix of our packages (pip lays out share/ament_index there).
if str(Path(sys.prefix)) not in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
    os.environ['AMENT_PREFIX_PATH'] = os.pathsep.join(
        p for p in (sys.prefix, os.environ.get('AMENT_PREFIX_PATH', '')) if p)

# Fast DDS uses ports 7400 + 250 * domain + ..., so domains stay <= 232. Tests take 10..139,
# below the experiment runner's 140..229 (experiments.domains.DOMAIN_RANGE), so that a test run
# beside a running grid never sees (or reverts) the grid's trainers. The ids come from the
# runner's DomainPool, whose machine-wide flock per id keeps two test runs on one machine (two
# checkouts, say) from ever sharing a domain while a test holds it.
TEST_DOMAINS = (10, 139)
_POOL = DomainPool(*TEST_DOMAINS)

#: Every test under this folder is an integration test: it gets the ``ros`` marker.
ROS_TESTS = Path(__file__).resolve().parent / 'ros'


def pytest_collection_modifyitems(items):
    """The folder sets the marker: ``ros`` on every test under tests/ros, on none elsewhere."""
    for item in items:
        if ROS_TESTS in Path(item.path).resolve().parents:
            item.add_marker(pytest.mark.ros)


@pytest.fixture
def domain_id():
    """A ROS domain id no other live test on this machine uses, held until the test ends."""
    domain = _POOL.acquire()
    yield domain
    _POOL.release(domain)


def ros_env(domain: int) -> dict:
    """:return: The environment for a node process in ``domain`` (the launcher's)."""
    return node_env(domain)


@pytest.fixture
def processes(tmp_path):
    """Start node processes; every one is stopped when the test ends."""
    started = []

    def start(argv, domain, name='node', env=None):
        proc = NodeProcess(argv, domain, tmp_path / f'{name}-{len(started)}.log', env)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.stop(timeout=10.0)


@pytest.fixture
def ros_context(domain_id):
    """An rclpy Context of the test's own, in its own domain, spun in a background thread
    (the conformance kit's :class:`~ctrlz_msgs_py.testing.SpunContext`: ``.node(name)``,
    ``.domain_id``)."""
    # Imported here, not at the top: pytest_plugins loads the kit first, with its asserts
    # rewritten (a module imported before that cannot be).
    from ctrlz_msgs_py.testing import SpunContext
    with SpunContext(domain_id) as ros:
        yield ros


def wait_for(predicate, timeout: float, what: str, interval: float = 0.05, proc=None):
    """Poll ``predicate`` until truthy; fail the test with ``what`` (and the log) on timeout,
    or at once when ``proc`` exits."""
    value = poll(predicate, timeout, interval,
                 give_up=None if proc is None else lambda: not proc.alive())
    if value:
        return value
    if proc is not None and not proc.alive():
        pytest.fail(f'{what}: process exited with {proc.proc.returncode}\n{proc.output()}')
    tail = f'\n--- log ---\n{proc.output()[-4000:]}' if proc is not None else ''
    pytest.fail(f'timed out after {timeout} s waiting for {what}{tail}')


def call_until_answered(client, request, timeout: float, what: str, every: float = 5.0,
                        proc=None):
    """
    Send ``request`` on ``client`` once it sees its server, and again every ``every`` s until
    one copy is answered; :return: that future. Only for requests whose repetition the test
    tolerates (a refusal; a revert to the same checkpoint): ``service_is_ready`` says the
    client matched the server's request reader, not that the server matched the client's
    response reader, so one answer can be dropped ("failed to send response (timeout)"), and
    a server that died can linger in the graph until its DDS lease ends.
    """
    futures = []

    def answered():
        done = next((f for f in futures if f.done()), None)
        if done is not None or not client.service_is_ready():
            return done
        if not futures or poll(futures[-1].done, every) is None:
            futures.append(client.call_async(request))
        return next((f for f in futures if f.done()), None)
    return wait_for(answered, timeout, what, proc=proc)


@pytest.fixture
def inprocess_supervisor(domain_id):
    """
    Make real :class:`~ctrlz_ros.supervisor_node.SupervisorNode` objects in this process (a
    context of their own, in the test's domain, not spun: tests drive their callbacks, as
    ``benchmarks.bench_ingest`` does). ``make(namespace, **parameters)``; destroyed at the end.
    """
    import gc
    import rclpy
    from rclpy.parameter import Parameter
    from ctrlz_ros.supervisor_node import SupervisorNode
    made = []

    def make(namespace: str, **params):
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain_id)
        overrides = [Parameter('trainers', value=[namespace])]
        overrides += [Parameter(name, value=value) for name, value in params.items()]
        node = SupervisorNode(context=context, parameter_overrides=overrides)
        made.append((node, context))
        return node

    yield make
    for node, context in made:
        node.destroy_node()
        rclpy.shutdown(context=context)
    gc.unfreeze()  # freeze_heap: the rest of the test session collects as usual
