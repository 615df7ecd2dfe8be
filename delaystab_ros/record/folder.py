"""
The run folder: the one place that knows its layout, writes it and reads it.

A run folder (``<out_dir>/run<id>/``, or ``run<id>_part<k>/`` when a restarted
monitor finds the first one there) holds:

``run.json``
    The run's start event as the monitor took it (system, step, initial
    states, the fit window used), one top-level key per line
    (:mod:`.jsonfile`).
``trajectory.csv``
    ``t,member,<component names>``: every ``record_every``-th state of the
    first ``record_members`` members.
``controls.csv``
    ``t_applied,t_source,carried_delay,t_arrival,member,<control names>``:
    the applied controls, of as many of those members as the plant's
    ``applied_members`` lets the monitor see.
``switches.csv``
    ``t,member,entry,sign``: every sign change of z (or of each Y_ij).
``events.jsonl``
    One JSON object a line: parameter changes at the run time they took
    effect, peer losses, the relays' and nodes' other run events.
``summary.json``
    Written once, atomically, when the run ends.

Writing goes through :class:`RunRecord`.  A full disk (or any other OSError
while writing) never raises out of it: every file on disk ends with a whole
line, the lines not written wait in memory (bounded by ``max_pending_bytes``)
for :meth:`RunRecord.retry` and :meth:`RunRecord.close`, and a record that
lost lines says so in its summary (``status: write_failed``, ``complete:
false``).  The readers (``read_*``) take whole lines only, so a folder cut
short by a killed monitor or a full disk reads up to its last complete line.

Plain Python: the monitor node, the bag replay (``bag.bag_to_record``),
``delaystab replay``, the plots and the runner all go through this module.
"""
from __future__ import annotations

from collections import deque
import errno
import io
import itertools
import json
import os

import numpy as np

from . import jsonfile
from ..core.systems import system_from_config

RUN_CONFIG = 'run.json'
TRAJECTORY = 'trajectory.csv'
CONTROLS = 'controls.csv'
SWITCHES = 'switches.csv'
EVENTS = 'events.jsonl'
SUMMARY = 'summary.json'
# Created when the record opens, in this order; summary.json comes at the end.
FILES = (RUN_CONFIG, TRAJECTORY, CONTROLS, SWITCHES, EVENTS)
SWITCHES_HEADER = ('t', 'member', 'entry', 'sign')


def trajectory_header(system) -> list:
    """Name the columns of trajectory.csv for ``system``."""
    return ['t', 'member', *system.component_names]


def controls_header(system) -> list:
    """Name the columns of controls.csv for ``system``."""
    return ['t_applied', 't_source', 'carried_delay', 't_arrival', 'member',
            *system.control_names]


def new_run_dir(out_dir, run) -> str:
    """
    Choose the folder a new record of run ``run`` goes to.

    It is ``run<id>``, or the first free ``run<id>_part<k>`` (k >= 2) when a
    monitor restarted mid-run finds its predecessor's record there and keeps it.
    """
    directory = os.path.join(out_dir, f'run{run}')
    part = 1
    while os.path.exists(directory):
        part += 1
        directory = os.path.join(out_dir, f'run{run}_part{part}')
    return directory


# -- reading ----------------------------------------------------------------------------

def _whole_lines(path) -> bytes:
    """Read ``path`` up to and with its last newline (a torn last line is left out)."""
    with open(path, 'rb') as f:
        raw = f.read()
    return raw[:raw.rfind(b'\n') + 1]


def read_config(directory) -> dict:
    """Read the run's start event as the monitor saved it (run.json)."""
    with open(os.path.join(directory, RUN_CONFIG)) as f:
        return json.load(f)


def read_rows(path):
    """
    Read a CSV of the folder, its whole lines only (a last line torn by a kill is left out).

    Returns
    -------
    header : list of str
        The column names.
    rows : numpy.ndarray, shape (n, columns)
        The rows as floats; n may be 0.

    Raises
    ------
    ValueError
        The file has no (whole) header line.

    """
    raw = _whole_lines(path)
    first = raw.find(b'\n')
    if first < 0:
        raise ValueError(f'{path}: no header line')
    header = raw[:first].decode().split(',')
    body = raw[first + 1:]
    if not body.strip():
        return header, np.empty((0, len(header)))
    return header, np.loadtxt(io.StringIO(body.decode()), delimiter=',', ndmin=2)


def read_trajectory(directory):
    """Read trajectory.csv: ``(header, rows)``, rows ``(n, 2 + dim)`` of t, member, state."""
    return read_rows(os.path.join(directory, TRAJECTORY))


def read_member(directory, member=0):
    """
    Read one member's trajectory from trajectory.csv.

    Returns
    -------
    names : list of str
        The state's component names.
    t : numpy.ndarray, shape (n,)
        Run times, in the order written (time order).
    states : numpy.ndarray, shape (n, dim)
        The member's states at those times.

    """
    header, rows = read_trajectory(directory)
    rows = rows[rows[:, 1] == member]
    return header[2:], rows[:, 0], rows[:, 2:]


def read_controls(directory):
    """
    Read controls.csv, the applied controls: ``(header, rows)``.

    Rows are ``(n, 5 + controls)``: t_applied, t_source, carried_delay,
    t_arrival, member, control.
    """
    return read_rows(os.path.join(directory, CONTROLS))


def read_switches(directory):
    """Read the rows of switches.csv, ``(k, 4)``: t, member, entry, sign."""
    return read_rows(os.path.join(directory, SWITCHES))[1]


def read_events(directory) -> list:
    """Read the run events of events.jsonl as dicts, in the order written (whole lines)."""
    text = _whole_lines(os.path.join(directory, EVENTS)).decode()
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def read_summary(directory):
    """
    Read summary.json.

    Returns
    -------
    summary : dict or None
        The summary; None when there is none (a run still going, a killed
        monitor) or it cannot be read or is not a JSON object.
    error : str or None
        Why a summary.json that is there could not be taken.

    """
    try:
        with open(os.path.join(directory, SUMMARY)) as f:
            summary = json.load(f)
    except FileNotFoundError:
        return None, None
    except (OSError, ValueError) as exc:
        return None, f'{SUMMARY}: {exc}'
    if not isinstance(summary, dict):
        return None, f'{SUMMARY}: not a JSON object'
    return summary, None


def write_summary(directory, summary):
    """
    Write ``summary`` as the folder's summary.json, whole or not at all.

    numpy values and non-finite floats are made plain JSON first; OSError if
    it cannot be written.

    For a folder whose :class:`RunRecord` is already closed (``bag.bag_to_record``);
    the monitor's summary goes through :meth:`RunRecord.close`.
    """
    jsonfile.write_atomic(os.path.join(directory, SUMMARY), jsonfile.to_jsonable(summary))


# -- writing ----------------------------------------------------------------------------

_OPEN_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, 'O_CLOEXEC', 0)
# Pending lines are written again in batches of about this many bytes.
_RETRY_BATCH = 1 << 20
TIME_TEXTS_KEPT = 1 << 14   # texts of times kept by a record (about 3 delays of steps)


def _write_all(fd, data, offset):
    """
    Write all of ``data`` at ``offset``.

    An OSError (ENOSPC after a short write too) propagates: the caller cuts
    the file back.
    """
    n = os.pwrite(fd, data, offset)
    while n < len(data):
        if n <= 0:  # no progress and no error: never loop forever
            raise OSError(errno.EIO, 'write made no progress')
        data = data[n:]
        offset += n
        n = os.pwrite(fd, data, offset)


class _File:
    """
    One file of the run folder, and the writes waiting in memory for it.

    ``offset`` is the byte offset after its last whole write: all of it is
    on disk and ends with a newline.
    """

    __slots__ = ('name', 'path', 'fd', 'created', 'offset', 'lines', 'pending', 'lost', 'torn')

    def __init__(self, directory, name):
        self.name = name
        self.path = os.path.join(directory, name)
        self.fd = None          # None: not (yet) created, or closed
        self.created = False
        self.offset = 0         # bytes on disk, whole writes only
        self.lines = 0          # lines on disk
        self.pending = deque()  # (bytes, lines) not written yet, in order
        self.lost = 0           # lines dropped: max_pending_bytes reached
        self.torn = False       # the cut back to ``offset`` failed too: redo it first


class RunRecord:
    """
    Writer of one run folder; every write reaches the file (the kernel) at once.

    Never raises OSError: the first one is kept in :attr:`failed`, each file is
    cut back to its last whole write, and the lines not written wait in memory
    until :meth:`retry` or :meth:`close` writes them, in order.  While a file has
    lines waiting, its new lines queue behind them (no write is tried until
    :meth:`retry`).  At most ``max_pending_bytes`` wait, all files together: from
    the first line beyond that on, every line is dropped (counted in
    :attr:`lost_lines`; the record can no longer be complete) until a retry has
    written what waits, so the loss is one hole, not scattered rows.

    :attr:`failed` is None while every line is on disk: a :meth:`retry` that
    writes everything (nothing was lost) sets it back to None; :attr:`first_error`
    keeps the first OSError of the record for good.
    """

    def __init__(self, directory, cfg, record_members, max_pending_bytes=256 << 20):
        self.dir = directory
        self.system = system_from_config(cfg)
        self.members = min(int(record_members), int(cfg['batch']))
        self.max_pending_bytes = int(max_pending_bytes)
        # The text of the first OSError while lines wait or were lost, e.g.
        # 'trajectory.csv: [Errno 28] No space left on device'; None: all on disk.
        self.failed = None
        self.first_error = None  # the first OSError of the record, never reset
        self.pending_bytes = 0  # bytes waiting in memory, all files
        self.lost_lines = 0     # lines dropped for good (max_pending_bytes, or left at close)
        self._closed = False
        self._dropping = False  # max_pending_bytes reached: drop until nothing waits
        self._time_text = {}    # time value -> its repr (RunRecord._rows)
        self._entry_sign_texts = []   # 3 entry + sign + 1 -> ',entry,sign\n' (switches_block)
        contents = [  # formatted first: a config that is not JSON raises before any file exists
            (RUN_CONFIG, jsonfile.dumps(cfg)),
            (TRAJECTORY, ','.join(trajectory_header(self.system)) + '\n'),
            (CONTROLS, ','.join(controls_header(self.system)) + '\n'),
            (SWITCHES, ','.join(SWITCHES_HEADER) + '\n'),
            (EVENTS, ''),
        ]
        self._files = [_File(directory, name) for name, _ in contents]
        self._run, self.traj, self.ctrl, self.sw, self.events = self._files
        self._have_dir = self._make_dir()
        for f, (_, text) in zip(self._files, contents):
            if self._have_dir:
                self._create(f)
            if text:
                self._put(f, text.encode(), text.count('\n'))

    # -- writing -----------------------------------------------------------------------

    def _note(self, what, exc):
        if self.failed is None:
            self.failed = f'{what}: {exc}'
            if self.first_error is None:
                self.first_error = self.failed

    def _make_dir(self):
        try:
            os.makedirs(self.dir, exist_ok=True)
            return True
        except OSError as exc:
            self._note(os.path.basename(os.path.normpath(self.dir)) or self.dir, exc)
            return False

    def _create(self, f):
        try:
            f.fd = os.open(f.path, _OPEN_FLAGS, 0o666)
            f.created = True
            return True
        except OSError as exc:
            self._note(f.name, exc)
            return False

    def _cut_back(self, f):
        """Truncate ``f`` to its last whole write (works on a full disk)."""
        try:
            os.ftruncate(f.fd, f.offset)
            f.torn = False
        except OSError:
            f.torn = True

    def _queue(self, f, data, lines):
        if self._dropping or self.pending_bytes + len(data) > self.max_pending_bytes:
            # From the first line that does not fit on, every line is dropped (all
            # files) until a retry has written what waits: one hole, not scattered rows.
            self._dropping = True
            f.lost += lines
            self.lost_lines += lines
            return
        f.pending.append((data, lines))
        self.pending_bytes += len(data)

    def _put(self, f, data, lines):
        if f.pending or f.fd is None or f.torn:
            if f.fd is None and self._closed:
                f.lost += lines
                self.lost_lines += lines
                return
            self._queue(f, data, lines)
            return
        try:
            n = os.pwrite(f.fd, data, f.offset)
            if n != len(data):
                _write_all(f.fd, data[n:], f.offset + n)
        except OSError as exc:
            self._note(f.name, exc)
            self._cut_back(f)
            self._queue(f, data, lines)
            return
        f.offset += len(data)
        f.lines += lines

    def _flush_pending(self, f):
        if f.fd is None and not (self._have_dir and self._create(f)):
            return
        if f.torn:
            self._cut_back(f)
            if f.torn:
                return
        pending = f.pending
        while pending:
            size, lines, k = 0, 0, 0
            for data, n in pending:
                if k and size + len(data) > _RETRY_BATCH:
                    break
                size += len(data)
                lines += n
                k += 1
            batch = [pending[i][0] for i in range(k)] if k > 1 else [pending[0][0]]
            try:
                _write_all(f.fd, batch[0] if k == 1 else b''.join(batch), f.offset)
            except OSError as exc:
                self._note(f.name, exc)
                self._cut_back(f)
                return
            for _ in range(k):
                pending.popleft()
            f.offset += size
            f.lines += lines
            self.pending_bytes -= size

    def _settled(self):
        return self.pending_bytes == 0 and all(f.created and not f.torn for f in self._files)

    def retry(self) -> bool:
        """
        Write the lines waiting in memory, in order; True when nothing waits.

        The folder or files that could not be created are created first.
        """
        if self._settled():
            return True
        if self._closed:
            return self.pending_bytes == 0  # 0: what waited at close is counted lost
        if not self._have_dir:
            self._have_dir = self._make_dir()
        for f in self._files:
            if f.pending or f.torn or not f.created:
                self._flush_pending(f)
        if not self._settled():
            return False
        self._dropping = False
        if self.lost_lines == 0:
            self.failed = None  # everything given to the record is on disk again
        return True

    @property
    def complete(self) -> bool:
        """Every line given to the record is on disk: nothing waits, nothing was lost."""
        return self.lost_lines == 0 and self._settled()

    @property
    def rows_written(self) -> int:
        """Rows of trajectory.csv on disk (the header not counted)."""
        return max(self.traj.lines - 1, 0)

    # -- the rows ----------------------------------------------------------------------

    def _rows(self, f, times, values):
        """
        Write the rows of ``values`` (n, members, k) after the time columns ``times`` (each (n,)).

        One line a member a sample: ``times..., member, values...``, floats as
        ``repr`` (the shortest text that reads back exactly), all in one write.
        ``repr`` is most of the cost, and the time columns repeat (a control's
        application time is its state's time, its source time an earlier
        state's, the carried delay a few values): their text is looked up.
        """
        n, members, k = values.shape
        if not n or not members:
            return
        if n == 1:   # one sample (a message a step): the table costs more than the rows
            head = ','.join(self._time_texts([float(col[0]) for col in times]))
            lines = [f'{head},{m},' + ','.join(map(repr, row))
                     for m, row in enumerate(values[0].tolist())]
            self._put(f, ('\n'.join(lines) + '\n').encode(), len(lines))
            return
        heads = list(map(','.join, zip(*(self._time_texts(col) for col in times))))
        text = list(map(repr, values.reshape(-1).tolist()))
        columns = [text[j::k] for j in range(k)]
        if members > 1:
            heads = [head for head in heads for _ in range(members)]
        ids = [str(m) for m in range(members)] * n
        lines = list(map(','.join, zip(heads, ids, *columns)))
        self._put(f, ('\n'.join(lines) + '\n').encode(), len(lines))

    def _time_texts(self, col):
        cache = self._time_text
        if len(cache) > TIME_TEXTS_KEPT:
            cache.clear()
        values = col if isinstance(col, list) else np.asarray(col, dtype=float).tolist()
        out = list(map(cache.get, values))
        if None in out:
            # New times (a block's states: all of them) texted in one pass.
            new = [v for v, text in zip(values, out) if text is None and v != 0.0]
            cache.update(zip(new, map(repr, new)))   # 0.0 == -0.0 as keys, not as text
            out = list(map(cache.get, values))
            if None in out:
                out = [repr(v) if text is None else text for v, text in zip(values, out)]
        return out

    def state(self, t, states):
        """Write the states ``(batch, dim)`` at run time ``t`` of the first members."""
        self.states(np.array([float(t)]), np.asarray(states)[None])

    def states(self, ts, states):
        """Write a block's samples ``(b, batch, dim)`` at run times ``ts``, in one write."""
        self._rows(self.traj, [np.asarray(ts, dtype=float)], np.asarray(states)[:, :self.members])

    def control(self, t_applied, t_source, t_arrival, u):
        """
        Write one applied control ``u`` ``(members, controls)`` to controls.csv.

        With its application, source and arrival run times; carried_delay is
        written as ``t_applied - t_source``.
        """
        self.controls(*(np.array([float(v)]) for v in (t_applied, t_source, t_arrival)),
                      np.asarray(u)[None])

    def controls(self, t_applied, t_source, t_arrival, u):
        """:meth:`control` of several, ``u`` (count, members, controls), in one write."""
        # u holds the plant's applied_members, which may be fewer than self.members.
        self._rows(self.ctrl, [t_applied, t_source, t_applied - t_source, t_arrival],
                   np.asarray(u)[:, :self.members])

    def switches(self, t, m, e, s):
        """Write the switches of members ``m`` whose entry ``e`` changed sign to ``s``."""
        # Plain ints, not numpy scalars: an ensemble switching together writes
        # thousands of rows at once, and formatting numpy scalars is ~4x slower.
        prefix = f'{t!r},'
        lines = [f'{prefix}{mi},{ei},{si}\n' for mi, ei, si in
                 zip(np.asarray(m).tolist(), np.asarray(e).tolist(),
                     np.asarray(s).astype(np.int64).tolist())]
        if lines:
            self._put(self.sw, ''.join(lines).encode(), len(lines))

    def switches_block(self, ts, i, m, e, s):
        """
        Write the switches of a block: ``(i, m, e, s)`` as from ``update_block``.

        Switch ``j`` is at sample ``i[j]`` (run time ``ts[i[j]]``), in sample order:
        the lines :meth:`switches` writes sample by sample, in one write.
        """
        if not len(i):
            return
        times = self._time_texts(np.asarray(ts, dtype=float)[np.asarray(i)])
        members = list(map(str, np.asarray(m).tolist()))
        codes = (np.asarray(e, dtype=np.int64) * 3 + np.asarray(s).astype(np.int64) + 1).tolist()
        tails = self._entry_sign_texts
        if max(codes) >= len(tails):
            tails += [f',{c // 3},{c % 3 - 1}\n' for c in range(len(tails), max(codes) + 1)]
        text = ''.join(itertools.chain.from_iterable(
            zip(times, itertools.repeat(','), members, map(tails.__getitem__, codes))))
        self._put(self.sw, text.encode(), len(codes))

    def event(self, event):
        """Write ``event`` (plain JSON) as a line of events.jsonl."""
        self._put(self.events, (json.dumps(event, sort_keys=True) + '\n').encode(), 1)

    # -- the end -----------------------------------------------------------------------

    def _mark_failed(self, summary):
        if summary.get('status') != 'write_failed':
            summary['status_before_failure'] = summary.get('status')
            summary['status'] = 'write_failed'
        summary['complete'] = False
        summary['write_error'] = self.failed
        summary['lost_lines'] = self.lost_lines

    def _write_summary(self, summary):
        tmp = os.path.join(self.dir, SUMMARY + '.tmp')
        data = jsonfile.dumps(summary).encode()  # a value that is not JSON raises here, no file
        fd = None
        try:
            fd = os.open(tmp, _OPEN_FLAGS, 0o666)
            _write_all(fd, data, 0)
            os.close(fd)
            fd = None
            os.replace(tmp, os.path.join(self.dir, SUMMARY))  # never a half-written file
            return True
        except OSError as exc:
            self._note(SUMMARY, exc)
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
            try:
                os.unlink(tmp)
            except OSError:
                pass
            return False

    def close(self, summary=None) -> bool:
        """
        Write what waits (one more try), close the files, write summary.json atomically.

        Returns whether summary.json was written (with no ``summary``: False).

        ``summary`` is updated in place: ``rows_written`` (rows of trajectory.csv on
        disk) unless it has one; for a record that did not get every line to disk,
        ``status = 'write_failed'`` (the status given kept in
        ``status_before_failure``), ``complete = False``, ``write_error`` (the first
        OSError) and ``lost_lines``.  A second close does nothing and returns False.
        """
        if self._closed:
            return False
        try:
            self.retry()
        finally:
            self._closed = True
            for f in self._files:
                if f.pending:  # nowhere to go now
                    n = sum(lines for _, lines in f.pending)
                    f.lost += n
                    self.lost_lines += n
                    f.pending.clear()
                if f.fd is not None:
                    try:
                        os.close(f.fd)
                    except OSError as exc:
                        self._note(f.name, exc)
                    f.fd = None
            self.pending_bytes = 0
        if summary is None:
            return False
        complete = self.complete
        summary.setdefault('rows_written', self.rows_written)
        if not complete:
            self._mark_failed(summary)
        if not self._have_dir:
            self._note(SUMMARY, 'the record folder does not exist')
            return False
        written = self._write_summary(summary)
        if not written and complete:
            self._mark_failed(summary)  # in memory only: the record has no summary.json
        return written

    def __del__(self):
        # Not closed (an exception in the node): release the fds, write nothing more.
        for f in getattr(self, '_files', ()):
            if f.fd is not None:
                try:
                    os.close(f.fd)
                except OSError:
                    pass
                f.fd = None


__all__ = ['RUN_CONFIG', 'TRAJECTORY', 'CONTROLS', 'SWITCHES', 'EVENTS', 'SUMMARY', 'FILES',
           'SWITCHES_HEADER', 'trajectory_header', 'controls_header', 'new_run_dir',
           'read_config', 'read_rows', 'read_trajectory', 'read_member', 'read_controls',
           'read_switches', 'read_events', 'read_summary', 'write_summary', 'RunRecord']
