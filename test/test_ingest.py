"""
RunIngest, the run folder's readers and the convergence rule, without a graph.

RunIngest is what the monitor and the bag replay both do with a run's
messages; here it is fed arrays and tags by hand (no node, no DDS), and what
it writes goes to a real RunRecord in a temporary folder, read back through
``record.folder``.
"""
import json
import os

from delaystab_ros.core.convergence import converged, ConvergenceTracker
from delaystab_ros.core.systems import planar, sln, so3, son
from delaystab_ros.record import folder
from delaystab_ros.record.ingest import CONFLICT, REFUSED, REPEAT, RunIngest, TAKEN
from delaystab_ros.ros.conversions import NS, PRIME, Tag
import numpy as np
import pytest

KEY = '00000000000000aa'
H_NS = 1_000_000
H = 1e-3


def _cfg(mode='sim', steps=10, batch=1, initial=(1.0, 0.0, 0.2)):
    return {'run': 7, 'key': KEY, 'system': 'planar', 'n': 2, 'dim': 3, 'batch': batch,
            'step': H, 'step_ns': H_NS, 'duration': steps * H, 'steps': steps, 'mode': mode,
            'applied_members': batch, 'initial_state': list(initial) * batch}


def _tag(k):
    return Tag(7, KEY, k)


def _x(k):
    return np.array([[0.9 ** k, 0.1 * k, 0.01 * (-1) ** k]])


def _applied(ks, delay_steps=2, t0_ns=0):
    """Make the applied controls of steps ``ks``: at t_k, from the state of k - delay."""
    t0 = t0_ns / NS
    times = np.array([[t0 + k * H, t0 + (k - delay_steps) * H, t0 + k * H] for k in ks])
    controls = np.array([[[0.5 * k, -0.5 * k]] for k in ks])
    return times, controls


def test_sim_run_steps_gaps_repeat_conflict_and_what_reaches_the_folder(tmp_path):
    cfg = _cfg()
    record = folder.RunRecord(str(tmp_path / 'run7'), cfg, 16)
    ing = RunIngest(cfg, record=record, record_every=2)
    verdicts = []
    for k in (0, 1, 2):
        verdicts.append(ing.state(_tag(k), _x(k), k * H_NS).verdict)
    verdicts.append(ing.state(_tag(2), _x(2), 2 * H_NS).verdict)           # offered again
    conflict = ing.state(_tag(2), _x(2) + 1e-9, 2 * H_NS)                  # not the same
    backwards = ing.state(_tag(1), _x(1), 1 * H_NS)
    off_grid = ing.state(_tag(3), _x(3), 3 * H_NS + 1)
    no_step = ing.state(Tag(7, KEY, None), _x(3), 3 * H_NS)
    gap_intake = ing.state(_tag(5), _x(5), 5 * H_NS)                        # 3, 4 lost
    assert verdicts == [TAKEN, TAKEN, TAKEN, REPEAT]
    assert conflict.verdict == CONFLICT and 'second, different state for step 2' in \
        conflict.reason
    assert backwards.verdict == REFUSED and 'step 1 after step 2' in backwards.reason
    assert off_grid.verdict == REFUSED and 'not the time of step 3' in off_grid.reason
    assert no_step.verdict == REFUSED and no_step.reason == f"tag 'run7.{KEY}' names no step"
    assert gap_intake.taken and gap_intake.t == pytest.approx(5e-3, abs=0)
    assert gap_intake.gap == {'from_step': 3, 'to_step': 4, 't_from': 3 * H, 't_to': 4 * H}
    assert (ing.count_states, ing.repeats, ing.conflicts, ing.next_step) == (4, 1, 1, 6)
    # A controller change that names the state of step 1 takes effect at the control
    # applied at step 3 (delay 2 steps); other events are written as they come.
    ing.event({'event': 'parameter', 'node': 'controller', 'name': 'alpha', 'value': 0.5,
               'source_t': 1 * H, 'run': 7, 'key': KEY})
    ing.event({'event': 'relay', 'node': 'delay_relay', 'side': 'sensor', 'delay': 2 * H,
               'effective_delay': 2 * H, 'run': 7, 'key': KEY})
    assert len(ing.pending_changes) == 1
    assert ing.applied(*_applied([0, 1, 2, 3, 4])) is None
    assert ing.pending_changes == []
    refused = ing.applied(*_applied([4, 5]))
    assert refused is not None and 'not after the last one' in refused
    assert ing.count_applied == 5
    # carried delay 2 steps each, all of it the relay's: no transport latency.
    assert ing.delays.summary()['mean'] == pytest.approx(2 * H, rel=1e-12)
    assert abs(ing.transport.summary()['max']) < 1e-15
    record.close()
    header, rows = folder.read_trajectory(str(tmp_path / 'run7'))
    assert header == ['t', 'member', 'x', 'y', 'z']
    # Every 2nd taken state: taken were steps 0, 1, 2, 5 -> rows of steps 0 and 2.
    assert rows[:, 0].tolist() == [0.0, 2 * H]
    np.testing.assert_array_equal(rows[:, 2:], np.vstack([_x(0), _x(2)]))
    assert ing.rows_written == 2
    c_header, controls = folder.read_controls(str(tmp_path / 'run7'))
    assert c_header[:5] == ['t_applied', 't_source', 'carried_delay', 't_arrival', 'member']
    assert controls[:, 0].tolist() == [0.0, 2 * H, 4 * H]        # every 2nd of five
    assert controls[:, 2] == pytest.approx([2 * H] * 3, abs=1e-15)
    events = folder.read_events(str(tmp_path / 'run7'))
    assert [e['event'] for e in events] == ['relay', 'parameter']
    change = events[1]
    assert (change['t'], change['step'], change['value']) == (3 * H, 3, 0.5)


def test_complete_rule_and_the_missing_tail():
    cfg = _cfg(steps=4)
    ing = RunIngest(cfg)
    for k in range(5):
        assert ing.state(_tag(k), _x(k), k * H_NS).taken
    assert ing.applied(*_applied(range(4))) is None
    end = {'event': 'end', 't': 4 * H, 'steps': 4}
    assert ing.all_in(end) and ing.finished_as_planned(end) and ing.complete(end)
    assert ing.missing(end) == []
    assert not ing.complete(dict(end, error='boom'))
    assert not ing.complete(dict(end, superseded_by=8))
    assert not ing.complete(end, finished=False)         # the monitor: status not 'completed'
    assert not ing.complete(dict(end, applied=5))        # one applied control short
    assert ing.expected_applied(dict(end, applied=5)) == 5
    # Announced six steps: the states of steps 5 and 6 never came.
    longer = {'event': 'end', 't': 6 * H, 'steps': 6}
    assert not ing.all_in(longer)
    assert ing.missing(longer) == [{'from_step': 5, 'to_step': 6, 't_from': 5 * H,
                                    't_to': 6 * H}]
    ing.state(_tag(4), _x(4) * 2, 4 * H_NS)                # a conflict spoils it
    assert not ing.complete(end)
    summary = ing.summary(end)
    assert (summary['states_received'], summary['controls_applied'], summary['conflicts'],
            summary['samples'], summary['fresh_control_fraction']) == (5, 4, 1, 5, 0.8)


def test_wall_mode_t0_future_stamps_and_gap_times():
    t0_ns = 1_700_000_000_000_000_000
    ing = RunIngest(_cfg(mode='wall'))
    ing.event({'event': 'wall_start', 't0_ns': t0_ns, 'node': 'plant', 'run': 7, 'key': KEY})
    assert ing.t0_ns == t0_ns
    now = t0_ns + 10 * H_NS
    # Wall stamps are not on the step grid: 0.3 ms for tick 0 is taken.
    assert ing.state(_tag(0), _x(0), t0_ns + 300_000, lambda: now).t == pytest.approx(3e-4)
    far = ing.state(_tag(1), _x(1), now + 2 * NS, lambda: now)
    assert far.verdict == REFUSED and 'in the future' in far.reason
    intake = ing.state(_tag(4), _x(4), t0_ns + 4_200_000, lambda: now)
    assert intake.gap == {'from_step': 1, 'to_step': 3, 't_from': pytest.approx(3e-4),
                          't_to': pytest.approx(4.2e-3)}
    # Applied controls are on the stamps' clock: written relative to t0.
    assert ing.applied(*_applied([4], t0_ns=t0_ns)) is None
    assert ing.count_applied == 1 and ing.expected_applied({'steps': 4}) == 0
    assert ing.owns(_tag(3)) and not ing.owns(_tag(PRIME)) and not ing.owns(Tag(8, KEY, 3))


def test_folder_readers_take_whole_lines_and_new_run_dir_numbers_parts(tmp_path):
    cfg = _cfg(batch=2, initial=(1.0, 0.0, 0.2))
    directory = tmp_path / 'run7'
    record = folder.RunRecord(str(directory), cfg, 2)
    record.state(0.0, np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]))
    record.state(H, np.array([[1.5, 2.5, 3.5], [4.5, 5.5, 6.5]]))
    record.switches(H, np.array([1]), np.array([0]), np.array([-1.0]))
    record.event({'event': 'peer_missing', 't': H})
    record.close({'status': 'completed', 'complete': True})
    with open(directory / folder.TRAJECTORY, 'a') as f:
        f.write('0.002,0,9.0,9.')                       # torn by a kill
    with open(directory / folder.EVENTS, 'a') as f:
        f.write('{"event": "cut')
    names, t, states = folder.read_member(str(directory), 1)
    assert names == ['x', 'y', 'z'] and t.tolist() == [0.0, H]
    assert states.tolist() == [[4.0, 5.0, 6.0], [4.5, 5.5, 6.5]]
    assert folder.read_switches(str(directory)).tolist() == [[H, 1.0, 0.0, -1.0]]
    assert folder.read_events(str(directory)) == [{'event': 'peer_missing', 't': H}]
    assert folder.read_config(str(directory))['initial_state'] == cfg['initial_state']
    summary, error = folder.read_summary(str(directory))
    assert error is None and summary['rows_written'] == 4 and summary['complete'] is True
    # The runner's and the plots' readers are the folder's.
    from delaystab_ros.graph.runner import read_events, read_trajectory
    from delaystab_ros.plots import load_run
    t0, y0 = read_trajectory(str(directory), 0)
    assert t0.tolist() == [0.0, H] and y0[:, 0].tolist() == [1.0, 1.5]
    assert read_events(str(directory)) == folder.read_events(str(directory))
    assert load_run(str(directory), 1)[3].tolist() == [H]
    (directory / folder.SUMMARY).write_text('[1, 2]')
    assert folder.read_summary(str(directory)) == (None, 'summary.json: not a JSON object')
    folder.write_summary(str(directory), {'rate': np.float64(np.inf), 'n': np.int64(3)})
    assert json.loads((directory / folder.SUMMARY).read_text()) == {'rate': None, 'n': 3}
    assert not (directory / 'summary.json.tmp').exists()
    assert folder.new_run_dir(str(tmp_path), 7) == os.path.join(str(tmp_path), 'run7_part2')
    os.mkdir(tmp_path / 'run7_part2')
    assert folder.new_run_dir(str(tmp_path), 7) == os.path.join(str(tmp_path), 'run7_part3')
    assert folder.new_run_dir(str(tmp_path), 8) == os.path.join(str(tmp_path), 'run8')
    assert folder.controls_header(so3())[5:] == list(so3().control_names)


def _old_tracker_rule(tracker):
    """ConvergenceTracker.converged as it was written before the rule was shared."""
    s = tracker.system
    x = np.linalg.norm(s.x_part(tracker.last_state), axis=-1)
    Y = np.linalg.norm(s.y_part(tracker.last_state), axis=-1)
    x0 = np.linalg.norm(s.x_part(tracker.initial), axis=-1)
    scale = np.maximum(tracker.max_norm, 1e-300)
    return (x <= 1e-2 * x0) & (Y <= 100.0 * x * x + 1e-14 * scale)


def _old_sweeps_rule(system, initial, final, max_norm=None):
    """experiments.sweeps.monitor_converged as it was written before."""
    initial = np.atleast_2d(np.asarray(initial, dtype=float))
    final = np.atleast_2d(np.asarray(final, dtype=float))
    x = np.linalg.norm(system.x_part(final), axis=-1)
    Y = np.linalg.norm(system.y_part(final), axis=-1)
    x0 = np.linalg.norm(system.x_part(initial), axis=-1)
    scale = system.norm(initial) if max_norm is None else np.asarray(max_norm, dtype=float)
    scale = np.maximum(np.maximum(scale, system.norm(final)), 1e-300)
    with np.errstate(invalid='ignore'):
        return (x <= 1e-2 * x0) & (Y <= 100.0 * x * x + 1e-14 * scale)


def test_converged_is_the_rule_on_a_hand_case():
    s = planar()
    initial = [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]
    final = [[0.01, 0.0, 0.0],        # x exactly x_tol * x0: converged
             [0.0101, 0.0, 0.0],      # x above it: not
             [0.001, 0.0, 1.01e-4],   # Y above 100 x^2 = 1e-4: not
             [0.0, 0.0, 1e-15]]       # x gone, Y below the floor 1e-14 * 2: converged
    assert converged(s, initial, final).tolist() == [True, False, False, True]
    # The floor scales with the largest norm seen.
    assert not converged(s, [[2.0, 0.0, 0.0]], [[0.0, 0.0, 1e-13]], max_norm=2.0)[0]
    assert converged(s, [[2.0, 0.0, 0.0]], [[0.0, 0.0, 1e-13]], max_norm=20.0)[0]


@pytest.mark.parametrize('system', [planar(), so3(), son(4), son(5), sln(3)],
                         ids=['planar', 'so3', 'n4', 'n5', 'sl3'])
def test_converged_matches_both_former_copies_bit_for_bit(system):
    rng = np.random.default_rng(11)
    for _ in range(300):
        batch = int(rng.integers(1, 6))
        initial = rng.normal(size=(batch, system.dim))
        final = initial * 10.0 ** rng.uniform(-9, 1, size=(batch, 1))
        final[:, system.n_x:] *= 10.0 ** rng.uniform(-14, 0)
        tracker = ConvergenceTracker(system, initial, (0.0, 1.0))
        tracker.update(0.5, final)
        assert np.array_equal(tracker.converged(), _old_tracker_rule(tracker))
        max_norm = rng.uniform(0.0, 3.0, size=batch)
        for args in ((initial, final), (initial, final, max_norm), (initial[0], final[0]),
                     (initial[0], final[0], 1.5)):
            assert np.array_equal(converged(system, *args), _old_sweeps_rule(system, *args))


def test_a_block_of_switches_is_written_as_sample_by_sample(tmp_path):
    rng = np.random.default_rng(11)
    cfg = dict(_cfg(batch=40), initial_state=[1.0, 0.0, 0.2] * 40)
    one, block = (folder.RunRecord(str(tmp_path / name), cfg, 3) for name in ('one', 'block'))
    ts = np.array([-0.0, 0.0, 1e-3, 0.1 + 0.2, 7.25, 1e-3])   # -0.0 and 0.0 read apart
    written = 0
    for _ in range(30):
        i = np.sort(rng.integers(0, len(ts), rng.integers(0, 60)))
        m, e = rng.integers(0, 40, len(i)), rng.integers(0, 12, len(i))
        s = rng.choice([-1.0, 0.0, 1.0], len(i))
        for j in np.unique(i).tolist():
            on = i == j
            one.switches(float(ts[j]), m[on], e[on], s[on])
        block.switches_block(ts, i, m, e, s)
        written += len(i)
    one.close({}), block.close({})
    text = (tmp_path / 'block' / 'switches.csv').read_bytes()
    assert text == (tmp_path / 'one' / 'switches.csv').read_bytes()
    lines = text.decode().splitlines()
    assert len(lines) == 1 + written > 500
    assert '-0.0,' in text.decode() and any(line.endswith(',0') for line in lines[1:])


def test_record_rows_are_each_float_as_its_repr_whatever_times_repeat(tmp_path, monkeypatch):
    # Times repeat (a control's application time is its state's), are 0.0 and -0.0
    # (equal as keys, not as text), and outnumber the texts a record keeps.
    monkeypatch.setattr(folder, 'TIME_TEXTS_KEPT', 50)
    rng = np.random.default_rng(5)
    cfg = dict(_cfg(batch=2), initial_state=[1.0, 0.0, 0.2] * 2)
    record = folder.RunRecord(str(tmp_path / 'r'), cfg, 2)
    pool = np.concatenate([[0.0, -0.0, 1e-3, 0.1 + 0.2, 1e16, 5e-324], rng.normal(size=40)])
    expected = []
    for _ in range(60):
        b = int(rng.integers(1, 9))
        ts = rng.choice(pool, b)
        values = rng.normal(size=(b, 2, 3))
        values[values > 1.5] = -0.0
        record.states(ts, values)
        expected += [f'{t!r},{m},' + ','.join(map(repr, row))
                     for t, sample in zip(ts.tolist(), values.tolist())
                     for m, row in enumerate(sample)]
    record.close({})
    lines = (tmp_path / 'r' / 'trajectory.csv').read_text().splitlines()
    assert lines[1:] == expected and len(expected) > 300
    assert any(line.startswith('-0.0,') for line in lines) and \
        any(line.startswith('0.0,') for line in lines)
