"""
Ensembles through the node graph: one sim-mode run of a batch, and graph sessions.

Through the graph an ensemble costs about as much as one member (one
JointState carries the whole batch): initial states are plant batch members,
gains are the controller's per-member ``alphas``.  The relay has ONE delay,
so a tau sweep is successive runs of one graph (:func:`graph_sessions`): the
delay is set on the relay and the plant is reset over its service.
"""
from __future__ import annotations

import atexit
import contextlib
import contextvars
from dataclasses import dataclass, field
import shutil
import tempfile

import numpy as np

from ..core.systems import make_system
from ..record import folder

DEFAULT_STEP = 1e-3


# --------------------------------------------------------------------------
# One graph run with an ensemble
# --------------------------------------------------------------------------

@dataclass
class GraphRun:
    """
    One sim-mode graph run of an ensemble, with its summary made per-member.

    ``summary`` is the monitor's summary with every per-member entry a list
    (the monitor reports scalars for a batch of one).  ``trajectories``
    (recorded members x samples x dim) and ``t`` are read from
    trajectory.csv, ``switch_rows`` (t, member, entry, sign) from switches.csv.
    """

    summary: dict
    directory: str
    wall_time: float
    steps: int
    step: float
    delay: float
    batch: int
    t: np.ndarray = None
    trajectories: np.ndarray = None
    switch_rows: np.ndarray = None
    params: dict = field(default_factory=dict)

    @property
    def effective_delay(self) -> float:
        from ..core.sampled import delay_steps
        return delay_steps(self.delay, self.step) * self.step

    def member_switch_times(self, member):
        rows = self.switch_rows
        return rows[rows[:, 1] == member, 0] if rows.size else np.zeros(0)


_PER_MEMBER = ('converged', 'final_norm', 'rate', 'switches', 'final_state', 'z_final',
               'Y_final')


def _per_member_summary(summary):
    s = dict(summary)
    if int(s.get('batch', 1)) == 1:
        for k in _PER_MEMBER:
            if k in s:
                s[k] = [s[k]]
    return s


def read_records(directory):
    """Return (t, trajectories (members, samples, dim), switch rows (k, 4)) of a run folder."""
    _, data = folder.read_trajectory(directory)
    if data.size:
        members = np.unique(data[:, 1]).astype(int)
        t = data[data[:, 1] == members[0], 0]
        traj = np.stack([data[data[:, 1] == m, 2:] for m in members])
    else:
        t, traj = np.zeros(0), np.zeros((0, 0, 0))
    switches = folder.read_switches(directory)
    return t, traj, switches if switches.size else np.zeros((0, 4))


def run_ensemble(states, *, delay, alpha=1.0, alphas=None, step=DEFAULT_STEP, duration=20.0,
                 system='planar', n=None, history='iota+', order='consistent', record_members=1,
                 record_every=1, fit_window=(), read=True, out_dir=None,
                 executor='events') -> GraphRun:
    """
    Run the node graph once (sim mode) on a batch of initial states.

    Parameters
    ----------
    states : array_like (batch, dim)
        Plant batch members.
    delay : float
        The relay's one delay (a whole number of steps, see core.sampled.delay_steps).
    alpha : float
        Controller gain, and the alpha the relay builds the iota slopes with.
    alphas : sequence, optional
        One controller gain per member (the controller parameter ``alphas``).
        With more than one distinct value only history 'constant' is allowed
        (the relay's iota slopes use the single ``alpha``).
    step : float
        Sampling step h of the plant.
    duration : float
        Length of the run (the plant's ``duration``).
    system, n : str, int or None
        The plant's system by registry name; n for 'son'/'sln'.
    history : str
        The relay's history (default 'iota+').
    order : {'consistent', 'printed'}
        Order of the controller's law.
    record_members, record_every : int
        What the monitor writes in full.
    fit_window : sequence of float
        The monitor's ``fit_window`` [t0, t1]; empty: the second half of the run.
    read : bool
        Read trajectory.csv and switches.csv back into the result.
    out_dir : str, optional
        Keep the record there; default: a temporary folder removed afterwards.
    executor : {'events', 'single'}
        The rclpy executor the graph spins on.

    """
    from ..graph.params import graph_params
    from ..graph.runner import run_graph
    sysobj = make_system(system, n)
    P = np.atleast_2d(np.asarray(states, dtype=float))
    sysobj.check_state(P)
    if alphas is not None:
        alphas = [float(a) for a in np.ravel(alphas)]
        if len(alphas) != P.shape[0]:
            raise ValueError(f'alphas has {len(alphas)} values for {P.shape[0]} members')
        if history != 'constant' and len(set(alphas)) > 1:
            raise ValueError(
                f'history {history!r} with an alpha ensemble: the relay builds the iota slopes '
                'with ONE alpha, so members with another alpha would not get their own iota '
                "history; use history 'constant' for alpha ensembles")
    in_session = out_dir is None and _SESSIONS.get() is not None
    tmp = None
    if out_dir is None and not in_session:
        tmp = out_dir = tempfile.mkdtemp(prefix='delaystab_sweep_')
    res = None
    try:
        params = graph_params(alpha, delay, P.ravel(), step=step, duration=duration,
                              history=history, system=sysobj.family, n=sysobj.n, order=order,
                              out_dir=_SESSION_DIR if in_session else out_dir,
                              record_every=record_every, fit_window=fit_window)
        params['monitor']['record_members'] = int(max(1, min(record_members, P.shape[0])))
        # Set even when empty: in a session the last run's gains would stay otherwise.
        params['controller']['alphas'] = alphas if alphas is not None else []
        res = _session_run(params, executor) if in_session else run_graph(params,
                                                                          executor=executor)
        out = GraphRun(summary=_per_member_summary(res.summary), directory=res.directory,
                       wall_time=float(res.wall_time), steps=int(res.steps), step=float(step),
                       delay=float(delay), batch=int(P.shape[0]), params=params)
        if read:
            out.t, out.trajectories, out.switch_rows = read_records(res.directory)
        return out
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        elif in_session and res is not None:
            shutil.rmtree(res.directory, ignore_errors=True)  # read; disk stays bounded


# The graphs of the active graph_sessions() block, one per (system, n, step,
# executor): a context variable, so the block is what turns sessions on, for
# the code it runs and nothing else (no module state outlives it).
_SESSIONS = contextvars.ContextVar('delaystab_graph_sessions', default=None)
_SESSION_DIR = '<the session folder>'  # stands in for out_dir until the session's is known


@contextlib.contextmanager
def graph_sessions():
    """
    Share one graph among the sweeps' graph runs within the block.

    Within the block, the graph runs of the sweeps share one graph per (system,
    n, step, executor): successive runs over the plant's reset service, the delay,
    gains and initial states set as parameters before each reset, instead of a
    new graph (discovery, matching) per run.  Re-entrant.
    """
    if _SESSIONS.get() is not None:
        yield
        return
    sessions = {}
    token = _SESSIONS.set(sessions)
    try:
        yield
    finally:
        _SESSIONS.reset(token)
        _close_sessions(sessions)


# A local worker's graphs (worker_graph_sessions): kept from task to task, the least
# recently used first out of MAX_KEPT_GRAPHS, closed at exit.
_WORKER_SESSIONS: dict = {}
_WORKER_EXIT = []   # [True] once their closing at exit is registered
MAX_KEPT_GRAPHS = 4


@contextlib.contextmanager
def worker_graph_sessions():
    """
    :func:`graph_sessions` whose graphs outlive the block, for the process's next tasks.

    A local worker of ``reproduce`` runs some fifty graph tasks: a graph of their
    own cost each 60 to 240 ms of discovery and matching, a run of the one the
    worker keeps ~1.5 ms.  At most MAX_KEPT_GRAPHS are kept (the least recently
    used is closed first); the rest are closed when the process exits (a local
    worker lives as long as its pool).  Not for a long-lived process serving many
    callers (a dask worker): it would hold graphs and DDS domain ids between them.
    """
    if _SESSIONS.get() is not None:
        yield
        return
    if not _WORKER_EXIT:
        _WORKER_EXIT.append(True)
        atexit.register(_close_sessions, _WORKER_SESSIONS)
    token = _SESSIONS.set(_WORKER_SESSIONS)
    try:
        yield
    finally:
        _SESSIONS.reset(token)
        # Bounded: a sweep over many steps or systems keeps the newest graphs only.
        while len(_WORKER_SESSIONS) > MAX_KEPT_GRAPHS:
            oldest = next(iter(_WORKER_SESSIONS))
            _close_sessions({oldest: _WORKER_SESSIONS.pop(oldest)})


def kept_graphs() -> int:
    """Return how many graphs this process keeps for its next tasks (worker_graph_sessions)."""
    return len(_WORKER_SESSIONS)


def close_kept_graphs():
    """Close the graphs :func:`worker_graph_sessions` keeps (as the process's exit does)."""
    _close_sessions(_WORKER_SESSIONS)


def _close_sessions(sessions):
    """Close each graph and remove its folder; one that fails to close does not stop the rest."""
    for session, tmp in list(sessions.values()):
        try:
            session.close()
        except Exception:  # noqa: BLE001 - a graph half gone still has its folder removed
            pass
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    sessions.clear()


def _alphas_change_batch(session, params) -> bool:
    """Tell whether ``params`` give per-member gains for another member count than before."""
    # The session's key fixes the system: member counts differ as state lengths do.
    last = session.plant.get_parameter('initial_state').value
    return bool(params['controller']['alphas']) and \
        len(last) != len(params['plant']['initial_state'])


def _session_run(params, executor):
    from ..graph.runner import GraphSession
    plant = params['plant']
    key = (plant['system'], plant['n'], plant['step'], executor)
    delay = params['delay_relay']['delay']
    sessions = _SESSIONS.get()
    entry = sessions.pop(key, None)
    if entry is not None:
        sessions[key] = entry   # the most recently used last (worker_graph_sessions' bound)
    if entry is not None and (entry[0].params['delay_relay']['max_delay'] < delay or
                              _alphas_change_batch(entry[0], params)):
        # The relay keeps max_delay of history: a longer delay needs more.  The
        # controller checks per-member gains against the members of the run it
        # knows, so gains for another number of members need a graph of their own.
        del sessions[key]
        _close_sessions({key: entry})
        entry = None
    try:
        if entry is None:
            tmp = tempfile.mkdtemp(prefix='delaystab_session_')
            params['monitor']['out_dir'] = tmp
            try:
                session = GraphSession(params, executor=executor)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
            sessions[key] = entry = (session, tmp)
            return entry[0].run()
        params['monitor']['out_dir'] = entry[1]
        changes = {k: dict(v) for k, v in params.items()}
        del changes['monitor']['out_dir'], changes['delay_relay']['max_delay']
        return entry[0].run(changes)
    except BaseException:
        # A graph a run failed in is not given to the next run: a fresh one is.
        if entry is not None and sessions.get(key) is entry:
            del sessions[key]
            _close_sessions({key: entry})
        raise
