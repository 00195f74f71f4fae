"""docs/benchmarks.md's table is generated: from the kept records, by ``benchmarks.table``."""

import json

import pytest

from benchmarks import table


def record(name, figure, exit_code=0):
    return {'name': name, 'command': f'python -m benchmarks.{name}', 'figure': figure,
            'exit_code': exit_code, 'seconds': 1.0, 'date': '2026-01-01 00:00 UTC',
            'machine': 'a CPU, 2 cores', 'load': '0.1 -> 0.2'}


def test_the_committed_table_is_the_one_its_records_render():
    text = table.PAGE.read_text()
    generated = text.split(table.BEGIN, 1)[1].split(table.END, 1)[0]
    assert generated.strip() == table.render_table(table.read_records()).strip(), (
        'docs/benchmarks.md differs from docs/benchmarks.json: run '
        '`python -m benchmarks.table --render`')


def test_every_record_names_a_known_benchmark_and_keeps_its_fields():
    for name, rec in table.read_records().items():
        assert name in table.BY_NAME
        assert table.stored(rec) == rec  # no field missing, none added


def test_a_row_shows_what_was_printed_verbatim_and_a_failed_run_says_so():
    rows = table.render_table({'decision': record('decision', ['median 36.9 us | p99 4 ms']),
                               'gpu': record('gpu', ['no GPU'], exit_code=1)})
    decision = next(r for r in rows.splitlines() if r.startswith('| one decision'))
    assert 'median 36.9 us \\| p99 4 ms' in decision  # a | in a figure does not split the row
    assert 'a CPU, 2 cores; 2026-01-01 00:00 UTC (load 0.1 -> 0.2)' in decision
    gpu = next(r for r in rows.splitlines() if r.startswith('| TD3 updates/s on a GPU'))
    assert '**exit code 1**' in gpu
    not_run = next(r for r in rows.splitlines() if r.startswith('| bursts and floods'))
    assert 'not run yet' in not_run
    assert len(rows.splitlines()) == 2 + len(table.BENCHMARKS)  # header, rule, one per bench


def test_the_page_is_rewritten_between_its_markers_only(tmp_path):
    page = tmp_path / 'b.md'
    page.write_text(f'# head\n\n{table.BEGIN}\nold table\n{table.END}\n\nprose after\n')
    table.render_page({'decision': record('decision', ['fast'])}, page)
    text = page.read_text()
    assert text.startswith('# head\n') and text.endswith('prose after\n')
    assert 'old table' not in text and '| fast |' in text
    page.write_text('no markers here\n')
    with pytest.raises(SystemExit, match='markers'):
        table.render_page({}, page)


def test_an_unknown_benchmark_is_refused_with_the_known_names(capsys):
    with pytest.raises(SystemExit):
        table.main(['--only', 'nope'])
    err = capsys.readouterr().err
    assert 'unknown benchmark nope' in err and 'decision' in err


def test_a_benchmark_that_fails_is_recorded_with_its_exit_code(tmp_path, monkeypatch):
    monkeypatch.setattr(table, 'RECORDS', tmp_path / 'records.json')
    bench = table.Benchmark('decision', 'x', 'bench_decision', ('--no-such-option',))
    rec = table.run(bench, 10, timeout=120)
    assert rec['exit_code'] == 2 and any('no-such-option' in line for line in rec['figure'])
    json.dumps(rec)  # a record is plain data
