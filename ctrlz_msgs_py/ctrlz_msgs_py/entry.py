"""The nodes' entry points: light enough (stdlib only) to catch a Ctrl-C during the heavy
imports, only the first SIGINT interrupts, and SIGUSR1 dumps every thread's stack.

``agent_node.trainer_main`` and ``ctrlz_ros.supervisor_main`` are each :func:`run` of their
node's ``main``: importing a node module (torch, Gymnasium, MuJoCo, rclpy) takes seconds, and a
Ctrl-C then raises KeyboardInterrupt from inside an import; here that is an ordinary exit 0
like any other Ctrl-C.

:func:`phase` marks the phases (``import``, ``init``, ``node``; the supervisor's ``evaluation``
callback) where a test can stop a node with ``CTRLZ_PAUSE_AT``, so that its signal lands in that
phase whatever the machine's speed (tests/ros/test_*_lifecycle.py).

:func:`dump_stacks_on` (first thing in :func:`run`): SIGUSR1 makes ``faulthandler`` write every
thread's Python stack to stderr, which the launcher sends to the node's log; the launcher asks
for it before it escalates a stop past SIGINT (``experiments.launch.NodeProcess.stop``). The
dump is written from the C signal handler, so it comes even while Python code never returns to
the interpreter loop (a C++ wait, a blocked join), and the node carries on as before.
"""

import faulthandler
import os
import signal
import sys
import threading
from typing import Callable, Optional, Sequence

#: The start-up phases, in order: before the node module's heavy imports; after ``rclpy.init``;
#: once the node is built, before it spins.
PHASES = ('import', 'init', 'node')
#: The phase to pause at, read once: phase() is also called per evaluation (a hot path).
_PAUSE_AT = os.environ.get('CTRLZ_PAUSE_AT')


def dump_stacks_on(sig: int = signal.SIGUSR1) -> bool:
    """
    Make ``sig`` write every thread's Python stack to stderr (``faulthandler``); the process
    goes on. :return: Whether it was registered (not where stderr is no file, e.g. captured).
    """
    try:
        faulthandler.register(sig, all_threads=True, file=sys.stderr)
    except (AttributeError, ValueError, OSError):  # no fileno() (io.UnsupportedOperation)
        return False
    return True


def interrupt_once(honour_ignored: bool = False) -> None:
    """
    Make the first SIGINT raise KeyboardInterrupt, as Python's own handler does, and ignore
    every later one.

    A terminal's Ctrl-C and ``ros2 launch``'s forwarded SIGINT reach a node milliseconds apart.
    A second KeyboardInterrupt raised while the first is handled lands in rclpy's C++ (a
    callback or a destructor during destroy_node: pybind11 aborts with ``terminate called``),
    cuts the cleanup short, or, once Python has reset SIGINT at exit, kills the process. A
    SIGINT ignored from the start (``cmd &`` in a script) stays ignored, unless
    ``honour_ignored``: a node that leaves SIGINT to Python (the supervisor) must stop on the
    SIGINT of ``ros2 launch`` or a runner whatever it inherited, as rclpy's handler did.
    """
    current = signal.getsignal(signal.SIGINT)
    if current is not signal.default_int_handler and not (
            honour_ignored and current is signal.SIG_IGN):
        return
    _interrupted.clear()
    _soft.clear()
    _stop.clear()
    signal.signal(signal.SIGINT, _on_sigint)


#: Set by the first SIGINT once :func:`stop_on_interrupt` was called (a node spinning).
_stop = threading.Event()
_soft = []  # non-empty once the first SIGINT should set _stop instead of raising
_interrupted = []


def _on_sigint(signum, frame):
    if _interrupted:  # a second signal tripped before SIG_IGN took over
        return
    _interrupted.append(signum)
    # SIG_IGN, not a Python function: Python keeps it through its own shutdown.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if _soft:
        _stop.set()
        return
    raise KeyboardInterrupt


def stop_on_interrupt() -> threading.Event:
    """
    From now on the first SIGINT sets the returned event instead of raising: for a node's spin
    loop, whose callbacks a KeyboardInterrupt would otherwise hit halfway (rclpy's executor logs
    it as FATAL with a stack). The loop checks the event and stops; the node is then destroyed
    with its context still valid. Call it after :func:`interrupt_once`, before the loop, in a
    process whose ``rclpy.init`` left SIGINT to Python (``SignalHandlerOptions.SIGTERM``).
    A SIGINT ignored from the start stays ignored (the event is never set).
    """
    _soft.append(True)
    if _interrupted:  # the Ctrl-C came before: stop at once
        _stop.set()
    return _stop


def phase(name: str) -> None:
    """
    A fault-injection point: when the environment's ``CTRLZ_PAUSE_AT`` names this phase, say
    ``ctrlz: paused at <name>`` and wait there until a signal ends the process (a Ctrl-C raises
    KeyboardInterrupt here, as it would in the phase's own work; in a spinning node's callback it
    sets :func:`stop_on_interrupt`'s event, and the callback returns). Otherwise nothing.
    """
    if _PAUSE_AT != name:
        return
    print(f'ctrlz: paused at {name} (CTRLZ_PAUSE_AT)', flush=True)
    while not _stop.wait(0.05):  # a Ctrl-C raises here, or, once spinning, sets _stop
        pass


def run(load_main: Callable[[], Callable], args: Optional[Sequence[str]] = None) -> int:
    """
    :param load_main: Imports the node module and returns its ``main``.
    :return: The node's exit code; 0 for a Ctrl-C while importing it.
    """
    dump_stacks_on()  # the launcher's SIGUSR1 before it escalates a stop: stacks in the log
    # Honoured even if inherited as ignored (`cmd &` in a script, a runner, CI under nohup): a
    # node stops on the SIGINT of ros2 launch, a runner or a test whoever started it, as
    # rclpy's own handler made it do once initialized.
    interrupt_once(honour_ignored=True)
    try:
        # Unblocked too, once the handler is in place: a signal mask survives exec, and Ray
        # starts its workers with SIGINT blocked, so a node started from a Ray task held every
        # SIGINT pending until SIGTERM (rclpy's) or SIGKILL. One that came early runs here.
        signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGINT, signal.SIGTERM))
        phase('import')
        node_main = load_main()
    except (KeyboardInterrupt, ImportError) as exc:
        # A Ctrl-C inside a pybind11 extension's import (rclpy's, torch's) comes out as
        # ImportError('initialization failed') raised from the KeyboardInterrupt.
        if isinstance(exc, KeyboardInterrupt) or isinstance(exc.__cause__, KeyboardInterrupt):
            return 0
        raise
    try:
        return node_main(args)
    except KeyboardInterrupt:
        # The one Ctrl-C, raised where main's handlers no longer catch it: rclpy's handler
        # shuts the context down at once, and Python raises KeyboardInterrupt at the next
        # bytecode, which can be inside main's `except` (spin_once's RCLError on the dead
        # context, under load) or its `finally`, which has then run. Uncaught, Python would
        # re-raise SIGINT on itself and exit -2 with a traceback.
        return 0
