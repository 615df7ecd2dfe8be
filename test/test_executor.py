"""
The executor seam: sweeps and reproduce on local workers or a dask cluster, same numbers.

A two-worker dask.distributed ``LocalCluster`` (worker processes, one thread
each) stands in for a real cluster: a sweep through ``--scheduler`` (the
Python API and the CLI in a subprocess) must give the numbers of the run in
this process bit for bit (compared as JSON text, so every float to its last
digit); so must the local process pool.  A scheduler the user got wrong is
one line naming ``--scheduler``, exit code 2, nothing made.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import socket
import subprocess
import sys

from delaystab_ros import cli
from delaystab_ros.experiments import executor as seam
from delaystab_ros.experiments.basin import basin_sweep
from delaystab_ros.experiments.heatmap import heatmap
from delaystab_ros.experiments.rate import rate_grid
from delaystab_ros.record.jsonfile import to_jsonable
import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = next(p for p in (REPO / '.venv' / 'bin', Path(sys.executable).parent)
           if (p / 'delaystab').exists())
# Small sweeps, each a fraction of a second in this process.
BASIN = {'alpha': 1.0, 'delays': [0.0, 0.05, 0.1], 'engine': 'sampled', 'step': 0.004}
RATE = {'alphas': [0.5, 1.0], 'delays': [0.0, 0.1, 0.2], 'window': (1.0, 3.0)}
HEAT = {'alphas': [1.0, 2.0], 'delays': [0.0, 0.1, 0.2], 'T': 1.0, 'order': 'both'}


def numbers(result):
    """JSON text of a result without its timings: equal text is equal numbers, bit for bit."""
    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if k != 'wall_time'}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v
    return json.dumps(strip(to_jsonable(result)), sort_keys=True, allow_nan=False)


def free_port():
    """Return a local TCP port nothing listens on (bound, then let go)."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def refused(argv, capsys):
    """Run the CLI in this process; return its one stderr line after exit code 2."""
    with pytest.raises(SystemExit) as stop:
        cli.main(argv)
    assert stop.value.code == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    assert '--scheduler' in err[0] and 'Traceback' not in err[0]
    return err[0]


# -- a scheduler the user got wrong (no process, no wait) ---------------------------

SWEEPS = [['basin-sweep', '--delays', '0.05'], ['heatmap', '--delays', '0.1'],
          ['reproduce', '--quick']]


@pytest.mark.parametrize('address', ['localhost', 'tcp://', 'tcp://host', 'http://host:8786',
                                     'host:0', 'host:99999', 'host:port'])
def test_a_malformed_scheduler_address_is_one_line_saying_what_is_expected(address, capsys):
    line = refused(['basin-sweep', '--scheduler', address], capsys)
    assert 'expected a dask scheduler address [SCHEME://]HOST:PORT' in line


@pytest.mark.parametrize('argv', SWEEPS, ids=[a[0] for a in SWEEPS])
def test_an_unreachable_scheduler_is_refused_before_anything_is_made(argv, capsys, tmp_path):
    out = tmp_path / 'new'
    argv = argv + (['--out', str(out)] if argv[0] == 'reproduce' else [])
    line = refused(argv + ['--scheduler', f'127.0.0.1:{free_port()}'], capsys)
    assert 'no scheduler reachable' in line
    assert list(tmp_path.iterdir()) == []


def test_a_scheduler_on_an_unknown_host_is_refused(capsys):
    line = refused(['basin-sweep', '--scheduler', 'no-such-host.invalid:8786'], capsys)
    assert 'unknown host' in line


def test_jobs_and_scheduler_exclude_each_other(capsys):
    with pytest.raises(SystemExit):
        cli.main(['heatmap', '--jobs', '2', '--scheduler', 'tcp://127.0.0.1:8786'])
    err = capsys.readouterr().err
    assert '--scheduler' in err and '--jobs' in err and 'not allowed with' in err


def test_without_spreading_the_cells_run_here_in_order():
    assert not seam.spread() and not seam.spread(jobs=1)
    assert seam.spread(jobs=2) and seam.spread(scheduler='tcp://h:1')
    assert seam.map_cells(divmod, [(7, 2), (9, 4)]) == [(3, 1), (2, 1)]


# -- real workers ------------------------------------------------------------------

@pytest.fixture(scope='module')
def cluster():
    distributed = pytest.importorskip(
        'distributed', reason='dask.distributed is not installed (pip install -r '
                              'requirements.txt; on apt: python3-distributed)')
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c:
        yield c


@pytest.fixture(scope='module')
def local():
    """Run the sweeps in this process: the numbers every other way must give."""
    return {'basin': basin_sweep(**BASIN), 'rate': rate_grid(**RATE), 'heat': heatmap(**HEAT)}


@pytest.mark.graph
def test_sweeps_on_a_two_worker_dask_cluster_equal_the_local_run(cluster, local):
    address = cluster.scheduler_address
    assert numbers(basin_sweep(**BASIN, scheduler=address)) == numbers(local['basin'])
    assert numbers(rate_grid(**RATE, scheduler=address)) == numbers(local['rate'])
    assert numbers(heatmap(**HEAT, scheduler=address)) == numbers(local['heat'])
    # the cells did go to the cluster's workers
    assert 'run_in_worker' in cluster.scheduler.task_prefixes


@pytest.mark.graph
def test_graph_runs_on_the_cluster_each_on_its_own_domain_equal_the_local_run(cluster):
    # engine 'ros': each graph run in a dask worker reserves its own DDS domain id
    grid = {'alphas': [0.6, 1.2], 'delays': [0.0, 0.05, 0.2], 'initial': (1.0, 0.0, 0.25),
            'window': (1.0, 2.0), 'history': 'constant', 'engine': 'ros', 'step': 1e-2}
    here = rate_grid(**grid)
    assert numbers(rate_grid(**grid, scheduler=cluster.scheduler_address)) == numbers(here)


@pytest.mark.graph
def test_the_cli_sweeps_on_the_cluster_with_the_numbers_of_the_local_run(cluster, local):
    argv = [str(BIN / 'delaystab'), 'basin-sweep', '--alpha', '1', '--engine', 'sampled',
            '--step', '0.004', '--delays', '0', '0.05', '0.1', '--json',
            '--scheduler', cluster.scheduler_address]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL, env=dict(os.environ, MPLBACKEND='Agg'))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert numbers(json.loads(proc.stdout)) == numbers(local['basin'])


@pytest.mark.graph
def test_the_local_process_pool_gives_the_numbers_of_the_local_run(local):
    assert numbers(rate_grid(**RATE, jobs=2)) == numbers(local['rate'])
    assert numbers(heatmap(**HEAT, jobs=2)) == numbers(local['heat'])


@pytest.mark.graph
def test_reproduce_runs_its_tasks_on_the_cluster(cluster, tmp_path, monkeypatch):
    import types
    from delaystab_ros.reproduce import common, driver

    def make(R, cfg, out):
        return common.section(1, 'fake.png', 'computed', 'numbers', '**Holds.**', True,
                              {'value': R['t1'] + R['t2']})
    fig = types.SimpleNamespace(KEY=1, PNG='fake.png', TITLE='fake', CAPTION='caption',
                                tasks=lambda cfg: [common.Task('t1', float, ('2.5',), 2.0),
                                                   common.Task('t2', abs, (-1.25,), 1.0)],
                                make=make)
    monkeypatch.setattr(driver, 'FIGURES', [fig])
    rep = driver.reproduce(str(tmp_path), quick=True, progress=False,
                           scheduler=cluster.scheduler_address)
    assert rep['figures']['1']['value'] == 3.75 and rep['jobs'] == 2
    assert f'2 worker(s) of the dask scheduler {cluster.scheduler_address}' in \
        (tmp_path / 'REPORT.md').read_text()


@pytest.mark.graph
def test_a_local_worker_keeps_its_graphs_from_task_to_task():
    from delaystab_ros.graph.ensembles import run_ensemble
    import numpy as np
    cells = [{'delay': d, 'step': 1e-2, 'duration': 1.0, 'read': False} for d in (0.1, 0.05, 0.1)]
    states = np.array([[1.0, 0.0, 0.3], [0.5, -0.2, 0.1]])
    with seam.executor(1) as pool:
        kept = [pool.submit(run_ensemble, states, **c).result() for c in cells]
    # One graph for the three tasks: its runs are 1, 2, 3 (a graph a task: 1, 1, 1).
    assert [r.summary['run'] for r in kept] == [1, 2, 3]
    for cell, got in zip(cells, kept):
        alone = run_ensemble(states, **cell)
        assert got.summary['final_state'] == alone.summary['final_state']
        assert got.summary['rate'] == alone.summary['rate']
    assert kept[0].summary['final_state'] == kept[2].summary['final_state']
    assert kept[0].summary['final_state'] != kept[1].summary['final_state']


@pytest.mark.graph
def test_the_graphs_a_worker_keeps_are_bounded_newest_kept():
    from delaystab_ros.graph import ensembles
    import numpy as np
    steps = (1e-2, 2e-2, 5e-3, 4e-2, 1e-2, 2.5e-2, 1e-2)   # a graph a step, 1e-2 thrice
    try:
        for h in steps:
            with ensembles.worker_graph_sessions():
                run = ensembles.run_ensemble(np.array([[1.0, 0.0, 0.3]]), delay=0.1,
                                             step=h, duration=0.2, read=False)
            assert ensembles.kept_graphs() <= ensembles.MAX_KEPT_GRAPHS
        # The fifth graph (2.5e-2) closed the least recently used (2e-2), not the oldest
        # (1e-2, used again just before): 1e-2's graph runs its third run.
        assert ensembles.kept_graphs() == ensembles.MAX_KEPT_GRAPHS == 4
        assert run.summary['run'] == 3 and run.summary['complete'] is True
    finally:
        ensembles.close_kept_graphs()
    assert ensembles.kept_graphs() == 0


@pytest.mark.graph
def test_a_server_that_is_not_a_scheduler_is_refused_within_the_timeout(cluster):
    worker = next(iter(cluster.scheduler.workers))
    with pytest.raises(seam.SchedulerError, match='dask Worker, not a scheduler'):
        seam.check_scheduler(worker)
    with socket.socket() as silent:    # accepts connections, never answers
        silent.bind(('127.0.0.1', 0))
        silent.listen(4)
        with pytest.raises(seam.SchedulerError, match='no dask scheduler answered there '
                                                      'within 0.5 s'):
            with seam.executor(scheduler=f'127.0.0.1:{silent.getsockname()[1]}', timeout=0.5):
                pass


@pytest.mark.graph
def test_importing_the_cli_and_the_seam_does_not_import_dask():
    code = ('import sys, delaystab_ros.cli, delaystab_ros.experiments.executor; '
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('dask', 'distributed')))")
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == '[]'
