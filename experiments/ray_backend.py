"""The runner on Ray (``python -m experiments run ... --backend ray``): each run one Ray task.

A task starts its run's trainer and supervisor together, on the one node Ray put it on, as the
local backend does (:func:`experiments.runs.execute_run`): in a ROS domain of their own from
the node's :class:`~experiments.domains.DomainPool` (machine-wide ``flock`` per id, so tasks on
one node never share an id), with discovery on localhost. A pair never spans nodes: DDS never
leaves the node. The task declares its CPUs (:func:`task_cpus`): one per process, the
trainer's being its ``torch_threads``.

Results land as the local backend's do: the same run directory under the driver's ``--out``.
By default the task runs in a staging directory on its node and returns the whole run
directory (a gzipped tar; the checkpoint blobs are already pruned unless
``--keep-checkpoints``), which the driver unpacks next to the run's place and renames into it,
so a run directory appears whole, ``done.json`` included, or not at all. With
``--shared-out PATH`` (``--out`` as the nodes see it, on a filesystem every node mounts) the
task writes there itself and returns only its outcome. Resumption, the progress lines and the
ETA are the local backend's (:func:`experiments.runs.plan`, :func:`experiments.runs.collect`);
a task's ``start`` line reaches the driver through a small actor as the run starts.

Ray is an optional extra (``requirements-ray.txt``, ``make ray-deps``); nothing imports it
until ``--backend ray`` is asked for. Without ``--address`` the driver starts a local Ray
instance of ``--ray-cpus`` CPUs (default: the core count) and shuts it down at the end; with
it, it joins that cluster (``auto`` or ``HOST:PORT``), where every node needs the ctrlz
environment (``make install ray-deps``); this package travels to the nodes with the job.
"""

import concurrent.futures as cf
import io
import json
import os
from pathlib import Path
import shutil
import signal
import socket
import tarfile
import tempfile
import threading
import time
from typing import Dict, List, Optional, Sequence, Tuple

from experiments.files import atomic_write_json
from experiments.grid import RunSpec
from experiments.domains import DOMAIN_RANGE, DomainPool
from experiments.launch import install_signal_handlers
from experiments.runs import collect, Console, execute_run
from experiments.pair import thread_env

INSTALL_HINT = 'Ray is not installed here: `make ray-deps` installs it (requirements-ray.txt)'
#: Object store of a local instance: the tasks return run directories, a few MB each.
LOCAL_OBJECT_STORE_BYTES = 256 * 1024 ** 2
#: How long an interrupted grid waits for its cancelled tasks to stop their nodes.
CANCEL_WAIT_S = 45.0
_STAGING_PREFIX = 'ctrlz-ray-'


def import_ray():
    """:return: The ``ray`` module. :raises RuntimeError: With the install hint if absent."""
    try:
        import ray
    except ImportError:
        raise RuntimeError(INSTALL_HINT) from None
    return ray


def task_cpus(spec: RunSpec) -> int:
    """:return: The CPUs a run's task declares: the trainer's torch threads (at least one:
    its main thread is torch's first), plus one for the supervisor, if any."""
    threads = int(spec.trainer.get('torch_threads', 1) or 1)
    return max(1, threads) + (spec.supervisor is not None)


def node_thread_env() -> Dict[str, str]:
    """:return: The thread settings of the node processes, decided on the driver: the local
    backend's (:func:`~experiments.pair.thread_env`), or the driver's own ``OMP_NUM_THREADS``
    and ``MKL_NUM_THREADS`` (a Ray worker's environment has Ray's value instead)."""
    return thread_env() or {k: os.environ[k] for k in ('OMP_NUM_THREADS', 'MKL_NUM_THREADS')
                            if k in os.environ}


# --- on the node: one task ---------------------------------------------------------------

class _InboxConsole:
    """The task's :class:`~experiments.runs.Console`: lines go to the driver's inbox."""

    def __init__(self, inbox):
        self.inbox, self.node = inbox, socket.gethostname()

    def say(self, text: str) -> None:
        # Not waited for: a task blocked in ray.get gives its CPUs back to the scheduler.
        self.inbox.put.remote(f'{text} on {self.node}')


def run_task(spec: RunSpec, driver_out: str, shared_out: Optional[str], timeout_s: float,
             keep_checkpoints: bool, extra_env: Dict[str, str], inbox,
             domains: Tuple[int, int] = DOMAIN_RANGE) -> Tuple[bool, str, Optional[bytes]]:
    """
    One run on this node (the body of the Ray task).

    :return: ``(ok, the outcome line, the run directory as a gzipped tar or None when
        written to ``shared_out``)``; paths in the line name the driver's copy.
    """
    _interruptible()
    staging = None if shared_out else Path(tempfile.mkdtemp(prefix=_STAGING_PREFIX))
    out = Path(shared_out) if shared_out else staging
    console = _InboxConsole(inbox)
    try:
        ok, text = execute_run(spec, out, DomainPool(*domains), threading.Event(), console,
                               timeout_s, keep_checkpoints, extra_env)
        run_dir = (out / spec.rel_dir).resolve()
        _note_node(run_dir, console.node, None if staging is None else str(run_dir))
        if staging is None:
            return ok, text, None
        return ok, text.replace(str(staging.resolve()), str(driver_out)), pack(run_dir)
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)


def _interruptible() -> None:
    """Let ``ray.cancel`` interrupt this task: it raises KeyboardInterrupt through Python's
    SIGINT handler, which a worker lacks when SIGINT was ignored where Ray started (a runner
    started with ``&`` or ``nohup``); then the nodes would outlive the cancel."""
    if (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) in (signal.SIG_IGN, signal.SIG_DFL, None)):
        signal.signal(signal.SIGINT, signal.default_int_handler)


def _note_node(run_dir: Path, node: str, staged_in: Optional[str]) -> None:
    """Add to run.json where the run ran: ``ray: {node, staged_in}`` (``staged_in``: the
    node's staging directory, which the paths in config.json and the logs name)."""
    try:
        record = json.loads((run_dir / 'run.json').read_text())
    except (OSError, ValueError):
        return  # interrupted before it started: nothing to note
    record['ray'] = {'node': node, 'staged_in': staged_in}
    atomic_write_json(run_dir / 'run.json', record)


def pack(run_dir: Path) -> bytes:
    """:return: ``run_dir``'s files as a gzipped tar (names relative to it)."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode='w:gz') as tar:
        for path in sorted(Path(run_dir).iterdir()):
            tar.add(path, arcname=path.name)
    return buffer.getvalue()


def unpack(payload: bytes, run_dir: Path) -> None:
    """Put a packed run directory at ``run_dir``, whole: unpacked beside it, then renamed
    into place (whatever was there goes)."""
    run_dir = Path(run_dir)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    incoming = Path(tempfile.mkdtemp(prefix=f'.{run_dir.name}.incoming-', dir=run_dir.parent))
    try:
        with tarfile.open(fileobj=io.BytesIO(payload), mode='r:gz') as tar:
            tar.extractall(incoming, filter='data')
        if run_dir.exists():
            shutil.rmtree(run_dir)
        incoming.rename(run_dir)
    finally:
        shutil.rmtree(incoming, ignore_errors=True)


class _Inbox:
    """The driver's inbox (a Ray actor): the tasks' start lines, in order."""

    def __init__(self):
        self.lines: List[str] = []

    def put(self, line: str) -> None:
        self.lines.append(line)

    def take(self) -> List[str]:
        lines, self.lines = self.lines, []
        return lines


# --- on the driver -----------------------------------------------------------------------

class RayRunner:
    """A grid's runs as Ray tasks, collected as the local backend collects its runs."""

    def __init__(self, ray, out: Path, console: Console, shared_out: Optional[str] = None,
                 domains: Tuple[int, int] = DOMAIN_RANGE):
        self.ray, self.out, self.console = ray, Path(out), console
        self.shared_out, self.domains = shared_out, domains
        self.inbox = ray.remote(num_cpus=0)(_Inbox).remote()
        self.task = ray.remote(max_retries=0)(run_task)
        self.refs: List = []
        self.started, self.finished = 0, 0

    def submit(self, spec: RunSpec, timeout_s: float, keep_checkpoints: bool,
               extra_env: Dict[str, str]) -> cf.Future:
        """:return: A future of ``(ok, text)``, set once the run directory is in place."""
        if not self.shared_out:
            shutil.rmtree(self.out / spec.rel_dir, ignore_errors=True)  # as the local backend
        ref = self.task.options(num_cpus=task_cpus(spec), name=spec.label).remote(
            spec, str(self.out.resolve()), self.shared_out, timeout_s, keep_checkpoints,
            extra_env, self.inbox, self.domains)
        self.refs.append(ref)
        result: cf.Future = cf.Future()

        def arrived(done: cf.Future) -> None:
            try:
                ok, text, payload = done.result()
                if payload is not None:
                    unpack(payload, self.out / spec.rel_dir)
                self.finished += 1
                result.set_result((ok, text))
            except BaseException as exc:  # the task failed (or was cancelled): say why
                self.finished += 1
                result.set_exception(exc)

        ref.future().add_done_callback(arrived)
        return result

    def tick(self) -> None:
        """Say the start lines the tasks sent."""
        for line in self.ray.get(self.inbox.take.remote()):
            self.started += 1
            self.console.say(line)

    def running(self) -> int:
        return max(0, self.started - self.finished)

    def cancel(self) -> None:
        """Cancel every task (a running one stops its nodes) and wait a while for them."""
        for ref in self.refs:
            self.ray.cancel(ref)
        deadline = time.monotonic() + CANCEL_WAIT_S
        pending = list(self.refs)
        while pending and time.monotonic() < deadline:
            _, pending = self.ray.wait(pending, num_returns=len(pending), timeout=1.0)


def check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """
    Fail fast on a cluster address that nothing answers: ``ray.init`` itself waits for
    minutes there and ignores SIGTERM while it does.

    :param address: ``host:port`` (``auto`` and ``ray://`` addresses are left to Ray).
    :raises ConnectionError: If no TCP connection opens within ``timeout_s``.
    """
    if address == 'auto' or '://' in address or ':' not in address:
        return
    host, _, port = address.rpartition(':')
    try:
        with socket.create_connection((host.strip('[]'), int(port)), timeout=timeout_s):
            pass
    except (OSError, ValueError) as exc:
        raise ConnectionError(f'no Ray cluster answers at {address} ({exc}); check it with '
                              '`ray status --address ...`') from None


def start_ray(ray, address: Optional[str], cpus: Optional[int], console: Console) -> None:
    """Join the cluster at ``address``, or start a local instance of ``cpus`` CPUs."""
    package = str(Path(__file__).resolve().parent)
    if address:
        check_reachable(address)
        ray.init(address=address, runtime_env={'py_modules': [package]},
                 log_to_driver=True)
        where = f'cluster at {address}'
    else:
        # On loopback: a local instance needs no other address (and this one sends nothing).
        ray.init(address='local', num_cpus=cpus or os.cpu_count() or 1, num_gpus=0,
                 include_dashboard=False, object_store_memory=LOCAL_OBJECT_STORE_BYTES,
                 runtime_env={'py_modules': [package]}, _node_ip_address='127.0.0.1')
        where = 'local Ray instance on 127.0.0.1'
    resources = ray.cluster_resources()
    console.say(f'ray: {where}, {len(ray.nodes())} node(s), {resources.get("CPU", 0):g} CPUs')


def run_all(todo: Sequence[RunSpec], total: int, skipped: int, out: Path, console: Console,
            timeout_s: float, keep_checkpoints: bool, status_period_s: float,
            address: Optional[str] = None, cpus: Optional[int] = None,
            shared_out: Optional[str] = None, domains: Tuple[int, int] = DOMAIN_RANGE) -> int:
    """
    Run ``todo`` on Ray (the local backend's :func:`experiments.runs.run_all`, its exit codes
    and its lines).

    :return: 0, 1 if any run failed, 130 on Ctrl-C (every task cancelled first).
    """
    failed: List[str] = []
    if todo:
        ray = import_ray()
        try:
            code = _run_on_ray(ray, todo, total, skipped, out, console, timeout_s,
                               keep_checkpoints, status_period_s, address, cpus, shared_out,
                               domains, failed)
        finally:
            ray.shutdown()  # a local instance goes; a joined cluster stays
        if code is not None:
            return code
    if failed:
        console.say(f'{len(failed)} run(s) failed: ' + ', '.join(failed))
        return 1
    console.say(f'all {total} runs done; report: python -m experiments report {out}')
    return 0


def _run_on_ray(ray, todo, total, skipped, out, console, timeout_s, keep_checkpoints,
                status_period_s, address, cpus, shared_out, domains,
                failed: List[str]) -> Optional[int]:
    """:return: None once every task ended (``failed`` filled), 130 on Ctrl-C, 2 when Ray
    cannot start or the cluster cannot be joined."""
    runner = None
    try:
        install_signal_handlers()  # SIGTERM and SIGHUP cancel the tasks too
        try:
            start_ray(ray, address, cpus, console)
        except ConnectionError as exc:
            console.say(f'ray: {exc}')
            return 2
        runner = RayRunner(ray, out, console, shared_out, domains)
        env = node_thread_env()
        futures = {runner.submit(spec, timeout_s, keep_checkpoints, env): spec
                   for spec in todo}
        collect(futures, total, skipped, console, failed, status_period_s,
                running=runner.running, tick=runner.tick)
    except KeyboardInterrupt:
        console.say('interrupted: cancelling every task (unfinished runs restart next time)')
        if runner is not None:
            runner.cancel()
        return 130
    return None
