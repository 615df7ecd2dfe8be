"""
Cost and accuracy of the reference DDE engine and the sampled twin against batch size.

Run:  python benchmarks/bench_engine.py            (about 30 seconds, 10 of them numba compiling)
      python benchmarks/bench_engine.py --quick    (batches up to 1000)

Prints three tables, all numbers measured in this run:

1. per batch size (alpha = 1, tau = 0.1, t_final = 5, initial conditions
   uniform in [-1, 1]^3): wall time per trajectory of the reference engine
   (default step and degree) and of the sampled twin (h = 1e-3), the speed-up
   over batch 1, the twin/reference cost ratio, and the error of member 0
   (sup over t = 0, 0.1, .., 5) against a tight solve of that member alone
   (steps_per_delay = 32, degree = 7);
2. the twin's first-order convergence to the continuous DDE: h, error at
   t = 3, ratio of successive errors (2 when h halves), for a run without
   switches and one with switches;
3. one trajectory (alpha = 1, tau = 0.1, (1, 0, 0.3), t_final = 20, output
   every 0.1): the reference engine at its default accuracy against jitcdde
   (compiled C, adaptive, the settings of test_dde.py) at rtol 1e-10 and
   1e-12 -- best wall time of a few runs, jitcdde's compile time apart, and
   each one's error (sup over the outputs) against a tight engine solve
   (steps_per_delay = 32, degree = 7) -- see :func:`reference_vs_jitcdde`;
   and, apart like jitcdde's, the compile time of the engine's compiled pass
   (numba, core/dde_kernel.py: a fresh process with an empty cache) and its
   first call in a fresh process once cached (what a test run pays) -- see
   :func:`kernel_compile_time`.

BLAS threads are pinned to 1: the engine's matrix products are small
(q + 1 by 2q + 2), where threading costs more than it gains.
"""
import argparse
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
import warnings

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')
os.environ.setdefault('MKL_NUM_THREADS', '1')

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from delaystab_ros.core import dde as core_dde  # noqa: E402
from delaystab_ros.core.dde import solve_dde  # noqa: E402
from delaystab_ros.core.history import make_history  # noqa: E402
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


def _jitcdde_planar(alpha, tau):
    """
    Build and compile the planar DDE in jitcdde; sign(z(t - tau)) is z / |z| (as in test_dde.py).

    Returns the integrator and the compile time, or None and the reason.
    """
    try:
        import jitcdde
        import symengine
    except ImportError as exc:
        return None, f'jitcdde not installed ({exc})'
    from jitcdde import t, y
    xd, yd, zd = y(0, t - tau), y(1, t - tau), y(2, t - tau)
    sg = zd / symengine.Abs(zd)
    u = -xd + alpha * yd * sg
    v = -yd - alpha * xd * sg
    t0 = time.perf_counter()
    dde = jitcdde.jitcdde([u, v, y(0) * v - y(1) * u], max_delay=tau, verbose=False)
    try:
        # simplify=False: simplification needs sympy, not a dependency here.
        dde.compile_C(simplify=False, verbose=False)
    except Exception as exc:  # depends on the host's C compiler
        return None, f'jitcdde could not compile its C module: {exc}'
    return dde, time.perf_counter() - t0


def _run_jitcdde(dde, p0, times, rtol):
    """Integrate one jitcdde trajectory from the iota+ history (test_dde.py's settings)."""
    slope = make_history(SP, [p0], 'iota+', alpha=ALPHA, delay=TAU).slope[0]
    p0 = np.asarray(p0, dtype=float)
    dde.purge_past()
    # The iota+ history is linear: two Hermite anchors with its slope represent it exactly.
    dde.add_past_point(-TAU, p0 - TAU * slope, slope)
    dde.add_past_point(0.0, p0, slope)
    dde.set_integration_parameters(rtol=rtol, atol=1e-15, first_step=1e-3, max_step=0.01,
                                   min_step=1e-17)
    dde.initial_discontinuities_handled = True     # (I2): the slope is the first control
    return np.array([dde.integrate(tt) for tt in times])


ROOT = Path(__file__).resolve().parents[1]
_FIRST_CALL = (
    'import sys, time; sys.path.insert(0, sys.argv[1]); '
    'from delaystab_ros.core import dde; from delaystab_ros.core.systems import planar; '
    't = time.perf_counter(); dde.solve_dde(planar(), 1.0, 0.1, (1.0, 0.0, 0.3), 0.3); '
    'print(time.perf_counter() - t, dde.USE_KERNEL)')


def kernel_compile_time():
    """
    Compile time of the engine's compiled pass (numba), measured in fresh processes.

    Returns ``(compile_s, cached_first_call_s)``: the first solve_dde call
    of a process with an empty numba cache (the compile, once per install)
    and of a second process with that cache (loading the compiled code, what
    every later process pays); or ``(None, reason)`` without numba.
    """
    if not core_dde.USE_KERNEL:
        return None, 'numba not available: the engine runs its numpy path'
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = []
        for _ in range(2):
            run = subprocess.run([sys.executable, '-c', _FIRST_CALL, str(ROOT)], env=env,
                                 capture_output=True, text=True, check=True)
            seconds, used = run.stdout.split()
            if used != 'True':
                return None, 'the compiled pass is off in a fresh process'
            out.append(float(seconds))
    return out[0], out[1]


def reference_vs_jitcdde(t_final=20.0, p0=(1.0, 0.0, 0.3), rtols=(1e-10, 1e-12), repeats=5,
                         kernel_compile=True):
    """
    One trajectory: the reference engine at its default accuracy against jitcdde.

    Both produce the state every 0.1 up to ``t_final``; times are the best of
    ``repeats`` runs (the engine and each jitcdde tolerance interleaved, so
    that a change of the machine's load hits all alike), jitcdde's compile
    time is measured apart, and every error is the sup over the outputs
    against a tight engine solve (steps_per_delay = 32, degree = 7).  So is
    the compile of the engine's compiled pass (``kernel_compile``, two fresh
    processes, :func:`kernel_compile_time`); this process has run it before
    timing.

    Returns
    -------
    dict
        ``engine_s``, ``engine_err``, ``engine_steps_per_delay``,
        ``engine_degree``, ``engine_compiled`` (whether the compiled pass ran),
        ``kernel_compile_s`` and ``kernel_first_call_s`` (or
        ``kernel_skipped``, the reason), ``switches``, ``jitcdde_compile_s`` and, per rtol,
        ``jitcdde[rtol] = {'s', 'err', 'engine_share'}`` (engine time / jitcdde
        time); ``jitcdde`` is empty and ``jitcdde_skipped`` says why if
        jitcdde cannot run.

    """
    times = np.linspace(0.0, t_final, int(round(t_final / 0.1)) + 1)
    tight = solve_dde(SP, ALPHA, TAU, p0, t_final, steps_per_delay=32, degree=7, t_eval=times)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        dde, compile_s = _jitcdde_planar(ALPHA, TAU)
        runs = {'engine': lambda: solve_dde(SP, ALPHA, TAU, p0, t_final, t_eval=times).y[0].T}
        if dde is not None:
            runs.update({rtol: (lambda rtol=rtol: _run_jitcdde(dde, p0, times, rtol))
                         for rtol in rtols})
        best = {key: np.inf for key in runs}
        out = {}
        for _ in range(repeats):
            for key, run in runs.items():
                y, dt = timed(run)
                best[key] = min(best[key], dt)
                out[key] = y
    ref = solve_dde(SP, ALPHA, TAU, p0, t_final, t_eval=times)
    res = {'t_final': t_final, 'outputs': times.size, 'engine_s': best['engine'],
           'engine_err': float(np.abs(out['engine'] - tight.y[0].T).max()),
           'engine_steps_per_delay': ref.steps_per_delay, 'engine_degree': ref.degree,
           'switches': len(ref.zero_times[0]), 'engine_compiled': bool(core_dde.USE_KERNEL),
           'jitcdde': {}}
    if kernel_compile:
        kc, first = kernel_compile_time()
        if kc is None:
            res['kernel_skipped'] = first
        else:
            res['kernel_compile_s'], res['kernel_first_call_s'] = kc, first
    if dde is None:
        res['jitcdde_skipped'] = compile_s
    else:
        res['jitcdde_compile_s'] = compile_s
        for rtol in rtols:
            res['jitcdde'][rtol] = {'s': best[rtol],
                                    'err': float(np.abs(out[rtol] - tight.y[0].T).max()),
                                    'engine_share': best['engine'] / best[rtol]}
    print(f'\none trajectory, alpha={ALPHA} tau={TAU} p0={tuple(p0)} t_final={t_final}, '
          f'{times.size} outputs, {res["switches"]} zero crossings of z; error = sup over the '
          f'outputs against steps_per_delay=32, degree=7; best of {repeats} runs:')
    print(f'  {"":28s} {"wall":>9} {"error":>9} {"engine/this":>11}')
    label = 'reference engine (m=%d, q=%d)%s' % (ref.steps_per_delay, ref.degree,
                                                 '' if core_dde.USE_KERNEL else ' numpy')
    print(f'  {label:28s} {res["engine_s"] * 1e3:7.1f}ms {res["engine_err"]:9.1e}')
    if dde is None:
        print(f'  jitcdde skipped: {compile_s}')
    else:
        for rtol, r in res['jitcdde'].items():
            print(f'  {"jitcdde rtol %g" % rtol:28s} {r["s"] * 1e3:7.1f}ms {r["err"]:9.1e} '
                  f'{r["engine_share"]:11.2f}')
        print(f'  jitcdde compile (once, not in the times above): {compile_s:.2f} s')
    if 'kernel_compile_s' in res:
        print(f'  engine compiled pass (numba) compile, empty cache (once per install, not in the '
              f'times above): {res["kernel_compile_s"]:.2f} s; first call of a process with the '
              f'cache: {res["kernel_first_call_s"]:.2f} s')
    elif kernel_compile:
        print(f'  engine compiled pass: {res["kernel_skipped"]}')
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='batches 1..1000 only')
    args = ap.parse_args(argv)
    batches = [1, 10, 100, 1000] if args.quick else [1, 10, 100, 1000, 10000]
    t0 = time.perf_counter()
    batch_table(batches)
    twin_convergence_table()
    reference_vs_jitcdde()
    print(f'\ntotal {time.perf_counter() - t0:.1f} s')


if __name__ == '__main__':
    main()
