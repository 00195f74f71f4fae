"""The runner on Ray (``--backend ray``) gives what the local backend gives.

A tiny grid (InvertedPendulum-v5, DDPG 16-16, 1200 steps, N=3 / M=2, seed 0) runs once through
the local backend and once through a local Ray instance of 2 CPUs (on 127.0.0.1), and the two
``runs.csv`` of ``report`` must be equal but for the wall time, the run directories must hold
the same files, and each run's ``episodes.csv`` must be the same bytes.

Equal numbers need deterministic runs. A run's episodes are a function of its seed and config
alone as long as nothing reverts it: a revert lands at the first episode boundary after the
supervisor's answer arrives, which depends on timing (load, discovery), so a reverting run may
differ between any two invocations, whichever backend. The grid therefore has the baseline (no
supervisor at all) and one supervised variant at threshold 0, ``ctrlz-mann_whitney@0``: its
trainer evaluates and publishes, a real supervisor judges every evaluation, and a threshold of
0 never reverts, so every field of its ``runs.csv`` row but ``wall_s`` is deterministic too
(``revert_requests`` is 0, ``reverts`` 0).

A second Ray invocation resumes the grid after "losing" one run and adds two runs that fail
(an environment that does not exist): the finished run is skipped, the lost one redone, the
failed ones show their log tail and the others go on. After each invocation no Ray process
(all are under the test's own ``RAY_TMPDIR``) and no node process is left.

Skipped, with the reason, where Ray is absent (it is an optional extra: ``make ray-deps``;
``make test`` installs it).
"""

import csv
import importlib.util
import json
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import socket
import sys
import tempfile
import time

from ctrlz_msgs_py.polling import poll
import pytest

from experiments.grid import load_grid
from experiments.ray_backend import pack, task_cpus, unpack
from test_experiments import cli_env, processes_mentioning, REPO, TINY_TRAINER  # noqa: I001

pytestmark = pytest.mark.long  # a Ray cluster

HAVE_RAY = importlib.util.find_spec('ray') is not None
needs_ray = pytest.mark.skipif(not HAVE_RAY, reason='Ray is not installed: it is the optional '
                               'extra requirements-ray.txt (`make ray-deps`; `make test` '
                               'installs it)')

GRID = {'name': 'tiny-ray', 'envs': ['InvertedPendulum-v5'], 'algos': ['ddpg'], 'seeds': [0],
        'variants': ['baseline', 'ctrlz-mann_whitney@0'], 'trainer': TINY_TRAINER}
RUNS = ['InvertedPendulum-v5/ddpg/baseline/seed0',
        'InvertedPendulum-v5/ddpg/ctrlz-mann_whitney@0/seed0']
STAGING = 'ctrlz-ray-'  # experiments.ray_backend's staging directories on a node


def run_cli(*args, env=None, timeout=240):
    return subprocess.run([sys.executable, '-m', 'experiments', *map(str, args)], cwd=REPO,
                          env=env or cli_env(), capture_output=True, text=True, timeout=timeout)


def files_under(root: Path):
    # The supervisor stores each run under its run id, which ends in random hex (a new run is
    # a new history): the same layout, under a different name. Which checkpoints' weights it
    # stored depends on when DDS matched it with the trainer, not on the backend: checkpoints
    # are transient-local for the latest 4 only, and this tiny trainer can publish dozens
    # before a loaded machine has matched them. So the weight files count as one entry.
    names = (re.sub(r'/runs/[^/]+-[0-9a-f]{8}/', '/runs/<run id>/', str(p.relative_to(root)))
             for p in root.rglob('*') if p.is_file())
    return sorted({re.sub(r'/checkpoints/\d+\.safetensors$', '/checkpoints/<weights>', n)
                   for n in names})


def runs_csv_without_wall(report_dir: Path):
    with open(report_dir / 'runs.csv') as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        assert float(row.pop('wall_s')) > 0
    return rows


def assert_nothing_left(ray_tmp: str, timeout: float = 20.0):
    """No Ray process of this test (they name its RAY_TMPDIR) and no node process."""
    poll(lambda: not processes_mentioning(ray_tmp), timeout, 0.5)
    assert not processes_mentioning(ray_tmp), 'Ray processes left running'
    assert not processes_mentioning(STAGING), 'node processes left running'


@pytest.fixture(scope='module')
def ray_env():
    """The runner's environment with a short RAY_TMPDIR of its own (Ray's sockets live
    there, and a Unix socket path has at most 107 bytes)."""
    ray_tmp = tempfile.mkdtemp(prefix='rt', dir='/tmp')
    env = {**cli_env(), 'RAY_TMPDIR': ray_tmp}
    env.pop('RAY_ADDRESS', None)
    yield env
    assert_nothing_left(ray_tmp)
    shutil.rmtree(ray_tmp, ignore_errors=True)


@pytest.fixture(scope='module')
def both(tmp_path_factory, ray_env):
    """The grid through each backend: ``(grid file, local out, ray out, ray process)``."""
    base = tmp_path_factory.mktemp('ray')
    grid = base / 'tiny.json'
    grid.write_text(json.dumps(GRID))
    local = run_cli('run', grid, '--out', base / 'local', '--jobs', '2')
    assert local.returncode == 0, local.stdout + local.stderr
    ray = run_cli('run', grid, '--out', base / 'ray', '--backend', 'ray', '--ray-cpus', '2',
                  '--status-period', '5', env=ray_env)
    assert_nothing_left(ray_env['RAY_TMPDIR'])
    return grid, base / 'local', base / 'ray', ray


@needs_ray
@pytest.mark.timeout(420)  # two grids, one on a Ray instance that starts in ~10 s
def test_ray_gives_the_local_backends_results(both, tmp_path):
    grid, local, ray_out, proc = both
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert 'ray: local Ray instance on 127.0.0.1, 1 node(s), 2 CPUs' in out
    assert out.count('start  ') == 2 and out.count('done   ') == 2, out
    assert 'progress: 2/2 runs done (0 skipped, 0 failed' in out and 'left 0:00:00, ETA ' in out
    assert files_under(ray_out) == files_under(local)  # same files, same layout
    for rel in RUNS:
        assert (ray_out / rel / 'episodes.csv').read_bytes() == (
            local / rel / 'episodes.csv').read_bytes(), rel
        ran = json.loads((ray_out / rel / 'run.json').read_text())['ray']
        assert ran['node'] and Path(ran['staged_in']).name == 'seed0'
        assert not Path(ran['staged_in']).exists()  # the node's staging directory is gone
    supervised = json.loads((ray_out / RUNS[1] / 'done.json').read_text())
    assert supervised['evaluations_judged'] >= 1 and supervised['revert_requests'] == 0
    reports = {}
    for name, runs_dir in (('local', local), ('ray', ray_out)):
        rep = run_cli('report', runs_dir, '--out', tmp_path / name, '--reps', '200')
        assert rep.returncode == 0, rep.stdout + rep.stderr
        reports[name] = runs_csv_without_wall(tmp_path / name)
    assert len(reports['ray']) == 2 and reports['ray'] == reports['local']


@needs_ray
@pytest.mark.timeout(300)
def test_ray_resumes_and_a_failed_task_shows_its_log_tail(both, ray_env):
    grid, _, ray_out, first = both
    assert first.returncode == 0
    lost = ray_out / RUNS[0]  # the baseline: one CPU, so it runs beside a failing run
    (lost / 'done.json').unlink()  # as if the driver had died during this run
    kept = ray_out / RUNS[1]
    before = {n: (kept / n).stat().st_mtime_ns for n in ('done.json', 'episodes.csv')}
    bad = dict(GRID, envs=['NoSuchEnv-v0', 'InvertedPendulum-v5'])
    grid.write_text(json.dumps(bad))
    proc = run_cli('run', grid, '--out', ray_out, '--backend', 'ray', '--ray-cpus', '2',
                   env=ray_env)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    out = proc.stdout
    assert '4 runs, 1 already done, 3 to run' in out
    assert f'start  {RUNS[0]}' in out and f'start  {RUNS[1]}' not in out
    assert 'FAILED NoSuchEnv-v0/ddpg/baseline/seed0' in out
    tail = f'--- {ray_out.resolve()}/NoSuchEnv-v0/ddpg/baseline/seed0/trainer.log (tail) ---'
    assert tail in out  # the log tail, named where the driver put the run directory
    assert 'progress: 2/4 runs done (1 skipped, 2 failed' in out
    assert (ray_out / 'NoSuchEnv-v0/ddpg/baseline/seed0/trainer.log').stat().st_size > 0
    assert not (ray_out / 'NoSuchEnv-v0/ddpg/baseline/seed0/done.json').exists()
    assert (lost / 'done.json').exists()
    assert {n: (kept / n).stat().st_mtime_ns for n in before} == before
    assert_nothing_left(ray_env['RAY_TMPDIR'])


# --- no Ray needed ------------------------------------------------------------------------

def test_without_ray_the_ray_backend_says_how_to_get_it(tmp_path):
    grid = tmp_path / 'tiny.json'
    grid.write_text(json.dumps(GRID))
    code = ('import sys; sys.modules["ray"] = None\n'  # as if it were not installed
            'from experiments.cli import main\n'
            f'sys.exit(main(["run", {str(grid)!r}, "--out", {str(tmp_path / "o")!r}, '
            '"--backend", "ray"]))')
    proc = subprocess.run([sys.executable, '-c', code], cwd=REPO, env=cli_env(),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert 'make ray-deps' in proc.stderr and not (tmp_path / 'o').exists()
    misplaced = run_cli('run', grid, '--out', tmp_path / 'o', '--address', 'auto')
    assert misplaced.returncode == 2 and '--backend ray' in misplaced.stderr


def test_task_resources_and_the_returned_run_directory(tmp_path):
    grid = tmp_path / 'g.json'
    grid.write_text(json.dumps(dict(GRID, per_variant={
        'ctrlz-mann_whitney@0': {'trainer': {'torch_threads': 3}}})))
    _, specs = load_grid(grid)
    assert [task_cpus(s) for s in specs] == [1, 4]  # trainer's torch threads + supervisor
    src = tmp_path / 'node' / 'seed0'
    (src / 'supervisor' / 'ns').mkdir(parents=True)
    (src / 'episodes.csv').write_text('env_step,episode\n')
    (src / 'supervisor' / 'ns' / 'state.json').write_text('{}')
    dst = tmp_path / 'driver' / 'seed0'
    dst.mkdir(parents=True)
    (dst / 'stale.log').write_text('from an unfinished earlier run')
    unpack(pack(src), dst)
    assert files_under(dst) == ['episodes.csv', 'supervisor/ns/state.json']
    assert os.listdir(dst.parent) == ['seed0']  # nothing left beside it
    with pytest.raises(Exception):
        unpack(b'not a tar', dst)
    assert files_under(dst) == ['episodes.csv', 'supervisor/ns/state.json']
    assert os.listdir(dst.parent) == ['seed0']


def test_a_task_can_be_cancelled_even_where_sigint_was_ignored():
    # ray.cancel interrupts a running task through Python's SIGINT handler; a worker started
    # by a runner under `&` or `nohup` inherits SIGINT ignored, and its nodes outlived the
    # cancel (seen here before the fix).
    from experiments.ray_backend import _interruptible
    saved = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        _interruptible()
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, saved)


def test_an_address_nothing_answers_is_a_clear_error_not_a_hang():
    from experiments.ray_backend import check_reachable

    with socket.socket() as probe:  # a free loopback port, closed again: nothing listens
        probe.bind(('127.0.0.1', 0))
        port = probe.getsockname()[1]
    started = time.monotonic()
    with pytest.raises(ConnectionError, match='no Ray cluster answers'):
        check_reachable(f'127.0.0.1:{port}', timeout_s=2.0)
    assert time.monotonic() - started < 5.0
    check_reachable('auto')  # left to Ray
