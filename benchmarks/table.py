"""Run the benchmarks and keep one current table of their figures: ``docs/benchmarks.md``.

Each benchmark is a script that prints its figures. This runs each one as its own process (in a
ROS domain of its own, discovery on localhost), keeps what it printed, the command, the machine
(CPU model, cores), the date and the load average before and after as one record in
``docs/benchmarks.json``, and renders those records as the table between the markers in
``docs/benchmarks.md``. A benchmark not run this time keeps its last record (its own date and
machine say when and where it was taken); the history of every figure is in git::

    make bench                                               # every benchmark, then the table
    bash scripts/with_env.sh .venv/bin/python -m benchmarks.table --only decision,burst
    bash scripts/with_env.sh .venv/bin/python -m benchmarks.table --render   # the table only

Figures are what the scripts print, verbatim: nothing here parses or rounds them.
"""

import argparse
from dataclasses import dataclass
import datetime
import json
import os
from pathlib import Path
import platform
import subprocess
import sys
import time
from typing import Dict, List, Optional, Sequence

from experiments.domains import DomainPool

REPO = Path(__file__).resolve().parents[1]
RECORDS = REPO / 'docs' / 'benchmarks.json'
PAGE = REPO / 'docs' / 'benchmarks.md'
BEGIN = '<!-- the table below is written by `python -m benchmarks.table` (make bench) -->'
END = '<!-- end of the generated table -->'
#: Each benchmark holds a ROS domain of the tests' range while it runs, from the machine-wide
#: locked pool the tests draw from, so a benchmark beside a test run never shares a domain.
DOMAINS = (10, 139)


@dataclass(frozen=True)
class Benchmark:
    """One row of the table: a script, its arguments, and what it is held to."""

    name: str
    what: str
    module: str
    args: Sequence[str] = ()
    target: str = ''
    domain: bool = False  # the script takes --domain


#: In the order ``make bench`` runs them: the fast, pure ones first.
BENCHMARKS = (
    Benchmark('decision', 'one decision against 1,000 checkpoints x 20 returns, checked against '
              'scipy; adding a checkpoint', 'bench_decision', ('--scipy-repeats', '2'),
              'Mann-Whitney decide < 100 us median'),
    Benchmark('trainer', 'our TD3 and DDPG against Stable-Baselines3, like for like (Hopper-v5, '
              '400-300, batch 100, RMSProp, one thread, best of 3 per side)', 'bench_trainer',
              ('--steps', '2500'), '>= 1.5x SB3 steps/s'),
    Benchmark('update', "per-update CPU time split of TD3 and DDPG, both update paths",
              'bench_update', ('--updates', '400')),
    Benchmark('reinforce', 'REINFORCE steps/s in its protocol driver (InvertedPendulum-v5, '
              'N=30, M=20)', 'bench_reinforce', ('--steps', '10000')),
    Benchmark('gpu', 'TD3 updates/s on a GPU, eager against CUDA graphs', 'bench_gpu'),
    Benchmark('transport', '2.1 MB checkpoint publish -> held by the supervisor, default '
              'transports against the shared-memory profile; revert call -> response',
              'bench_transport', ('--repeats', '20', '--rounds', '2'),
              "the supervisor's callback < 5 ms", domain=True),
    Benchmark('burst', 'bursts and floods: 2,000 evaluations at once; 10,000 at 2,500/s with a '
              'store; 1,000 concurrent revert requests to a training trainer', 'bench_burst',
              (), '>= 2,000 evaluations/s sustained with a store', domain=True),
    Benchmark('ingest', "where the supervisor's time per evaluation goes (the real node, "
              'in-process, 5,000 evaluations)', 'bench_ingest', ('--count', '5000'), domain=True),
    Benchmark('scale_100', 'collapse -> revert request, one supervisor and 100 stand-in '
              'trainers', 'bench_scale', ('--trainers', '100'), 'p99 < 10 ms', domain=True),
    Benchmark('scale_1000', 'the same with 1,000 stand-in trainers, each every 20 s',
              'bench_scale', ('--trainers', '1000', '--settle', '10'), 'p99 < 50 ms',
              domain=True),
    Benchmark('overhead', "the trainer's steps/s with a supervisor attached against without "
              '(TD3, Hopper-v5, N=30, M=20, alternating pairs)', 'bench_overhead',
              ('--steps', '4000', '--pairs', '6'), 'ratio >= 0.99', domain=True),
    Benchmark('sb3_overhead', "SB3 TD3's steps/s with CtrlZCallback and a real supervisor "
              'against without (Hopper-v5, alternating pairs)', 'bench_sb3_overhead',
              ('--steps', '4000', '--pairs', '3'), 'ratio >= 0.97'),
)
BY_NAME = {b.name: b for b in BENCHMARKS}


def machine() -> str:
    """:return: The CPU model and the number of cores, as the table shows them."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return f'{model}, {os.cpu_count()} cores'


def load() -> str:
    """:return: The 1-minute load average, as text."""
    return f'{os.getloadavg()[0]:.1f}'


def command_text(bench: Benchmark, domain: int) -> str:
    """:return: The command a reader types to get the same figures."""
    args = list(bench.args) + (['--domain', str(domain)] if bench.domain else [])
    return (f'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID={domain} bash '
            f'scripts/with_env.sh .venv/bin/python -m benchmarks.{bench.module} '
            + ' '.join(args)).rstrip()


def run(bench: Benchmark, domain: int, timeout: float) -> Dict:
    """Run one benchmark and return its record (what it printed, when, where, how it ended)."""
    args = list(bench.args) + (['--domain', str(domain)] if bench.domain else [])
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
           'ROS_DOMAIN_ID': str(domain)}
    started = datetime.datetime.now(datetime.timezone.utc)
    load_before = load()
    t0 = time.monotonic()
    try:
        proc = subprocess.run([sys.executable, '-m', f'benchmarks.{bench.module}', *args],
                              cwd=REPO, env=env, capture_output=True, text=True,
                              timeout=timeout)
        code, out = proc.returncode, proc.stdout
        if code != 0:
            out += proc.stderr[-2000:]
    except subprocess.TimeoutExpired as exc:
        code = None
        out = (exc.stdout or b'').decode() if isinstance(exc.stdout, bytes) else (exc.stdout or '')
        out += f'\n(stopped after {timeout:.0f} s)'
    return {'name': bench.name, 'command': command_text(bench, domain),
            'figure': [line.rstrip() for line in out.splitlines() if line.strip()],
            'exit_code': code, 'seconds': round(time.monotonic() - t0, 1),
            'date': started.strftime('%Y-%m-%d %H:%M UTC'), 'machine': machine(),
            'load': f'{load_before} -> {load()}'}


def read_records(path: Path = RECORDS) -> Dict[str, Dict]:
    """:return: The records kept, by benchmark name (none when there is no file yet)."""
    if not path.exists():
        return {}
    return {r['name']: r for r in json.loads(path.read_text())}


def stored(record: Dict) -> Dict:
    """A record as it is stored: its keys in one fixed order."""
    keys = ('name', 'command', 'figure', 'exit_code', 'seconds', 'date', 'machine', 'load')
    return {k: record[k] for k in keys}


def _cell(text: str) -> str:
    return text.replace('|', '\\|')


def render_table(records: Dict[str, Dict]) -> str:
    """:return: The markdown table: one row per benchmark, in the registry's order."""
    rows = ['| what | figure (as printed) | target | command | machine, date (load) |',
            '| --- | --- | --- | --- | --- |']
    for bench in BENCHMARKS:
        rec = records.get(bench.name)
        if rec is None:
            figure = 'not run yet: `make bench`'
            command, where = f'`python -m benchmarks.{bench.module}`', '—'
        else:
            figure = '<br>'.join(_cell(line) for line in rec['figure']) or '(nothing printed)'
            if rec['exit_code'] != 0:
                figure += f"<br>**exit code {rec['exit_code']}**"
            command = f"`{rec['command']}`"
            where = f"{rec['machine']}; {rec['date']} (load {rec['load']})"
        rows.append(f'| {_cell(bench.what)} | {figure} | {_cell(bench.target) or "—"} | '
                    f'{command} | {where} |')
    return '\n'.join(rows) + '\n'


def render_page(records: Dict[str, Dict], page: Path = PAGE) -> None:
    """Replace the generated table in ``page`` (between its markers) by the current one."""
    text = page.read_text()
    if BEGIN not in text or END not in text:
        raise SystemExit(f'{page}: the markers of the generated table are missing')
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    page.write_text(f'{head}{BEGIN}\n\n{render_table(records)}\n{END}{tail}')


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--only', default='',
                        help='comma-separated names to run (default: all): '
                             + ', '.join(BY_NAME))
    parser.add_argument('--render', action='store_true',
                        help='run nothing: write the table from the kept records')
    parser.add_argument('--timeout', type=float, default=1800.0,
                        help='seconds one benchmark may run (default 1800)')
    args = parser.parse_args(argv)
    names = [n for n in args.only.split(',') if n] or list(BY_NAME)
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        parser.error(f'unknown benchmark {", ".join(unknown)}; known: {", ".join(BY_NAME)}')
    records = read_records()
    pool = DomainPool(*DOMAINS)
    if not args.render:
        for i, name in enumerate(names, 1):
            bench = BY_NAME[name]
            domain = pool.acquire()
            print(f'[{i}/{len(names)}] {name}: {command_text(bench, domain)}', flush=True)
            try:
                rec = run(bench, domain, args.timeout)
            finally:
                pool.release(domain)
            for line in rec['figure']:
                print(f'    {line}', flush=True)
            records[name] = rec
            # kept after each one: an interrupted `make bench` loses only the running benchmark
            RECORDS.write_text(json.dumps([stored(records[n]) for n in BY_NAME
                                           if n in records], indent=1) + '\n')
    render_page(records)
    print(f'wrote {PAGE.relative_to(REPO)} ({len(records)} of {len(BENCHMARKS)} benchmarks '
          f'recorded)')
    failed = [n for n in names if not args.render and records[n]['exit_code'] != 0]
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
