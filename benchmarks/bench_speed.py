"""
How fast each way of computing one delayed-feedback run is, all measured in this run.

Run:  python benchmarks/bench_speed.py                  (about 1.5 minutes on 2 CPUs)
      python benchmarks/bench_speed.py --quick          (short runs, batches up to 100)
      python benchmarks/bench_speed.py --json out.json  (also write every number)
      python benchmarks/bench_speed.py --markdown       (also print the README's tables)

Planar system, alpha = 1, tau = 0.1, h = 1e-3, initial state (1, 0, 0.3).

1. One trajectory, T = 20 (20,000 steps; --quick: T = 2), each way timed in
   repetitions that alternate (graph block automatic, graph block 1, ring,
   twin, reference engine) so a slow spell of the machine hits them alike;
   the best repetition is reported:

   - the full node graph (``GraphSession``: plant, relay, controller, monitor
     writing every state, /clock on, EventsExecutor, one process), a second
     run of the session (the first one, discovery included, is discarded),
     with the plant's ``block`` 0 (automatic: up to d = tau / h samples per
     message) and 1 (one sample per message);
   - a minimal three-node ring written here: plant -> relay -> controller ->
     plant, sensor_msgs/JointState of 3 doubles, lockstep (each node publishes
     on receipt, the plant integrates one step per control), the same
     arithmetic in plain floats, EventsExecutor, one Context on its own domain
     id, the graph's data QoS, no monitor, no /clock: what a hand-written rclpy
     loop of one sample per message costs (the targets' baseline); and the same
     ring on raw CDR bytes (raw subscriptions, bytes published, as the graph's
     nodes do), for the floor of the graph's own transport;
   - the sampled-data twin (``simulate_sampled``, every state recorded);
   - the reference DDE engine (``solve_dde``, default accuracy);

   each with its error against the reference engine (max over t = k h of the
   state difference; for the sampled ways that is the O(h) sampling error, so
   the difference to the twin is printed too: the graph and the ring must do
   the twin's arithmetic).  The reference engine's own error is against a
   tight solve (steps_per_delay 32, degree 7).  jitcdde at rtol 1e-10 and
   1e-12 (compile time apart) comes from ``bench_engine.reference_vs_jitcdde``
   when that exists.

2. Ensembles of 1, 10, 100, 1,000, 10,000 members (--quick: up to 100),
   initial states uniform in [-1, 1]^3: the graph's cost per step (block
   automatic, monitor record_every = 100 of its 16 recorded members, relay
   max_delay = tau so it keeps the twin's history; T = 5 up to 100 members,
   2 for 1,000, 1 for 10,000) beside the twin's for the same batch (its
   record_every set so it records about as many values as the monitor), the
   ratio, the largest final-state difference graph - twin, and the peak RSS of
   the process after each row (it must not grow without bound).

Targets (ratios measured in this run; absolute numbers drift with the machine)
are printed as PASS/FAIL lines.
"""
import argparse
import contextlib
import json
import os
from pathlib import Path
import platform
import resource
import shutil
import struct
import sys
import tempfile
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')
os.environ.setdefault('MKL_NUM_THREADS', '1')
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from delaystab_ros.core.dde import solve_dde  # noqa: E402
from delaystab_ros.core.history import make_history  # noqa: E402
from delaystab_ros.core.sampled import delay_steps, simulate_sampled  # noqa: E402
from delaystab_ros.core.systems import planar  # noqa: E402
from delaystab_ros.graph.params import graph_params  # noqa: E402
from delaystab_ros.graph.runner import GraphSession, make_executor, reserve_domain_id  # noqa: E402
from delaystab_ros.ros import topics  # noqa: E402
from delaystab_ros.ros.conversions import decode_joint_state, encode_joint_state  # noqa: E402
import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
import rclpy.logging  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.task import Future  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from bench_graph import cpu_steal  # noqa: E402,I100  (the same /proc/stat reading)

ALPHA, TAU, STEP = 1.0, 0.1, 1e-3
STATE = (1.0, 0.0, 0.3)
SP = planar()
ENSEMBLE_RECORD_EVERY = 100

# Targets of issue 11.
GRAPH_MIN_RATE = 50_000        # steps/s, block automatic
GRAPH_MIN_OVER_RING = 5.0      # block automatic vs the ring, steps/s
BLOCK1_MAX_OVER_RING = 1.3     # block 1 vs the ring, time per step
TWIN_MIN_RATE = 500_000        # steps/s
REF_MAX_OVER_JIT = 1 / 3       # reference time / jitcdde time at rtol 1e-10
REF_ERR_FACTOR = 100.0         # jitcdde error / reference error at least this
ENSEMBLE_MAX_OVER_TWIN = 1.3   # graph / twin per step at 10,000 members


# -- the minimal ring ---------------------------------------------------------------------
def _planar_law_and_step():
    """Return the planar law and held step in plain floats, checked against the core's once."""
    def law(x, y, z):
        s = ALPHA if z > 0 else (-ALPHA if z < 0 else 0.0)
        return -x + s * y, -y - s * x

    def step(x, y, z, u, v):
        return x + STEP * u, y + STEP * v, z + STEP * (v * x - u * y)

    rng = np.random.default_rng(1)
    from delaystab_ros.core.feedback import feedback
    for p in rng.uniform(-1, 1, (20, 3)):
        u = feedback(SP, p, ALPHA)
        if not (np.allclose(law(*p), u, rtol=0, atol=1e-15) and
                np.allclose(step(*p, *u), SP.step_held(p, u, STEP), rtol=0, atol=1e-15)):
            raise RuntimeError('ring arithmetic differs from the core planar law')
    return law, step


# The raw ring's messages: JointState with no frame_id, no names and 3 doubles of
# position, as bytes (what ros.conversions.encode_joint_state writes: the doubles,
# then the empty velocity and effort counts).  The graph's nodes read and write
# their JointStates as bytes too.
_RAW = encode_joint_state(0, '', (), position=[0.0, 0.0, 0.0])
DOUBLES_AT = len(_RAW) - 8 - 24
RAW_HEAD, RAW_TAIL = _RAW[:DOUBLES_AT], _RAW[DOUBLES_AT + 24:]
THREE = struct.Struct('<3d')
if decode_joint_state(RAW_HEAD + THREE.pack(1.0, 2.0, 3.0) + RAW_TAIL).position.tolist() != \
        [1.0, 2.0, 3.0]:
    raise RuntimeError('the raw ring does not write the JointState it means')


class RingPlant(Node):
    def __init__(self, context, n_steps, step_fn, raw=False):
        super().__init__('ring_plant', context=context)
        self.raw = raw
        self.pub = self.create_publisher(JointState, '/ring/state', topics.DATA_QOS)
        self.sub = self.create_subscription(JointState, '/ring/control', self._on_control,
                                            topics.DATA_QOS, raw=raw)
        self.msg = JointState()
        self.state = STATE
        self.n, self.k = n_steps, 0
        self.step_fn = step_fn
        self.states = [STATE]
        self.done = Future()

    def _send(self, s):
        if self.raw:
            self.pub.publish(RAW_HEAD + THREE.pack(*s) + RAW_TAIL)
        else:
            self.msg.position = s
            self.pub.publish(self.msg)

    def start(self):
        self._send(self.state)

    def _on_control(self, msg):
        u, v, _ = THREE.unpack_from(msg, DOUBLES_AT) if self.raw else msg.position
        self.state = s = self.step_fn(*self.state, u, v)
        self.states.append(s)
        self.k += 1
        if self.k >= self.n:
            self.done.set_result(True)
            return
        self._send(s)


class RingRelay(Node):
    """Hands out sample k - d for state k (the history before 0)."""

    def __init__(self, context, raw=False):
        super().__init__('ring_relay', context=context)
        self.raw = raw
        self.pub = self.create_publisher(JointState, '/ring/delayed', topics.DATA_QOS)
        self.sub = self.create_subscription(JointState, '/ring/state', self._on_state,
                                            topics.DATA_QOS, raw=raw)
        self.msg = JointState()
        self.d = d = delay_steps(TAU, STEP)
        hist = make_history(SP, np.array([STATE]), 'iota+', alpha=np.array([ALPHA]),
                            delay=np.array([TAU]), order='consistent')
        # slot j mod (d + 1) holds sample j; samples -d .. -1 are the history.
        self.L = d + 1
        self.buf = [None] * self.L
        for j in range(-d, 0):
            sample = tuple(float(v) for v in hist(j * STEP)[0])
            self.buf[j % self.L] = RAW_HEAD + THREE.pack(*sample) + RAW_TAIL if raw else sample
        self.k = 0

    def _on_state(self, msg):
        k = self.k
        if self.raw:   # the bytes as they came: the relay only holds them
            self.buf[k % self.L] = msg
            self.k = k + 1
            self.pub.publish(self.buf[(k - self.d) % self.L])
            return
        self.buf[k % self.L] = msg.position
        self.msg.position = self.buf[(k - self.d) % self.L]
        self.k = k + 1
        self.pub.publish(self.msg)


class RingController(Node):
    def __init__(self, context, law, raw=False):
        super().__init__('ring_controller', context=context)
        self.raw = raw
        self.pub = self.create_publisher(JointState, '/ring/control', topics.DATA_QOS)
        self.sub = self.create_subscription(JointState, '/ring/delayed', self._on_sample,
                                            topics.DATA_QOS, raw=raw)
        self.msg = JointState()
        self.law = law

    def _on_sample(self, msg):
        if self.raw:
            u, v = self.law(*THREE.unpack_from(msg, DOUBLES_AT))
            self.pub.publish(RAW_HEAD + THREE.pack(u, v, 0.0) + RAW_TAIL)
            return
        u, v = self.law(*msg.position)
        self.msg.position = (u, v, 0.0)
        self.pub.publish(self.msg)


def ring_run(n_steps, law, step_fn, timeout=300.0, raw=False):
    """One ring run of n_steps in a fresh context: (wall s, states (n + 1, 3))."""
    with contextlib.ExitStack() as stack:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=reserve_domain_id(stack))
        nodes, ex = [], None
        try:
            plant = RingPlant(ctx, n_steps, step_fn, raw)
            nodes = [plant, RingRelay(ctx, raw), RingController(ctx, law, raw)]
            ex = make_executor('events', ctx)
            for node in nodes:
                ex.add_node(node)
            deadline = time.monotonic() + 10.0
            while not all(n.pub.get_subscription_count() and n.sub.get_publisher_count()
                          for n in nodes):
                ex.spin_once(timeout_sec=0.01)
                if time.monotonic() > deadline:
                    raise RuntimeError('ring: endpoints did not match within 10 s')
            t0 = time.perf_counter()
            plant.start()
            ex.spin_until_future_complete(plant.done, timeout_sec=timeout)
            wall = time.perf_counter() - t0
            if not plant.done.done():
                raise RuntimeError(f'ring did not finish within {timeout} s '
                                   f'(at step {plant.k} of {n_steps})')
            return wall, np.array(plant.states)
        finally:
            if ex is not None:
                ex.shutdown()
            for node in nodes:
                node.destroy_node()
            rclpy.shutdown(context=ctx)


# -- the graph ------------------------------------------------------------------------------
def graph_run(session, block=None, duration=None):
    """One timed run of a session: (wall s, steps, directory)."""
    plant = {}
    if block is not None:
        plant['block'] = int(block)
    if duration is not None:
        plant['duration'] = float(duration)
    res = session.run({'plant': plant} if plant else None, timeout=600.0)
    s = res.summary
    if s.get('status') != 'completed' or not s.get('complete'):
        raise RuntimeError(f"graph run ended {s.get('status')!r}, complete={s.get('complete')}")
    return res.wall_time, res.steps, res


def read_graph_states(res):
    t, y = res.trajectory(0)
    return np.asarray(t), np.asarray(y)


# -- helpers ----------------------------------------------------------------------------------
def _load():
    with contextlib.suppress(OSError):
        return [round(v, 2) for v in os.getloadavg()]
    return None


def _rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def _rclpy_version():
    from importlib.metadata import version
    for dist in ('rclpy', 'ros-jazzy-rclpy'):
        with contextlib.suppress(Exception):
            return version(dist)
    return '?'


def _max_err(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return float('nan')
    return float(np.abs(a - b).max())


def verdict(ok):
    return 'PASS' if ok else 'FAIL'


def _flatten(d, prefix=''):
    out = {}
    for k, v in d.items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(_flatten(v, key + '.'))
        else:
            out[key] = v
    return out


def jitcdde_figures():
    """``bench_engine.reference_vs_jitcdde()`` (flattened) or None if it is not there yet."""
    try:
        sys.path.insert(0, str(HERE))
        import bench_engine
        fn = bench_engine.reference_vs_jitcdde
    except (ImportError, AttributeError):
        return None
    try:
        return fn()
    except Exception as exc:   # jitcdde missing or its compiler failing: say so, go on
        return {'error': f'{type(exc).__name__}: {exc}'}


# -- main ------------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='short runs, batches up to 100')
    ap.add_argument('--json', metavar='PATH', help='write every number to this JSON file')
    ap.add_argument('--repeats', type=int, default=None, help='repetitions (3; --quick 2)')
    ap.add_argument('--markdown', action='store_true',
                    help='also print the tables as Markdown (for the README)')
    args = ap.parse_args(argv)
    quick = args.quick
    T = 2.0 if quick else 20.0
    reps = args.repeats or (2 if quick else 3)
    batches = (1, 10, 100) if quick else (1, 10, 100, 1000, 10000)
    N = int(round(T / STEP))

    for name in ('plant', 'controller', 'delay_relay', 'monitor', 'runner'):
        rclpy.logging.set_logger_level(name, rclpy.logging.LoggingSeverity.WARN)
    out = {'machine': {'platform': platform.platform(), 'python': platform.python_version(),
                       'rclpy': _rclpy_version(), 'cpus': os.cpu_count(),
                       'rmw': os.environ.get('RMW_IMPLEMENTATION', 'default'),
                       'load_start': _load()},
           'settings': {'alpha': ALPHA, 'tau': TAU, 'h': STEP, 'T': T, 'repeats': reps,
                        'quick': quick}}
    t_start = time.perf_counter()
    print(f'delaystab_ros speed benchmark: planar, alpha = {ALPHA}, tau = {TAU}, h = {STEP}, '
          f'initial state {STATE}')
    m = out['machine']
    print(f"{m['platform']}; python {m['python']}, rclpy {m['rclpy']}, rmw {m['rmw']}, "
          f"{m['cpus']} CPUs; load average at start: {m['load_start']}")
    root = tempfile.mkdtemp(prefix='bench_speed_')
    targets = []
    steal0 = cpu_steal()
    try:
        single(out, root, T, N, reps, targets)
        ensembles(out, root, batches, reps, targets, quick)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    steal1 = cpu_steal()
    if steal0 and steal1 and steal1[1] > steal0[1]:
        out['machine']['steal_percent'] = 100 * (steal1[0] - steal0[0]) / (steal1[1] - steal0[1])

    print()
    print('targets (ratios from this run):')
    for line in targets:
        print('  ' + line)
    out['targets'] = targets
    out['machine']['load_end'] = _load()
    out['total_s'] = time.perf_counter() - t_start
    steal = out['machine'].get('steal_percent')
    print(f"\ntotal {out['total_s']:.0f} s; load average at end: {out['machine']['load_end']}"
          + (f'; CPU time taken by the host (steal): {steal:.1f} %' if steal is not None else '')
          + ' (other work on the machine inflates the times; the best repetition is shown)')
    if args.markdown:
        print()
        print(markdown(out))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=float) + '\n')
        print(f'numbers written to {args.json}')


def single(out, root, T, N, reps, targets):
    law, step_fn = _planar_law_and_step()
    t_grid = np.arange(N + 1) * STEP
    ref_traj = solve_dde(SP, ALPHA, TAU, STATE, T, t_eval=t_grid).y[0].T
    tight_grid = np.linspace(0.0, T, int(round(T / 0.1)) + 1)
    tight = solve_dde(SP, ALPHA, TAU, STATE, T, steps_per_delay=32, degree=7,
                      t_eval=tight_grid).y[0]
    twin_traj = simulate_sampled(SP, ALPHA, TAU, STATE, T, STEP).y[0].T

    params = graph_params(ALPHA, TAU, STATE, step=STEP, duration=T, record_every=1,
                          out_dir=tempfile.mkdtemp(prefix='graph_', dir=root))
    params['plant']['block'] = 0
    times = {k: [] for k in ('graph_auto', 'graph_block1', 'ring', 'ring_raw', 'twin',
                             'reference')}
    errs, vs_twin = {}, {}
    with GraphSession(params, executor='events') as session:
        for blk in (0, 1):   # warm-up: discovery, first runs of every code path
            _, _, res = graph_run(session, block=blk, duration=min(T, 0.5))
            shutil.rmtree(res.directory, ignore_errors=True)
        graph_run(session, duration=T)  # back to the full length (discarded)
        for rep in range(reps):
            for key, blk in (('graph_auto', 0), ('graph_block1', 1)):
                wall, steps, res = graph_run(session, block=blk)
                assert steps == N, (steps, N)
                times[key].append(wall)
                if rep == 0:
                    _, y = read_graph_states(res)
                    errs[key], vs_twin[key] = _max_err(y, ref_traj), _max_err(y, twin_traj)
                shutil.rmtree(res.directory, ignore_errors=True)
            for key, raw in (('ring', False), ('ring_raw', True)):
                wall, y = ring_run(N, law, step_fn, raw=raw)
                times[key].append(wall)
                if rep == 0:
                    errs[key], vs_twin[key] = _max_err(y, ref_traj), _max_err(y, twin_traj)
            t0 = time.perf_counter()
            tw = simulate_sampled(SP, ALPHA, TAU, STATE, T, STEP)
            times['twin'].append(time.perf_counter() - t0)
            if rep == 0:
                errs['twin'], vs_twin['twin'] = _max_err(tw.y[0].T, ref_traj), 0.0
            t0 = time.perf_counter()
            ref = solve_dde(SP, ALPHA, TAU, STATE, T, t_eval=tight_grid)
            times['reference'].append(time.perf_counter() - t0)
            if rep == 0:
                errs['reference'] = _max_err(ref.y[0], tight)

    best = {k: min(v) for k, v in times.items()}
    rate = {k: N / v for k, v in best.items()}
    ring = best['ring']
    print()
    print(f'1. one trajectory, T = {T:g} ({N} steps), best of {reps} interleaved repetitions')
    head = (f'{"way":<34} {"steps/s":>10} {"us/step":>8} {"s/run":>8} {"vs ring":>8} '
            f'{"err vs ref":>10} {"vs twin":>9}')
    print(head)
    print('-' * len(head))
    rows = [('graph, block automatic', 'graph_auto'), ('graph, block 1', 'graph_block1'),
            ('minimal 3-node ring (block 1)', 'ring'),
            ('the ring on raw CDR bytes', 'ring_raw'), ('sampled twin', 'twin'),
            ('reference engine (default)', 'reference')]
    for label, key in rows:
        tw_col = f'{vs_twin[key]:9.1e}' if key in vs_twin else f'{"-":>9}'
        # The reference engine takes its own steps (h = tau / 8): per-step figures of the
        # sampled ways would mean nothing for it; its time per run is what compares.
        per_step = f'{"-":>10} {"-":>8}' if key == 'reference' else \
            f'{rate[key]:10.0f} {1e6 * best[key] / N:8.2f}'
        print(f'{label:<34} {per_step} {best[key]:8.3f} '
              f'{ring / best[key]:7.2f}x {errs[key]:10.2e} {tw_col}')
    print("(vs ring: the ring's time / this time, > 1 is faster; err vs ref: max |state - "
          'reference| over t = k h;')
    print(' for the reference engine: against a tight solve, every 0.1 s)')

    jit = jitcdde_figures()
    print()
    print('   reference engine vs jitcdde (bench_engine.reference_vs_jitcdde):')
    if jit is None:
        print('   (not available)')
    else:
        for k, v in _flatten(jit).items():
            print(f'   {k:<40} {v:.4g}' if isinstance(v, float) else f'   {k:<40} {v}')
    out['single'] = {'steps': N, 'times_s': times, 'best_s': best, 'steps_per_s': rate,
                     'over_ring': {k: ring / v for k, v in best.items()},
                     'error_vs_reference': errs, 'difference_vs_twin': vs_twin,
                     'reference_vs_jitcdde': jit}

    q = f' (T = {T:g}, --quick)' if T != 20.0 else ''
    targets.append(f"{verdict(rate['graph_auto'] >= GRAPH_MIN_RATE)}  graph block automatic: "
                   f"{rate['graph_auto']:.0f} steps/s >= {GRAPH_MIN_RATE}{q}")
    targets.append(f"{verdict(rate['graph_auto'] >= GRAPH_MIN_OVER_RING * rate['ring'])}  "
                   f"graph block automatic / ring steps/s: {rate['graph_auto'] / rate['ring']:.2f}"
                   f' >= {GRAPH_MIN_OVER_RING:g}')
    targets.append(f"{verdict(best['graph_block1'] <= BLOCK1_MAX_OVER_RING * ring)}  "
                   f"graph block 1 / ring time per step: {best['graph_block1'] / ring:.2f} "
                   f'<= {BLOCK1_MAX_OVER_RING:g}')
    targets.append(f"{verdict(rate['twin'] >= TWIN_MIN_RATE)}  sampled twin: "
                   f"{rate['twin']:.0f} steps/s >= {TWIN_MIN_RATE}")
    targets.extend(jitcdde_targets(jit))


def jitcdde_targets(jit):
    """Return the engine-vs-jitcdde target lines from ``reference_vs_jitcdde()``'s dict."""
    if jit is None:
        return ['(not available)  reference engine vs jitcdde at rtol 1e-10: '
                'bench_engine.reference_vs_jitcdde() is not there']
    if 'error' in jit or 1e-10 not in jit.get('jitcdde', {}):
        return ['(failed)  reference engine vs jitcdde: '
                f"{jit.get('error', jit.get('jitcdde_skipped', 'no rtol 1e-10 run'))}"]
    ten = jit['jitcdde'][1e-10]
    ratio = ten['err'] / jit['engine_err'] if jit['engine_err'] > 0 else float('inf')
    return [f"{verdict(jit['engine_s'] <= REF_MAX_OVER_JIT * ten['s'])}  reference engine / "
            f"jitcdde rtol 1e-10 time (compile excluded): {jit['engine_s'] / ten['s']:.3f} "
            '<= 1/3',
            f'{verdict(ratio >= REF_ERR_FACTOR)}  jitcdde rtol 1e-10 error / reference error: '
            f'{ratio:.3g} >= {REF_ERR_FACTOR:g}']


def ensembles(out, root, batches, reps, targets, quick):
    rng = np.random.default_rng(20240611)
    P_all = rng.uniform(-1.0, 1.0, (max(batches), 3))
    P_all[0] = STATE
    print()
    print('2. ensembles through the graph (block automatic) vs the sampled twin, '
          f'best of {reps} interleaved')
    head = (f'{"batch":>6} {"T":>4} {"graph us/step":>14} {"twin us/step":>13} '
            f'{"graph/twin":>11} {"member-steps/s":>15} {"final |g - t|":>14} '
            f'{"twin rec_every":>14} {"peak RSS MB":>12}')
    print(head)
    print('-' * len(head))
    rss0 = _rss_mb()
    rows = []
    for B in batches:
        T = 5.0 if B <= 100 else (2.0 if B <= 1000 else 1.0)
        if quick:
            T = min(T, 1.0)
        N = int(round(T / STEP))
        P = P_all[:B]
        members = min(B, 16)   # the monitor's record_members
        # The monitor writes `members` members every ENSEMBLE_RECORD_EVERY steps; the twin
        # records all B: space its records so it keeps about as many values.
        twin_every = max(1, min(N, int(round(ENSEMBLE_RECORD_EVERY * B / members))))
        params = graph_params(ALPHA, TAU, P.ravel(), step=STEP, duration=T,
                              record_every=ENSEMBLE_RECORD_EVERY,
                              out_dir=tempfile.mkdtemp(prefix=f'ens{B}_', dir=root))
        params['delay_relay']['max_delay'] = TAU
        params['plant']['block'] = 0
        g_best = t_best = float('inf')
        diff = float('nan')
        with GraphSession(params, executor='events') as session:
            _, _, res = graph_run(session, duration=min(T, 0.2))   # warm-up
            shutil.rmtree(res.directory, ignore_errors=True)
            for rep in range(reps):
                wall, steps, res = graph_run(session, duration=T)
                assert steps == N, (steps, N)
                g_best = min(g_best, wall / N)
                g_final = np.reshape(np.asarray(res.summary['final_state'], float), (-1, 3))
                shutil.rmtree(res.directory, ignore_errors=True)
                t0 = time.perf_counter()
                tw = simulate_sampled(SP, ALPHA, TAU, P, T, STEP, record_every=twin_every)
                t_best = min(t_best, (time.perf_counter() - t0) / tw.n_steps)
                if rep == 0:
                    diff = _max_err(g_final, tw.final_state)
                del tw
        rss = _rss_mb()
        row = {'batch': B, 'T': T, 'steps': N, 'graph_s_per_step': g_best,
               'twin_s_per_step': t_best, 'graph_over_twin': g_best / t_best,
               'member_steps_per_s': B / g_best, 'final_state_difference': diff,
               'twin_record_every': twin_every, 'peak_rss_mb': rss}
        rows.append(row)
        print(f'{B:>6} {T:>4g} {1e6 * g_best:14.1f} {1e6 * t_best:13.1f} '
              f'{g_best / t_best:11.2f} {B / g_best:15.3g} {diff:14.1e} {twin_every:>14} '
              f'{rss:12.0f}')
    growth = _rss_mb() - rss0
    print(f'peak RSS of the process: {rss0:.0f} MB before the table, {_rss_mb():.0f} MB after '
          f'(growth {growth:.0f} MB)')
    out['ensembles'] = {'rows': rows, 'rss_before_mb': rss0, 'rss_after_mb': _rss_mb(),
                        'rss_growth_mb': growth, 'monitor_record_every': ENSEMBLE_RECORD_EVERY}
    big = [r for r in rows if r['batch'] == 10000]
    if big:
        r = big[0]
        targets.append(f"{verdict(r['graph_over_twin'] <= ENSEMBLE_MAX_OVER_TWIN)}  ensemble of "
                       f"10,000 through the graph / twin per step: {r['graph_over_twin']:.2f} "
                       f'<= {ENSEMBLE_MAX_OVER_TWIN:g}')
    else:
        targets.append('(not measured)  ensemble of 10,000 / twin per step: run without --quick')


def markdown(out):
    """Return the README's tables, from the numbers of this run."""
    s, m = out['single'], out['machine']
    lines = [f"Measured by `python benchmarks/bench_speed.py` ({m['platform']}, {m['cpus']} CPUs, "
             f"python {m['python']}, rclpy {m['rclpy']}; best of {out['settings']['repeats']} "
             f"interleaved repetitions; one planar trajectory, T = {out['settings']['T']:g}, "
             'h = 1e-3, tau = 0.1, alpha = 1):', '',
             '| way | steps/s | us/step | s/run | vs ring (time) | max error vs reference |',
             '|---|---:|---:|---:|---:|---:|']
    labels = {'graph_auto': 'graph, block automatic', 'graph_block1': 'graph, block 1',
              'ring': 'minimal 3-node rclpy ring', 'ring_raw': 'the ring on raw CDR bytes',
              'twin': 'sampled twin',
              'reference': 'reference engine (default accuracy)'}
    for key, label in labels.items():
        per_step = '- | -' if key == 'reference' else \
            f"{s['steps_per_s'][key]:,.0f} | {1e6 * s['best_s'][key] / s['steps']:.2f}"
        lines.append(f"| {label} | {per_step} | {s['best_s'][key]:.3f} | "
                     f"{s['over_ring'][key]:.2f}x | {s['error_vs_reference'][key]:.1e} |")
    lines += ['', '| batch | graph us/step | twin us/step | graph / twin | member-steps/s |',
              '|---:|---:|---:|---:|---:|']
    for r in out['ensembles']['rows']:
        lines.append(f"| {r['batch']:,} | {1e6 * r['graph_s_per_step']:.1f} | "
                     f"{1e6 * r['twin_s_per_step']:.1f} | {r['graph_over_twin']:.2f} | "
                     f"{r['member_steps_per_s']:.3g} |")
    lines += ['', 'Targets:', ''] + [f'- {t}' for t in out['targets']]
    return '\n'.join(lines)


if __name__ == '__main__':
    main()
