"""
Reading the bags the bag_recorder writes: states, events, a rebuilt summary, a replay.

This is the package's own reading path, through ``rosbags`` (its rosbag2
Reader and the Jazzy typestore's CDR deserializer), so it needs no ROS
install; messages become arrays through ``ros.conversions`` as everywhere
else.  A bag holds one run (``run<id>_bag/``, see ``nodes/bag_recorder``);
its start event on ``/delaystab/run_event`` says what the run was.

What the summary is rebuilt from, and how it relates to the monitor's: the
bag's states, applied controls and (for a run folder) events of the run, in
log order, fed to the monitor's own ingestion (``record.ingest.RunIngest``):
the same step, gap and conflict rules, the same ``ConvergenceTracker``,
the same ``complete`` rule.  The fit window is the one ``delaystab replay``
uses (the second half of the run).  A bag holds every member of an
ensemble, so the summary covers all of them.
"""
from __future__ import annotations

from contextlib import contextmanager
import os
from pathlib import Path
import shutil
import tempfile

import numpy as np

from .folder import RunRecord, write_summary
from .ingest import RunIngest
from ..ros import topics
from ..ros.conversions import (MessageError, msg_to_applied, msg_to_block, NS, parse_tag, PRIME,
                               RunKey)
from ..ros.events import parse_event


class BagError(ValueError):
    """A bag that cannot be read or is not a delaystab run; the text says why."""


def is_bag(path) -> bool:
    """Tell a rosbag2 folder (``metadata.yaml`` or ``*.mcap`` inside) or ``.mcap`` file."""
    p = Path(path)
    if p.is_file():
        return p.suffix == '.mcap'
    return p.is_dir() and ((p / 'metadata.yaml').exists() or any(p.glob('*.mcap')))


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _metadata(path) -> dict:
    """Read ``rosbag2_bagfile_information`` of a bag folder's metadata.yaml ({} if none)."""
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
    """Open a rosbags Reader; every failure becomes a BagError that says what is wrong."""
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
    """
    Driver of a :class:`~.ingest.RunIngest` with a bag's messages of one run.

    The messages come in log order; the monitor drives the same class with
    the live ones.
    """

    def __init__(self, path, cfg, events, record_dir=None, record_members=16, record_every=1,
                 keep=False):
        self.path, self.cfg = path, cfg
        self.run = int(cfg['run'])
        self.record = None
        if record_dir is not None:
            self.record = RunRecord(record_dir, cfg, record_members)
        self.ingest = RunIngest(cfg, record=self.record, record_every=record_every)
        key = self.ingest.key
        mine = [e for e in events if RunKey(e['run'], e['key']) == key]
        if self.ingest.wall:
            # The bag holds the whole run: its wall_start gives t0 even when it was
            # logged after the first state (the monitor then takes that state's).
            wall = [e for e in mine if e['event'] == 'wall_start']
            if wall:
                self.ingest.t0_ns = int(wall[0]['t0_ns'])
        ends = [e for e in mine if e['event'] == 'end']
        self.end = ends[0] if ends else None
        self.t, self.states = [], []
        self.keep = keep  # keep the states in memory (read_bag_states)
        self.offered = 0       # the run's states in the bag that could be read
        self.other_runs = 0
        self.rejected = 0      # messages of the run that could not be read, or were refused

    def _tag(self, msg):
        """Return the message's tag if it is part of this run, else None (counted)."""
        try:
            tag = parse_tag(msg.header.frame_id)
        except MessageError:
            self.rejected += 1
            return None
        if tag.step == PRIME:
            return None  # wall mode's loop check before t = 0, not part of the run
        if not self.ingest.owns(tag):
            self.other_runs += 1
            return None
        return tag

    def state(self, msg):
        tag = self._tag(msg)
        if tag is None:
            return
        ingest = self.ingest
        try:
            states, stamp_ns, _ = msg_to_block(msg, ingest.system.component_names, 'position',
                                               ingest.batch)
        except MessageError:
            self.rejected += 1
            return
        self.offered += 1
        intake = ingest.states(tag, states, stamp_ns)
        if intake.taken and self.keep:
            # A block's samples one by one (ros.conversions, "block").
            self.t.extend((stamp_ns + np.arange(len(states)) * ingest.step_ns - ingest.t0_ns) / NS)
            self.states.extend(states)

    def applied_control(self, msg):
        tag = self._tag(msg)
        if tag is None:
            return
        ingest = self.ingest
        try:
            times, controls, _ = msg_to_applied(msg, ingest.system.control_names,
                                                ingest.applied_members)
        except MessageError:
            self.rejected += 1
            return
        if ingest.applied(times, controls) is not None:
            self.rejected += 1

    def event(self, msg):
        try:
            event = parse_event(msg)
        except MessageError:
            return
        if RunKey(event['run'], event['key']) != self.ingest.key or \
                event['event'] in ('start', 'end'):
            return  # the start is run.json, the end went into the summary
        self.ingest.event(event)

    def summary(self, custom):
        """
        Return the summary rebuilt from the bag.

        It has the keys of ``replay.recompute_summary`` and what the bag adds.
        """
        ingest = self.ingest
        out = {'run': self.run, 'system': self.cfg['system'], 'step': ingest.h,
               'duration_planned': self.cfg['duration'], 'recorded_members': ingest.batch,
               'complete': ingest.complete(self.end), 'gaps': ingest.missing(self.end),
               'source': 'bag', 'bag': str(self.path),
               'bag_status': custom.get('delaystab.status', 'unknown')}
        out.update(ingest.tracker.summary())
        out['states_in_bag'] = self.offered
        out['states_repeated'] = self.offered - ingest.count_states   # offered, not taken
        out['controls_applied'] = ingest.count_applied
        out['conflicts'] = ingest.conflicts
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
    if run.ingest.count_states == 0:
        raise BagError(f'{path}: no state of run {run.run} on {topics.STATE}')
    try:
        custom = bag_info(path)['custom']
    except BagError:
        custom = {}
    return run, custom


def read_bag_states(path, topic=topics.STATE):
    """
    ``(t, states, names)`` of the bag's run: t (n,), states (n, batch, dim), names (dim,).

    t is run time (the stamp; in wall mode minus the run's first stamp), each
    state once, in stamp order, exactly as the monitor records it.
    """
    if topic != topics.STATE:
        raise BagError(f'read_bag_states reads {topics.STATE}, not {topic}')
    run, _ = _rebuild(path, topic_names=(topics.STATE,), keep=True)
    return (np.asarray(run.t, dtype=float), np.stack(run.states),
            list(run.ingest.system.component_names))


def recompute_bag_summary(path) -> dict:
    """Rebuild the run's summary from the bag (the keys of ``replay.recompute_summary``)."""
    run, custom = _rebuild(path, topic_names=(topics.STATE, topics.APPLIED))
    return run.summary(custom)


def bag_to_record(path, out_dir, record_members=16, record_every=1) -> dict:
    """
    Write the bag's run as a run folder; return the rebuilt summary.

    The folder has what a monitor's has (``run.json``, ``trajectory.csv``,
    ``controls.csv``, ``switches.csv``, ``events.jsonl``), and ``summary.json``
    with the rebuilt summary.
    """
    run, custom = _rebuild(path, record_dir=out_dir, record_members=record_members,
                           record_every=record_every)
    summary = run.summary(custom)
    write_summary(out_dir, summary)
    return summary


def replay_bag(path, png=None) -> dict:
    """
    Re-plot a bag's run (member 0, as ``delaystab replay`` does a record), re-summarize it.

    The figure goes next to the bag, never into it (default ``<bag>_replay.png``).
    """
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
