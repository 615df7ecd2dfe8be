"""
Cost and accuracy of the reference DDE engine and the sampled twin against batch size.

Run:  python benchmarks/bench_engine.py            (about 1-2 minutes)
      python benchmarks/bench_engine.py --quick    (batches up to 1000)

Prints two tables, all numbers measured in this run:

1. per batch size (alpha = 1, tau = 0.1, t_final = 5, initial conditions
   uniform in [-1, 1]^3): wall time per trajectory of the reference engine
   (default step and degree) and of the sampled twin (h = 1e-3), the speed-up
   over batch 1, the twin/reference cost ratio, and the error of member 0
   (sup over t = 0, 0.1, .., 5) against a tight solve of that member alone
   (steps_per_delay = 32, degree = 7);
2. the twin's first-order convergence to the continuous DDE: h, error at
   t = 3, ratio of successive errors (2 when h halves), for a run without
   switches and one with switches.

BLAS threads are pinned to 1: the engine's matrix products are small
(q + 1 by 2q + 2), where threading costs more than it gains.
"""
import argparse
import os
from pathlib import Path
import sys
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')
os.environ.setdefault('MKL_NUM_THREADS', '1')

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from delaystab_ros.core.dde import solve_dde  # noqa: E402
from delaystab_ros.core.sampled import simulate_sampled  # noqa: E402
from delaystab_ros.core.systems import planar  # noqa: E402
import numpy as np  # noqa: E402

ALPHA, TAU, T_FINAL, TWIN_STEP = 1.0, 0.1, 5.0, 1e-3
SP = planar()


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def batch_table(batches):
    rng = np.random.default_rng(20240601)
    p_all = rng.uniform(-1, 1, (max(batches), 3))
    # Accuracy: sup over t in {0, 0.1, .., 5} of |state - tight| for member 0
    # (the same member in every batch), states being O(1) at the start.
    t_out = np.linspace(0.0, T_FINAL, 51)
    every = int(round(0.1 / TWIN_STEP))
    tight = solve_dde(SP, ALPHA, TAU, p_all[0], T_FINAL, steps_per_delay=32, degree=7,
                      t_eval=t_out)
    rows = []
    for B in batches:
        p = p_all[:B]
        ref, t_ref = timed(lambda: solve_dde(SP, ALPHA, TAU, p, T_FINAL, t_eval=t_out))
        twin, t_twin = timed(lambda: simulate_sampled(SP, ALPHA, TAU, p, T_FINAL, TWIN_STEP,
                                                      record_every=every))
        assert np.allclose(twin.t, t_out)
        rows.append({'B': B, 'ref': t_ref / B, 'twin': t_twin / B,
                     'ref_err': float(np.abs(ref.y[0] - tight.y[0]).max()),
                     'twin_err': float(np.abs(twin.y[0] - tight.y[0]).max()),
                     'step': ref.step, 'degree': ref.degree, 'pieces': ref.max_pieces,
                     'switching': float(np.mean([len(z) > 0 for z in ref.zero_times]))})
    r0 = rows[0]
    print(f'alpha={ALPHA} tau={TAU} t_final={T_FINAL}; reference: h={r0["step"]:.4g}, '
          f'degree={r0["degree"]} (order {r0["degree"] + 1}); twin: h={TWIN_STEP:g}; '
          f'member 0 switches {len(tight.zero_times[0])} times')
    print(f'{"batch":>6} | {"ref s/traj":>10} {"speedup":>8} {"ref err":>9} | '
          f'{"twin s/traj":>11} {"speedup":>8} {"twin err":>9} | {"twin/ref":>8} | '
          f'{"switching":>9} {"pieces":>6}')
    for r in rows:
        print(f'{r["B"]:6d} | {r["ref"]:10.3e} {r0["ref"] / r["ref"]:8.1f} {r["ref_err"]:9.2e} | '
              f'{r["twin"]:11.3e} {r0["twin"] / r["twin"]:8.1f} {r["twin_err"]:9.2e} | '
              f'{r["twin"] / r["ref"]:8.3f} | {r["switching"]:9.2f} {r["pieces"]:6d}')
    return rows


def twin_convergence_table():
    print('\nsampled twin -> continuous DDE (alpha=1, tau=0.1, t=3, error = max |state(3)|):')
    for z0, label in ((3.0, 'no switch, z0=3'), (0.3, 'with switches, z0=0.3')):
        ref = solve_dde(SP, ALPHA, TAU, [1.0, 0.0, z0], 3.0, steps_per_delay=16)
        print(f'  {label}: {len(ref.zero_times[0])} zero crossings of z')
        print(f'  {"h":>9} {"d":>4} {"error":>10} {"ratio":>7} {"error/h":>8}')
        prev = None
        for d in (10, 20, 40, 80, 160):
            h = TAU / d
            res = simulate_sampled(SP, ALPHA, TAU, [1.0, 0.0, z0], 3.0, h, record_every=10 ** 6)
            e = float(np.abs(res.final_state - ref.final_state).max())
            ratio = f'{prev / e:7.3f}' if prev else f'{"":>7}'
            print(f'  {h:9.6f} {res.delay_steps[0]:4d} {e:10.3e} {ratio} {e / h:8.3f}')
            prev = e


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='batches 1..1000 only')
    args = ap.parse_args(argv)
    batches = [1, 10, 100, 1000] if args.quick else [1, 10, 100, 1000, 10000]
    t0 = time.perf_counter()
    batch_table(batches)
    twin_convergence_table()
    print(f'\ntotal {time.perf_counter() - t0:.1f} s')


if __name__ == '__main__':
    main()
