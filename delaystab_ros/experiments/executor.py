"""
The one seam through which sweeps and ``reproduce`` hand out their tasks.

:func:`executor` yields a :class:`concurrent.futures.Executor`: spawned local
worker processes by default, or the workers of a dask.distributed scheduler
when its address is given (``--scheduler ADDRESS``).  Both are the standard
concurrent.futures interface (dask through ``Client.get_executor``), so the
callers keep one code path.  :func:`map_cells` runs a sweep's cells through it
(or in this process, one graph for every cell, when there is nothing to spread)
and returns their results in order: the same numbers either way, since every
cell is a deterministic function of its arguments.

Why dask.distributed rather than Ray: it is pure Python (wheels with no
compiled core or extra daemons), its client is a concurrent.futures Executor,
a ``LocalCluster`` starts in-process for the tests, and its scheduler and
workers are two plain commands (``dask scheduler``, ``dask worker ADDRESS``).
Ray brings its own object store and raylet daemons and its own task API.

dask is imported only when a scheduler address is given: the local path and
``import delaystab_ros.cli`` stay light, and dask stays optional (test and
cluster runs; rosdep has no key for it, see docs/ARCHITECTURE.md).

Graph tasks (engine 'ros') reserve their DDS domain id per graph through
domain_coordinator, machine-wide, so they run in local workers and in dask
workers alike; a worker process runs one task at a time (:func:`run_in_worker`),
since rclpy graphs and matplotlib are not made to share a process between threads.
A local worker keeps its graphs from task to task
(:func:`~delaystab_ros.graph.ensembles.worker_graph_sessions`): a graph of its own
cost a task 60 to 240 ms, more than most of reproduce's graph runs take.
"""
from __future__ import annotations

import asyncio
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
import contextlib
import multiprocessing as mp
import os
import re
import socket
import threading

from ..graph.ensembles import graph_sessions, worker_graph_sessions

SCHEMES = ('tcp', 'tls', 'ws', 'wss')
CONNECT_TIMEOUT_S = 10.0   # a scheduler that answers at all answers within a second
ADDRESS = re.compile(r'^(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://)?'
                     r'(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>[0-9]{1,5})/?$')
EXPECTED = (f'a dask scheduler address [SCHEME://]HOST:PORT (SCHEME one of '
            f'{", ".join(SCHEMES)}; e.g. tcp://10.0.0.5:8786)')
INSTALL = 'pip install -r requirements.txt (the distributed package)'


class SchedulerError(ValueError):
    """The scheduler address is malformed, unreachable, or dask.distributed is missing."""


def parse_address(address):
    """
    Split a scheduler address into (scheme, host, port).

    Parameters
    ----------
    address : str
        ``[SCHEME://]HOST:PORT``; no scheme means tcp, as for dask itself.

    Returns
    -------
    tuple of (str, str, int)

    Raises
    ------
    SchedulerError
        Naming what was expected.

    """
    m = ADDRESS.match(address.strip()) if isinstance(address, str) else None
    if m is None:
        raise SchedulerError(f'expected {EXPECTED}, got {address!r}')
    scheme = (m['scheme'] or 'tcp').lower()
    if scheme not in SCHEMES:
        raise SchedulerError(f'expected {EXPECTED}, got scheme {scheme!r} in {address!r}')
    port = int(m['port'])
    if not 1 <= port <= 65535:
        raise SchedulerError(f'expected {EXPECTED} with a port in [1, 65535], got {address!r}')
    return scheme, m['host'].strip('[]'), port


def check_scheduler(address, timeout=CONNECT_TIMEOUT_S):
    """
    Check that a dask scheduler answers at ``address``; return its address and workers.

    In turn: the address must parse (:func:`parse_address`), dask.distributed
    must be installed, something must accept a TCP connection at HOST:PORT (a
    plain probe: a refused port fails at once, where dask's own connect
    retries for the whole timeout), and it must answer dask's ``identity``
    call as a Scheduler (not a worker's port, not another server) within
    ``timeout`` (dask's client bounds the connection, not the reply).

    Returns
    -------
    tuple of (str, int)
        The address with its scheme (``tcp://`` when it had none), and the
        number of workers the scheduler has now.

    Raises
    ------
    SchedulerError
        With the reason, in words for the user.

    """
    import importlib.util
    scheme, host, port = parse_address(address)
    if importlib.util.find_spec('distributed') is None:
        raise SchedulerError(f'a scheduler needs dask.distributed, which is not installed: '
                             f'{INSTALL}')
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except socket.gaierror as exc:
        raise SchedulerError(f'{address}: unknown host {host!r} ({exc.strerror or exc})') \
            from None
    except (socket.timeout, TimeoutError):
        raise SchedulerError(f'{address}: no answer within {timeout:g} s') from None
    except OSError as exc:
        raise SchedulerError(f'{address}: no scheduler reachable ({exc.strerror or exc})') \
            from None
    full = f'{scheme}://{host if ":" not in host else f"[{host}]"}:{port}'
    try:
        info = _in_own_loop(_identity(full, timeout))
    except (asyncio.TimeoutError, TimeoutError):   # before OSError, its base class
        raise SchedulerError(f'{address}: no dask scheduler answered there within '
                             f'{timeout:g} s') from None
    except OSError as exc:
        raise SchedulerError(f'{address}: not a dask scheduler ({exc})') from None
    kind = info.get('type') if isinstance(info, dict) else None
    if kind != 'Scheduler':
        raise SchedulerError(f'{address}: that is a dask {kind or "server"}, not a scheduler '
                             '(give the address the scheduler printed)')
    return full, int(info.get('n_workers', len(info.get('workers', ()))))


async def _identity(address, timeout):
    from distributed.core import rpc
    from distributed.security import Security
    # The TLS settings of dask's config, as the Client would take them (tls:// addresses).
    args = Security().get_connection_args('client')
    async with rpc(address, timeout=timeout, connection_args=args) as scheduler:
        return await asyncio.wait_for(scheduler.identity(), timeout)


def _in_own_loop(coro):
    # A thread of its own: asyncio.run refuses to start inside a running loop (a notebook).
    with ThreadPoolExecutor(max_workers=1) as thread:
        return thread.submit(asyncio.run, coro).result()


def worker_init(log_dir=None):
    """
    Prepare a local worker process: ROS discovery on this host, Agg plots, its output.

    With ``log_dir`` the worker's stdout and stderr (rclpy's node logs) go to
    ``log_dir/worker-PID.log``; without, its stdout goes to stderr, so that
    what the main process prints on stdout (``--json``) stays its own.
    """
    global _LOCAL_WORKER
    _LOCAL_WORKER = True
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('MPLBACKEND', 'Agg')
    if log_dir is None:
        os.dup2(2, 1)
        return
    path = os.path.join(log_dir, f'worker-{os.getpid()}.log')
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)


_ONE_AT_A_TIME = threading.Lock()
_LOCAL_WORKER = False   # set by worker_init: this process is a worker of our own pool


def run_in_worker(fn, *args, **kwargs):
    """
    Call ``fn(*args, **kwargs)`` in a worker: one task at a time per process.

    A dask worker runs tasks on threads (``--nthreads``); two graph runs
    would then share one process, which rclpy's contexts and matplotlib's
    state are not made for, so the tasks of one process queue here (start dask
    workers with ``--nthreads 1`` and as many processes as wanted).  The
    environment of :func:`worker_init` is set here too: a dask worker never
    ran it.
    """
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('MPLBACKEND', 'Agg')
    # A local worker keeps its graphs from task to task; a dask worker's serve other
    # callers too, so each task there gets graphs of its own.
    graphs = worker_graph_sessions() if _LOCAL_WORKER else graph_sessions()
    with _ONE_AT_A_TIME, graphs:
        return fn(*args, **kwargs)


class Pool(Executor):
    """
    A concurrent.futures Executor whose tasks run through :func:`run_in_worker`.

    Attributes
    ----------
    workers : int
        Worker processes (local) or the scheduler's workers when it was reached.
    where : str
        'local processes' or the scheduler's address.

    """

    def __init__(self, inner, workers, where):
        self.inner, self.workers, self.where = inner, workers, where

    def submit(self, fn, /, *args, **kwargs):
        """Schedule ``fn(*args, **kwargs)``; returns a concurrent.futures.Future."""
        return self.inner.submit(run_in_worker, fn, *args, **kwargs)

    def shutdown(self, wait=True, *, cancel_futures=False):
        """Shut the inner executor down (dask's cancels what is pending unless ``wait``)."""
        if isinstance(self.inner, ProcessPoolExecutor):
            self.inner.shutdown(wait=wait, cancel_futures=cancel_futures)
        else:
            self.inner.shutdown(wait=wait and not cancel_futures)


def default_jobs():
    """Local worker processes when none is asked for: min(2, CPUs)."""
    return max(1, min(2, os.cpu_count() or 1))


@contextlib.contextmanager
def executor(jobs=None, scheduler=None, *, log_dir=None, timeout=CONNECT_TIMEOUT_S):
    """
    Yield the Executor that tasks are submitted to, and shut it down after the block.

    Parameters
    ----------
    jobs : int, optional
        Local worker processes (spawned; default :func:`default_jobs`).
        Ignored with a scheduler: its workers are what there is.
    scheduler : str, optional
        A dask.distributed scheduler address; dask is imported only then.
    log_dir : str, optional
        Local workers write their output there (:func:`worker_init`).
    timeout : float
        Seconds to reach the scheduler and complete the handshake.

    Yields
    ------
    Pool
        A concurrent.futures Executor.

    Raises
    ------
    SchedulerError
        The scheduler cannot be used (:func:`check_scheduler`), or did not
        answer as a dask scheduler within ``timeout``.

    """
    if scheduler is None:
        jobs = int(jobs) if jobs else default_jobs()
        inner = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context('spawn'),
                                    initializer=worker_init, initargs=(log_dir,))
        pool = Pool(inner, jobs, 'local processes')
    else:
        address, workers = check_scheduler(scheduler, timeout)
        from distributed import Client
        try:
            client = Client(address, timeout=f'{timeout}s', set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise SchedulerError(f'{scheduler}: the scheduler answered, then the client could '
                                 f'not connect ({type(exc).__name__}: {exc})') from None
        # pure=False: a task is run each time it is submitted, never taken from a cache.
        pool = Pool(client.get_executor(pure=False), workers, address)
    failed = True
    try:
        yield pool
        failed = False
    finally:
        pool.shutdown(wait=not failed, cancel_futures=failed)
        if scheduler is not None:
            client.close()


def spread(jobs=None, scheduler=None):
    """Tell whether a sweep's cells go to workers: more than one job, or a scheduler."""
    return scheduler is not None or (jobs is not None and int(jobs) > 1)


def map_cells(func, cells, *, jobs=None, scheduler=None):
    """
    Return ``[func(*cell) for cell in cells]``, the cells spread over workers if asked.

    Parameters
    ----------
    func : callable
        A module-level function (it is pickled by name for the workers).
    cells : sequence of tuple
        The arguments of each call.
    jobs, scheduler
        As for :func:`executor`; with neither (or ``jobs=1``) the cells run
        here, in order, sharing one graph for the graph runs
        (:func:`~delaystab_ros.graph.ensembles.graph_sessions`).

    Returns
    -------
    list
        The results in the order of ``cells``, whichever worker ran each.

    """
    cells = list(cells)
    if not spread(jobs, scheduler) or not cells:
        with graph_sessions():
            return [func(*cell) for cell in cells]
    workers = min(int(jobs), len(cells)) if jobs else None
    with executor(workers, scheduler) as pool:
        futures = [pool.submit(func, *cell) for cell in cells]
        return [f.result() for f in futures]
