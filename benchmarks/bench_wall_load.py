"""
Wall mode under load: how fresh the controls are when the machine is busy.

Run:  .venv/bin/python benchmarks/bench_wall_load.py [--quick] [--json] [--duration S]
(about 2 minutes; --quick: h = 1, 5 ms x 0, 2 hogs; --json: JSON instead of Markdown)

What it measures
----------------
For each step h in (1, 2, 5) ms and 0, 1, 2 background CPU hogs (``python
-c 'while True: pass'``, started for the run and killed after it), one
wall-mode run of the four nodes as OS processes (monitor, delay_relay,
controller, plant from ``--bin``, default this Python's bin/; ``mode: wall``
on plant and relay, ``use_sim_time: false``): alpha = 1, tau = 0.1 s,
history iota+, from (1, 0, 0.3), for ``--duration`` s.  8 s by default: the
state decays at rate ~1, so the monitor's ``||x(T)|| <= 0.01 ||x(0)||``
needs T > ln(100) ~ 4.6 s; 8 s clears it with margin, gives 8,000 ticks at
1 kHz (80 beyond the p99) and keeps the matrix near 2 minutes.  From the
monitor's summary.json:

``fresh_control_fraction`` (controls applied / states: 1 when every tick
applied a new control), ``carried_delay`` p50 and p99 (source stamp to
application: tau + transport + the wait for the next tick), the plant's
``missed_ticks`` and ``late_ticks``, ``converged`` and the verdict.

Per process, CPU (utime + stime from /proc/<pid>/stat) from run.json to
summary.json, % of one core; the notes give it for the h = 1 ms runs.

One extra run (h = 1 ms, no hogs) adds a bare subscriber of /delaystab/state
(this script with ``--listen``: the nodes' spin loop, a callback that only
counts).  Its CPU is what receiving the 1 kHz state topic costs a Python
node before any bookkeeping; the plant's CPU beside the baseline run's is
what one more state reader costs the publisher.  Each run reserves its own
DDS domain id (domain_coordinator); discovery stays on this host.  A failed
run's folder (node logs, record) is kept under /tmp and named on stderr.
"""
import argparse
import contextlib
import functools
import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import time

from delaystab_ros.graph.runner import reserved_domain_id
import yaml

NODES = ('monitor', 'delay_relay', 'controller', 'plant')   # the plant waits for its peers
STEPS_MS = (1, 2, 5)
HOGS = (0, 1, 2)
HOG = 'while True: pass'
DELAY = 0.1
HZ = os.sysconf('SC_CLK_TCK')
POLL = 0.05
START_TIMEOUT = 60.0      # s, until run.json
STOP_TIMEOUT = 10.0       # s, after SIGINT before SIGKILL
log = functools.partial(print, file=sys.stderr, flush=True)


def cpu_seconds(pid):
    """Return utime + stime of a process (all its threads) in s; None once it is gone."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()   # from field 3 (state) on
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / HZ       # fields 14, 15: utime, stime


def write_params(tmp, out, h, duration):
    params = {'/**': {'use_sim_time': False},
              'plant': {'mode': 'wall', 'step': h, 'duration': duration,
                        'initial_state': [1.0, 0.0, 0.3]},
              'delay_relay': {'mode': 'wall', 'delay': DELAY, 'history': 'iota+', 'alpha': 1.0},
              'controller': {'alpha': 1.0}, 'monitor': {'out_dir': str(out)}}
    path = tmp / 'wall.yaml'
    path.write_text(yaml.safe_dump({k: {'ros__parameters': v} for k, v in params.items()}))
    return path


def wait_for(path, procs, timeout, what):
    """Poll for ``path``; raise if a process exits first or at the deadline."""
    deadline = time.monotonic() + timeout
    while not path.exists():
        dead = [n for n, p in procs.items() if p.poll() is not None]
        if dead or time.monotonic() > deadline:
            raise RuntimeError(f'{dead} exited before {what}' if dead else
                               f'no {what} within {timeout:.0f} s')
        time.sleep(POLL)


def stop(procs):
    """SIGINT every live process (plant first), SIGKILL what outlives STOP_TIMEOUT."""
    codes = {}
    live = [(n, p) for n, p in reversed(procs.items()) if p.poll() is None]
    for _, p in live:
        with contextlib.suppress(ProcessLookupError):
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + STOP_TIMEOUT
    for name, p in live:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            codes[name] = 'SIGKILL after SIGINT timeout'
    return {n: codes.get(n, p.returncode) for n, p in procs.items()}


def run_one(bin_dir, h_ms, hogs, duration, listen=False):
    tmp = Path(tempfile.mkdtemp(prefix=f'wall_load_h{h_ms}_g{hogs}_'))
    out = tmp / 'out'
    params = write_params(tmp, out, h_ms / 1000, duration)
    row = {'h_ms': h_ms, 'hogs': hogs, 'listener': listen, 'dir': str(tmp)}
    cmds = {n: [str(bin_dir / n), '--ros-args', '--params-file', str(params)] for n in NODES}
    if listen:
        cmds['listener'] = [sys.executable, str(Path(__file__).resolve()), '--listen']
    procs, hog_procs = {}, []
    with reserved_domain_id() as domain:
        env = {k: v for k, v in os.environ.items()
               if k not in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS')}
        env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                   ROS_LOG_DIR=str(tmp / 'ros_log'), PYTHONUNBUFFERED='1')
        (tmp / 'ros_log').mkdir()
        try:  # the hogs first: the machine is loaded from the nodes' start on
            hog_procs = [subprocess.Popen([sys.executable, '-c', HOG]) for _ in range(hogs)]
            for name, cmd in cmds.items():
                with open(tmp / f'{name}.log', 'w') as f:
                    procs[name] = subprocess.Popen(
                        cmd, cwd=tmp, env=env, stdin=subprocess.DEVNULL, stdout=f,
                        stderr=subprocess.STDOUT, start_new_session=True)
            watched = {**procs, **{f'hog{i}': p for i, p in enumerate(hog_procs)}}
            wait_for(out / 'run1' / 'run.json', procs, START_TIMEOUT, 'run.json')
            t0, c0 = time.monotonic(), {n: cpu_seconds(p.pid) for n, p in watched.items()}
            wait_for(out / 'run1' / 'summary.json', procs, duration + 60, 'summary.json')
            t1, c1 = time.monotonic(), {n: cpu_seconds(p.pid) for n, p in watched.items()}
            row['cpu_percent'] = {n: round(100 * (c1[n] - c0[n]) / (t1 - t0), 1)
                                  for n in watched if None not in (c0[n], c1[n])}
            row['summary'] = json.loads((out / 'run1' / 'summary.json').read_text())
        except RuntimeError as exc:
            row['error'] = str(exc)
        finally:
            row['exit_codes'] = stop(procs)
            for p in hog_procs:
                p.kill()
                p.wait()
    if listen:  # the listener's last line: 'listener: <count> states'
        row['listener_states'] = (tmp / 'listener.log').read_text().split('listener:')[-1].strip()
    if 'error' not in row:
        shutil.rmtree(tmp)
    return row


def cells(row):
    if 'error' in row:
        return [row['h_ms'], row['hogs']] + ['-'] * 6 + [f"FAILED: {row['error']}"]
    s, v = row['summary'], row['summary'].get('verdict', {})
    ok = all(s['converged']) if isinstance(s['converged'], list) else s['converged']
    return [row['h_ms'], row['hogs'], f"{s['fresh_control_fraction']:.3f}",
            f"{1000 * s['carried_delay']['p50']:.1f}", f"{1000 * s['carried_delay']['p99']:.1f}",
            s.get('missed_ticks', '-'), s.get('late_ticks', '-'),
            'yes' if ok else 'NO', f"{v.get('level', '?')}: {v.get('message', '')}"]


def cpu_text(cpu):
    return ', '.join(f'{n} {v:.0f} %' for n, v in cpu.items())


def markdown(rows, extra, duration):
    head = ['h [ms]', 'hogs', 'fresh fraction', 'carried delay p50 [ms]',
            'carried delay p99 [ms]', 'missed ticks', 'late ticks', 'converged', 'verdict']
    lines = [f"| {' | '.join(map(str, r))} |" for r in [head, ['---'] * 9, *map(cells, rows)]]
    lines += ['', f'Wall mode, alpha = 1, tau = {DELAY} s, iota+, from (1, 0, 0.3), '
              f'{duration:g} s per run, {os.cpu_count()} cores.  CPU per process over the run, '
              '% of one core:']
    lines += [f"* h = 1 ms, {r['hogs']} hog(s): {cpu_text(r['cpu_percent'])}"
              for r in rows if r['h_ms'] == 1 and 'cpu_percent' in r]
    base = next((r['cpu_percent'] for r in rows if (r['h_ms'], r['hogs']) == (1, 0)
                 and 'cpu_percent' in r), None)
    if extra is not None and 'cpu_percent' in extra and base is not None:
        cpu, loop = extra['cpu_percent'], sum(base[n] for n in NODES)
        lines += [f'* h = 1 ms, 0 hogs, + a bare state subscriber: {cpu_text(cpu)} (it received '
                  f"{extra.get('listener_states')})",
                  f"* monitor: {base['monitor']:.0f} % of a core, {base['monitor'] / loop:.0%}"
                  f" of the loop's {loop:.0f} %; the 1 kHz state topic alone costs a receiver "
                  f"{cpu['listener']:.0f} %, and the plant {cpu['plant'] - base['plant']:+.0f} % "
                  'for one more reader']
    elif extra is not None:
        lines.append(f"* state subscriber run: {extra.get('error', 'no baseline to compare')}")
    bad = [f"h = {r['h_ms']} ms, {r['hogs']} hogs: {r['exit_codes']}" for r in rows + [extra]
           if r is not None and any(c != 0 for c in r['exit_codes'].values())]
    return '\n'.join(lines + [f'* non-zero exits: {b}' for b in bad])


def listen():
    """Run a bare subscriber of the state topic, spun like the nodes (``run_node``)."""
    from delaystab_ros.ros import topics
    from delaystab_ros.ros.common import run_node
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    class Listener(Node):
        count = 0

        def __init__(self):
            super().__init__('bench_state_listener')
            self.create_subscription(JointState, topics.STATE, self.on_state, topics.DATA_QOS)

        def on_state(self, msg):
            self.count += 1

        def close(self):
            print(f'listener: {self.count} states', flush=True)

    return run_node(Listener)


def main():
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='h = 1, 5 ms x 0, 2 hogs, no listener')
    ap.add_argument('--json', action='store_true', help='JSON on stdout instead of Markdown')
    ap.add_argument('--duration', type=float, default=8.0, help='run length [s] (8)')
    ap.add_argument('--bin', type=Path, default=Path(sys.executable).parent,
                    help="where the node executables are (default: this Python's bin/)")
    ap.add_argument('--listen', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.listen:
        return listen()
    missing = [n for n in NODES if not (args.bin / n).exists()]
    if missing:
        sys.exit(f'no {missing} in {args.bin} (pip install -e . there, or pass --bin)')
    started = time.monotonic()
    plan = [(h, g, False) for h in ((1, 5) if args.quick else STEPS_MS)
            for g in ((0, 2) if args.quick else HOGS)] + ([] if args.quick else [(1, 0, True)])
    rows, extra = [], None
    for i, (h, hogs, listener) in enumerate(plan):
        log(f'[{i + 1}/{len(plan)}] h = {h} ms, {hogs} hog(s)'
            f"{', + state listener' if listener else ''} ...")
        row = run_one(args.bin, h, hogs, args.duration, listen=listener)
        c = cells(row)
        log(f"  FAILED (logs in {row['dir']}): {c[-1]}" if 'error' in row else
            f'  fresh {c[2]}, delay p50/p99 {c[3]}/{c[4]} ms, missed/late {c[5]}/{c[6]}, '
            f"converged {c[7]}, {c[8]}; cpu {cpu_text(row['cpu_percent'])}")
        extra = row if listener else extra
        rows += [] if listener else [row]
    wall = time.monotonic() - started
    log(f'wall time {wall:.0f} s')
    print(json.dumps({'duration': args.duration, 'delay': DELAY, 'wall_time_s': wall,
                      'cores': os.cpu_count(), 'runs': rows, 'listener_run': extra}, indent=1)
          if args.json else markdown(rows, extra, args.duration))
    return 0


if __name__ == '__main__':
    sys.exit(main())
