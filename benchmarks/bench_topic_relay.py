"""
What the any-topic relay costs per message beside the typed delay_relay.

Run:  .venv/bin/python benchmarks/bench_topic_relay.py [--messages N] [--json]
(about 30 s with the default N = 3000)

What it measures
----------------
Both relays run as OS processes on one reserved DDS domain (discovery on
this host), in wall mode, fed and read by this script:

* ``delay_relay`` (typed: it deserializes the JointState, checks its run
  tag and values against the run's start event, which this script
  publishes as a plant would, and publishes a retagged message) on
  /delaystab/state -> /delaystab/delayed_state;
* ``topic_relay`` (raw: serialized bytes in, the same bytes out) on
  /bench/state -> /bench/delayed_state, type found on the graph.

Ping, delay 0: one state message (sensor_msgs/JointState, the loop's
3-value state) to one relay, wait for it to come out, then the other relay,
alternating, N times each, so that both see the same machine.  Per relay:
the hop latency (send to receive on this process's steady clock: two DDS
hops and the relay's work; median and p99) and its CPU per message (utime +
stime of its process from /proc over the loop, divided by N: everything the
process did meanwhile, its timers too: delay_relay polls its release queue
every 0.5 ms, topic_relay arms a one-shot timer only while it holds
something).  The ratios topic_relay / delay_relay are of this one run.
For scale, a direct hop (this script to itself over DDS) is timed in the
same loop.

Hold, delay 20 ms: a 200 Hz stream for 2 s through each relay in turn; the
carried delay minus tau (median, p99, max), i.e. how late the release is.

Payload: topic_relay alone, pinged with a 640x480 rgb8 sensor_msgs/Image
(921,600 bytes of data): the cost of carrying bytes it never looks at.
"""
import argparse
import contextlib
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

from bench_wall_load import cpu_seconds
from delaystab_ros.graph.runner import reserved_domain_id
from delaystab_ros.ros import topics
from delaystab_ros.ros.conversions import new_key, RunKey, vectors_to_msg
from delaystab_ros.ros.events import event_msg
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String

BIN = Path(sys.executable).parent
NS = 1_000_000_000
NAMES = ['x', 'y', 'z']
HOLD_DELAY = 0.02
HOLD_RATE_HZ = 200.0
HOLD_SECONDS = 2.0
START_TIMEOUT = 30.0
STOP_TIMEOUT = 10.0


def relay_command(name, module):
    exe = BIN / name
    return [str(exe)] if exe.is_file() else [sys.executable, '-m', module]


RELAYS = {
    'delay_relay': (relay_command('delay_relay', 'delaystab_ros.nodes.delay_relay'),
                    ['-p', 'mode:=wall', '-p', 'delay:=0.0', '-p', 'history:=constant'],
                    topics.STATE, topics.DELAYED_STATE),
    'topic_relay': (relay_command('topic_relay', 'delaystab_ros.nodes.topic_relay'),
                    ['-p', 'mode:=wall', '-p', 'delay:=0.0', '-p', 'input_topic:=/bench/state',
                     '-p', 'output_topic:=/bench/delayed_state'],
                    '/bench/state', '/bench/delayed_state'),
}


class Bench(Node):
    """Feeds both relays, reads them back, and plays the plant's part for delay_relay."""

    def __init__(self, context):
        super().__init__('bench', context=context)
        self.key = RunKey(1, new_key())
        self.events = self.create_publisher(String, topics.RUN_EVENT, topics.EVENT_QOS)
        self.pubs, self.subs, self.got = {}, {}, {}
        for name, (_, _, src, dst) in RELAYS.items():
            self.pubs[name] = self.create_publisher(JointState, src, topics.DATA_QOS)
            self.got[name] = []
            self.subs[name] = self.create_subscription(
                JointState, dst, lambda m, n=name: self.got[n].append(
                    (time.monotonic_ns(), m.position[0], m.header.stamp)), topics.DATA_QOS)
        self.pubs['direct'] = self.create_publisher(JointState, '/bench/direct', topics.DATA_QOS)
        self.got['direct'] = []
        self.subs['direct'] = self.create_subscription(
            JointState, '/bench/direct',
            lambda m: self.got['direct'].append((time.monotonic_ns(), m.position[0], None)),
            topics.DATA_QOS)
        self.got['image'] = []
        self.image_pub = self.create_publisher(Image, '/bench/image', topics.DATA_QOS)
        self.image_sub = self.create_subscription(
            Image, '/bench/image_delayed',
            lambda m: self.got['image'].append((time.monotonic_ns(), m.header.frame_id, None)),
            topics.DATA_QOS)
        self.ex = SingleThreadedExecutor(context=context)
        self.ex.add_node(self)
        self.step = 0

    def start_run(self, steps):
        """Say the run's start as the plant would: delay_relay relays only a run it knows."""
        self.events.publish(event_msg(
            event='start', run=self.key, node='plant', system='planar', n=2, dim=3, batch=1,
            step=1e-3, step_ns=1_000_000, duration=steps * 1e-3, steps=steps, mode='wall',
            clock='system', applied_members=1, block=1, block_bytes=topics.BLOCK_BYTES_DEFAULT,
            names=NAMES, initial_state=[1.0, 0.0, 0.3], t0_ns=self.now_ns()))

    def now_ns(self):
        return self.get_clock().now().nanoseconds

    def state(self, value):
        self.step += 1
        return vectors_to_msg(np.array([[float(value), 0.0, 0.0]]), NAMES, self.now_ns(),
                              self.key, step=self.step)

    def spin_until(self, cond, seconds, what, procs=()):
        deadline = time.monotonic() + seconds
        while not cond():
            dead = [n for n, p in procs if p.poll() is not None]
            if dead or time.monotonic() > deadline:
                raise RuntimeError(f'{dead} exited while waiting for {what}' if dead
                                   else f'no {what} within {seconds} s')
            self.ex.spin_once(timeout_sec=0.01)

    def ping(self, name, value):
        """Send ``value`` to ``name`` and wait for it; the hop time in ns."""
        got = self.got[name]
        count = len(got)
        sent = time.monotonic_ns()
        self.pubs[name].publish(self.state(value))
        while len(got) == count:
            self.ex.spin_once(timeout_sec=1.0)
            if time.monotonic_ns() - sent > 5 * NS:
                raise RuntimeError(f'{name} did not answer ping {value} within 5 s')
        assert got[-1][1] == value, (name, got[-1][1], value)
        return got[-1][0] - sent


def quantiles(ns):
    a = np.asarray(ns, dtype=float) / 1e3
    return {'median_us': float(np.median(a)), 'p99_us': float(np.percentile(a, 99)),
            'max_us': float(a.max())}


def ping_phase(bench, procs, n):
    names = list(RELAYS) + ['direct']
    for k in range(200):   # warm-up: discovery settled, caches warm, nothing measured
        for name in names:
            bench.ping(name, float(k))
    hops = {name: [] for name in names}
    cpu0 = {name: cpu_seconds(p.pid) for name, p in procs}
    t0 = time.monotonic()
    for k in range(n):
        for name in names:
            hops[name].append(bench.ping(name, float(k)))
    wall = time.monotonic() - t0
    cpu1 = {name: cpu_seconds(p.pid) for name, p in procs}
    out = {}
    for name in names:
        out[name] = quantiles(hops[name])
        if name in cpu0:
            out[name]['cpu_us_per_message'] = 1e6 * (cpu1[name] - cpu0[name]) / n
            out[name]['cpu_percent'] = 100 * (cpu1[name] - cpu0[name]) / wall
    return out


def idle_phase(bench, procs, seconds=3.0):
    """CPU of each relay process with nothing to relay, % of a core (its timers alone)."""
    cpu0, t0 = {name: cpu_seconds(p.pid) for name, p in procs}, time.monotonic()
    end = t0 + seconds
    while (left := end - time.monotonic()) > 0:
        bench.ex.spin_once(timeout_sec=min(left, 0.1))
    wall = time.monotonic() - t0
    return {name: 100 * (cpu_seconds(p.pid) - cpu0[name]) / wall for name, p in procs}


def set_delay(bench, name, value):
    client = AsyncParameterClient(bench, name)
    if not client.wait_for_services(timeout_sec=START_TIMEOUT):
        raise RuntimeError(f'{name} has no parameter services')
    future = client.set_parameters([Parameter('delay', value=value)])
    bench.spin_until(future.done, 10, f'{name} to take delay {value}')
    result = future.result().results[0]
    if not result.successful:
        raise RuntimeError(f'{name} refused delay {value}: {result.reason}')


def hold_phase(bench, procs):
    out = {}
    for name in RELAYS:
        set_delay(bench, name, HOLD_DELAY)
        got = bench.got[name]
        first = len(got)
        n = int(HOLD_SECONDS * HOLD_RATE_HZ)
        sent = {}
        start = time.monotonic()
        for k in range(n):
            sent[float(k)] = time.monotonic_ns()
            bench.pubs[name].publish(bench.state(float(k)))
            end = start + (k + 1) / HOLD_RATE_HZ
            while (left := end - time.monotonic()) > 0:
                bench.ex.spin_once(timeout_sec=min(left, 0.002))
        bench.spin_until(lambda: len(got) >= first + n, 10, f'{name}: the hold stream', procs)
        late = [t - sent[v] - int(HOLD_DELAY * NS) for t, v, _ in got[first:first + n]]
        out[name] = quantiles(late)
        out[name]['min_us'] = float(min(late)) / 1e3
        set_delay(bench, name, 0.0)
    return out


def image_phase(bench, proc, n):
    msg = Image(height=480, width=640, encoding='rgb8', step=640 * 3)
    msg.data = np.random.default_rng(1).integers(0, 256, 480 * 640 * 3, dtype=np.uint8).tobytes()
    for k in range(20):
        msg.header.frame_id = str(k)
        count = len(bench.got['image'])
        bench.image_pub.publish(msg)
        bench.spin_until(lambda: len(bench.got['image']) > count, 10, 'the image warm-up')
    hops = []
    cpu0 = cpu_seconds(proc.pid)
    for k in range(n):
        msg.header.frame_id = str(k)
        count = len(bench.got['image'])
        sent = time.monotonic_ns()
        bench.image_pub.publish(msg)
        bench.spin_until(lambda: len(bench.got['image']) > count, 10, 'an image')
        hops.append(bench.got['image'][-1][0] - sent)
    out = quantiles(hops)
    out['cpu_us_per_message'] = 1e6 * (cpu_seconds(proc.pid) - cpu0) / n
    return out


def start(tmp, env, label, cmd):
    log = open(tmp / f'{label}.log', 'w')
    proc = subprocess.Popen(cmd, cwd=tmp, env=env, stdin=subprocess.DEVNULL, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    log.close()
    return proc


def stop(procs):
    for _, p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGINT)
    for _, p in procs:
        try:
            p.wait(timeout=STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def measure(n):
    tmp = Path(tempfile.mkdtemp(prefix='bench_topic_relay_'))
    (tmp / 'ros_log').mkdir()
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        env = {k: v for k, v in os.environ.items()
               if k not in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS')}
        env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                   ROS_LOG_DIR=str(tmp / 'ros_log'), PYTHONUNBUFFERED='1')
        procs = [(name, start(tmp, env, name, cmd + ['--ros-args', *args]))
                 for name, (cmd, args, _, _) in RELAYS.items()]
        image_cmd = RELAYS['topic_relay'][0] + [
            '--ros-args', '-r', '__node:=image_relay', '-p', 'mode:=wall', '-p', 'delay:=0.0',
            '-p', 'input_topic:=/bench/image', '-p', 'output_topic:=/bench/image_delayed']
        image_proc = start(tmp, env, 'image_relay', image_cmd)
        stack.callback(stop, procs + [('image_relay', image_proc)])
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain)
        stack.callback(rclpy.shutdown, context=ctx)
        bench = Bench(ctx)
        stack.callback(bench.destroy_node)
        watched = procs + [('image_relay', image_proc)]
        bench.spin_until(lambda: all(bench.pubs[n].get_subscription_count() and
                                     bench.subs[n].get_publisher_count() for n in RELAYS) and
                         bench.image_pub.get_subscription_count() and
                         bench.image_sub.get_publisher_count(), START_TIMEOUT,
                         'every relay matched', watched)
        bench.start_run(steps=10 * n + 10_000)
        return {'messages': n, 'cores': os.cpu_count(), 'idle_cpu_percent': idle_phase(
                    bench, procs), 'ping': ping_phase(bench, procs, n),
                'hold': hold_phase(bench, procs),
                'image_640x480': image_phase(bench, image_proc, max(n // 10, 50))}


def report(r):
    ping, hold = r['ping'], r['hold']
    typed, raw = ping['delay_relay'], ping['topic_relay']
    lines = [f"ping, delay 0, {r['messages']} messages each, alternating, {r['cores']} cores:"]
    for name in ('delay_relay', 'topic_relay', 'direct'):
        p = ping[name]
        cpu = (f", CPU {p['cpu_us_per_message']:.0f} us/message ({p['cpu_percent']:.0f} % of a "
               'core)' if 'cpu_us_per_message' in p else ' (no relay: one DDS hop)')
        lines.append(f"  {name:12s} hop median {p['median_us']:.0f} us, p99 {p['p99_us']:.0f} us"
                     f'{cpu}')
    idle = r['idle_cpu_percent']
    lines.append('  idle (nothing to relay): ' + ', '.join(
        f'{name} {idle[name]:.1f} % of a core' for name in RELAYS))
    # Net of idle: what the process would have spent over the loop's time anyway.
    net = {name: ping[name]['cpu_us_per_message'] * (1 - idle[name] / ping[name]['cpu_percent'])
           if ping[name]['cpu_percent'] > 0 else 0.0 for name in RELAYS}
    lines.append('  CPU per message net of idle: ' + ', '.join(
        f'{name} {net[name]:.0f} us' for name in RELAYS))
    lines.append('  ratio topic_relay / delay_relay: hop median '
                 f"{raw['median_us'] / typed['median_us']:.2f}, CPU per message "
                 f"{raw['cpu_us_per_message'] / typed['cpu_us_per_message']:.2f} (net of idle "
                 f"{net['topic_relay'] / net['delay_relay']:.2f})")
    lines.append(f'hold, delay {HOLD_DELAY * 1e3:.0f} ms, {HOLD_RATE_HZ:.0f} Hz for '
                 f'{HOLD_SECONDS:g} s (carried delay minus tau):')
    for name, h in hold.items():
        lines.append(f"  {name:12s} late median {h['median_us']:.0f} us, p99 {h['p99_us']:.0f} "
                     f"us, max {h['max_us']:.0f} us, min {h['min_us']:.0f} us")
    img = r['image_640x480']
    lines.append(f"topic_relay, 640x480 rgb8 Image ping: hop median {img['median_us']:.0f} us, "
                 f"p99 {img['p99_us']:.0f} us, CPU {img['cpu_us_per_message']:.0f} us/message")
    return '\n'.join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--messages', type=int, default=3000, help='pings per relay')
    parser.add_argument('--json', action='store_true', help='print JSON instead of text')
    args = parser.parse_args(argv)
    result = measure(args.messages)
    print(json.dumps(result, indent=1) if args.json else report(result))


if __name__ == '__main__':
    main()
