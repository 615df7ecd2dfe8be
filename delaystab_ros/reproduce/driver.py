"""
Run the figures: their tasks in a worker pool, each figure drawn once its tasks are done.

:func:`reproduce` collects every figure's tasks (:data:`.registry.FIGURES`; a
task two figures list is run once), runs the dear ones first, longest first, and
the cheap ones figure by figure (:func:`task_order`; by the task times of the
previous report.json where it has them: :func:`task_costs`) on ``jobs``
spawned worker processes or on the workers of a dask scheduler
(``scheduler``; the seam is :func:`..experiments.executor.executor`), draws
each figure in the main process as soon as the tasks it listed are done,
then writes ``REPORT.md`` and ``report.json``: the
latter merges what each figure returned (its ``figures.<key>`` entry and the
top-level keys it owns) with the run facts.  If a report.json was there before
(or ``compare_with`` names one) the new numbers are compared with it
(:mod:`.compare`) and the result printed.
"""
from __future__ import annotations

from concurrent.futures import FIRST_COMPLETED, wait
import contextlib
import json
import os
import platform
import shutil
import sys
import tempfile
import time

from .common import CONFIGS, table
from .compare import compare_reports, format_comparison
from .registry import EXTRA_FILES, FIGURE_FILES, FIGURES
from ..experiments.executor import default_jobs, executor
from ..record.jsonfile import to_jsonable


# ===========================================================================
# Tasks and worker plumbing
# ===========================================================================

def collect_tasks(cfg, figures=FIGURES):
    """(every task once, in the order the figures list them; figure key -> task names)."""
    tasks, seen, needs = [], {}, {}
    for m in figures:
        names = set()
        for t in m.tasks(cfg):
            prev = seen.get(t.name)
            if prev is None:
                seen[t.name] = t
                tasks.append(t)
            elif prev.func is not t.func or prev.args != t.args:
                raise ValueError(f'two different tasks are named {t.name!r}')
            names.add(t.name)
        needs[m.KEY] = names
    return tasks, needs


def task_costs(tasks, old=None, mode=None):
    """
    Return {task name: expected seconds}: the costs :func:`task_order` packs by.

    A task's own estimate (:attr:`.common.Task.cost`) unless ``old`` (a previous
    report.json of the same ``mode``) measured it: then its time there.  The
    estimates of the tasks it did not measure are scaled by the median ratio of
    measured to estimated time over those it did, so both kinds stay comparable
    on a machine faster or slower than the estimates' (and after an engine got
    faster, the next run packs by the new times).
    """
    measured = {}
    if old is not None and old.get('mode') == mode and isinstance(old.get('task_times_s'), dict):
        measured = {n: float(v) for n, v in old['task_times_s'].items()
                    if isinstance(v, (int, float)) and v >= 0}
    ratios = sorted(measured[t.name] / t.cost for t in tasks if t.name in measured and t.cost > 0)
    scale = ratios[len(ratios) // 2] if ratios else 1.0
    return {t.name: measured.get(t.name, t.cost * scale) for t in tasks}


#: a task dearer than this share of a worker's expected load is started first, longest first
#: (:func:`task_order`); the cheaper ones go figure by figure
BIG_TASK_SHARE = 0.05


def task_order(tasks, needs, costs, jobs, figures=FIGURES):
    """
    Return ``tasks`` in the order to start them: the dear ones longest first, then by figure.

    A figure is drawn in this process as soon as its tasks are done.  Started
    purely longest first, the cheap tasks of almost every figure run last and
    the figures are all drawn after the last task, while the workers stand
    idle (measured: 3-4.6 s of the full run's wall time; 0.3-0.5 s this way).
    So the tasks dearer than
    :data:`BIG_TASK_SHARE` of a worker's expected load (the total cost over
    ``jobs``) start first, longest first (they decide how evenly the workers
    finish); then the others one figure at a time (longest first within it),
    the figure whose dearest remaining task is dearest first (ties: the most
    remaining work).  The figures then complete one after the other while the
    workers still have work, and the cheap tasks end the run.  ``costs``:
    :func:`task_costs`; ``needs``: figure key -> task names (:func:`collect_tasks`).
    """
    by_cost = sorted(tasks, key=lambda t: -costs[t.name])
    split = BIG_TASK_SHARE * sum(costs.values()) / max(1, int(jobs))
    order = [t for t in by_cost if costs[t.name] >= split]
    small = {t.name: t for t in by_cost if costs[t.name] < split}

    def remaining(m):
        c = [costs[n] for n in needs[m.KEY] if n in small]
        return (max(c), sum(c)) if c else (-1.0, 0.0)

    while small:
        m = max(figures, key=remaining)
        if remaining(m)[0] < 0:         # tasks of no figure (none as listed): last
            order += sorted(small.values(), key=lambda t: -costs[t.name])
            break
        order += sorted((small.pop(n) for n in [n for n in needs[m.KEY] if n in small]),
                        key=lambda t: -costs[t.name])
    return order


#: the BLAS/OpenMP thread counts a local worker starts with (unless the caller set them)
BLAS_THREADS = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')


@contextlib.contextmanager
def _one_blas_thread():
    """
    Start the local workers with one BLAS thread each (the spawned workers inherit it).

    The pool has one worker a core and a worker runs one task at a time, so a BLAS
    thread pool per worker only oversubscribes the cores: OpenBLAS then spends about
    as much CPU again spinning as the reference rows compute (measured: ~0.85 s CPU
    for 0.45 s of wall time), CPU the other worker needed.  A value the caller set
    is kept; this process's own BLAS (loaded already) is not affected.
    """
    saved = {k: os.environ.get(k) for k in BLAS_THREADS}
    for k in BLAS_THREADS:
        os.environ.setdefault(k, '1')
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _timed(func, args):
    t0 = time.perf_counter()
    out = func(*args)
    return out, time.perf_counter() - t0


def _logs_done(log_dir, keep, say):
    if keep:
        say(f'worker logs kept in {log_dir}')
    else:
        shutil.rmtree(log_dir, ignore_errors=True)


def _worker_logs(log_dir, scheduler):
    """Return the tail of each local worker's log (a dask worker keeps its own log)."""
    if scheduler is not None:
        return f"(the task's output is in the logs of the dask workers of {scheduler})"
    return ''.join(open(os.path.join(log_dir, p)).read()[-3000:] for p in os.listdir(log_dir))


class Progress:
    """The ``[reproduce   12.3 s] ...`` lines on stderr (silent if not ``enabled``)."""

    def __init__(self, enabled):
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def elapsed(self):
        return time.perf_counter() - self.t0

    def __call__(self, text):
        if self.enabled:
            sys.stderr.write(f'[reproduce {self.elapsed():7.1f} s] {text}\n')
            sys.stderr.flush()


# ===========================================================================
# Report
# ===========================================================================

def _summary_row(s):
    if not isinstance(s['key'], int):
        return [s['key'], 'n/a (beyond the paper)', s['note'] or '']
    note = s['verdict'].split('**')[1] if '**' in s['verdict'] else ''
    return [str(s['key']), 'yes' if s['holds'] else 'no / partly', note]


def write_report(out, figures, sections, cfg, mode, wall, jobs, task_times, cached=None,
                 scheduler=None):
    """REPORT.md: summary, key numbers, one section per figure (in ``figures`` order)."""
    how = (f' in **{wall:.1f} s** wall time' if cached is None else
           f' from cached task results (computed in {cached:.1f} s; drawn in {wall:.1f} s)')
    where = (f'{jobs} worker process(es) on a {os.cpu_count()}-core machine' if scheduler is None
             else f'{jobs} worker(s) of the dask scheduler {scheduler}')
    key_numbers = [['graph step h', cfg['h']]] + [row for s in sections
                                                  for row in s['key_numbers']]
    lines = ["# Reproduction of the paper's figures", '',
             f'Generated by `delaystab reproduce --out {out}'
             f'{" --quick" if mode == "quick" else ""}`'
             f'{how} ({mode} mode, {where}, Python {platform.python_version()}; the machine '
             'was shared with other jobs, so times vary by up to ~3x).', '',
             'Every figure is computed twice where that makes sense: by the **continuous '
             'reference DDE engine** (`core.dde.solve_dde`, method of steps, switches located at '
             'their true times) and **through the ROS 2 node graph** (plant, delay relay, '
             'controller, monitor in one process, sim mode, deterministic; it computes the '
             f'sampled-data loop with a zero-order hold of step h = {cfg["h"]:g} s). First-order '
             'theory (`core.theory`, corrected per ERRATA.md) is drawn where the paper has one. '
             "Verdicts say plainly whether each caption's claim holds, and name the ERRATA item "
             'where it holds only once corrected or does not hold.', '',
             '## Summary', '',
             table(['figure', 'claim holds?', 'note'], [_summary_row(s) for s in sections]), '',
             'Key numbers (`report.json`):', '',
             table(['quantity', 'value'], key_numbers), '']
    for m, s in zip(figures, sections):
        k = s['key']
        if isinstance(k, int):
            lines += [f'## Figure {k}: {m.TITLE}', '', f'![figure {k}]({s["png"]})', '',
                      f"**Paper's caption.** {m.CAPTION}", '']
        else:
            lines += [f'## {m.TITLE}', '', f'![{k}]({s["png"]})', '']
        lines += [f'**What we computed.** {s["computed"]}', '', '**Numbers.**', '', s['numbers'],
                  '', f'**Verdict.** {s["verdict"]}', '']
    lines += ['## Task timings', '',
              table(['task', 'seconds'], [[n, t] for n, t in sorted(task_times.items(),
                                                                    key=lambda x: -x[1])]), '']
    with open(os.path.join(out, 'REPORT.md'), 'w') as f:
        f.write('\n'.join(lines))


def read_report(path):
    """Read a report.json as a dict; ValueError (with the reason) if it is not one."""
    try:
        with open(path) as f:
            rep = json.load(f)
    except (OSError, ValueError) as exc:
        raise ValueError(f'{path}: cannot read a report: {type(exc).__name__}: {exc}') from None
    if not isinstance(rep, dict):
        raise ValueError(f'{path}: not a report (a JSON object), found {type(rep).__name__}')
    return rep


# ===========================================================================
# The run
# ===========================================================================

def reproduce(out, quick=False, jobs=None, progress=True, keep_logs=False, cache=None,
              compare_with=None, scheduler=None) -> dict:
    """
    Recompute every figure into ``out``; returns the content of report.json.

    ``jobs``: local worker processes (default min(2, CPUs); 1 runs the tasks
    in this process).  ``scheduler``: a dask.distributed scheduler address
    whose workers run the tasks instead; if it cannot be used,
    :class:`..experiments.executor.SchedulerError` comes before anything is
    written.

    ``cache`` (development aid): a pickle file of the task results; if it exists the
    tasks are not run again, otherwise it is written after they ran.

    ``compare_with``: a report.json to compare the new numbers with (ValueError at
    once if it cannot be read); by default the one already in ``out``, if any (read
    before it is overwritten).  The comparison (:func:`.compare.format_comparison`)
    is printed on stdout.
    """
    mode = 'quick' if quick else 'full'
    cfg = dict(CONFIGS[mode])
    jobs = int(jobs) if jobs else default_jobs()
    say = Progress(progress)
    old, old_path = None, compare_with or os.path.join(out, 'report.json')
    if compare_with or os.path.isfile(old_path):
        try:
            old = read_report(old_path)
        except ValueError as exc:
            if compare_with:
                raise
            say(f'no comparison: {exc}')
    cached = None
    if cache and os.path.exists(cache):
        import pickle
        with open(cache, 'rb') as f:
            cached = pickle.load(f)
    tasks, needs = collect_tasks(cfg, FIGURES)
    results, task_times = {}, {}
    sections = {}

    def render_ready():
        for m in FIGURES:
            k = m.KEY
            if k in sections or not needs[k] <= set(results):
                continue
            t0 = time.perf_counter()
            R = {n: v for n, v in results.items() if n in needs[k]}
            sec = m.make(R, cfg, out)
            sections[k] = sec
            label = f'figure {k}' if isinstance(k, int) else f'extra {k}'
            say(f'{label} written: {sec["png"]} ({time.perf_counter() - t0:.1f} s to draw) - '
                f'claim {"holds" if sec["holds"] else "does NOT fully hold"}')

    with contextlib.ExitStack() as stack:
        log_dir = tempfile.mkdtemp(prefix='delaystab_reproduce_logs_')
        stack.callback(_logs_done, log_dir, keep_logs, say)
        pool = None
        # The pool before --out: a scheduler that cannot be used stops the run with
        # nothing written.
        if cached is None and (jobs > 1 or scheduler is not None):
            if scheduler is None:
                stack.enter_context(_one_blas_thread())
            pool = stack.enter_context(executor(jobs, scheduler, log_dir=log_dir))
            jobs = pool.workers
        # The dear tasks first, longest first (so the workers finish together), then the
        # cheap ones figure by figure (so the figures are drawn while the workers still
        # compute), by the times the previous report measured, packed for the workers
        # there are (a scheduler's, not this machine's cores).
        costs = task_costs(tasks, old, mode)
        ordered = task_order(tasks, needs, costs, jobs)
        os.makedirs(out, exist_ok=True)
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        os.environ.setdefault('MPLBACKEND', 'Agg')
        where = f'{jobs} worker(s)' if pool is None or scheduler is None else \
            f'{jobs} worker(s) of the dask scheduler {pool.where}'
        say(f'{mode} mode, {where}, graph step h = {cfg["h"]:g} s, output {out}')
        if pool is not None and pool.workers == 0:
            say('the scheduler has no worker yet: the tasks wait for one')
        if cached is not None:
            say(f'task results loaded from {cache}')
            results.update(cached['results'])
            task_times.update(cached['task_times'])
        elif pool is None:
            for t in ordered:
                res, dt = _timed(t.func, t.args)
                results[t.name], task_times[t.name] = res, dt
                say(f'task {t.name} done ({dt:.1f} s)')
                render_ready()
        else:
            futs = {pool.submit(_timed, t.func, t.args): t.name for t in ordered}
            pending = set(futs)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    name = futs[f]
                    try:
                        res, dt = f.result()
                    except Exception as exc:
                        raise RuntimeError(f'task {name} failed: {exc!r}\n'
                                           f'{_worker_logs(log_dir, scheduler)}') from exc
                    results[name], task_times[name] = res, dt
                    say(f'task {name} done ({dt:.1f} s)')
                if not pending and scheduler is None:
                    # the workers' exit (their interpreters' teardown: ~0.5 s, measured)
                    # overlaps the last figures and the report instead of following them
                    pool.shutdown(wait=False)
                render_ready()
        render_ready()
        if cache and cached is None:
            import pickle
            with open(cache, 'wb') as f:
                pickle.dump({'results': results, 'task_times': task_times,
                             'wall_time': say.elapsed()}, f)
    missing = [m.KEY for m in FIGURES if m.KEY not in sections]
    if missing:
        raise RuntimeError(f'figures not drawn: {missing}')
    wall = say.elapsed()
    secs = [sections[m.KEY] for m in FIGURES]
    summary = {'mode': mode, 'h_graph': cfg['h'], 'jobs': jobs}
    for s in secs:                      # the top-level keys each figure owns
        for key, value in s['summary'].items():
            if key in summary:
                raise RuntimeError(f'report.json key {key!r} written by two figures')
            summary[key] = value
    if cached is not None:
        summary['cached_compute_wall_time_s'] = cached.get('wall_time')
    summary['wall_time_s'] = wall
    summary['task_times_s'] = task_times
    summary['figures'] = {str(s['key']): dict(png=s['png'], holds=bool(s['holds']), **s['json'])
                          for s in secs}
    summary['figure_files'] = list(FIGURE_FILES.values())
    summary['extra_files'] = list(EXTRA_FILES.values())
    write_report(out, FIGURES, secs, cfg, mode, wall, jobs, task_times,
                 cached=summary.get('cached_compute_wall_time_s'),
                 scheduler=pool.where if pool is not None and scheduler is not None else None)
    clean = to_jsonable(summary)
    with open(os.path.join(out, 'report.json'), 'w') as f:
        json.dump(clean, f, indent=1, allow_nan=False)
    say(f'done in {wall:.1f} s: {os.path.join(out, "REPORT.md")}, report.json')
    if old is not None:
        print(format_comparison(compare_reports(old, clean), old_path), flush=True)
    return clean
