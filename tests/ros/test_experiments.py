"""The experiment runner, its report and the demo, end to end with real node processes.

A tiny grid (InvertedPendulum-v5, DDPG with 16-16 networks, 1200 steps, N=3 / M=2, baseline and
Ctrl-Z Mann-Whitney, two seeds, two runs at a time) is run once through the runner's command
line; the tests then check its files, resume it after "losing" one run, and report on it. The
demo runs with the same tiny settings. Plus the runner's failure and Ctrl-C paths, the grid
validation and the report's statistics.
"""

import contextlib
import csv
import datetime
import json
import math
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import time

from conftest import wait_for
from ctrlz_msgs_py.polling import poll
from ctrlz_msgs_py.records import DecisionRecord
from ctrlz_ros.core.decision_log import DecisionLog, DECISIONS, read_decisions
from ctrlz_ros.core.journal import Writer
import numpy as np
import pytest

from experiments.episodes import (
    EpisodeTail, evaluations_published, read_episodes, running_mean, StepMeter, summarize,
)
from experiments.grid import GridError, load_grid
from experiments import launch
from experiments.launch import node_argv, NodeProcess, stop_together
from experiments.live import decision_line
from experiments.params import format_value
from experiments.runs import eta_s, left_and_eta, run_stats
from experiments.stats import (
    bootstrap_mean, bootstrap_poi, probability_of_improvement, rng_for,
)
from experiments.variants import parse_variant

REPO = Path(__file__).resolve().parents[2]


# 1200 steps: ~2 s of training with one torch thread, well over the ~0.5 s DDS discovery
# takes here (a run shorter than discovery ends before the supervisor sees it).
STEPS = 1200
TINY_TRAINER = {'total_steps': STEPS, 'hidden': [16, 16], 'start_steps': 100,
                'train_episodes': 3, 'eval_episodes': 2, 'progress_period_s': 1.0}
TINY_GRID = {'name': 'tiny', 'envs': ['InvertedPendulum-v5'], 'algos': ['ddpg'],
             'seeds': [0, 1], 'variants': ['baseline', 'ctrlz-mann_whitney'],
             'trainer': TINY_TRAINER}
RUN_DIRS = [f'InvertedPendulum-v5/ddpg/{v}/seed{s}'
            for s in (0, 1) for v in ('baseline', 'ctrlz-mann_whitney')]


def cli_env():
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PATH'] = os.pathsep.join([str(Path(sys.executable).parent), env.get('PATH', '')])
    env['PYTHONUNBUFFERED'] = '1'
    return env


def cli(*args, timeout=120):
    """Run ``python -m <args>`` from the repository root, as the README does."""
    return subprocess.run([sys.executable, '-m', *map(str, args)], cwd=REPO, env=cli_env(),
                          capture_output=True, text=True, timeout=timeout)


def processes_mentioning(text: str):
    """:return: The pids of live processes whose command line contains ``text``."""
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
        except OSError:
            continue
        if text in cmdline:
            found.append(int(entry.name))
    return found


def write_grid(path: Path, grid: dict) -> Path:
    path.write_text(json.dumps(grid))
    return path


@pytest.fixture(scope='module')
def grid_run(tmp_path_factory):
    """The tiny grid, run once: ``(grid file, out dir, completed process)``."""
    base = tmp_path_factory.mktemp('grid')
    grid = write_grid(base / 'tiny.json', TINY_GRID)
    out = base / 'runs'
    proc = cli(RUNNER, 'run', grid, '--out', out, '--jobs', '2', '--status-period', '5')
    return grid, out, proc


RUNNER = 'experiments'
DEMO = 'scripts.demo'


def test_grid_runs_complete_with_their_files(grid_run):
    grid, out, proc = grid_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count('start  ') == 4 and proc.stdout.count('done   ') == 4
    assert 'progress: 4/4 runs done' in proc.stdout
    for rel in RUN_DIRS:
        run_dir = out / rel
        done = json.loads((run_dir / 'done.json').read_text())
        assert done['trainer_exit'] == 0 and done['wall_s'] > 0
        assert done['spec']['trainer']['total_steps'] == STEPS
        config = json.loads((run_dir / 'config.json').read_text())
        config = config.get('config', config)  # the config in force (resolved, perturbed)
        assert config['hidden'] == [16, 16] and config['seed'] == done['spec']['seed']
        with open(run_dir / 'episodes.csv') as f:
            assert next(csv.reader(f)) == ['env_step', 'episode', 'phase', 'return', 'length',
                                           'checkpoint', 'reverted']
        ep = read_episodes(run_dir / 'episodes.csv')
        assert len(ep) > 0 and ep.train.any()
        assert np.all(np.diff(ep.env_step) > 0), 'env_step must increase'
        assert ep.env_step[-1] <= STEPS
        assert (run_dir / 'trainer.log').stat().st_size > 0
        ctrlz = 'ctrlz' in rel
        assert config['ctrlz'] is ctrlz
        assert ep.eval.any() == ctrlz, 'evaluation episodes only for Ctrl-Z'
        assert done['reverts'] == int(ep.reverted.sum())
        if ctrlz:
            assert done['supervisor_exit'] == 0
            assert 1 <= done['evaluations_judged'] <= done['evaluations_published']
            # The judgments come from the store's decisions.csv, not the log.
            decisions = read_decisions(run_dir / 'supervisor' / DECISIONS)
            assert len(decisions) == done['evaluations_judged']
            assert done['revert_requests'] == sum(d.revert for d in decisions)
            assert len({d.namespace for d in decisions}) == 1
            # the store keeps the evaluations; the checkpoint blobs are pruned once done
            # The history journal of the trainer's run (one JSON line per change).
            assert list((run_dir / 'supervisor').glob('*/runs/*/journal.jsonl'))
            assert not list((run_dir / 'supervisor').glob('*/checkpoints/*'))
        else:
            assert not (run_dir / 'supervisor.log').exists()
            assert done['eval_steps'] == 0
    assert not processes_mentioning(str(out)), 'node processes left running'


def test_resume_reruns_only_the_unfinished_run(grid_run):
    grid, out, first = grid_run
    assert first.returncode == 0
    lost = out / RUN_DIRS[3]
    (lost / 'done.json').unlink()  # as if the runner had died during this run
    rows = (lost / 'episodes.csv').read_text().splitlines()
    (lost / 'episodes.csv').write_text('\n'.join(rows[:3]) + '\n12,3,tra')  # a partial line
    (lost / 'leftover.tmp').write_text('partial')
    others = [out / rel for rel in RUN_DIRS[:3]]
    names = ('done.json', 'episodes.csv', 'trainer.log')
    before = {(d, n): (d / n).stat().st_mtime_ns for d in others for n in names}

    proc = cli(RUNNER, 'run', grid, '--out', out, '--jobs', '2')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert '3 already done, 1 to run' in proc.stdout
    assert proc.stdout.count('start  ') == 1 and f'start  {RUN_DIRS[3]}' in proc.stdout
    assert {k: (k[0] / k[1]).stat().st_mtime_ns for k in before} == before
    assert not (lost / 'leftover.tmp').exists(), 'an unfinished run restarts from scratch'
    assert (lost / 'done.json').exists()
    ep = read_episodes(lost / 'episodes.csv')
    assert len(ep) > 3 and np.all(np.diff(ep.env_step) > 0)

    # a third invocation has nothing to do; different settings are refused, not mixed in
    again = cli(RUNNER, 'run', grid, '--out', out)
    assert again.returncode == 0 and '0 to run' in again.stdout
    changed = cli(RUNNER, 'run', grid, '--out', out, '--steps', '500')
    assert changed.returncode == 2 and 'other settings' in changed.stderr


def test_report_renders_every_variant(grid_run, tmp_path):
    grid, out, first = grid_run
    assert first.returncode == 0
    report = tmp_path / 'report'
    proc = cli(RUNNER, 'report', out, '--out', report, '--reps', '2000')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for name in ('curves_InvertedPendulum-v5_ddpg.png', 'lifetime_return.png',
                 'probability_of_improvement.png'):
        assert (report / name).stat().st_size > 1000, name
    md = (report / 'results.md').read_text()
    for variant in TINY_GRID['variants']:
        assert f'| {variant} |' in md
    assert 'mean lifetime return' in md and 'P(improvement' in md
    assert '## Step-weighted lifetime return (every episode, weighted by its length' in md
    assert '## Training episodes only: mean return' in md
    assert '## Lifetime return after the warm-up' in md
    assert 'sign-flip p' in md and 'P(improvement, unpaired)' in md
    with open(report / 'runs.csv') as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    for row in rows:  # mean lifetime return: every episode lived (the paper's), then training
        ep = read_episodes(out / row['env'] / row['algo'] / row['variant'] / f'seed{row["seed"]}'
                           / 'episodes.csv')
        assert float(row['mean_lifetime_return']) == pytest.approx(ep.return_.mean())
        assert float(row['step_weighted_return']) == pytest.approx(
            (ep.return_ * ep.length).sum() / ep.length.sum())
        assert float(row['train_lifetime_return']) == pytest.approx(ep.return_[ep.train].mean())
        train_lengths = ep.length[ep.train]
        assert float(row['train_step_weighted_return']) == pytest.approx(
            (ep.return_[ep.train] * train_lengths).sum() / train_lengths.sum())
        assert int(row['eval_steps']) == int(ep.length[ep.eval].sum())
        learned = ep.env_step - ep.length >= TINY_TRAINER['start_steps']
        assert float(row['after_warmup_return']) == pytest.approx(ep.return_[learned].mean())
    with open(report / 'episodes_tidy.csv') as f:
        assert next(csv.reader(f)) == ['env', 'algo', 'variant', 'seed', 'env_step', 'phase',
                                       'return']

    # --until-step: every run as a budget of half the steps would have recorded it
    cut, short = STEPS // 2, tmp_path / 'short'
    proc = cli(RUNNER, 'report', out, '--out', short, '--reps', '200', '--until-step', cut)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f'Cut at env step {cut:,}' in (short / 'results.md').read_text()
    with open(short / 'runs.csv') as f:
        for row in csv.DictReader(f):
            ep = read_episodes(out / row['env'] / row['algo'] / row['variant']
                               / f'seed{row["seed"]}' / 'episodes.csv')
            kept = ep.env_step <= cut
            assert 0 < kept.sum() < len(ep)
            assert float(row['mean_lifetime_return']) == pytest.approx(ep.return_[kept].mean())
    refused = cli(RUNNER, 'report', out, '--out', short, '--until-step', '0')
    assert refused.returncode == 2 and 'must be positive' in refused.stderr


@pytest.mark.long  # the demo, end to end
@pytest.mark.parametrize('preset', [None, 'recommended'])
def test_demo_smoke(tmp_path, preset):
    out = tmp_path / 'demo'
    # DDPG with tiny networks: the default REINFORCE would finish 1200 steps in a fraction of a
    # second, before the live lines this test looks for have anything to show.
    proc = cli(DEMO, '--algo', 'ddpg', '--steps', str(STEPS), '--hidden', '16', '16',
               '--start-steps', '100', '--train-episodes', '3', '--eval-episodes', '2',
               '--out', out, *(('--preset', preset) if preset else ()), timeout=150)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (out / 'demo.png').stat().st_size > 1000
    summary = (out / 'summary.txt').read_text()
    for text in ('reverts', 'mean lifetime return', 'step-weighted', 'wall', 'baseline'):
        assert text in summary, text
    assert 'supervisor: checkpoint' in proc.stdout  # the decisions, as they happen
    assert 'Ctrl-Z: step' in proc.stdout  # the progress line
    assert not read_episodes(out / 'baseline' / 'episodes.csv').eval.any()
    ctrlz = read_episodes(out / 'ctrlz' / 'episodes.csv')
    if preset is None:
        assert 'best checkpoint' in summary and ctrlz.eval.any()
    else:  # both nodes run the preset: rolling evaluation, no evaluation episodes
        assert 'judged on their training episodes (rolling evaluation)' in summary
        assert not ctrlz.eval.any() and 'preset:=recommended' in summary
        for log in ('trainer.log', 'supervisor.log'):
            assert 'preset recommended in force' in (out / 'ctrlz' / log).read_text(), log
        # the baseline is the grids': the plain trainer, without the preset
        assert 'preset recommended' not in (out / 'baseline' / 'trainer.log').read_text()
    assert not processes_mentioning(str(out))


def test_failed_run_is_reported_and_the_others_go_on(tmp_path):
    grid = write_grid(tmp_path / 'bad.json', {
        'envs': ['NoSuchEnv-v0', 'InvertedPendulum-v5'], 'algos': ['ddpg'], 'seeds': [0],
        'variants': ['baseline'], 'trainer': {**TINY_TRAINER, 'total_steps': 150}})
    out = tmp_path / 'runs'
    proc = cli(RUNNER, 'run', grid, '--out', out, '--jobs', '2')
    assert proc.returncode == 1
    assert 'FAILED NoSuchEnv-v0/ddpg/baseline/seed0' in proc.stdout
    assert 'trainer.log (tail)' in proc.stdout  # the failed run's log is shown
    assert not (out / 'NoSuchEnv-v0/ddpg/baseline/seed0/done.json').exists()
    assert (out / 'InvertedPendulum-v5/ddpg/baseline/seed0/done.json').exists()


def _sigint_as(disposition):
    """preexec_fn: SIGINT as a terminal gives it (default) or as ``cmd &`` in a script does."""
    return lambda: signal.signal(signal.SIGINT, disposition)


# Ctrl-C from a terminal; and SIGTERM to a runner that a script started with `nohup ... &`,
# which the shell starts with SIGINT ignored (POSIX), so that kill -INT does nothing there. The
# disposition is set for the child whatever pytest's own is (CI may start it in the background).
@pytest.mark.parametrize('sig, sigint', [(signal.SIGINT, signal.SIG_DFL),
                                         (signal.SIGTERM, signal.SIG_IGN)],
                         ids=['ctrl-c', 'sigterm-background'])
def test_ctrl_c_stops_every_process(tmp_path, sig, sigint):
    grid = write_grid(tmp_path / 'long.json', {
        'envs': ['InvertedPendulum-v5'], 'algos': ['ddpg'], 'seeds': [0],
        'variants': ['ctrlz-mann_whitney'], 'trainer': {**TINY_TRAINER, 'total_steps': 10 ** 6}})
    out = tmp_path / 'runs'
    proc = subprocess.Popen([sys.executable, '-m', RUNNER, 'run', grid, '--out', out], cwd=REPO,
                            env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, preexec_fn=_sigint_as(sigint))
    try:
        csv_path = out / 'InvertedPendulum-v5/ddpg/ctrlz-mann_whitney/seed0/episodes.csv'
        assert poll(lambda: csv_path.exists() and csv_path.stat().st_size > 100, 60, 0.2,
                    give_up=lambda: proc.poll() is not None), 'no run started'
        assert len(processes_mentioning(str(out))) >= 2  # trainer and supervisor
        proc.send_signal(sig)
        # Both nodes stop on their first SIGINT in a few seconds; the bound is the runner's
        # designed worst case (NodeProcess.stop escalates to SIGKILL) with a margin.
        output, _ = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        left = processes_mentioning(str(out))
        for pid in left:  # never leave a node behind a failure
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
    assert proc.returncode == 130, output
    assert 'interrupted' in output
    assert ('SIGINT is ignored here' in output) == (sigint == signal.SIG_IGN), output
    assert not left, 'node processes left running after the stop'
    assert not (csv_path.parent / 'done.json').exists()


# --- the launcher -------------------------------------------------------------------------

def test_launcher_waits_for_the_node_on_the_graph_and_stops_it(tmp_path, domain_id):
    sup = NodeProcess(node_argv('ctrlz_ros', 'supervisor'), domain_id, tmp_path / 'sup.log')
    try:
        assert sup.wait_on_graph('ctrlz_supervisor', '/', timeout=30), sup.output()
        assert not sup.wait_on_graph('no_such_node', '/', timeout=0.5)
    finally:
        assert sup.stop() == 0  # SIGINT is enough: a clean exit
    assert sup.poll() == 0


# SIGINT is set to Python's handler first: a child inherits an ignored SIGINT (pytest started
# with `nohup ... &`), and rclpy nodes install their own handler anyway.
SIGNALS = ('import signal, time\nsignal.signal(signal.SIGINT, signal.default_int_handler)\n{}\n'
           'print("ready", flush=True)\ntime.sleep(120)')


def stubborn(tmp_path, name, *signals):
    """A process that stops on SIGINT, except for ``signals`` that it ignores, once it says so."""
    code = SIGNALS.format('\n'.join(f'signal.signal(signal.{s}, signal.SIG_IGN)'
                                    for s in signals))
    proc = NodeProcess([sys.executable, '-c', code], 10, tmp_path / f'{name}.log')
    wait_for(lambda: 'ready' in proc.output(), 30, f'{name} ready', proc=proc)
    return proc


@pytest.fixture
def kept_logs(tmp_path, monkeypatch):
    """The logs of escalated stops go to the test's folder, not the machine's."""
    monkeypatch.setattr(launch, 'KEPT_LOGS', tmp_path / 'kept')
    return tmp_path / 'kept'


def test_launcher_stop_escalates_within_its_bounds(tmp_path, kept_logs):
    deaf = stubborn(tmp_path, 'deaf', 'SIGINT')
    t0 = time.monotonic()
    # No SIGUSR1 to a process without a handler for it (its default action would end it).
    assert deaf.stop(timeout=0.5, escalate_s=2.0) == -signal.SIGTERM
    assert 'no stack dump (SIGUSR1 not handled there)' in deaf.kept_log.read_text()
    deafer = stubborn(tmp_path, 'deafer', 'SIGINT', 'SIGTERM')
    assert deafer.stop(timeout=0.5, escalate_s=0.5) == -signal.SIGKILL
    assert time.monotonic() - t0 < 10
    gone = NodeProcess([sys.executable, '-c', 'pass'], 10, tmp_path / 'gone.log')
    assert not gone.wait_on_graph('anything', timeout=30)  # it exited: no 30 s wait
    assert gone.stop() == 0


def test_stop_together_bounds_the_stop_by_one_node_not_the_sum(tmp_path, kept_logs):
    deaf = [stubborn(tmp_path, f'deaf{i}', 'SIGINT') for i in range(2)]
    polite = stubborn(tmp_path, 'polite')
    t0 = time.monotonic()
    codes = stop_together([deaf[0], None, polite, deaf[1]], timeout=3.0, escalate_s=5.0)
    took = time.monotonic() - t0
    # An uncaught KeyboardInterrupt ends Python by SIGINT; the deaf ones go on SIGTERM.
    assert codes == [-signal.SIGTERM, None, -signal.SIGINT, -signal.SIGTERM]
    assert 3.0 <= took < 5.9, took  # one shared 3 s deadline; one after the other: 6 s or more


COUNTS_SIGINTS = """
import signal, sys, time
count = 0
def on_sigint(signum, frame):
    global count
    count += 1
signal.signal(signal.SIGINT, on_sigint)
print("ready", flush=True)
while not count:
    time.sleep(0.01)
time.sleep(1.0)  # its cleanup, during which a second SIGINT would arrive
sys.exit(count)
"""


def test_a_node_gets_one_sigint_whoever_stops_it(tmp_path):
    # A run's pair and the runner's stop_all stop the same node at once on Ctrl-C.
    node = NodeProcess([sys.executable, '-c', COUNTS_SIGINTS], 10, tmp_path / 'count.log')
    wait_for(lambda: 'ready' in node.output(), 30, 'the node ready', proc=node)
    node.interrupt()
    assert stop_together([node]) == [1]  # one SIGINT, not two


# A node that sits out SIGINT, started through the nodes' entry point (ctrlz_msgs_py.entry.run,
# which registers the SIGUSR1 stack dump), with a second thread waiting as well.
SITS_OUT_SIGINT = """
import signal, sys, threading, time
from ctrlz_msgs_py.entry import run

def worker_waits():
    time.sleep(120)

def main_sits_out_sigint(args):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=worker_waits, daemon=True).start()
    print("ready", flush=True)
    time.sleep(120)

sys.exit(run(lambda: main_sits_out_sigint))
"""


def test_a_stop_that_escalates_leaves_every_threads_stack_in_the_kept_log(tmp_path, kept_logs,
                                                                          capsys):
    node = NodeProcess([sys.executable, '-c', SITS_OUT_SIGINT], 10, tmp_path / 'trainer.log')
    wait_for(lambda: 'ready' in node.output(), 30, 'the node ready', proc=node)
    t0 = time.monotonic()
    assert node.stop(timeout=1.0, escalate_s=5.0) == -signal.SIGTERM
    assert time.monotonic() - t0 < 1.0 + launch.DUMP_WAIT_S + 5.0
    log = node.log_path.read_text()
    marker = re.search(r'--- launch: no exit [\d.]+ s after SIGINT \(SIGINT there: ignored\): '
                       'SIGUSR1', log)
    assert marker, log
    dump = log[marker.end():]
    assert 'Current thread' in dump and 'most recent call first' in dump, log
    assert 'in main_sits_out_sigint' in dump and 'in worker_waits' in dump, log  # both threads
    # Kept outside the run folder, and the launcher says where.
    assert node.kept_log.parent == kept_logs and node.kept_log.read_text() == log
    said = capsys.readouterr().err
    assert 'sat out SIGINT; sent SIGTERM; exit -15' in said and str(node.kept_log) in said


# --- pure parts: grid validation, statistics, formatting -----------------------------------

def test_grid_validation(tmp_path):
    def load(**changes):
        return load_grid(write_grid(tmp_path / 'g.json', {**TINY_GRID, **changes}))

    grid, runs = load(variants=['baseline', 'ctrlz-gaussian@0.05', 'ctrlz-rolling'],
                      perturb=True, seeds=3)
    assert len(runs) == 9 and [r.seed for r in runs[:3]] == [0, 0, 0]  # seed-major
    rolling = [r for r in runs if r.variant.name == 'ctrlz-rolling'][0]
    assert rolling.trainer['rolling'] is True and rolling.supervisor['test'] == 'mann_whitney'
    gauss = [r for r in runs if r.variant.name == 'ctrlz-gaussian@0.05'][0]
    assert gauss.supervisor == {'test': 'gaussian', 'threshold': 0.05}
    assert all(r.trainer['perturb_seed'] == r.seed for r in runs)
    assert [r for r in runs if r.variant.name == 'baseline'][0].supervisor is None
    for bad in ({'variants': ['ctrlz-nope']}, {'variants': ['ctrlz-mean@2']},
                {'trainer': {'env': 'Hopper-v5'}}, {'trainer': {'no_such_field': 1}},
                {'trainer': {'train_episodes': 0}}, {'seeds': []}, {'typo_key': 1},
                {'supervisor': {'threshold': 0.2}}):
        with pytest.raises(GridError):
            load(**bad)
    # a labelled variant gets its own trainer and supervisor parameters
    _, runs = load(variants=['baseline', 'ctrlz-mann_whitney:paper@0.05'],
                   per_variant={'ctrlz-mann_whitney:paper@0.05': {
                       'trainer': {'eval_actions': 'deterministic'},
                       'supervisor': {'history': 'best_k', 'k': 3}}})
    paper = [r for r in runs if r.variant.supervised][0]
    assert paper.trainer['eval_actions'] == 'deterministic' and paper.variant.threshold == 0.05
    assert paper.supervisor == {'history': 'best_k', 'k': 3, 'test': 'mann_whitney',
                                'threshold': 0.05}
    assert 'eval_actions' not in [r for r in runs if not r.variant.supervised][0].trainer
    assert paper.variant.family == 'ctrlz-mann_whitney:paper'
    for bad in ({'per_variant': {'ctrlz-mean': {}}},                       # not in the grid
                {'variants': ['ctrlz-mean:x'], 'per_variant': {'ctrlz-mean:x': {'seed': 1}}},
                {'variants': ['ctrlz-mean:x'],
                 'per_variant': {'ctrlz-mean:x': {'trainer': {'seed': 1}}}},  # runner's key
                {'variants': ['ctrlz-mean:x'],
                 'per_variant': {'ctrlz-mean:x': {'trainer': {'eval_actions': 'nope'}}}},
                {'variants': ['ctrlz-mean:bad label']}):
        with pytest.raises(GridError):
            load(**bad)
    shipped = sorted((REPO / 'experiments' / 'grids').rglob('*.json'))
    assert len(shipped) >= 10
    for path in shipped:  # every shipped grid is valid
        _, runs = load_grid(path)
        assert runs, path


def test_a_grid_extends_another(tmp_path):
    base = {**TINY_GRID, 'name': 'base', 'description': 'the base', 'envs': [
        'InvertedPendulum-v5', 'Reacher-v5'], 'variants': ['baseline', 'ctrlz-mean:x'],
        'per_env': {'Reacher-v5': {'total_steps': 900}},
        'per_variant': {'ctrlz-mean:x': {'supervisor': {'history': 'all'}}}}
    write_grid(tmp_path / 'base.json', base)
    (tmp_path / 'sub').mkdir()
    child = write_grid(tmp_path / 'sub' / 'child.json', {
        'extends': '../base.json', 'name': 'child', 'seeds': [1],
        'trainer': {'total_steps': 700}})
    grid, runs = load_grid(child)
    assert grid['name'] == 'child' and 'description' not in grid  # its own words only
    # merged key by key: the child's total_steps, the base's other trainer parameters
    assert {r.trainer['total_steps'] for r in runs if r.env == 'InvertedPendulum-v5'} == {700}
    assert {r.trainer['total_steps'] for r in runs if r.env == 'Reacher-v5'} == {900}
    assert all(r.trainer['train_episodes'] == TINY_GRID['trainer']['train_episodes']
               for r in runs)
    assert [r.supervisor['history'] for r in runs if r.variant.supervised] == ['all', 'all']
    assert {r.seed for r in runs} == {1}
    # the same runs as the grid written out in full
    full = write_grid(tmp_path / 'full.json', {**base, 'seeds': [1], 'trainer': {
        **TINY_GRID['trainer'], 'total_steps': 700}})
    assert [r.to_dict() for r in runs] == [r.to_dict() for r in load_grid(full)[1]]
    # an env or variant the child drops takes its inherited entries with it ...
    narrow = write_grid(tmp_path / 'narrow.json', {
        'extends': 'base.json', 'envs': ['InvertedPendulum-v5'], 'variants': ['baseline']})
    assert [r.variant.name for r in load_grid(narrow)[1]] == ['baseline', 'baseline']
    # ... but its own entries must still name one it keeps
    for bad in ({'extends': 'base.json', 'variants': ['baseline'],
                 'per_variant': {'ctrlz-mean:x': {}}},
                {'extends': 'missing.json'}, {'extends': 3}, {'extends': 'base.json', 'typo': 1}):
        with pytest.raises(GridError):
            load_grid(write_grid(tmp_path / 'bad.json', bad))
    write_grid(tmp_path / 'a.json', {'extends': 'b.json'})
    write_grid(tmp_path / 'b.json', {'extends': 'a.json'})
    with pytest.raises(GridError, match='cycle'):
        load_grid(tmp_path / 'a.json')
    for i in range(12):  # a chain deeper than MAX_EXTENDS
        write_grid(tmp_path / f'c{i}.json', {'extends': f'c{i + 1}.json'} if i < 11 else base)
    with pytest.raises(GridError, match='deep'):
        load_grid(tmp_path / 'c0.json')
    assert load_grid(tmp_path / 'c4.json')[1]  # 7 deep is fine


def test_variants_and_parameter_formatting():
    assert parse_variant('baseline').supervised is False
    v = parse_variant('ctrlz-mann_whitney@0.05')
    assert (v.test, v.threshold, v.rolling, v.family) == ('mann_whitney', 0.05, False,
                                                          'ctrlz-mann_whitney')
    assert parse_variant('ctrlz-mean').threshold == 0.1
    assert parse_variant('ctrlz-rolling-gaussian').test == 'gaussian'
    assert format_value(0.002) == '0.002' and format_value(1, as_float=True) == '1.0'
    assert format_value(1e-5) == '1.0e-05' and format_value(-1.0) == '-1.0'
    assert format_value(True) == 'true' and format_value([16, 16]) == '[16,16]'
    assert format_value('') == "''"


def test_statistics():
    poi = probability_of_improvement
    assert poi([2, 3], [1, 1]) == 1.0 and poi([1, 1], [2, 3]) == 0.0
    assert poi([1, 2], [1, 2]) == 0.5  # ties count one half (rliable)
    assert poi([3], [1, 3, 5]) == pytest.approx((1 + 0.5) / 3)
    rng = np.random.default_rng(0)
    x, y = rng.normal(1.0, 1.0, 10), rng.normal(0.0, 1.0, 10)
    point, lo, hi = bootstrap_poi([(x, y)], 4000, rng_for(0, 'a'))
    assert point == poi(x, y) and lo <= point <= hi and 0 <= lo and hi <= 1
    again = bootstrap_poi([(x, y)], 4000, rng_for(0, 'a'))
    assert again == (point, lo, hi)  # seeded
    m, lo, hi = bootstrap_mean([x], 4000, rng_for(0, 'b'))
    assert m == pytest.approx(x.mean()) and lo < m < hi
    # stratified over two tasks: the aggregate is the mean of the per-task means
    m2, lo2, hi2 = bootstrap_mean([x, y + 100], 4000, rng_for(0, 'c'))
    assert m2 == pytest.approx((x.mean() + y.mean() + 100) / 2) and lo2 < m2 < hi2
    assert list(running_mean(np.array([1.0, 3.0, 5.0, 7.0]), 2)) == [1.0, 2.0, 4.0, 6.0]


def test_episodes_as_they_grow_and_their_summary(tmp_path):
    path = tmp_path / 'episodes.csv'
    tail = EpisodeTail(path)
    assert tail.rows() == []  # no file yet
    path.write_text('env_step,episode,phase,return,length,checkpoint,reverted\n'
                    '10,0,train,1.5,10,-1,0\n20,1,eval,3.0,10,0,0\n30,2,ev')
    assert [(r.env_step, r.phase) for r in tail.rows()] == [(10, 'train'), (20, 'eval')]
    with open(path, 'a') as f:  # the partial line completes; a revert to 0; 2 ties 0
        f.write('al,1.0,10,1,0\n45,3,train,2.0,15,0,1\n55,4,eval,3.0,10,2,0\n')
    rows = tail.rows()
    assert [r.env_step for r in rows] == [30, 45, 55] and rows[1].reverted == 1
    s = summarize(read_episodes(path))
    assert (s.episodes, s.train_episodes, s.eval_steps, s.env_steps) == (5, 2, 30, 55)
    # The headline counts every episode lived, evaluation included (the paper's metric).
    assert s.reverts == [(30, 0)] and s.lifetime == pytest.approx((1.5 + 3 + 1 + 2 + 3) / 5)
    assert s.train_lifetime == pytest.approx(1.75)
    # Per env step: each episode weighs its length (the 15-step one 1.5 times a 10-step one).
    assert s.step_weighted == pytest.approx((15 + 30 + 10 + 30 + 30) / 55)
    assert s.train_step_weighted == pytest.approx((10 * 1.5 + 15 * 2.0) / 25)
    assert s.evaluations == 3 and s.best == (2, 3.0, 55)  # ties go to the newest checkpoint
    # After the warm-up: only episodes that start at or after start_steps count.
    assert s.after_warmup == s.lifetime  # no warm-up given
    assert summarize(read_episodes(path), start_steps=30).after_warmup == pytest.approx(2.5)
    assert summarize(read_episodes(path), start_steps=1).after_warmup == pytest.approx(2.25)
    assert summarize(read_episodes(path), start_steps=31).after_warmup == pytest.approx(3.0)
    assert math.isnan(summarize(read_episodes(path), start_steps=46).after_warmup)


def _decision(checkpoint, revert):
    return DecisionRecord(namespace='/demo', checkpoint=checkpoint, revert=revert,
                          target=1 if revert else None, argmin=1, min_rho=0.02 if revert else 0.5,
                          compared=checkpoint, test='mann_whitney', threshold=0.1, mean=2.0,
                          returns=2, reason='rho 0.02 < 0.1' if revert else 'min rho 0.5 >= 0.1')


def test_run_stats_come_from_the_files_not_the_logs(tmp_path):
    # No log at all: episodes.csv, config.json and the store's decisions.csv say everything.
    (tmp_path / 'episodes.csv').write_text(
        'env_step,episode,phase,return,length,checkpoint,reverted\n'
        '10,0,train,1.0,10,-1,0\n20,1,eval,2.0,10,0,0\n30,2,eval,2.0,10,0,0\n'
        '40,3,train,1.0,10,0,0\n50,4,eval,1.0,10,1,0\n60,5,eval,1.0,10,1,0\n'
        '70,6,train,5.0,10,0,1\n80,7,eval,4.0,10,2,0\n')  # the last phase was cut: 1 of 2
    (tmp_path / 'config.json').write_text(json.dumps({'config': {'eval_episodes': 2}}))
    writer = Writer(threaded=False)
    log = DecisionLog(tmp_path / 'supervisor', writer)
    log.append(_decision(0, False))
    log.append(_decision(1, True))
    stats = run_stats(tmp_path)
    assert (stats['evaluations_published'], stats['evaluations_judged'],
            stats['revert_requests'], stats['reverts']) == (2, 2, 1, 1)
    assert stats['mean_lifetime_return'] == pytest.approx(17.0 / 8)  # every episode
    assert stats['train_lifetime_return'] == pytest.approx(7.0 / 3)
    assert not list(tmp_path.glob('*.log'))


@pytest.mark.long  # every committed study
def test_committed_runs_give_the_same_evaluation_counts_from_their_episodes():
    # docs/results holds runs made when the runner still read the logs; the count from the
    # trainer's episodes.csv must agree with the log's on every one of them.
    checked = 0
    for done_path in sorted(REPO.glob('docs/results/*/runs/**/done.json')):
        done = json.loads(done_path.read_text())
        config = json.loads((done_path.parent / 'config.json').read_text())
        config = config.get('config', config)
        got = evaluations_published(read_episodes(done_path.parent / 'episodes.csv'),
                                    config['eval_episodes'])
        assert got == done['evaluations_published'], done_path
        checked += 1
    assert checked >= 20


def test_live_view_lines_for_decisions():
    assert decision_line(_decision(3, True)) == (
        '  supervisor: checkpoint 3 (mean 2.00, 2 returns): rho 0.02 < 0.1 -> REVERT to '
        'checkpoint 1')
    assert decision_line(_decision(4, False)).endswith('min rho 0.5 >= 0.1')


def test_readme_examples_are_the_shipped_files():
    readme = (REPO / 'README.md').read_text()
    guide = (REPO / 'docs' / 'own-trainer.md').read_text()
    assert (REPO / 'examples' / 'sb3_td3.py').read_text().rstrip() in readme
    for name in ('own_loop.py', 'sb3_td3.py'):
        assert (REPO / 'examples' / name).read_text().rstrip() in guide, name


def test_snapshot_keeps_finished_runs_and_restores_them(tmp_path):
    from experiments import snapshot

    grid = tmp_path / 'runs'
    done, unfinished = grid / 'e' / 'a' / 'v' / 'seed0', grid / 'e' / 'a' / 'v' / 'seed1'
    for run in (done, unfinished):
        (run / 'supervisor').mkdir(parents=True)
        (run / 'supervisor' / 'journal.jsonl').write_text('{}')
        (run / 'episodes.csv').write_text('env_step\n')
    (done / 'done.json').write_text('{"spec": {}}')
    assert snapshot.snapshot(grid, tmp_path / 'snap') == 1
    kept = sorted(p.name for p in (tmp_path / 'snap').rglob('*') if p.is_file())
    assert kept == ['done.json', 'episodes.csv']  # no store, no unfinished run
    fresh = tmp_path / 'fresh'
    (fresh / 'e' / 'a' / 'v' / 'seed0').mkdir(parents=True)  # an unfinished copy: replaced
    assert snapshot.restore(tmp_path / 'snap', fresh) == 1
    assert (fresh / 'e' / 'a' / 'v' / 'seed0' / 'done.json').is_file()
    assert snapshot.restore(tmp_path / 'snap', fresh) == 0  # already there


def test_step_meter_measures_steps_per_second_from_episodes_csv(tmp_path):
    path = tmp_path / 'episodes.csv'
    now = [0.0]
    meter = StepMeter(path, clock=lambda: now[0])
    meter.poll()  # no file yet
    path.write_text('env_step,episode,phase,return,length,checkpoint,reverted\n'
                    '100,0,train,1.0,100,-1,0\n')
    meter.poll()
    assert meter.rate() != meter.rate()  # NaN: one sample
    for t, step in ((1.0, 400), (2.0, 700), (3.0, 1300)):
        now[0] = t
        with open(path, 'a') as f:
            f.write(f'{step},1,train,1.0,300,-1,0\n')
        meter.poll()
    assert meter.rate() == pytest.approx(400.0)
    assert meter.rate(start=2.0) == pytest.approx(600.0)


def test_eta_counts_the_runs_under_way_as_half_done():
    assert math.isnan(eta_s(60.0, 0, 2, 20))  # nothing has ended: no throughput yet
    # Two at a time, ten-minute runs: the first ends at 10 min with two more under way; 19
    # are left, so about 9.5 runs' worth of time remains (finished alone would say 190 min).
    assert eta_s(600.0, 1, 2, 19) == pytest.approx(600.0 / 2 * 18)
    assert eta_s(600.0, 1, 0, 19) == pytest.approx(600.0 * 19)  # one at a time, between runs
    assert eta_s(1000.0, 5, 1, 1) == pytest.approx(1000.0 / 5.5 * 0.5)
    assert eta_s(1000.0, 5, 3, 0) == 0.0  # all done: whatever running says


def test_the_progress_line_says_the_time_left_and_the_clock_time_it_ends():
    noon = datetime.datetime(2026, 12, 24, 12, 0, tzinfo=datetime.timezone.utc)
    assert left_and_eta(float('nan'), noon) == 'left ?'
    assert left_and_eta(5 * 3600 + 51 * 60 + 30, noon) == 'left 5:51:30, ETA 17:51 UTC'
    # Past midnight the date is said too: "ETA 00:30" alone would read as a time today.
    assert left_and_eta(12.5 * 3600, noon) == 'left 12:30:00, ETA 2026-12-25 00:30 UTC'
