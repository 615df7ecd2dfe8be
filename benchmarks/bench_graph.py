"""Throughput of the node graph in sim mode against the cost of a bare ROS round trip.

Run:  python benchmarks/bench_graph.py            (about 1-2 minutes)
      python benchmarks/bench_graph.py --quick    (shorter runs, batches up to 100)

All numbers are measured in this run, in this process:

1. per executor ('events', 'single'): lockstep steps per second of the whole
   graph in one process (``runner.run_graph``: planar, alpha = 1, tau = 0.1,
   h = 1e-3, a 5 s run = 5000 steps, monitor record_every = 100), beside the
   median one-way latency of a publish/subscribe ping-pong between two nodes
   on the same kind of executor (sensor_msgs/JointState of 3 doubles, the
   graph's data QoS).  A graph step is three sequential hops (state -> relay,
   delayed state -> controller, control -> plant) plus the side traffic the
   plant and the monitor add (applied control, /clock), so "step / 3 hops" is
   what a step costs beyond its three bare hops.
2. per batch size (1, 100, 10000 members, the initial state repeated), the
   graph's steps per second ('events' executor) beside the core sampled-data
   twin's (``simulate_sampled``, same run, record_every = 100), and their ratio.

Graph runs and round trips are repeated and the best repetition is reported
(the graph is deterministic; what varies is the machine).
"""
import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')
os.environ.setdefault('MKL_NUM_THREADS', '1')
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import argparse  # noqa: E402
import contextlib  # noqa: E402
import platform  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rclpy  # noqa: E402
import rclpy.logging  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.task import Future  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from delaystab_ros.core.sampled import simulate_sampled  # noqa: E402
from delaystab_ros.core.systems import planar  # noqa: E402
from delaystab_ros.graph_experiments import graph_params  # noqa: E402
from delaystab_ros.ros import topics  # noqa: E402
from delaystab_ros.runner import make_executor, reserve_domain_id, run_graph  # noqa: E402

ALPHA, TAU, STEP = 1.0, 0.1, 1e-3
STATE = [1.0, 0.0, 0.3]
RECORD_EVERY = 100


# -- the graph ------------------------------------------------------------------------
def graph_rate(executor, batch, duration, out_root):
    """(steps per second, steps, wall s) of one sim-mode run through run_graph."""
    out = tempfile.mkdtemp(prefix=f'{executor}_{batch}_', dir=out_root)
    params = graph_params(ALPHA, TAU, np.tile(STATE, batch), step=STEP, duration=duration,
                          out_dir=out, record_every=RECORD_EVERY)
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


def round_trip(executor, n, warmup=200, timeout=120.0):
    """Round-trip times [s] of n ping-pongs between two nodes of one context and executor."""
    with contextlib.ExitStack() as stack:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=reserve_domain_id(stack))
        ping = pong = ex = None
        try:
            ping, pong = Pinger(ctx, n, warmup), Ponger(ctx)
            ex = make_executor(executor, ctx)
            ex.add_node(ping)
            ex.add_node(pong)
            deadline = time.monotonic() + 10.0
            while not (ping.pub.get_subscription_count() and pong.pub.get_subscription_count()):
                ex.spin_once(timeout_sec=0.01)
                if time.monotonic() > deadline:
                    raise RuntimeError('ping/pong endpoints did not match within 10 s')
            ping.ping()
            ex.spin_until_future_complete(ping.done, timeout_sec=timeout)
            if not ping.done.done():
                raise RuntimeError(f'round trip ({executor}) did not finish: '
                                   f'{ping.count} of {n + warmup}')
            return np.array(ping.rtt_ns) / 1e9
        finally:
            if ex is not None:
                ex.shutdown()
            for node in (ping, pong):
                if node is not None:
                    node.destroy_node()
            rclpy.shutdown(context=ctx)


def best_round_trip(executor, n, repeats):
    """Median round trip [s] of the best of ``repeats`` series."""
    return min(float(np.median(round_trip(executor, n))) for _ in range(repeats))


# -- the twin -----------------------------------------------------------------------------
def twin_rate(batch, duration, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = simulate_sampled(planar(), ALPHA, TAU, np.tile(STATE, (batch, 1)), duration, STEP,
                               record_every=RECORD_EVERY)
        best = min(best, time.perf_counter() - t0)
    return res.n_steps / best


# -- tables -------------------------------------------------------------------------------
def fmt_us(seconds):
    return f'{seconds * 1e6:9.1f}'


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='short runs, batches up to 100')
    ap.add_argument('--duration', type=float, default=None, help='graph run length [s] (5)')
    args = ap.parse_args(argv)
    duration = args.duration or (1.0 if args.quick else 5.0)
    batches = (1, 100) if args.quick else (1, 100, 10000)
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
          f'best of {repeats} runs ({min(repeats, 2)} for single, 1 for batch 10000); '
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
        print("2. graph ('events') vs core sampled twin, against batch size")
        head = (f'{"batch":>6} {"graph steps/s":>14} {"twin steps/s":>13} {"twin/graph":>11} '
                f'{"graph member-steps/s":>21}')
        print(head)
        print('-' * len(head))
        for batch in batches:
            g_rate, _, _ = best_graph_rate('events', batch, duration, out_root,
                                           1 if batch >= 10000 else repeats)
            t_rate = twin_rate(batch, duration, repeats)
            print(f'{batch:>6} {g_rate:14.0f} {t_rate:13.0f} {t_rate / g_rate:11.1f} '
                  f'{g_rate * batch:21.3g}')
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
