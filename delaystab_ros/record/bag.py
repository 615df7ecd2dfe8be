"""Reading the bags the bag_recorder writes: states, events, a rebuilt summary, a replay.

This is the package's own reading path, through ``rosbags`` (its rosbag2
Reader and the Jazzy typestore's CDR deserializer), so it needs no ROS
install; messages become arrays through ``ros.conversions`` as everywhere
else.  A bag holds one run (``run<id>_bag/``, see ``nodes/bag_recorder``);
its start event on ``/delaystab/run_event`` says what the run was.

What the summary is rebuilt from, and how it relates to the monitor's: the
states on ``/delaystab/state`` in their stamp order, each taken once (a
state the plant offered again, with the same stamp, is left out, as the
monitor leaves it out), fed to the same ``ConvergenceTracker`` with the fit
window ``delaystab replay`` uses (the second half of the run).  A bag holds
every member of an ensemble, so the summary covers all of them.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..core.convergence import ConvergenceTracker
from ..core.systems import system_from_config
from ..ros import topics
from ..ros.conversions import (NS, PRIME, MessageError, RunKey, msg_to_applied,
                              msg_to_vectors, parse_tag)
from ..ros.events import parse_event


class BagError(ValueError):
    """A bag that cannot be read or is not a delaystab run; the text says why."""


def is_bag(path) -> bool:
    """A rosbag2 folder (``metadata.yaml`` or ``*.mcap`` inside) or an ``.mcap`` file."""
    p = Path(path)
    if p.is_file():
        return p.suffix == '.mcap'
    return p.is_dir() and ((p / 'metadata.yaml').exists() or any(p.glob('*.mcap')))


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _metadata(path) -> dict:
    """The ``rosbag2_bagfile_information`` of a bag folder's metadata.yaml ({} if it has none)."""
    meta_path = Path(path) / 'metadata.yaml'
    if not meta_path.is_file():
        return {}
    import yaml
    try:
        meta = yaml.safe_load(meta_path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise BagError(f'{path}: metadata.yaml is not readable YAML: {_describe(exc)}') from None
    info = meta.get('rosbag2_bagfile_information') if isinstance(meta, dict) else None
    if not isinstance(info, dict):
        raise BagError(f'{path}: metadata.yaml holds no rosbag2_bagfile_information mapping')
    return info


@contextmanager
def _reader(path):
    """An open rosbags Reader; every failure becomes a BagError that says what is wrong."""
    from rosbags.rosbag2 import Reader
    p = Path(path)
    if not p.exists():
        raise BagError(f'{path}: no such bag folder or file')
    target = p
    hint = ''
    if p.is_dir() and not (p / 'metadata.yaml').exists():
        mcaps = sorted(p.glob('*.mcap'))
        if len(mcaps) != 1:
            raise BagError(f'{path}: not a rosbag2 bag (no metadata.yaml and '
                           f'{len(mcaps)} .mcap files)')
        # A recorder killed before closing the bag writes no metadata.yaml;
        # a complete .mcap still reads on its own.
        target = mcaps[0]
        hint = ' (metadata.yaml is missing: the bag was not closed, e.g. its recorder was killed)'
    elif p.is_dir():
        _metadata(p)
    try:
        reader = Reader(target)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises many kinds; say which
        raise BagError(f'{path}: cannot read the bag, it is truncated or corrupt{hint}: '
                       f'{_describe(exc)}') from None
    try:
        yield reader
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - a storage file cut short inside its data
        raise BagError(f'{path}: cannot read the bag, it is truncated or corrupt{hint}: '
                       f'{_describe(exc)}') from None
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001
            pass


def _describe(exc):
    text = str(exc).strip()
    return f'{type(exc).__name__}: {text}' if text else type(exc).__name__


def iter_bag(path, topic_names=()):
    """``(topic, log time ns, message)`` in log-time order, deserialized with rosbags."""
    store = _typestore()
    with _reader(path) as reader:
        conns = [c for c in reader.connections if not topic_names or c.topic in topic_names]
        if not conns:
            return  # (rosbags reads every topic when given none)
        for conn, log_ns, raw in reader.messages(connections=conns):
            yield conn.topic, log_ns, store.deserialize_cdr(raw, conn.msgtype)


def bag_info(path) -> dict:
    """Storage, message count, per-topic type and count, and the recorder's custom data."""
    meta = _metadata(path) if Path(path).is_dir() else {}
    with _reader(path) as reader:
        return {
            'path': str(path),
            'storage': meta.get('storage_identifier', 'mcap'),
            'version': meta.get('version'),
            'message_count': int(reader.message_count),
            'topics': {name: {'type': info.msgtype, 'count': int(info.msgcount)}
                       for name, info in reader.topics.items()},
            'custom': dict(meta.get('custom_data') or {}),
        }


def read_bag_events(path) -> list:
    """Every run event in the bag, as the dicts that were published."""
    events = []
    for _, _, msg in iter_bag(path, (topics.RUN_EVENT,)):
        try:
            events.append(parse_event(msg))
        except MessageError:
            continue
    return events


def _start_event(path, events=None):
    events = read_bag_events(path) if events is None else events
    starts = [e for e in events if e['event'] == 'start']
    if not starts:
        raise BagError(f'{path}: no start event on {topics.RUN_EVENT}: '
                       'not a bag of a delaystab run')
    return starts[0]


class _Run:
    """What the monitor keeps of a run, rebuilt from the bag's messages in log order."""

    def __init__(self, path, cfg, events, record_dir=None, record_members=16, record_every=1,
                 keep=False):
        self.path, self.cfg = path, cfg
        self.run = int(cfg['run'])
        self.key = RunKey(self.run, cfg['key'])
        self.next_step = 0
        self.gaps = []
        self.system = system_from_config(cfg)
        self.h = float(cfg['step'])
        self.batch = int(cfg['batch'])
        duration = float(cfg['duration'])
        initial = np.reshape(cfg['initial_state'], (-1, self.system.dim))
        self.tracker = ConvergenceTracker(self.system, initial, (0.5 * duration, duration))
        mine = [e for e in events if RunKey(e['run'], e['key']) == self.key]
        wall = [e for e in mine if e['event'] == 'wall_start']
        self.t0_ns = (int(wall[0]['t0_ns']) if wall else None) \
            if cfg.get('mode', 'sim') == 'wall' else 0
        ends = [e for e in mine if e['event'] == 'end']
        self.end = ends[0] if ends else None
        self.t, self.states = [], []
        self.keep = keep  # keep the states in memory (read_bag_states)
        self.count = 0
        self.repeated = 0
        self.other_runs = 0
        self.rejected = 0
        self.applied = 0
        self.record_every = int(record_every)
        self.pending_changes = []
        self.record = None
        if record_dir is not None:
            from .writer import RunRecord
            self.record = RunRecord(record_dir, cfg, record_members)

    def _vectors(self, msg, names, field='position'):
        try:
            tag = parse_tag(msg.header.frame_id)
            if tag.step == PRIME:
                return None  # wall mode's loop check before t = 0, not part of the run
            if tag.run_key != self.key:
                self.other_runs += 1
                return None
            return msg_to_vectors(msg, names, field, batch=self.batch)
        except MessageError:
            self.rejected += 1
            return None

    def state(self, msg):
        got = self._vectors(msg, self.system.component_names)
        if got is None:
            return
        states, stamp_ns, tag = got
        if tag.step is not None and tag.step >= self.next_step:
            if tag.step > self.next_step:
                self.gaps.append({'from_step': self.next_step, 'to_step': tag.step - 1})
            self.next_step = tag.step + 1
        if self.t0_ns is None:
            self.t0_ns = stamp_ns  # wall mode without wall_start: the first state is t = 0
        t = (stamp_ns - self.t0_ns) / NS
        if self.count and t <= self.tracker.last_t:
            self.repeated += 1  # offered again (same stamp), or out of order: the monitor drops it
            return
        switches = self.tracker.update(t, states)
        if self.record is not None:
            if len(switches):
                self.record.switches(t, *switches)
            if self.count % self.record_every == 0:
                self.record.state(t, states)
        if self.keep:
            self.t.append(t)
            self.states.append(states)
        self.count += 1

    def applied_control(self, msg):
        try:
            tag = parse_tag(msg.header.frame_id)
            if tag.step == PRIME:
                return
            if tag.run_key != self.key:
                self.other_runs += 1
                return
            times, controls, _ = msg_to_applied(
                msg, self.system.control_names,
                int(self.cfg.get('applied_members', self.batch)))
        except MessageError:
            self.rejected += 1
            return
        t0 = (self.t0_ns or 0) / NS
        for (t_applied, t_source, t_arrival), u in zip((times - t0).tolist(), controls):
            if self.record is not None:
                if self.applied % self.record_every == 0:
                    self.record.control(t_applied, t_source, t_arrival, u)
                if self.pending_changes:  # as the monitor: a change's time is its first use
                    from .writer import take_effect
                    self.pending_changes = take_effect(self.pending_changes, t_source + t0,
                                                       t_applied, self.h, self.record)
            self.applied += 1

    def event(self, msg):
        if self.record is None:
            return
        try:
            event = parse_event(msg)
        except MessageError:
            return
        if RunKey(event['run'], event['key']) != self.key or event['event'] in ('start', 'end'):
            return
        if event['event'] == 'parameter' and 'source_t' in event:
            self.pending_changes.append(event)
        else:
            self.record.event(event)

    def missing(self):
        """The state steps the bag lacks: holes between its states, and its tail."""
        gaps = list(self.gaps)
        if self.end is not None and self.next_step <= int(self.end['steps']):
            gaps.append({'from_step': self.next_step, 'to_step': int(self.end['steps'])})
        return gaps

    def complete(self):
        """As the monitor decides it: the run ended as planned, with every state and
        every applied record the plant says it sent."""
        end = self.end
        if end is None or 'error' in end or 'superseded_by' in end:
            return False
        wall = self.cfg.get('mode', 'sim') == 'wall'
        applied = int(end.get('applied', 0 if wall else end['steps']))
        return self.count > 0 and not self.missing() and self.applied >= applied and \
            self.tracker.last_t >= float(end['t']) - 0.5 * self.h

    def summary(self, custom):
        out = {'run': self.run, 'system': self.cfg['system'], 'step': self.h,
               'duration_planned': self.cfg['duration'], 'recorded_members': self.batch,
               'complete': bool(self.complete()), 'gaps': self.missing(),
               'source': 'bag', 'bag': str(self.path),
               'bag_status': custom.get('delaystab.status', 'unknown')}
        out.update(self.tracker.summary())
        out['states_in_bag'] = self.count + self.repeated
        out['states_repeated'] = self.repeated
        out['controls_applied'] = self.applied
        return out


def _rebuild(path, record_dir=None, record_members=16, record_every=1, topic_names=None,
             keep=False):
    events = read_bag_events(path)
    cfg = _start_event(path, events)
    try:
        run = _Run(path, cfg, events, record_dir, record_members, record_every, keep)
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f'{path}: the start event does not describe a run: {_describe(exc)}') \
            from None
    handlers = {topics.STATE: run.state, topics.APPLIED: run.applied_control,
                topics.RUN_EVENT: run.event}
    wanted = tuple(handlers) if topic_names is None else tuple(topic_names)
    try:
        for topic, _, msg in iter_bag(path, wanted):
            handlers[topic](msg)
    finally:
        if run.record is not None:
            run.record.close()
    if run.count == 0:
        raise BagError(f'{path}: no state of run {run.run} on {topics.STATE}')
    try:
        custom = bag_info(path)['custom']
    except BagError:
        custom = {}
    return run, custom


def read_bag_states(path, topic=topics.STATE):
    """``(t, states, names)`` of the bag's run: t (n,), states (n, batch, dim), names (dim,).

    t is run time (the stamp; in wall mode minus the run's first stamp), each
    state once, in stamp order, exactly as the monitor records it.
    """
    if topic != topics.STATE:
        raise BagError(f'read_bag_states reads {topics.STATE}, not {topic}')
    run, _ = _rebuild(path, topic_names=(topics.STATE,), keep=True)
    return (np.asarray(run.t, dtype=float), np.stack(run.states),
            list(run.system.component_names))


def recompute_bag_summary(path) -> dict:
    """The run's summary rebuilt from the bag (the keys of ``replay.recompute_summary``)."""
    run, custom = _rebuild(path, topic_names=(topics.STATE, topics.APPLIED))
    return run.summary(custom)


def bag_to_record(path, out_dir, record_members=16, record_every=1) -> dict:
    """Write the bag's run as a monitor record folder (``run.json``, ``trajectory.csv``,
    ``controls.csv``, ``switches.csv``, ``events.jsonl``, and ``summary.json`` with the
    rebuilt summary); return that summary."""
    from . import jsonfile
    run, custom = _rebuild(path, record_dir=out_dir, record_members=record_members,
                           record_every=record_every)
    summary = run.summary(custom)
    with open(os.path.join(out_dir, 'summary.json'), 'w') as f:
        jsonfile.dump(jsonfile.to_jsonable(summary), f)
    return summary


def replay_bag(path, png=None) -> dict:
    """Re-plot a bag's run (member 0, as ``delaystab replay`` does a record) and
    recompute its summary.  The figure goes next to the bag, never into it
    (default ``<bag>_replay.png``)."""
    from ..plots import plot_run
    base = str(path).rstrip('/')
    png = png or (os.path.splitext(base)[0] if base.endswith('.mcap') else base) + '_replay.png'
    tmp = tempfile.mkdtemp(prefix='delaystab_bag_')
    try:
        summary = bag_to_record(path, tmp, record_members=1)
        plot_run(tmp, png, title=f"replay of run {summary['run']} (bag)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    summary['figure'] = png
    return summary


__all__ = ['BagError', 'is_bag', 'iter_bag', 'bag_info', 'read_bag_events', 'read_bag_states',
           'recompute_bag_summary', 'bag_to_record', 'replay_bag']
