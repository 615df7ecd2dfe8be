"""
Throughput of the node graph in sim mode against the cost of a bare ROS round trip.

Run:  python benchmarks/bench_graph.py            (about 4 minutes)
      python benchmarks/bench_graph.py --quick    (shorter runs, batches up to 100)

All numbers are measured in this run, in this process:

1. per executor ('events', 'single'): lockstep steps per second of the whole
   graph in one process (``runner.run_graph``: planar, alpha = 1, tau = 0.1,
   h = 1e-3, a 5 s run = 5000 steps, monitor record_every = 100, relay
   max_delay = tau: it keeps the same history as the twin), beside the
   median one-way latency of a publish/subscribe ping-pong between two nodes
   on the same kind of executor (sensor_msgs/JointState of 3 doubles, the
   graph's data QoS).  A graph step is three sequential hops (state -> relay,
   delayed state -> controller, control -> plant) plus the side traffic the
   plant and the monitor add (applied control, /clock), so "step / 3 hops" is
   what a step costs beyond its three bare hops.
2. per batch size (1, 10, 100, 1000, 10000 members, the initial state repeated), the
   graph's cost per step ('events' executor) beside the core sampled-data
   twin's for the same batch (``simulate_sampled``, record_every = 100), their
   ratio, and the cost of the graph's messages alone: four nodes passing the
   same messages per step (state to relay and monitor, delayed state, control,
   and every 50 steps the applied records of 16 members) and doing nothing else.  For a large batch
   the messages-only cost plus the law and the integration (which the twin
   also pays) is the least any graph of this shape can cost in rclpy.

Graph runs, twin runs and round trips are repeated and the best repetition is
reported (the graph is deterministic; what varies is the machine); in table 2
the three are interleaved, so a slow spell of the machine (a VM's host taking
CPU time, printed as 'steal') hits them alike.
"""
import argparse
import contextlib
import os
from pathlib import Path
import platform
import shutil
import sys
import tempfile
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')
os.environ.setdefault('MKL_NUM_THREADS', '1')
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from delaystab_ros.core.sampled import simulate_sampled  # noqa: E402
from delaystab_ros.core.systems import planar  # noqa: E402
from delaystab_ros.graph.params import graph_params  # noqa: E402
from delaystab_ros.graph.runner import make_executor, reserve_domain_id, run_graph  # noqa: E402
from delaystab_ros.ros import topics  # noqa: E402
from delaystab_ros.ros.conversions import vectors_to_msg  # noqa: E402
import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
import rclpy.logging  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.task import Future  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

ALPHA, TAU, STEP = 1.0, 0.1, 1e-3
STATE = [1.0, 0.0, 0.3]
RECORD_EVERY = 100
APPLIED_EVERY = 50   # the plant's default applied_every


# -- the graph ------------------------------------------------------------------------
def graph_rate(executor, batch, duration, out_root):
    """Run one sim-mode run through run_graph: (steps per second, steps, wall s)."""
    out = tempfile.mkdtemp(prefix=f'{executor}_{batch}_', dir=out_root)
    params = graph_params(ALPHA, TAU, np.tile(STATE, batch), step=STEP, duration=duration,
                          out_dir=out, record_every=RECORD_EVERY)
    # The relay keeps max_delay of samples (1 s by default, so the delay can be raised
    # mid-run); the twin keeps tau of them. Same history, same memory traffic.
    params['delay_relay']['max_delay'] = TAU
    result = run_graph(params, executor=executor, timeout=600.0)
    status = result.summary['status']
    if status != 'completed':
        raise RuntimeError(f'graph run ({executor}, batch {batch}) ended {status!r}')
    if result.summary['states_received'] != result.steps + 1:
        raise RuntimeError(f'graph run ({executor}, batch {batch}) recorded '
                           f"{result.summary['states_received']} states, not {result.steps + 1}")
    shutil.rmtree(out, ignore_errors=True)
    return result.steps / result.wall_time, result.steps, result.wall_time


def best_graph_rate(executor, batch, duration, out_root, repeats):
    runs = [graph_rate(executor, batch, duration, out_root) for _ in range(repeats)]
    return max(runs, key=lambda r: r[0])


# -- a bare round trip ------------------------------------------------------------------
class Pinger(Node):
    """Publishes a 3-double JointState on /bench/ping and the next one when /bench/pong answers."""

    def __init__(self, context, n, warmup):
        super().__init__('bench_ping', context=context)
        self.pub = self.create_publisher(JointState, '/bench/ping', topics.DATA_QOS)
        self.sub = self.create_subscription(JointState, '/bench/pong', self._on_pong,
                                            topics.DATA_QOS)
        self.n, self.warmup = n, warmup
        self.rtt_ns = []
        self.count = 0
        self.sent = 0
        self.done = Future()
        self.msg = JointState()
        self.msg.name = ['x', 'y', 'z']
        self.msg.position = [1.0, 0.0, 0.3]

    def ping(self):
        self.sent = time.perf_counter_ns()
        self.pub.publish(self.msg)

    def _on_pong(self, msg):
        now = time.perf_counter_ns()
        if self.count >= self.warmup:
            self.rtt_ns.append(now - self.sent)
        self.count += 1
        if self.count >= self.n + self.warmup:
            self.done.set_result(True)
            return
        self.ping()


class Ponger(Node):
    def __init__(self, context):
        super().__init__('bench_pong', context=context)
        self.pub = self.create_publisher(JointState, '/bench/pong', topics.DATA_QOS)
        self.sub = self.create_subscription(JointState, '/bench/ping', self.pub.publish,
                                            topics.DATA_QOS)


def spin_nodes(executor, make_nodes, matched, start, done, timeout, what):
    """
    Time the nodes of ``make_nodes(context)`` from ``start()`` to the first one's ``done``.

    Build them in a fresh context (own domain id) on one executor, spin until
    ``matched()`` (at most 10 s), call ``start()``, spin until the future ``done`` of
    the first node completes; (first node, seconds from start to done).
    """
    with contextlib.ExitStack() as stack:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=reserve_domain_id(stack))
        nodes, ex = [], None
        try:
            nodes = make_nodes(ctx)
            ex = make_executor(executor, ctx)
            for node in nodes:
                ex.add_node(node)
            deadline = time.monotonic() + 10.0
            while not matched(nodes):
                ex.spin_once(timeout_sec=0.01)
                if time.monotonic() > deadline:
                    raise RuntimeError(f'{what}: endpoints did not match within 10 s')
            t0 = time.perf_counter()
            start(nodes)
            ex.spin_until_future_complete(done(nodes), timeout_sec=timeout)
            wall = time.perf_counter() - t0
            if not done(nodes).done():
                raise RuntimeError(f'{what} ({executor}) did not finish within {timeout} s')
            return nodes[0], wall
        finally:
            if ex is not None:
                ex.shutdown()
            for node in nodes:
                node.destroy_node()
            rclpy.shutdown(context=ctx)


def round_trip(executor, n, warmup=200, timeout=120.0):
    """Round-trip times [s] of n ping-pongs between two nodes of one context and executor."""
    ping, _ = spin_nodes(
        executor, lambda ctx: [Pinger(ctx, n, warmup), Ponger(ctx)],
        matched=lambda nodes: all(node.pub.get_subscription_count() for node in nodes),
        start=lambda nodes: nodes[0].ping(), done=lambda nodes: nodes[0].done,
        timeout=timeout, what='round trip')
    return np.array(ping.rtt_ns) / 1e9


def best_round_trip(executor, n, repeats):
    """Median round trip [s] of the best of ``repeats`` series."""
    return min(float(np.median(round_trip(executor, n))) for _ in range(repeats))


# -- the same messages with no work: the floor a graph of this shape cannot go below -------
class _NullPlant(Node):
    """Sends the batch state, and the next one when a control for it comes back."""

    def __init__(self, context, batch, steps, applied_members):
        super().__init__('null_plant', context=context)
        self.state_pub = self.create_publisher(JointState, '/null/state', topics.DATA_QOS)
        self.applied_pub = self.create_publisher(JointState, '/null/applied', topics.DATA_QOS)
        self.create_subscription(JointState, '/null/control', self._on_control, topics.DATA_QOS)
        self.state = np.tile(STATE, batch)
        self.applied = np.zeros(2 * min(batch, applied_members))
        self.steps, self.k = steps, 0
        self.done = Future()

    def send(self):
        self.state_pub.publish(vectors_to_msg(self.state, ['x', 'y', 'z'], self.k, 1,
                                              step=self.k))

    def _on_control(self, msg):
        if self.k % APPLIED_EVERY == 0:  # the plant sends its records 50 at a time
            self.applied_pub.publish(vectors_to_msg(
                np.tile(self.applied, APPLIED_EVERY), ['u', 'v'], self.k, 1, field='effort',
                extra_position=np.zeros(3 * APPLIED_EVERY), step=self.k))
        self.k += 1
        if self.k >= self.steps:
            self.done.set_result(True)
            return
        self.send()


class _NullRelay(Node):
    def __init__(self, context):
        super().__init__('null_relay', context=context)
        self.pub = self.create_publisher(JointState, '/null/delayed', topics.DATA_QOS)
        self.create_subscription(JointState, '/null/state', self.pub.publish, topics.DATA_QOS)


class _NullController(Node):
    def __init__(self, context, batch):
        super().__init__('null_controller', context=context)
        self.pub = self.create_publisher(JointState, '/null/control', topics.DATA_QOS)
        self.create_subscription(JointState, '/null/delayed', self._on_state, topics.DATA_QOS)
        self.u = np.zeros(2 * batch)

    def _on_state(self, msg):
        self.pub.publish(vectors_to_msg(self.u, ['u', 'v'], 0, 1, field='effort'))


class _NullMonitor(Node):
    def __init__(self, context):
        super().__init__('null_monitor', context=context)
        for topic in ('/null/state', '/null/applied'):
            self.create_subscription(JointState, topic, lambda msg: None, topics.DATA_QOS)


def messages_only_rate(batch, steps, applied_members=16, timeout=300.0):
    """
    Measure the steps per second of four nodes that only pass the graph's messages.

    Per step they pass the messages of one graph step (state to relay and monitor,
    delayed state, control, applied records; the same sizes) and do nothing else.
    """
    def matched(nodes):
        plant = nodes[0]
        return (plant.state_pub.get_subscription_count() == 2 and
                plant.applied_pub.get_subscription_count() and
                plant.get_publishers_info_by_topic('/null/control'))
    _, wall = spin_nodes(
        'events', lambda ctx: [_NullPlant(ctx, batch, steps, applied_members), _NullRelay(ctx),
                               _NullController(ctx, batch), _NullMonitor(ctx)],
        matched=matched, start=lambda nodes: nodes[0].send(),
        done=lambda nodes: nodes[0].done, timeout=timeout, what='null graph')
    return steps / wall


# -- the twin -----------------------------------------------------------------------------
def twin_rate(batch, duration):
    t0 = time.perf_counter()
    res = simulate_sampled(planar(), ALPHA, TAU, np.tile(STATE, (batch, 1)), duration, STEP,
                           record_every=RECORD_EVERY)
    return res.n_steps / (time.perf_counter() - t0)


def cpu_steal():
    """(steal, total) jiffies of all CPUs so far: a VM's host taking the CPUs away."""
    with contextlib.suppress(OSError, ValueError, IndexError):
        with open('/proc/stat') as f:
            values = [int(v) for v in f.readline().split()[1:]]
        return values[7], sum(values)
    return None


# -- tables -------------------------------------------------------------------------------
def fmt_us(seconds):
    return f'{seconds * 1e6:9.1f}'


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='short runs, batches up to 100')
    ap.add_argument('--duration', type=float, default=None, help='graph run length [s] (5)')
    args = ap.parse_args(argv)
    duration = args.duration or (1.0 if args.quick else 5.0)
    batches = (1, 100) if args.quick else (1, 10, 100, 1000, 10000)
    repeats = 1 if args.quick else 3
    pings = 2000 if args.quick else 10000

    # The nodes' INFO lines ("recording run 1 to ...") would break up the tables.
    for name in ('plant', 'controller', 'delay_relay', 'monitor'):
        rclpy.logging.set_logger_level(name, rclpy.logging.LoggingSeverity.WARN)
    t_start = time.perf_counter()
    out_root = tempfile.mkdtemp(prefix='bench_graph_')
    print(f'delaystab_ros graph benchmark: planar, alpha = {ALPHA}, tau = {TAU}, h = {STEP}, '
          f'{duration:g} s runs ({int(round(duration / STEP))} steps), '
          f'monitor record_every = {RECORD_EVERY}')
    print(f'python {platform.python_version()}, rclpy {_rclpy_version()}, '
          f'rmw {os.environ.get("RMW_IMPLEMENTATION", "default")}, {os.cpu_count()} CPUs; '
          f'best of {repeats} runs ({min(repeats, 2)} for single); '
          f'round trips: median of {pings}')
    print(f'load average at start: {_load()}')
    try:
        graph_rate('events', 1, 1.0, out_root)   # warm-up (imports, first discovery), discarded
        print()
        print('1. graph step vs bare round trip (batch 1, one process, one executor)')
        head = (f'{"executor":<9} {"steps/s":>9} {"step [us]":>10} {"RTT [us]":>9} '
                f'{"1-way [us]":>10} {"step/RTT":>9} {"step/3 hops":>11}')
        print(head)
        print('-' * len(head))
        for executor in ('events', 'single'):
            # 'single' is 4-5x slower per step: two repetitions keep the run short.
            reps = repeats if executor == 'events' else min(repeats, 2)
            rate, _, _ = best_graph_rate(executor, 1, duration, out_root, reps)
            rtt = best_round_trip(executor, pings, reps)
            step = 1.0 / rate
            one_way = rtt / 2
            print(f'{executor:<9} {rate:9.0f} {fmt_us(step):>10} {fmt_us(rtt):>9} '
                  f'{fmt_us(one_way):>10} {step / rtt:9.2f} {step / (3 * one_way):11.2f}')

        print()
        print("2. graph ('events') vs core sampled twin, against batch size; 'messages only' is")
        print('   the same messages per step passed by four nodes doing nothing else')
        head = (f'{"batch":>6} {"graph [us]":>11} {"twin [us]":>10} {"graph/twin":>11} '
                f'{"messages only [us]":>19} {"graph member-steps/s":>21}')
        print(head)
        print('-' * len(head))
        steal0 = cpu_steal()
        for batch in batches:
            # Interleaved, so a slow spell of the machine hits all three alike.
            g_rate = t_rate = m_rate = 0.0
            for _ in range(repeats):
                g_rate = max(g_rate, graph_rate('events', batch, duration, out_root)[0])
                t_rate = max(t_rate, twin_rate(batch, duration))
                m_rate = max(m_rate, messages_only_rate(batch, int(round(duration / STEP))))
            print(f'{batch:>6} {fmt_us(1 / g_rate):>11} {fmt_us(1 / t_rate):>10} '
                  f'{t_rate / g_rate:11.2f} {fmt_us(1 / m_rate):>19} {g_rate * batch:21.3g}')
        steal1 = cpu_steal()
        if steal0 and steal1 and steal1[1] > steal0[1]:
            print(f'CPU time taken by the host (steal) during table 2: '
                  f'{100 * (steal1[0] - steal0[0]) / (steal1[1] - steal0[1]):.1f} %')
    finally:
        shutil.rmtree(out_root, ignore_errors=True)
    print()
    print(f'total {time.perf_counter() - t_start:.0f} s; load average at end: {_load()} '
          '(other work on the machine inflates the times; the best repetition is shown)')


def _load():
    with contextlib.suppress(OSError):
        return ' '.join(f'{v:.2f}' for v in os.getloadavg())
    return '?'


def _rclpy_version():
    try:
        from importlib.metadata import version
        for dist in ('ros-jazzy-rclpy', 'rclpy'):
            with contextlib.suppress(Exception):
                return version(dist)
    except ImportError:
        pass
    return '?'


if __name__ == '__main__':
    main()
