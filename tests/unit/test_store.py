"""Tests of the history store (pure: no ROS)."""

import json
import os

import numpy as np
import pytest

from ctrlz_ros.core.history import History, Record
from ctrlz_ros.core.store import atomic_write, HistoryStore, namespace_from_key, namespace_key


def leftovers(directory):
    return sorted(p.name for p in directory.rglob('*') if p.name.endswith('.tmp'))


def filled_store(tmp_path, namespace='/robot1'):
    store = HistoryStore(tmp_path / 'store')
    rng = np.random.default_rng(31)
    records = []
    for checkpoint_id in (0, 1, 2, 12):
        record = Record.from_returns(checkpoint_id, rng.normal(100.0, 10.0, size=20),
                                     env_step=checkpoint_id * 1000, stamp=1.5 * checkpoint_id)
        store.save_evaluation(namespace, record)
        store.save_checkpoint(namespace, checkpoint_id, b'safetensors-%d' % checkpoint_id)
        records.append(record)
    return store, records


# -- atomic_write -----------------------------------------------------------------------------

def test_atomic_write_replaces_and_leaves_no_temp_files(tmp_path):
    target = tmp_path / 'file.bin'
    atomic_write(target, b'first')
    atomic_write(target, memoryview(b'second version'))
    assert target.read_bytes() == b'second version'
    assert [p.name for p in tmp_path.iterdir()] == ['file.bin']


def test_atomic_write_failure_keeps_old_file(tmp_path):
    target = tmp_path / 'file.bin'
    atomic_write(target, b'old')
    with pytest.raises(TypeError):
        atomic_write(target, 'not bytes')
    assert target.read_bytes() == b'old'
    assert leftovers(tmp_path) == [] and len(list(tmp_path.iterdir())) == 1
    with pytest.raises(OSError):
        atomic_write(tmp_path / 'missing' / 'file.bin', b'x')


# -- namespace keys ---------------------------------------------------------------------------

@pytest.mark.parametrize('namespace, key, canonical', [
    ('', '_root', '/'),
    ('/', '_root', '/'),
    ('/robot1', 'robot1', '/robot1'),
    ('robot1', 'robot1', '/robot1'),
    ('/robot1/', 'robot1', '/robot1'),
    ('/a/b', 'a.b', '/a/b'),
    ('/fleet/arm_2/_x', 'fleet.arm_2._x', '/fleet/arm_2/_x'),
    ('/_root', '_root-', '/_root'),
    ('/_root/x', '_root.x', '/_root/x'),
])
def test_namespace_key_round_trip(namespace, key, canonical):
    assert namespace_key(namespace) == key
    assert namespace_from_key(key) == canonical
    assert namespace_key(namespace_from_key(key)) == key


@pytest.mark.parametrize('namespace', ['//', '/a//b', '/1robot', '/a.b', '/a-b', '/../x',
                                       '/a b', None])
def test_invalid_namespace_rejected(namespace):
    with pytest.raises(ValueError):
        namespace_key(namespace)


@pytest.mark.parametrize('key', ['', 'a..b', '.a', 'a.', '1a', 'a-b', '..'])
def test_invalid_key_rejected(key):
    with pytest.raises(ValueError):
        namespace_from_key(key)


# -- round trip -------------------------------------------------------------------------------

def test_round_trip(tmp_path):
    store, records = filled_store(tmp_path)
    store.save_state('/robot1', {'reverts': 3, 'last_id': 12})
    base = tmp_path / 'store' / 'robot1'
    assert (base / 'evaluations' / '0000000012.json').is_file()
    assert store.checkpoint_path('/robot1', 12) == base / 'checkpoints' / '0000000012.safetensors'
    assert store.checkpoint_path('/robot1', 12).read_bytes() == b'safetensors-12'
    assert store.has_checkpoint('/robot1', 2) and not store.has_checkpoint('/robot1', 3)

    loaded, with_checkpoint, problems = store.load('/robot1')
    assert problems == []
    assert loaded == records  # returns bit for bit, env_step, stamp, mean
    assert with_checkpoint == {0, 1, 2, 12}
    assert store.load_state('/robot1') == {'reverts': 3, 'last_id': 12}
    assert store.namespaces() == ['/robot1']
    assert leftovers(tmp_path) == []

    history = History.from_records(loaded, last_id=store.load_state('/robot1')['last_id'])
    assert history.ids() == [0, 1, 2, 12] and history.last_id == 12


def test_namespaces_are_separate(tmp_path):
    store = HistoryStore(tmp_path)
    store.save_evaluation('/', Record.from_returns(1, [1.0]))
    store.save_evaluation('/a/b', Record.from_returns(2, [2.0]))
    store.save_state('/_root', {'x': 1})
    (tmp_path / 'not a namespace').mkdir()
    assert store.namespaces() == ['/', '/_root', '/a/b']
    assert [r.checkpoint_id for r in store.load('/')[0]] == [1]
    assert [r.checkpoint_id for r in store.load('/a/b')[0]] == [2]
    assert store.load('/_root')[0] == [] and store.load_state('/') == {}
    assert store.load('/never') == ([], set(), [])
    assert HistoryStore(tmp_path / 'absent').namespaces() == []


def test_delete_removes_both_files(tmp_path):
    store, _ = filled_store(tmp_path)
    assert store.delete('/robot1', 1) is True
    assert store.delete('/robot1', 1) is False
    loaded, with_checkpoint, problems = store.load('/robot1')
    assert [r.checkpoint_id for r in loaded] == [0, 2, 12]
    assert with_checkpoint == {0, 2, 12} and problems == []


# -- damaged files ----------------------------------------------------------------------------

def test_corrupt_and_truncated_files_are_reported_and_skipped(tmp_path):
    store, records = filled_store(tmp_path)
    evaluations = tmp_path / 'store' / 'robot1' / 'evaluations'
    (evaluations / '0000000001.json').write_bytes(b'\x00\xffgarbage')
    text = (evaluations / '0000000002.json').read_text()
    (evaluations / '0000000002.json').write_text(text[:len(text) // 2])
    store.checkpoint_path('/robot1', 12).write_bytes(b'')
    # An interrupted write and an unrelated file.
    (evaluations / '.0000000013.json.abc123.tmp').write_text('{"checkpoint_id": 13')
    (evaluations / 'notes.txt').write_text('hello')

    loaded, with_checkpoint, problems = store.load('/robot1')
    assert loaded == [records[0], records[3]]
    assert with_checkpoint == {0, 1, 2}
    # The interrupted write's temporary file is removed (and reported): it never piles up.
    assert len(problems) == 7, problems
    assert not (evaluations / '.0000000013.json.abc123.tmp').exists()
    joined = '\n'.join(problems)
    assert 'left by an interrupted write' in joined
    assert '0000000001.json: skipped, not valid JSON' in joined
    assert '0000000002.json: skipped, not valid JSON' in joined
    assert '0000000012.safetensors: skipped, empty checkpoint file' in joined
    assert 'notes.txt: unexpected entry' in joined
    assert 'checkpoint 1 has a blob but no evaluation' in joined
    assert 'checkpoint 2 has a blob but no evaluation' in joined
    assert joined.count('.tmp') == 1  # only the removal is reported


@pytest.mark.parametrize('document, message', [
    ({'checkpoint_id': 4, 'returns': [1.0], 'mean': 1.0}, 'holds checkpoint 4, not 3'),
    ({'checkpoint_id': 3, 'returns': [1.0, float('nan')], 'mean': 1.0}, 'NaN at index 1'),
    ({'checkpoint_id': 3, 'returns': [], 'mean': 1.0}, 'is empty'),
    ({'checkpoint_id': 3, 'mean': 1.0}, "'returns'"),
    ({'checkpoint_id': '3', 'returns': [1.0]}, 'not an integer'),
    ({'checkpoint_id': 3, 'returns': [1.0], 'env_step': 1.5}, 'env_step'),
    ({'checkpoint_id': 3, 'returns': [1.0], 'stamp': 'now'}, 'stamp'),
    ([1, 2, 3], 'not an object'),
])
def test_inconsistent_evaluation_is_skipped(tmp_path, document, message):
    store = HistoryStore(tmp_path)
    store.save_evaluation('/r', Record.from_returns(1, [5.0]))
    path = store.evaluation_path('/r', 3)
    path.write_text(json.dumps(document))
    loaded, _, problems = store.load('/r')
    assert [r.checkpoint_id for r in loaded] == [1]
    assert len(problems) == 1 and '0000000003.json: skipped' in problems[0]
    assert message in problems[0]


def test_wrong_mean_is_recomputed_and_reported(tmp_path):
    store = HistoryStore(tmp_path)
    path = store.evaluation_path('/r', 3)
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({'checkpoint_id': 3, 'returns': [1.0, 3.0], 'mean': 7.0}))
    loaded, _, problems = store.load('/r')
    assert loaded[0].mean == 2.0 and loaded[0].env_step is None and loaded[0].stamp == 0.0
    assert len(problems) == 1 and 'stored mean 7.0 disagrees' in problems[0]


def test_non_canonical_names_do_not_alias(tmp_path):
    store = HistoryStore(tmp_path)
    store.save_evaluation('/r', Record.from_returns(1, [5.0]))
    alias = store.evaluation_path('/r', 1).with_name('00000000001.json')
    alias.write_text(json.dumps({'checkpoint_id': 1, 'returns': [6.0], 'mean': 6.0}))
    loaded, _, problems = store.load('/r')
    assert [r.returns.tolist() for r in loaded] == [[5.0]]
    assert len(problems) == 1 and 'unexpected entry' in problems[0]


def test_corrupt_state(tmp_path):
    store = HistoryStore(tmp_path)
    store.save_state('/r', {'reverts': 1})
    store.state_path('/r').write_text('{"reverts": ')
    assert store.load_state('/r') == {}
    _, _, problems = store.load('/r')
    assert len(problems) == 1 and 'unreadable state' in problems[0]
    store.state_path('/r').write_text('[1, 2]')
    assert store.load_state('/r') == {}
    with pytest.raises(TypeError):
        store.save_state('/r', [1, 2])
    with pytest.raises(ValueError):
        store.save_state('/r', {'x': float('nan')})


def test_files_survive_as_written_bytes(tmp_path):
    store = HistoryStore(tmp_path)
    blob = os.urandom(1 << 16)
    store.save_checkpoint('/r', 7, bytearray(blob))
    assert store.checkpoint_path('/r', 7).read_bytes() == blob
    with pytest.raises(ValueError):
        store.checkpoint_path('/r', -1)
    with pytest.raises(TypeError):
        store.checkpoint_path('/r', 1.0)
