"""
RunRecord on a full disk: no OSError escapes, whole lines only, nothing silently lost.

No ROS: plain RunRecord and replay.recompute_summary.  The full disk is a real
tiny tmpfs mounted by the test (root needed; the tests that need one skip with
the reason when the mount is refused) and always unmounted afterwards.  Each
record on it is driven by a fixed list of calls, and the same calls on a
normal disk give the reference files the retried record must equal, byte for
byte.
"""
import errno
import json
import os
import subprocess

from delaystab_ros.record import folder as rr
from delaystab_ros.record.folder import RunRecord
from delaystab_ros.record.replay import recompute_summary
import numpy as np
import pytest

pytestmark = pytest.mark.graph

STEP = 1e-3
CFG = {'n': 2, 'batch': 3, 'run': 1, 'system': 'planar', 'step': STEP, 'duration': 10.0,
       'mode': 'sim', 'initial_state': [1.0, 0.0, 0.5, 0.9, 0.1, -0.4, 1.1, -0.2, 0.3]}
FILES = ('run.json', 'trajectory.csv', 'controls.csv', 'switches.csv', 'events.jsonl')
ENOSPC_TEXT = f'[Errno {errno.ENOSPC}] {os.strerror(errno.ENOSPC)}'


def _mount(path, options):
    path.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', options, 'tmpfs', str(path)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs at {path} (root needed): '
                    f'{done.stderr.strip() or done.returncode}')


def _umount(path):
    subprocess.run(['umount', str(path)], capture_output=True)


@pytest.fixture
def tiny_disk(tmp_path):
    """Mount a 64 KiB tmpfs, with a 24 KiB filler file written first (delete it to free)."""
    disk = tmp_path / 'disk'
    _mount(disk, 'size=64k')
    try:
        filler = disk / 'filler'
        with open(filler, 'wb') as f:
            f.write(b'\0' * (24 << 10))
        yield disk, filler
    finally:
        _umount(disk)


def _state(k):
    # Values of varying repr length, so the disk fills at arbitrary points of a line.
    base = np.array([[1.0, 0.0, 0.5], [0.9, 0.1, -0.4], [1.1, -0.2, 0.3]])
    return base * np.exp(-0.37 * k * STEP) + np.sin(k * np.arange(9).reshape(3, 3)) / (k + 7)


def _call(record, k):
    """Make the k-th of a fixed sequence of calls touching every file."""
    t = k * STEP
    record.state(t, _state(k))
    if k % 3 == 0:
        record.control(t, t - 0.1, t - 0.05, _state(k)[:, :2])
    if k % 17 == 0:
        record.switches(t, np.array([0, 2]), np.array([0, 0]), np.array([1.0, -1.0]))
    if k % 50 == 0:
        record.event({'event': 'param', 'name': 'gain', 'value': k, 't': t})


def _lines(k):
    """Count the lines the k-th call writes (all files)."""
    return 3 + 3 * (k % 3 == 0) + 2 * (k % 17 == 0) + (k % 50 == 0)


def _fill(record, extra=40, limit=100_000):
    """Call until the disk is full, then ``extra`` more; return the number of calls made."""
    k = 0
    while record.failed is None:
        assert k < limit, 'the disk never filled'
        _call(record, k)
        k += 1
    for _ in range(extra):
        _call(record, k)
        k += 1
    return k


def _reference(directory, calls, members=3):
    record = RunRecord(str(directory), CFG, members)
    for k in range(calls):
        _call(record, k)
    record.close()
    return {name: (directory / name).read_bytes() for name in FILES}


def _check_whole_lines(directory):
    """Every file ends with a newline and parses line by line."""
    names = set(os.listdir(directory))
    assert 'summary.json.tmp' not in names
    for name in FILES:
        raw = (directory / name).read_bytes()
        if name == 'events.jsonl' and not raw:
            continue
        assert raw.endswith(b'\n'), f'{name} ends mid-line: {raw[-60:]!r}'
        text = raw.decode()
        if name == 'run.json':
            assert json.loads(text) == CFG
        elif name == 'events.jsonl':
            for line in text.splitlines():
                json.loads(line)
        else:
            header, *lines = text.splitlines()
            columns = len(header.split(','))
            for line in lines:
                fields = line.split(',')
                assert len(fields) == columns, f'{name}: {line!r}'
                [float(v) for v in fields]


@pytest.fixture
def short_writes(monkeypatch):
    """Count the writes that reached the disk only in part (ENOSPC came mid-write)."""
    seen = {'short': 0}
    real = os.pwrite

    def pwrite(fd, data, offset):
        n = real(fd, data, offset)
        if n < len(data):
            seen['short'] += 1
        return n
    monkeypatch.setattr(rr.os, 'pwrite', pwrite)
    return seen


def test_full_disk_whole_lines_kept_then_retried_byte_for_byte(tiny_disk, tmp_path,
                                                               short_writes):
    disk, filler = tiny_disk
    folder = disk / 'run1'
    record = RunRecord(str(folder), CFG, 3)
    calls = _fill(record)
    assert record.failed is not None and ENOSPC_TEXT in record.failed, record.failed
    assert record.failed.split(':')[0] in FILES
    assert short_writes['short'] > 0, 'the disk filled on a line boundary: no cut tested'
    assert record.pending_bytes > 0 and record.lost_lines == 0
    assert not record.complete
    assert record.retry() is False  # still full: nothing raises, everything still waits
    _check_whole_lines(folder)
    rows_on_disk = len((folder / 'trajectory.csv').read_bytes().splitlines()) - 1
    assert record.rows_written == rows_on_disk
    replayed = recompute_summary(str(folder))  # no summary.json: not complete
    assert replayed['complete'] is False and replayed['rows'] == rows_on_disk
    assert replayed['samples'] == rows_on_disk // 3 and replayed['gaps'] == []

    filler.unlink()  # space again
    first = record.failed
    assert record.retry() is True
    assert record.pending_bytes == 0 and record.complete
    assert record.failed is None and record.first_error == first  # all on disk again
    reference = _reference(tmp_path / 'normal', calls)
    for name in FILES:
        assert (folder / name).read_bytes() == reference[name], name
    # Writing goes on straight to the file, and the record closes complete.
    _call(record, calls)
    summary = {'run': 1, 'status': 'completed', 'complete': True}
    assert record.close(summary) is True
    assert summary['status'] == 'completed' and summary['rows_written'] == 3 * (calls + 1)
    assert record.close(summary) is False  # a second close: nothing
    reference = _reference(tmp_path / 'normal2', calls + 1)
    for name in FILES:
        assert (folder / name).read_bytes() == reference[name], name
    on_disk = json.loads((folder / 'summary.json').read_text())
    assert on_disk == summary
    assert not (folder / 'summary.json.tmp').exists()
    again = recompute_summary(str(folder))
    assert again['complete'] is True and again['rows'] == 3 * (calls + 1)


def test_close_on_a_full_disk_leaves_no_tmp_and_no_success(tiny_disk):
    disk, _ = tiny_disk
    folder = disk / 'run1'
    record = RunRecord(str(folder), CFG, 3)
    _fill(record, extra=5)
    waiting = record.pending_bytes
    assert waiting > 0
    summary = {'run': 1, 'status': 'completed', 'complete': True, 'samples': 12}
    written = record.close(summary)
    names = set(os.listdir(folder))
    assert 'summary.json.tmp' not in names
    assert ('summary.json' in names) is written
    assert summary['status'] == 'write_failed' and summary['status_before_failure'] == 'completed'
    assert summary['complete'] is False and summary['lost_lines'] > 0
    assert ENOSPC_TEXT in summary['write_error']
    assert record.lost_lines > 0 and record.pending_bytes == 0 and not record.complete
    # Closed: nothing waits any more (it is counted lost), and a second close is a no-op.
    assert record.retry() is True and record.close() is False and not record.complete
    _check_whole_lines(folder)
    replayed = recompute_summary(str(folder))
    assert replayed['complete'] is False
    if written:
        assert json.loads((folder / 'summary.json').read_text())['status'] == 'write_failed'
    # delaystab replay on it: the summary, and no figure (no room) rather than an error.
    from delaystab_ros.record.replay import replay
    out = replay(str(folder))
    assert out['complete'] is False and out['figure'] is None
    assert ENOSPC_TEXT in out['figure_error'] and not (folder / 'replay.png').exists()


def test_max_pending_bytes_overflow_is_counted_and_summarized(tiny_disk):
    disk, filler = tiny_disk
    folder = disk / 'run1'
    record = RunRecord(str(folder), CFG, 3, max_pending_bytes=3000)
    calls = _fill(record, extra=200)
    assert 0 < record.pending_bytes <= 3000
    assert record.lost_lines > 0
    lost = record.lost_lines
    filler.unlink()
    assert record.retry() is True  # what was kept goes out; the dropped lines are gone
    assert record.pending_bytes == 0 and record.lost_lines == lost and not record.complete
    assert ENOSPC_TEXT in record.failed  # lines lost: failed for good
    for k in range(calls, calls + 30):  # on disk again, after a hole
        _call(record, k)
    summary = {'run': 1, 'status': 'completed', 'complete': True}
    assert record.close(summary) is True
    _check_whole_lines(folder)
    on_disk = json.loads((folder / 'summary.json').read_text())
    assert on_disk['status'] == 'write_failed' and on_disk['complete'] is False
    assert on_disk['status_before_failure'] == 'completed' and on_disk['lost_lines'] == lost
    replayed = recompute_summary(str(folder))
    assert replayed['complete'] is False
    # No 'gaps' in this summary: derived from the recorded times, the dropped states.
    assert len(replayed['gaps']) == 1
    gap = replayed['gaps'][0]
    # Dropped from the overflow on, all files alike, until the retry: one hole.
    assert 3 * (gap['to_step'] - gap['from_step'] + 1) <= lost <= \
        sum(_lines(k) for k in range(gap['from_step'] - 1, calls))


def test_disk_full_before_run_json_then_recovered(tmp_path):
    disk = tmp_path / 'disk'
    _mount(disk, 'size=64k')
    try:
        fd = os.open(disk / 'filler', os.O_WRONLY | os.O_CREAT)
        try:
            while True:
                os.write(fd, b'\0' * 4096)
        except OSError as exc:
            assert exc.errno == errno.ENOSPC
        finally:
            os.close(fd)
        folder = disk / 'run1'
        record = RunRecord(str(folder), CFG, 3)
        assert record.failed is not None and ENOSPC_TEXT in record.failed
        for k in range(20):
            _call(record, k)
        assert record.retry() is False and record.pending_bytes > 0
        (disk / 'filler').unlink()
        assert record.retry() is True and record.complete and record.failed is None
        record.close()
        reference = _reference(tmp_path / 'normal', 20)
        for name in FILES:
            assert (folder / name).read_bytes() == reference[name], name
    finally:
        _umount(disk)


@pytest.mark.parametrize('where', ['under_a_regular_file', 'read_only_mount'])
def test_a_folder_that_cannot_be_created_fails_the_record_without_raising(tmp_path, where):
    if where == 'under_a_regular_file':
        (tmp_path / 'plain').write_text('not a folder\n')
        folder = tmp_path / 'plain' / 'run1'
        expected = f'[Errno {errno.ENOTDIR}]'
    else:
        ro = tmp_path / 'ro'
        _mount(ro, 'size=64k,ro')
        folder = ro / 'run1'
        expected = f'[Errno {errno.EROFS}]'
    try:
        record = RunRecord(str(folder), CFG, 3)
        assert record.failed is not None and expected in record.failed, record.failed
        for k in range(10):
            _call(record, k)
        assert record.pending_bytes > 0 and record.retry() is False
        summary = {'run': 1, 'status': 'completed', 'complete': True}
        assert record.close(summary) is False
        assert summary['status'] == 'write_failed' and summary['complete'] is False
        assert record.lost_lines > 0
        assert not folder.exists()
    finally:
        if where == 'read_only_mount':
            _umount(tmp_path / 'ro')


def _normal_record(directory, calls=60, summary=None):
    record = RunRecord(str(directory), CFG, 3)
    for k in range(calls):
        _call(record, k)
    record.close(summary)
    return directory


def test_healthy_record_writes_what_the_plain_file_writes(tmp_path):
    """On a healthy disk the files are exactly the lines, headers and JSON of old."""
    folder = _normal_record(tmp_path / 'run1', calls=4)
    traj = (folder / 'trajectory.csv').read_text().splitlines()
    assert traj[0] == 't,member,x,y,z' and len(traj) == 1 + 4 * 3
    assert traj[4] == ','.join([repr(STEP), '0', *map(repr, _state(1)[0].tolist())])
    assert (folder / 'controls.csv').read_text().splitlines()[0] == \
        't_applied,t_source,carried_delay,t_arrival,member,u,v'
    assert (folder / 'switches.csv').read_text() == 't,member,entry,sign\n0.0,0,0,1\n0.0,2,0,-1\n'
    assert (folder / 'events.jsonl').read_text() == \
        json.dumps({'event': 'param', 'name': 'gain', 'value': 0, 't': 0.0},
                   sort_keys=True) + '\n'


def test_recompute_summary_torn_line_unreadable_summary_and_legacy_fields(tmp_path):
    folder = _normal_record(tmp_path / 'run1')
    with open(folder / 'trajectory.csv', 'a') as f:
        f.write('0.06,0,0.5')  # a kill mid-line
    out = recompute_summary(str(folder))
    assert out['complete'] is False and out['rows'] == 180 and out['samples'] == 60
    assert out['gaps'] == [] and 'summary_error' not in out

    (folder / 'summary.json').write_text('{"run": 1, "status": "compl')
    out = recompute_summary(str(folder))
    assert out['complete'] is False and out['summary_error'].startswith('summary.json: ')

    # A summary without 'complete': its status decides; rows_written must agree.
    (folder / 'summary.json').write_text(json.dumps({'run': 1, 'status': 'completed'}))
    assert recompute_summary(str(folder))['complete'] is True
    (folder / 'summary.json').write_text(json.dumps({'run': 1, 'status': 'interrupted'}))
    assert recompute_summary(str(folder))['complete'] is False
    (folder / 'summary.json').write_text(json.dumps({'run': 1, 'status': 'completed',
                                                     'complete': True, 'rows_written': 183}))
    assert recompute_summary(str(folder))['complete'] is False
    gaps = [{'from_step': 10, 'to_step': 20, 't_from': 0.01, 't_to': 0.02}]
    (folder / 'summary.json').write_text(json.dumps({'run': 1, 'status': 'completed',
                                                     'complete': True, 'rows_written': 180,
                                                     'gaps': gaps}))
    out = recompute_summary(str(folder))
    assert out['complete'] is True and out['gaps'] == gaps
    for key in ('run', 'system', 'step', 'duration_planned', 'recorded_members', 't_end',
                'batch', 'converged_count', 'samples', 'final_state'):
        assert key in out, key


def test_recompute_summary_derives_gaps_from_a_record_with_record_every(tmp_path):
    record = RunRecord(str(tmp_path / 'run1'), CFG, 3)
    steps = [k for k in range(0, 400, 4) if not 100 <= k < 160]  # record_every = 4, a hole
    for k in steps:
        record.state(k * STEP, _state(k))
    record.close({'run': 1, 'status': 'completed', 'complete': True})
    out = recompute_summary(str(tmp_path / 'run1'))
    assert out['complete'] is True and out['rows'] == 3 * len(steps)
    assert out['gaps'] == [{'from_step': 97, 'to_step': 159, 't_from': 97 * STEP,
                            't_to': 159 * STEP}]
