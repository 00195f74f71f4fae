"""Running a grid: every run as a trainer/supervisor pair in a ROS domain of its own, up to
``jobs`` at a time, resumable.

Each run lives in ``OUT/<env>/<algo>/<variant>/seed<k>/`` with the trainer's ``episodes.csv``
and ``config.json``, ``trainer.log``, ``supervisor.log``, the supervisor's store
(``supervisor/``; the checkpoint blobs are deleted once the run is done unless
``keep_checkpoints``), ``run.json`` (what was started) and ``done.json`` (written atomically
only when the trainer exited 0). A rerun skips runs with ``done.json`` and deletes and restarts
the others. A Ctrl-Z run whose supervisor judged none of the trainer's evaluations (a run
shorter than DDS discovery) counts as failed, not as a run without reverts.
"""

import concurrent.futures as cf
from dataclasses import dataclass
import datetime
import json
import math
import os
from pathlib import Path
import shutil
import subprocess
import threading
import time
import traceback
from typing import Callable, Dict, List, Optional, Tuple

from ctrlz_ros.core.decision_log import DECISIONS, read_decisions

from experiments.episodes import evaluations_published, read_episodes, summarize
from experiments.files import atomic_write_json, log_tail
from experiments.grid import RunSpec
from experiments.domains import DomainPool
from experiments.launch import install_signal_handlers, stop_all
from experiments.pair import PairResult, run_pair, thread_env, waiting_for_supervisor
from experiments.params import supervisor_command, trainer_command


class Console:
    """Thread-safe, timestamped progress lines."""

    def __init__(self):
        self._lock = threading.Lock()
        self.t0 = time.monotonic()

    def say(self, text: str) -> None:
        with self._lock:
            print(f'[{hms(time.monotonic() - self.t0)}] {text}', flush=True)


def hms(seconds: float) -> str:
    """:return: ``h:mm:ss`` ('?' for an unknown duration)."""
    if seconds is None or not math.isfinite(seconds):
        return '?'
    seconds = int(round(seconds))
    return f'{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}'


def left_and_eta(left_s: float, now: Optional[datetime.datetime] = None) -> str:
    """:return: ``left h:mm:ss, ETA HH:MM UTC`` (the time left, then the clock time it ends),
        or ``left ?`` before the first run ends."""
    if left_s is None or not math.isfinite(left_s):
        return 'left ?'
    now = now or datetime.datetime.now(datetime.timezone.utc)
    end = now + datetime.timedelta(seconds=left_s)
    day = '' if end.date() == now.date() else f' {end:%Y-%m-%d}'
    return f'left {hms(left_s)}, ETA{day} {end:%H:%M} UTC'


def eta_s(elapsed: float, finished: int, running: int, left: int) -> float:
    """
    :return: Seconds until the runs left (running ones included) are done, from the throughput
        so far; NaN before the first run ends. Each running run counts as half done: with J runs
        at a time the first one ends after about one run's time while J are under way, so
        counting finished runs alone would put the throughput, and the ETA, J times too
        pessimistic (it read 2:51 where 0:54 was left, at ``--jobs 2``).
    """
    if finished <= 0:
        return float('nan')
    running = max(0, min(running, left))
    return elapsed / (finished + 0.5 * running) * (left - 0.5 * running)


def read_done(run_dir: Path) -> Optional[Dict]:
    """:return: The run's done.json, or None when absent or unreadable (an unfinished run)."""
    try:
        done = json.loads((run_dir / 'done.json').read_text())
    except (OSError, ValueError):
        return None
    return done if isinstance(done, dict) and 'spec' in done else None


def run_stats(run_dir: Path) -> Dict:
    """
    :return: Counts from a finished run's files, never its logs: episodes, steps, reverts and
        returns from the trainer's episodes.csv (and config.json), the supervisor's judgments
        from its store's decisions.csv (none for a baseline run).
    """
    ep = read_episodes(run_dir / 'episodes.csv')
    s = summarize(ep)
    decisions = read_decisions(run_dir / 'supervisor' / DECISIONS)
    try:
        config = json.loads((run_dir / 'config.json').read_text())
        eval_episodes = config.get('config', config)['eval_episodes']  # the config in force
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        eval_episodes = 1
    return {
        'episodes': s.episodes, 'train_episodes': s.train_episodes,
        'eval_episodes': s.eval_episodes, 'env_steps': s.env_steps, 'eval_steps': s.eval_steps,
        'reverts': len(s.reverts),
        'evaluations_published': evaluations_published(ep, eval_episodes),
        'evaluations_judged': len(decisions),
        'revert_requests': sum(1 for d in decisions if d.revert),
        # every episode lived, training and evaluation (the paper's metric), then training only
        'mean_lifetime_return': None if math.isnan(s.lifetime) else s.lifetime,
        'train_lifetime_return': None if math.isnan(s.train_lifetime) else s.train_lifetime,
    }


def execute_run(spec: RunSpec, out: Path, pool: DomainPool, stop: threading.Event,
                console: Console, timeout_s: float = 0.0, keep_checkpoints: bool = False,
                extra_env: Optional[Dict[str, str]] = None) -> Tuple[bool, str]:
    """
    Run one grid entry from scratch and write its done.json if the trainer finished.

    :return: ``(ok, a one-line summary or the failure with log tails)``.
    """
    if stop.is_set():
        return False, f'FAILED {spec.label}: interrupted before it started'
    run_dir = (out / spec.rel_dir).resolve()
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    trainer = {**spec.trainer, 'output_dir': str(run_dir)}
    supervisor = None
    if spec.supervisor is not None:
        supervisor = {**spec.supervisor, 'store_dir': str(run_dir / 'supervisor')}
        trainer = waiting_for_supervisor(trainer)  # what run_pair starts, in run.json too
    domain = pool.acquire()
    try:
        _write_run_json(run_dir, spec, trainer, supervisor, domain, extra_env)
        console.say(f'start  {spec.label} (domain {domain})')
        result = run_pair(run_dir, spec.namespace, trainer, supervisor, domain,
                          stop_event=stop, timeout_s=timeout_s, extra_env=extra_env)
    finally:
        pool.release(domain)
    stats = run_stats(run_dir) if result.ok else None
    error = result.error or _finished_wrong(spec, run_dir, stats)
    if error is not None:
        return False, _failure(spec, run_dir, result, error)
    if not keep_checkpoints:
        for blobs in (run_dir / 'supervisor').glob('*/checkpoints'):
            shutil.rmtree(blobs, ignore_errors=True)
    atomic_write_json(run_dir / 'done.json', {
        'spec': spec.to_dict(), 'trainer_exit': result.trainer_rc,
        'supervisor_exit': result.supervisor_rc, 'wall_s': round(result.wall_s, 3),
        'domain': domain, 'finished_at': _now(), **stats})
    return True, _done_line(spec, result, stats)


def _write_run_json(run_dir: Path, spec: RunSpec, trainer: Dict, supervisor: Optional[Dict],
                    domain: int, extra_env: Optional[Dict[str, str]]) -> None:
    commands = {'trainer': trainer_command(spec.namespace, trainer)}
    if supervisor is not None:
        commands['supervisor'] = supervisor_command({'trainers': [spec.namespace], **supervisor})
    atomic_write_json(run_dir / 'run.json', {
        'spec': spec.to_dict(), 'namespace': spec.namespace, 'domain': domain,
        'commands': commands, 'env': extra_env or {}, 'started_at': _now(),
        'source': source_commit()})


def source_commit() -> Optional[Dict]:
    """:return: The commit of the tree the runner runs from and whether it has changes not
    committed (a pre-registered run names the code it ran), None outside a git checkout."""
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(['git', '-C', str(root), 'rev-parse', 'HEAD'], check=True,
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(['git', '-C', str(root), 'status', '--porcelain',
                                '--untracked-files=no'], check=True, capture_output=True,
                               text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return {'commit': head, 'uncommitted_changes': bool(dirty)}


def _finished_wrong(spec: RunSpec, run_dir: Path, stats: Dict) -> Optional[str]:
    """:return: Why a run whose trainer exited 0 still failed, or None."""
    if stats['episodes'] == 0:
        return 'trainer exited 0 but recorded no episodes'
    if not (run_dir / 'config.json').exists():
        return 'trainer exited 0 but wrote no config.json'
    if (spec.supervisor is not None and stats['evaluations_published'] > 0
            and stats['evaluations_judged'] == 0):
        # Not a Ctrl-Z run at all: the trainer finished before the supervisor discovered
        # it (a run of well under a second), or the supervisor never got the messages.
        return (f'the supervisor judged none of the {stats["evaluations_published"]} '
                'evaluations published (run too short for DDS discovery?)')
    return None


def _failure(spec: RunSpec, run_dir: Path, result: PairResult, error: str) -> str:
    text = f'FAILED {spec.label} after {result.wall_s:.1f} s: {error}'
    if error != 'interrupted':
        text += f'\n--- {run_dir / "trainer.log"} (tail) ---\n' + log_tail(
            run_dir / 'trainer.log', 25)
        if spec.supervisor is not None and (result.supervisor_rc not in (0, None)
                                            or 'supervisor' in error):
            text += f'\n--- {run_dir / "supervisor.log"} (tail) ---\n' + log_tail(
                run_dir / 'supervisor.log', 15)
    return text


def _done_line(spec: RunSpec, result: PairResult, stats: Dict) -> str:
    mlr = stats['mean_lifetime_return']
    text = f'done   {spec.label} in {result.wall_s:.1f} s: {stats["env_steps"]} steps'
    if mlr is not None:
        text += f', mean lifetime return {mlr:.2f}'
    if spec.supervisor is not None:
        text += f', {stats["reverts"]} revert(s) applied, {stats["eval_steps"]} eval steps'
    if result.supervisor_rc not in (0, None):
        text += f' (warning: supervisor exited with {result.supervisor_rc} when stopped)'
    return text


def _now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec='seconds')


@dataclass
class Plan:
    """Which runs of a grid are done, which to run, and which finished with other settings."""

    todo: List[RunSpec]
    skipped: List[RunSpec]
    changed: List[RunSpec]


def plan(runs: List[RunSpec], out: Path) -> Plan:
    """:return: The runs sorted by what their done.json says."""
    result = Plan([], [], [])
    for spec in runs:
        done = read_done(out / spec.rel_dir)
        if done is None:
            result.todo.append(spec)
        elif json.loads(json.dumps(done['spec'])) == json.loads(json.dumps(spec.to_dict())):
            result.skipped.append(spec)
        else:
            result.changed.append(spec)
    return result


def run_all(todo: List[RunSpec], total: int, skipped: int, out: Path, pool: DomainPool,
            jobs: int, console: Console, timeout_s: float, keep_checkpoints: bool,
            status_period_s: float) -> int:
    """
    Run ``todo``, ``jobs`` at a time, with a progress line every ``status_period_s``.

    :return: 0, 1 if any run failed, 130 on Ctrl-C (every process stopped first).
    """
    stop = threading.Event()
    failed: List[str] = []
    install_signal_handlers()
    executor = cf.ThreadPoolExecutor(max_workers=jobs, thread_name_prefix='run')
    try:
        futures = {executor.submit(execute_run, spec, out, pool, stop, console, timeout_s,
                                   keep_checkpoints, thread_env()): spec for spec in todo}
        collect(futures, total, skipped, console, failed, status_period_s)
    except KeyboardInterrupt:
        console.say('interrupted: stopping every run (unfinished runs restart next time)')
        stop.set()
        executor.shutdown(wait=False, cancel_futures=True)
        stop_all()
        executor.shutdown(wait=True)
        return 130
    finally:
        stop.set()
        executor.shutdown(wait=True)
        stop_all()
    if failed:
        console.say(f'{len(failed)} run(s) failed: ' + ', '.join(failed))
        return 1
    console.say(f'all {total} runs done; report: python -m experiments report {out}')
    return 0


def collect(futures: Dict, total: int, skipped: int, console: Console, failed: List[str],
            status_period_s: float, running: Optional[Callable[[], int]] = None,
            tick: Optional[Callable[[], None]] = None) -> None:
    """
    Say each run's outcome as it ends, and the overall progress now and then (every backend's
    loop: ``futures`` maps a future of ``(ok, text)`` to its run).

    :param running: How many runs are running now (default: the futures that are running).
    :param tick: Called about once a second, before the outcomes (a backend's start lines).
    """
    pending = set(futures)
    finished = 0
    last_status = t0 = time.monotonic()
    while pending:
        if tick is not None:
            tick()
        done_now, pending = cf.wait(pending, timeout=1.0, return_when=cf.FIRST_COMPLETED)
        if tick is not None and done_now:
            tick()  # a start line before the outcome of a run shorter than a second
        for future in done_now:
            spec = futures[future]
            try:
                ok, text = future.result()
            except Exception:  # a bug in the runner itself: report, keep going
                ok, text = False, f'FAILED {spec.label}: runner error\n{traceback.format_exc()}'
            console.say(text)
            finished += 1
            if not ok:
                failed.append(spec.label)
        if time.monotonic() - last_status >= status_period_s or (done_now and not pending):
            last_status = time.monotonic()
            elapsed = time.monotonic() - t0
            left = len(futures) - finished
            now_running = (running() if running is not None
                           else sum(1 for f in pending if f.running()))
            eta = eta_s(elapsed, finished, now_running, left)
            console.say(f'progress: {skipped + finished - len(failed)}/{total} runs done '
                        f'({skipped} skipped, {len(failed)} failed, {now_running} running), '
                        f'elapsed {hms(elapsed)}, {left_and_eta(eta)}')


def default_jobs(jobs: Optional[int], pool: DomainPool, todo: int) -> int:
    """:return: Runs at a time: ``jobs`` (default: the cores), at most one per domain id."""
    return max(1, min(jobs or os.cpu_count() or 1, len(pool), max(1, todo)))
