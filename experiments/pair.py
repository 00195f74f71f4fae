"""One run: a trainer and (unless it is the baseline) its supervisor, as two node processes in
one ROS domain, from start to the trainer's exit, both stopped on any way out."""

from dataclasses import dataclass
import os
from pathlib import Path
import threading
import time
from typing import Callable, Dict, Mapping, Optional

from experiments.launch import node_env, NodeProcess, stop_together
from experiments.params import supervisor_command, trainer_command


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


def waiting_for_supervisor(trainer_params: Mapping, timeout_s: float = 30.0) -> Dict:
    """
    :return: ``trainer_params`` with ``wait_for_supervisor_s`` (unless set): the supervisor
        being on the graph does not mean the trainer's discovery has paired with it, and in CI
        a 1 s run published all 40 of its evaluations before the two matched.
    """
    return {'wait_for_supervisor_s': timeout_s, **trainer_params}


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

    The supervisor starts first, the trainer once the supervisor is on the graph (or
    ``supervisor_ready_timeout_s`` passed with it alive: evaluations and checkpoints are
    transient-local, so a late subscriber still gets them); the supervisor is stopped after
    the trainer exits. Logs go to ``run_dir/trainer.log`` and ``run_dir/supervisor.log``.
    Both processes are stopped, at once, on any way out (failure, ``stop_event``,
    ``timeout_s``, an exception in ``on_tick``).

    :param trainer_params: The trainer's parameters (output_dir included).
    :param supervisor_params: The supervisor's parameters; ``trainers`` is set here.
    :param on_tick: Called every ``tick_s`` while the trainer runs (the demo's live line).
    :param extra_env: Added to both processes' environment (e.g. ``OMP_NUM_THREADS``).
    :return: Exit codes, wall time and, on failure, why.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    env = node_env(domain, extra_env)
    stop_event = stop_event or threading.Event()
    supervisor = trainer = None
    error = None
    t0 = time.monotonic()
    try:
        if supervisor_params is not None:
            supervisor = NodeProcess(
                supervisor_command({'trainers': [namespace], **supervisor_params}),
                domain, run_dir / 'supervisor.log', env, cwd=run_dir)
            supervisor.wait_on_graph('ctrlz_supervisor', '/', supervisor_ready_timeout_s,
                                     stop_event)
            if not supervisor.alive():
                error = f'supervisor exited with code {supervisor.poll()} at start'
        if error is None and stop_event.is_set():
            error = 'interrupted'
        if error is None:
            if supervisor is not None:
                trainer_params = waiting_for_supervisor(trainer_params,
                                                        supervisor_ready_timeout_s)
            trainer = NodeProcess(trainer_command(namespace, trainer_params),
                                  domain, run_dir / 'trainer.log', env, cwd=run_dir)
            error = _watch(trainer, supervisor, stop_event, t0, timeout_s, on_tick, tick_s)
    finally:
        # Both at once: after a normal finish the trainer has exited already; after an
        # interruption or a failure neither has to wait for the other.
        trainer_rc, supervisor_rc = stop_together([trainer, supervisor])
    if on_tick is not None and error is None:
        on_tick()
    return PairResult(trainer_rc, supervisor_rc, time.monotonic() - t0, error)


def _watch(trainer: NodeProcess, supervisor: Optional[NodeProcess], stop: threading.Event,
           t0: float, timeout_s: float, on_tick, tick_s: float) -> Optional[str]:
    """:return: Why the run failed while the trainer ran, or None when it exited 0."""
    while trainer.poll() is None:
        if supervisor is not None and not supervisor.alive():
            return f'supervisor exited early with code {supervisor.poll()}'
        if stop.is_set():
            return 'interrupted'
        if timeout_s and time.monotonic() - t0 > timeout_s:
            return f'timed out after {timeout_s:g} s'
        if on_tick is not None:
            on_tick()
        time.sleep(tick_s)
    if trainer.poll() != 0:
        return f'trainer exited with code {trainer.poll()}'
    return None
