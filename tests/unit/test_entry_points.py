"""The two entry points exit 0 on a Ctrl-C during their heavy imports, and only then.

A finder placed first on ``sys.meta_path`` raises what a Ctrl-C raises inside that import: a bare
KeyboardInterrupt (a Python import) or, as a pybind11 extension's import does (rclpy's
``_rclpy_pybind11``: CI met it), ``ImportError('initialization failed')`` raised from it. The
integration tests send a real SIGINT at start-up (tests/ros/test_trainer_lifecycle.py,
tests/ros/test_supervisor_lifecycle.py); which import it lands in depends on the machine's speed, so
this tier pins each case.
"""

import importlib.abc
import signal
import subprocess
import sys

from agent_node import trainer_main
from ctrlz_ros import supervisor_main
import pytest

ENTRY_POINTS = [(trainer_main, 'agent_node.trainer_node'),
                (supervisor_main, 'ctrlz_ros.supervisor_node')]


def _c_extension_interrupt() -> ImportError:
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as interrupt:
            raise ImportError('initialization failed') from interrupt
    except ImportError as exc:
        return exc


class _Failing(importlib.abc.MetaPathFinder):
    def __init__(self, name: str, exc: BaseException):
        self.name, self.exc = name, exc

    def find_spec(self, fullname, path=None, target=None):
        if fullname == self.name:
            raise self.exc
        return None


@pytest.fixture(autouse=True)
def _sigint_restored():
    # main() installs the entry point's SIGINT handler in this (pytest's) process.
    before = signal.getsignal(signal.SIGINT)
    yield
    signal.signal(signal.SIGINT, before)


@pytest.fixture
def failing_import(monkeypatch):
    def install(name: str, exc: BaseException):
        monkeypatch.delitem(sys.modules, name, raising=False)
        monkeypatch.setattr(sys, 'meta_path', [_Failing(name, exc), *sys.meta_path])
    return install


@pytest.mark.parametrize('entry, heavy', ENTRY_POINTS)
@pytest.mark.parametrize('make', [KeyboardInterrupt, _c_extension_interrupt],
                         ids=['interrupt', 'import-error-from-interrupt'])
def test_ctrl_c_during_the_heavy_import_exits_zero(failing_import, entry, heavy, make):
    failing_import(heavy, make())
    assert entry.main([]) == 0


@pytest.mark.parametrize('entry, heavy', ENTRY_POINTS)
def test_a_real_import_error_still_raises(failing_import, entry, heavy):
    failing_import(heavy, ImportError('libfoo.so: cannot open shared object file'))
    with pytest.raises(ImportError, match='libfoo'):
        entry.main([])


@pytest.mark.parametrize('entry', [trainer_main, supervisor_main])
def test_only_the_first_sigint_interrupts(entry):
    # The terminal's and ros2 launch's SIGINTs, milliseconds apart: the second must not raise
    # into the first one's cleanup (tests/ros/test_*_lifecycle.py send both to the real nodes).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    entry.interrupt_once()
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)
    signal.raise_signal(signal.SIGINT)  # ignored: no exception
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # kept through Python's exit


@pytest.mark.parametrize('entry', [trainer_main, supervisor_main])
def test_a_sigint_ignored_from_the_start_stays_ignored(entry):
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # as `cmd &` in a script starts it
    entry.interrupt_once()
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_a_ctrl_c_that_escapes_main_exits_zero_without_a_traceback():
    # Under load the one KeyboardInterrupt can land in main's own `except` or `finally` (after
    # rclpy's handler has shut the context down and spin_once raised RCLError): uncaught, Python
    # re-raises SIGINT on itself (exit -2, a traceback). run() ends it as the Ctrl-C it is.
    from ctrlz_msgs_py.entry import run
    signal.signal(signal.SIGINT, signal.default_int_handler)

    def main(args):
        try:
            raise RuntimeError('failed to initialize wait set: the given context is not valid')
        except RuntimeError:
            raise KeyboardInterrupt

    try:
        code = run(lambda: main, [])
    except KeyboardInterrupt:  # not raised out of the test: it would stop pytest itself
        pytest.fail('the KeyboardInterrupt escaped run()')
    assert code == 0
    with pytest.raises(RuntimeError, match='not a Ctrl-C'):  # anything else still raises
        run(lambda: lambda args: (_ for _ in ()).throw(RuntimeError('not a Ctrl-C')), [])


def test_a_node_that_keeps_sigint_honours_it_even_when_inherited_ignored():
    # The supervisor leaves SIGINT to Python; started by `cmd &` or under a runner that ignores
    # SIGINT, it must still stop on launch's SIGINT, as rclpy's own handler made it do.
    from ctrlz_msgs_py.entry import interrupt_once, stop_on_interrupt
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    interrupt_once(honour_ignored=True)
    stop = stop_on_interrupt()
    signal.raise_signal(signal.SIGINT)  # spinning: sets the event, raises nothing
    assert stop.is_set() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN


# A node that waits for its Ctrl-C, started through run() as both entry points are.
WAITS_FOR_CTRL_C = """
import sys, time
from ctrlz_msgs_py.entry import run
def main(args):
    print('ready', flush=True)
    while True:
        time.sleep(0.05)  # the node's work
sys.exit(run(lambda: main, []))
"""


def test_a_sigint_blocked_in_the_inherited_signal_mask_still_stops_the_node():
    # Ray starts its workers with SIGINT blocked (a preexec_fn), and the mask survives exec:
    # a node started from a Ray task held its SIGINT pending until SIGTERM or SIGKILL.
    proc = subprocess.Popen(
        [sys.executable, '-c', WAITS_FOR_CTRL_C], stdout=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}))
    try:
        assert proc.stdout.readline().strip() == 'ready'
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0  # the Ctrl-C, not a SIGTERM's or SIGKILL's end
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
