"""Helpers shared by the experiment runner (``experiments/runner.py``) and the demo
(``scripts/demo.py``): starting a trainer and a supervisor as two ROS 2 processes the way
``ros2 run`` would, stopping them whatever happens, and reading a run's ``episodes.csv``.

The nodes are found as ``ros2 run`` finds them: ``get_package_prefix(pkg)/lib/pkg/exe`` (the
ament index under the venv prefix). Every process gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
the ``ROS_DOMAIN_ID`` of its trainer/supervisor pair, and the venv's ``bin`` first on ``PATH``
(the node scripts start with ``#!/usr/bin/env python3``). Every process started here is kept
in a registry, so :func:`stop_all` can stop what is left on Ctrl-C or an error.
"""

from dataclasses import dataclass, fields
import csv
import fcntl
import json
import math
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

REPO = Path(__file__).resolve().parents[1]

#: Default range of ROS domain ids handed to trainer/supervisor pairs (Fast DDS: 0..232).
DOMAIN_RANGE = (140, 229)

#: Supervisor parameters of type double (an integer value must still be written with a dot).
SUPERVISOR_FLOATS = ('threshold', 'discovery_period_s', 'diagnostics_period_s',
                     'revert_backoff_s', 'revert_timeout_s', 'stale_after_s')
#: Continual-improvement tests the supervisor knows.
TESTS = ('mann_whitney', 'gaussian', 'mean')
#: The supervisor's default threshold (and the paper's).
DEFAULT_THRESHOLD = 0.1


# --- the trainer's configuration fields --------------------------------------------------

def trainer_fields() -> Dict[str, type]:
    """:return: Every TrainerConfig field name and its type (``tuple`` for the width lists)."""
    from agent_node.config import TrainerConfig  # stdlib only: no torch, no rclpy
    kinds = {}
    for f in fields(TrainerConfig):
        kinds[f.name] = f.type if f.type in (bool, int, float, str) else tuple
    return kinds


def check_trainer_params(params: Mapping) -> None:
    """
    Validate trainer parameters before anything is started (a typo in a grid should fail at
    once, not in run 57): unknown names and values the trainer's own validation refuses.

    :raises ValueError: Naming the problem.
    """
    from agent_node.config import TrainerConfig
    TrainerConfig.from_dict(dict(params)).resolved().validate()


# --- command lines -----------------------------------------------------------------------

def format_value(value, as_float: bool = False) -> str:
    """
    :return: ``value`` written the way ``--ros-args -p name:=value`` parses back to the same
        type: booleans as ``true``/``false``, doubles always with a dot (``2.0``, ``1.0e-05``),
        lists as ``[a,b]``, the empty string as ``''``.
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(format_value(v) for v in value) + ']'
    if as_float or isinstance(value, float):
        x = float(value)
        if math.isnan(x):
            return '.nan'
        if math.isinf(x):
            return '.inf' if x > 0 else '-.inf'
        text = repr(x)
        if 'e' in text and '.' not in text.split('e')[0]:
            mantissa, exponent = text.split('e')
            text = f'{mantissa}.0e{exponent}'
        elif '.' not in text and 'e' not in text:
            text += '.0'
        return text
    if isinstance(value, str):
        return value if value else "''"
    return str(value)


def ros_params(params: Mapping, floats: Sequence[str] = ()) -> List[str]:
    """:return: ``['-p', 'name:=value', ...]`` for ``params`` (``floats``: double-typed names)."""
    argv = []
    for name, value in params.items():
        argv += ['-p', f'{name}:={format_value(value, as_float=name in floats)}']
    return argv


def executable(package: str, name: str) -> Path:
    """:return: ``<prefix>/lib/<package>/<name>``, exactly what ``ros2 run`` starts."""
    from ament_index_python.packages import get_package_prefix
    path = Path(get_package_prefix(package)) / 'lib' / package / name
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f'{path} is missing or not executable; run `make install`')
    return path


def check_nodes_installed() -> None:
    """
    Check that both node executables are where ``ros2 run`` looks.

    :raises LookupError: If a package is not in the ament index.
    :raises OSError: If an executable is missing.
    """
    executable('agent_node', 'trainer')
    executable('ctrlz_ros', 'supervisor')


def trainer_command(namespace: str, params: Mapping) -> List[str]:
    """:return: The trainer's command line in ``namespace`` with ``params``."""
    floats = [n for n, k in trainer_fields().items() if k is float]
    return [str(executable('agent_node', 'trainer')), '--ros-args', '-r', f'__ns:={namespace}',
            *ros_params(params, floats)]


def supervisor_command(params: Mapping) -> List[str]:
    """:return: The supervisor's command line with ``params``."""
    return [str(executable('ctrlz_ros', 'supervisor')), '--ros-args',
            *ros_params(params, SUPERVISOR_FLOATS)]


def node_env(domain: int) -> Dict[str, str]:
    """:return: The environment of a node process in ROS domain ``domain``."""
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
    return env


def namespace_for(*parts) -> str:
    """:return: A valid ROS namespace made of ``parts`` (other characters become ``_``)."""
    text = '_'.join(str(p) for p in parts)
    text = re.sub(r'[^A-Za-z0-9_]', '_', text)
    text = re.sub(r'_+', '_', text).strip('_') or 'run'
    if text[0].isdigit():
        text = 'r' + text
    return '/' + text


# --- variants ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Variant:
    """
    A method of the comparison. Names: ``baseline`` (no evaluations, no supervisor),
    ``ctrlz-<test>`` (``mann_whitney``, ``gaussian`` or ``mean``), ``ctrlz-rolling`` (rolling
    evaluation judged by Mann-Whitney; ``ctrlz-rolling-<test>`` for another test), each with
    an optional ``:<label>`` naming a configuration of its own (the grid's ``per_variant``
    gives its trainer and supervisor parameters, e.g. ``ctrlz-mann_whitney:paper``) and an
    optional ``@<threshold>`` (default 0.1), e.g. ``ctrlz-mann_whitney:paper@0.05``.
    """

    name: str
    supervised: bool
    test: Optional[str] = None
    threshold: Optional[float] = None
    rolling: bool = False

    @property
    def family(self) -> str:
        """:return: The name without its threshold (variants that differ only in threshold)."""
        return self.name.split('@')[0]

    def trainer_params(self) -> Dict:
        """:return: The trainer parameters that make this variant."""
        return {'ctrlz': self.supervised, 'rolling': self.rolling}

    def supervisor_params(self) -> Optional[Dict]:
        """:return: The supervisor's test and threshold, or None for the baseline."""
        if not self.supervised:
            return None
        return {'test': self.test, 'threshold': float(self.threshold)}


_VARIANT_LABEL = re.compile(r'^[A-Za-z0-9_+-]{1,40}$')


def parse_variant(name: str) -> Variant:
    """:raises ValueError: On a name that is not a variant (see :class:`Variant`)."""
    text = name.strip()
    if text == 'baseline':
        return Variant(text, supervised=False)
    base, _, threshold_text = text.partition('@')
    base, _, label = base.partition(':')
    if ':' in text and not _VARIANT_LABEL.match(label):
        raise ValueError(f'variant {name!r}: label {label!r} must be letters, digits, "_", "-" '
                         'or "+"')
    if threshold_text:
        try:
            threshold = float(threshold_text)
        except ValueError:
            raise ValueError(f'variant {name!r}: threshold {threshold_text!r} is not a number') \
                from None
        if not 0.0 <= threshold <= 1.0:
            raise ValueError(f'variant {name!r}: threshold must be in [0, 1]')
    else:
        threshold = DEFAULT_THRESHOLD
    if not base.startswith('ctrlz-'):
        raise ValueError(f'unknown variant {name!r}: expected baseline, ctrlz-<test>[@t] or '
                         f'ctrlz-rolling[-<test>][@t] with test one of {", ".join(TESTS)}')
    rest = base[len('ctrlz-'):]
    rolling = False
    if rest == 'rolling' or rest.startswith('rolling-'):
        rolling = True
        rest = rest[len('rolling-'):] if rest != 'rolling' else 'mann_whitney'
    if rest not in TESTS:
        raise ValueError(f'variant {name!r}: unknown test {rest!r} (one of {", ".join(TESTS)})')
    return Variant(text, supervised=True, test=rest, threshold=threshold, rolling=rolling)


# --- processes ---------------------------------------------------------------------------

_LIVE: set = set()
_LIVE_LOCK = threading.Lock()


class ManagedProcess:
    """A node process in a session of its own, output (stdout and stderr) to ``log_path``."""

    def __init__(self, argv: Sequence[str], env: Mapping[str, str], log_path: Path,
                 cwd: Optional[Path] = None):
        self.argv = [str(a) for a in argv]
        self.log_path = Path(log_path)
        self._log = open(self.log_path, 'ab')
        with _LIVE_LOCK:
            self.proc = subprocess.Popen(self.argv, env=dict(env), stdout=self._log,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         start_new_session=True, cwd=cwd)
            _LIVE.add(self)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> Optional[int]:
        return self.proc.poll()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        self._log.flush()
        try:
            return self.log_path.read_text(errors='replace')
        except OSError:
            return ''

    def stop(self, timeout: float = 15.0) -> int:
        """SIGINT (as Ctrl-C), then SIGKILL after ``timeout`` s. :return: The exit code."""
        if self.proc.poll() is None:
            self._signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self._signal(signal.SIGKILL)
                try:
                    self.proc.wait(10)
                except subprocess.TimeoutExpired:
                    pass
        if not self._log.closed:
            self._log.close()
        with _LIVE_LOCK:
            _LIVE.discard(self)
        return self.proc.returncode

    def _signal(self, sig):
        try:
            os.killpg(self.proc.pid, sig)  # its own session: the group is the node (and kids)
        except (ProcessLookupError, PermissionError):
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass


def stop_all(timeout: float = 10.0) -> None:
    """Stop every process started here that is still running (SIGINT to all, then SIGKILL)."""
    with _LIVE_LOCK:
        live = list(_LIVE)
    for proc in live:
        if proc.alive():
            proc._signal(signal.SIGINT)
    deadline = time.monotonic() + timeout
    for proc in live:
        try:
            proc.proc.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
        proc.stop(timeout=1.0)


def install_signal_handlers() -> None:
    """Turn SIGTERM and SIGHUP into KeyboardInterrupt, so that cleanup runs on them too."""
    def handler(signum, frame):
        raise KeyboardInterrupt(f'signal {signum}')
    for sig in (signal.SIGTERM, signal.SIGHUP):
        try:
            signal.signal(sig, handler)
        except (ValueError, OSError):  # not the main thread, or not supported
            pass


class DomainPool:
    """
    ROS domain ids for pairs running at the same time; never one id to two live pairs, on the
    whole machine: each id in use holds an exclusive ``flock`` on
    ``<tempdir>/ctrlz-domains/<id>.lock``, so two runners (a grid and a test's tiny grid, the
    demo beside a grid) skip each other's ids; the kernel releases the lock if a runner dies.
    """

    def __init__(self, low: int = DOMAIN_RANGE[0], high: int = DOMAIN_RANGE[1]):
        if not 0 <= low <= high <= 232:
            raise ValueError(f'domain range {low}..{high} is not within 0..232')
        ids = list(range(low, high + 1))
        offset = os.getpid() % len(ids)  # spread the first choices of runners started at once
        self._free = ids[offset:] + ids[:offset]
        self._held: Dict[int, int] = {}  # domain -> fd of its lock file
        self._lock = threading.Lock()
        self._dir = Path(tempfile.gettempdir()) / 'ctrlz-domains'

    def __len__(self):
        return len(self._free)

    def acquire(self) -> int:
        with self._lock:
            self._dir.mkdir(exist_ok=True)
            for domain in list(self._free):
                fd = os.open(self._dir / f'{domain}.lock', os.O_CREAT | os.O_RDWR, 0o666)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:  # another runner on this machine has it
                    os.close(fd)
                    continue
                self._free.remove(domain)
                self._held[domain] = fd
                return domain
            raise RuntimeError('no free ROS domain id')

    def release(self, domain: int) -> None:
        with self._lock:
            fd = self._held.pop(domain, None)
            if fd is not None:
                os.close(fd)  # closing drops the flock
            self._free.append(domain)


def thread_env() -> Dict[str, str]:
    """
    :return: ``OMP_NUM_THREADS=1`` (and MKL's) for a trainer, unless the caller set it.

    Measured on the 2-core development machine with other work running: 600 DDPG steps
    (400-300 networks) take 3.5 s with one torch thread and 15 s with torch's default of one
    per core (a 16-16 network: 0.6 s against 34 s); torch's threads spin against each other
    and against parallel runs, and these networks are too small to gain from more threads.
    """
    if 'OMP_NUM_THREADS' in os.environ:
        return {}
    return {'OMP_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'}


@dataclass
class PairResult:
    """How a trainer/supervisor pair ended."""

    trainer_rc: Optional[int]
    supervisor_rc: Optional[int]
    wall_s: float
    error: Optional[str] = None  #: why the run failed; None when the trainer finished

    @property
    def ok(self) -> bool:
        return self.error is None and self.trainer_rc == 0


def run_pair(run_dir: Path, namespace: str, trainer_params: Mapping,
             supervisor_params: Optional[Mapping], domain: int,
             stop_event: Optional[threading.Event] = None, timeout_s: float = 0.0,
             on_tick: Optional[Callable[[], None]] = None, tick_s: float = 0.5,
             supervisor_ready_timeout_s: float = 30.0,
             extra_env: Optional[Mapping[str, str]] = None) -> PairResult:
    """
    Run one trainer (and its supervisor, unless ``supervisor_params`` is None) to the end.

    The supervisor starts first and the trainer once the supervisor is up (it says so in its
    log, or ``supervisor_ready_timeout_s`` passed with the process alive); the supervisor is stopped with SIGINT after the trainer exits. Logs go to
    ``run_dir/trainer.log`` and ``run_dir/supervisor.log``. Both processes are stopped on any
    way out (failure, ``stop_event``, ``timeout_s``, an exception in ``on_tick``).

    :param trainer_params: The trainer's parameters (output_dir included).
    :param supervisor_params: The supervisor's parameters; ``trainers`` is set here.
    :param on_tick: Called every ``tick_s`` while the trainer runs (the demo's live line).
    :param extra_env: Added to both processes' environment (e.g. ``OMP_NUM_THREADS``).
    :return: Exit codes, wall time and, on failure, why.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    env = node_env(domain)
    env.update(extra_env or {})
    supervisor = trainer = None
    error = None
    t0 = time.monotonic()
    try:
        if supervisor_params is not None:
            params = {'trainers': [namespace], **supervisor_params}
            supervisor = ManagedProcess(supervisor_command(params), env,
                                        run_dir / 'supervisor.log', cwd=run_dir)
            deadline = time.monotonic() + supervisor_ready_timeout_s
            while 'supervising' not in supervisor.output():
                if not supervisor.alive():
                    error = f'supervisor exited with code {supervisor.poll()} at start'
                    break
                if stop_event is not None and stop_event.is_set():
                    error = 'interrupted'
                    break
                if time.monotonic() > deadline:
                    # alive but silent (its start message changed?): go on; evaluations and
                    # checkpoints are transient-local, so a late subscriber still gets them
                    break
                time.sleep(0.1)
        if error is None and stop_event is not None and stop_event.is_set():
            error = 'interrupted'
        if error is None:
            trainer = ManagedProcess(trainer_command(namespace, trainer_params), env,
                                     run_dir / 'trainer.log', cwd=run_dir)
            while trainer.poll() is None:
                if supervisor is not None and not supervisor.alive():
                    error = f'supervisor exited early with code {supervisor.poll()}'
                    break
                if stop_event is not None and stop_event.is_set():
                    error = 'interrupted'
                    break
                if timeout_s and time.monotonic() - t0 > timeout_s:
                    error = f'timed out after {timeout_s:g} s'
                    break
                if on_tick is not None:
                    on_tick()
                time.sleep(tick_s)
            if error is None and trainer.poll() != 0:
                error = f'trainer exited with code {trainer.poll()}'
    finally:
        trainer_rc = trainer.stop() if trainer is not None else None
        supervisor_rc = supervisor.stop() if supervisor is not None else None
    if on_tick is not None and error is None:
        on_tick()
    return PairResult(trainer_rc, supervisor_rc, time.monotonic() - t0, error)


# --- reading runs ------------------------------------------------------------------------

EPISODE_COLUMNS = ('env_step', 'episode', 'phase', 'return', 'length', 'checkpoint', 'reverted')


@dataclass
class Episodes:
    """A run's episodes.csv as arrays, one entry per finished episode."""

    env_step: np.ndarray    #: total env steps (evaluation included) when the episode ended
    episode: np.ndarray
    phase: np.ndarray       #: 'train' or 'eval'
    ret: np.ndarray
    length: np.ndarray
    checkpoint: np.ndarray  #: train: the checkpoint trained from; eval: the one evaluated
    reverted: np.ndarray    #: 1 on the first episode after a revert was applied

    def __len__(self):
        return len(self.env_step)

    @property
    def train(self) -> np.ndarray:
        return self.phase == 'train'

    @property
    def eval(self) -> np.ndarray:
        return self.phase == 'eval'


def read_episodes(path: Path) -> Episodes:
    """
    Read an episodes.csv, also one being written: a partial last line (or any malformed
    row) is skipped. A missing file reads as no episodes.

    :raises ValueError: If the header is not the trainer's.
    """
    rows = []
    try:
        with open(path, newline='') as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is not None and tuple(header) != EPISODE_COLUMNS:
                raise ValueError(f'{path}: unexpected header {header}')
            for row in reader:
                if len(row) != len(EPISODE_COLUMNS) or row[2] not in ('train', 'eval'):
                    continue
                try:
                    rows.append((int(row[0]), int(row[1]), row[2], float(row[3]), int(row[4]),
                                 int(row[5]), int(row[6])))
                except ValueError:
                    continue
    except FileNotFoundError:
        pass
    cols = list(zip(*rows)) if rows else [()] * 7
    return Episodes(np.asarray(cols[0], dtype=np.int64), np.asarray(cols[1], dtype=np.int64),
                    np.asarray(cols[2], dtype='<U5'), np.asarray(cols[3], dtype=float),
                    np.asarray(cols[4], dtype=np.int64), np.asarray(cols[5], dtype=np.int64),
                    np.asarray(cols[6], dtype=np.int64))


def evaluation_points(ep: Episodes) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    :return: ``(env_step, mean return, checkpoint id)`` of every complete evaluation (its
        episodes grouped by checkpoint id; the step is that of its last episode).
    """
    steps, means, ids = [], [], []
    mask = ep.eval
    if not mask.any():
        return np.array([], dtype=np.int64), np.array([]), np.array([], dtype=np.int64)
    cps, st, rets = ep.checkpoint[mask], ep.env_step[mask], ep.ret[mask]
    # consecutive runs of one id: an evaluation phase
    boundaries = np.flatnonzero(np.diff(cps)) + 1
    for chunk in np.split(np.arange(len(cps)), boundaries):
        steps.append(st[chunk[-1]])
        means.append(rets[chunk].mean())
        ids.append(cps[chunk[0]])
    return np.asarray(steps), np.asarray(means), np.asarray(ids)


def revert_points(ep: Episodes) -> List[Tuple[int, int]]:
    """:return: ``(env_step at which it was applied, checkpoint restored)`` of every revert."""
    idx = np.flatnonzero(ep.reverted == 1)
    return [(int(ep.env_step[i] - ep.length[i]), int(ep.checkpoint[i])) for i in idx]


def running_mean(values: np.ndarray, window: int) -> np.ndarray:
    """:return: The trailing mean over the last ``window`` values (fewer at the start)."""
    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return values
    window = max(1, int(window))
    csum = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(0, idx - window)
    return (csum[idx] - csum[lo]) / (idx - lo)


def log_tail(path: Path, lines: int = 30) -> str:
    """:return: The last ``lines`` lines of a log file ('' if there is none)."""
    try:
        text = Path(path).read_text(errors='replace')
    except OSError:
        return ''
    return '\n'.join(text.rstrip('\n').splitlines()[-lines:])


def atomic_write_json(path: Path, obj) -> None:
    """Write ``obj`` as JSON to ``path`` atomically: temporary file, fsync, rename."""
    path = Path(path)
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.{threading.get_ident()}.tmp')
    with open(tmp, 'w') as f:
        json.dump(obj, f, indent=2, sort_keys=True)
        f.write('\n')
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    try:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


#: A supervisor log line with a decision: "<ns>: checkpoint 3 evaluated (...): reason".
DECISION_RE = re.compile(r'checkpoint (\d+) evaluated \((.*?)\): (.*?)(?: -> revert to checkpoint '
                         r'(\d+))?\s*$')


def supervisor_decisions(log_text: str) -> List[Dict]:
    """:return: The decisions in a supervisor log: checkpoint, summary, reason, target."""
    out = []
    for line in log_text.splitlines():
        m = DECISION_RE.search(line)
        if m:
            out.append({'checkpoint': int(m.group(1)), 'summary': m.group(2),
                        'reason': m.group(3),
                        'revert_to': int(m.group(4)) if m.group(4) else None})
    return out
