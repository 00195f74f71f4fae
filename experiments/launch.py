"""One node launcher: start a ctrlz node as ``ros2 run`` does, in a ROS domain of its own, wait
until it is on the graph, and stop it with a bounded escalation.

The experiment runner, the demo and the test fixtures (``tests/conftest.py``) all start their
nodes here.

- **Found** as ``ros2 run`` finds it: ``get_package_prefix(pkg)/lib/<pkg>/<exe>``, the ament
  index under the venv prefix (:func:`executable`).
- **Environment** (:func:`node_env`): the ``ROS_DOMAIN_ID`` given, discovery on localhost only
  (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), the venv's ``bin`` first on ``PATH`` (the
  node scripts start with ``#!/usr/bin/env python3``) and the venv on ``AMENT_PREFIX_PATH``.
- **On the graph** (:meth:`NodeProcess.wait_on_graph`): a hidden probe node of our own in the
  same domain sees the node's name.
- **Stop** (:meth:`NodeProcess.stop`): SIGINT (as Ctrl-C), then SIGTERM, then SIGKILL, each
  after a bounded wait, to the node's process group (it runs in a session of its own).
  :func:`stop_together` stops several at once (one node's bound, not the sum), and
  :func:`stop_all` whatever this process started and is still running.
- **Evidence of a stop that had to escalate**: before each escalation step, a line in the
  node's log with the kernel's state of SIGINT there; a node that catches SIGUSR1 (the entry
  points register ``faulthandler`` for it, :func:`ctrlz_msgs_py.entry.dump_stacks_on`) is sent
  SIGUSR1 and given :data:`DUMP_WAIT_S` to write every thread's Python stack into its log.
  Once it has ended, its log is copied to :data:`KEPT_LOGS` (a rerun deletes an unfinished
  run's folder) and stderr says where.
- **Domains**: each node gets the id it is given; :class:`experiments.domains.DomainPool`
  hands them out.
"""

import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Mapping, Optional, Sequence

#: The signal that makes a node write every thread's stack to its log (ctrlz_msgs_py.entry).
DUMP_SIGNAL = signal.SIGUSR1
#: Seconds a node gets to write that dump before the escalation goes on.
DUMP_WAIT_S = 1.0
#: Where the log of a node whose stop had to escalate is copied (outside the run folders).
KEPT_LOGS = Path(tempfile.gettempdir()) / 'ctrlz-escalated'


# --- where a node is, and its environment ------------------------------------------------

def executable(package: str, name: str) -> Path:
    """:return: ``<prefix>/lib/<package>/<name>``, exactly what ``ros2 run`` starts."""
    from ament_index_python.packages import get_package_prefix
    path = Path(get_package_prefix(package)) / 'lib' / package / name
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f'{path} is missing or not executable; run `make install`')
    return path


def node_argv(package: str, name: str, *ros_args: str) -> List[str]:
    """:return: The command line of ``ros2 run package name --ros-args *ros_args``."""
    return [str(executable(package, name)), '--ros-args', *ros_args]


def check_nodes_installed() -> None:
    """
    Check that both node executables are where ``ros2 run`` looks.

    :raises LookupError: If a package is not in the ament index.
    :raises OSError: If an executable is missing.
    """
    executable('agent_node', 'trainer')
    executable('ctrlz_ros', 'supervisor')


def node_env(domain: int, extra: Optional[Mapping[str, str]] = None) -> Dict[str, str]:
    """:return: The environment of a node process in ROS domain ``domain``, plus ``extra``."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(int(domain))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_COLORIZED_OUTPUT'] = '0'
    bin_dir = str(Path(sys.executable).parent)
    path = env.get('PATH', '')
    if not path.split(os.pathsep)[:1] == [bin_dir]:
        env['PATH'] = os.pathsep.join(p for p in (bin_dir, path) if p)
    prefixes = env.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
    if sys.prefix not in prefixes:
        env['AMENT_PREFIX_PATH'] = os.pathsep.join(p for p in [sys.prefix, *prefixes] if p)
    env.update(extra or {})
    return env


# --- a node process ----------------------------------------------------------------------

_LIVE: set = set()
_LIVE_LOCK = threading.Lock()
#: rclpy's init and shutdown of the graph probes, one at a time (runner threads probe at once).
_PROBE_LOCK = threading.Lock()


class NodeProcess:
    """
    A node in a process (and session) of its own, stdout and stderr to ``log_path``.

    :param env: The whole environment; default :func:`node_env` of ``domain``.
    """

    def __init__(self, argv: Sequence[str], domain: int, log_path: Path,
                 env: Optional[Mapping[str, str]] = None, cwd: Optional[Path] = None):
        self.argv = [str(a) for a in argv]
        # One SIGINT only, whoever stops it (a run's pair and the runner's stop_all may at
        # once): a second one would interrupt the node's own cleanup.
        self._interrupted = False
        self._interrupt_lock = threading.Lock()
        self._stop_sent_at: Optional[float] = None  # monotonic time of the stop's first signal
        self.log_path = Path(log_path)
        #: The copy of the log kept after a stop that had to escalate (None otherwise).
        self.kept_log: Optional[Path] = None
        self.domain = int(domain)
        self._log = open(self.log_path, 'wb')
        with _LIVE_LOCK:
            self.proc = subprocess.Popen(
                self.argv, env=dict(env) if env is not None else node_env(domain),
                stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True, cwd=cwd)
            _LIVE.add(self)

    def poll(self) -> Optional[int]:
        return self.proc.poll()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        """:return: Everything the node has written so far."""
        if not self._log.closed:
            self._log.flush()
        try:
            return self.log_path.read_text(errors='replace')
        except OSError:
            return ''

    def wait_on_graph(self, node: str, namespace: str = '/', timeout: float = 30.0,
                      stop: Optional[threading.Event] = None) -> bool:
        """
        Wait until the node ``namespace``/``node`` is on the graph of this process's domain.

        :return: True once it is; False if the process exited, ``stop`` was set or ``timeout``
            seconds passed first.
        """
        deadline = time.monotonic() + timeout
        with _GraphProbe(self.domain) as probe:
            while not probe.sees(node, namespace):
                if not self.alive() or (stop is not None and stop.is_set()):
                    return False
                if time.monotonic() > deadline:
                    return False
                time.sleep(0.1)
        return True

    def stop(self, sig: int = signal.SIGINT, timeout: float = 15.0,
             escalate_s: float = 5.0) -> Optional[int]:
        """
        Stop it: ``sig`` (SIGINT, as Ctrl-C), after ``timeout`` s SIGTERM, after ``escalate_s``
        more SIGKILL; a SIGINT sent before (:func:`stop_together`) is not sent again. Before
        each escalation (unless ``sig`` is SIGKILL) the node is asked for a stack dump
        (:meth:`dump_stacks`), and at the end its log is kept (:meth:`_keep_log`).
        :return: The exit code (None only if even SIGKILL did not end it).
        """
        steps = [(sig, timeout)] + [(s, escalate_s) for s in (signal.SIGTERM, signal.SIGKILL)
                                    if s != sig]
        escalated = []  # the signals sent after the first one
        for step_sig, wait_s in steps:
            if self.proc.poll() is not None:
                break
            if step_sig == signal.SIGINT:
                self.interrupt()
            elif step_sig == sig:
                self._stop_sent_at = time.monotonic()
                self._signal(sig)
            else:
                if sig != signal.SIGKILL:
                    waited = time.monotonic() - (self._stop_sent_at or time.monotonic())
                    sent = ', '.join([signal.Signals(sig).name, *escalated])
                    self.dump_stacks(f'no exit {waited:.1f} s after {sent}')
                    if self.proc.poll() is not None:
                        break
                escalated.append(signal.Signals(step_sig).name)
                self._signal(step_sig)
            try:
                self.proc.wait(wait_s)
            except subprocess.TimeoutExpired:
                continue
        if not self._log.closed:
            self._log.close()
        with _LIVE_LOCK:
            _LIVE.discard(self)
        if escalated and sig != signal.SIGKILL:
            self._keep_log(signal.Signals(sig).name, escalated)
        return self.proc.poll()

    def dump_stacks(self, why: str, wait_s: float = DUMP_WAIT_S) -> bool:
        """
        Ask the node for every thread's Python stack in its log: a marker line, with what the
        kernel says of SIGINT there (:func:`_signal_state`; an entry point ignores every
        SIGINT after its first, a ``blocked`` one is never delivered), then :data:`DUMP_SIGNAL`
        to the node alone (not its group), then up to ``wait_s`` s for it to write. Only to a
        node that catches that signal: to any other process its default action is to end it.

        :return: Whether the dump was asked for.
        """
        why += f' (SIGINT there: {_signal_state(self.proc.pid, signal.SIGINT)})'
        if not _signal_state(self.proc.pid, DUMP_SIGNAL).startswith('caught'):
            self._note(f'{why}; no stack dump ({DUMP_SIGNAL.name} not handled there)')
            return False
        self._note(f'{why}: {DUMP_SIGNAL.name}, every thread\'s stack follows')
        try:
            os.kill(self.proc.pid, DUMP_SIGNAL)
            self.proc.wait(wait_s)  # faulthandler writes at once; under load it may wait a bit
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
        return True

    def _note(self, text: str) -> None:
        """One line of the launcher's own in the node's log (the same file, appended)."""
        if not self._log.closed:
            self._log.write(f'--- launch: {text} ---\n'.encode())
            self._log.flush()

    def _keep_log(self, first: str, escalated: List[str]) -> None:
        """Copy the log of a stop that had to escalate to :data:`KEPT_LOGS`; say where."""
        name = f'{time.strftime("%Y%m%d-%H%M%S")}-d{self.domain}-p{self.proc.pid}'
        try:
            KEPT_LOGS.mkdir(parents=True, exist_ok=True)
            self.kept_log = KEPT_LOGS / f'{name}-{self.log_path.name}'
            shutil.copyfile(self.log_path, self.kept_log)
        except OSError as exc:
            self.kept_log = None
            where = f'{self.log_path} (not copied: {exc})'
        else:
            where = str(self.kept_log)
        print(f'launch: {Path(self.argv[0]).name} (pid {self.proc.pid}, domain {self.domain}) '
              f'sat out {first}; sent {", ".join(escalated)}; exit {self.proc.poll()}; its log, '
              f'with a stack dump where it could give one: {where}', file=sys.stderr, flush=True)

    def interrupt(self) -> None:
        """Send SIGINT (as Ctrl-C), unless it was sent before."""
        with self._interrupt_lock:
            if not self._interrupted:
                self._interrupted = True
                self._stop_sent_at = time.monotonic()
                self._signal(signal.SIGINT)

    def _signal(self, sig: int) -> None:
        try:
            os.killpg(self.proc.pid, sig)  # its own session: the group is the node (and kids)
        except (ProcessLookupError, PermissionError):
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass


def _signal_state(pid: int, sig: int) -> str:
    """
    :return: What the kernel says of ``sig`` in process ``pid`` (Linux ``/proc/<pid>/status``,
        its main thread): ``default``, ``ignored`` or ``caught``, then ``blocked`` and
        ``pending`` where so; ``unknown`` without /proc.
    """
    try:
        status = Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return 'unknown'
    masks = {key: int(value, 16) for key, _, value in
             (line.partition(':') for line in status.splitlines())
             if key in ('SigPnd', 'ShdPnd', 'SigBlk', 'SigIgn', 'SigCgt')}
    bit = 1 << (sig - 1)
    words = ['ignored' if masks.get('SigIgn', 0) & bit else
             'caught' if masks.get('SigCgt', 0) & bit else 'default']
    if masks.get('SigBlk', 0) & bit:
        words.append('blocked')
    if (masks.get('SigPnd', 0) | masks.get('ShdPnd', 0)) & bit:
        words.append('pending')
    return ', '.join(words)


class _GraphProbe:
    """A hidden rclpy node in ``domain``, only to look at the graph; gone on exit."""

    def __init__(self, domain: int):
        self.domain = domain

    def __enter__(self):
        import rclpy
        from rclpy.signals import SignalHandlerOptions
        # Read by rmw at init: the probe, like every process here, discovers on localhost only.
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        with _PROBE_LOCK:
            self._context = rclpy.Context()
            # No signal handlers: Ctrl-C stays the caller's KeyboardInterrupt, in any thread.
            rclpy.init(context=self._context, domain_id=self.domain,
                       signal_handler_options=SignalHandlerOptions.NO)
            self._node = rclpy.create_node('_ctrlz_launch_probe', context=self._context,
                                           enable_rosout=False, start_parameter_services=False)
        return self

    def sees(self, node: str, namespace: str) -> bool:
        return (node, namespace) in self._node.get_node_names_and_namespaces()

    def __exit__(self, *exc):
        import rclpy
        with _PROBE_LOCK:
            self._node.destroy_node()
            rclpy.try_shutdown(context=self._context)
        return False


def stop_together(procs: Sequence[Optional['NodeProcess']], timeout: float = 15.0,
                  escalate_s: float = 5.0) -> List[Optional[int]]:
    """
    Stop ``procs`` at once (None entries are skipped): SIGINT to every live one, then each
    escalates as :meth:`NodeProcess.stop` does on one shared deadline, so that the worst case
    is one node's bound, not the sum of them.

    :return: Their exit codes, None for a None entry.
    """
    for proc in procs:
        if proc is not None and proc.alive():
            proc.interrupt()
    deadline = time.monotonic() + timeout
    return [None if proc is None else
            proc.stop(timeout=max(0.1, deadline - time.monotonic()), escalate_s=escalate_s)
            for proc in procs]


def stop_all(timeout: float = 10.0) -> None:
    """Stop every process started here that is still running, all at once."""
    with _LIVE_LOCK:
        live = list(_LIVE)
    stop_together(live, timeout=timeout, escalate_s=2.0)


def sigint_ignored() -> bool:
    """
    :return: Whether this process ignores SIGINT: a non-interactive shell starts ``cmd &``
        so (POSIX), and Python keeps it, so Ctrl-C and ``kill -INT`` do nothing here; SIGTERM
        still stops it.
    """
    return signal.getsignal(signal.SIGINT) == signal.SIG_IGN


def install_signal_handlers() -> None:
    """Turn SIGTERM and SIGHUP into KeyboardInterrupt, so that cleanup runs on them too."""
    def handler(signum, frame):
        raise KeyboardInterrupt(f'signal {signum}')
    for sig in (signal.SIGTERM, signal.SIGHUP):
        try:
            signal.signal(sig, handler)
        except (ValueError, OSError):  # not the main thread, or not supported
            pass
