"""
The node graph as an entry of the engine table (``ENGINES['ros']``).

One :class:`~delaystab_ros.core.engines.Problem` is one sim-mode run of the
graph: the members are the plant's batch, per-member gains are the
controller's ``alphas``, the relay holds the one delay.  The record is read
back into the same :class:`~delaystab_ros.core.engines.Solution` the other
engines return.  Inside :func:`.ensembles.graph_sessions` successive problems
reuse one graph.
"""
from __future__ import annotations

import numpy as np

from .ensembles import run_ensemble
from ..core.engines import Engine, history_kind, Solution


# What the monitor records (the rest of a run is set by the problem itself).
OPTIONS = ('record_members', 'record_every', 'fit_window', 'read')


class GraphEngine(Engine):
    """The plant -> relay -> controller -> plant graph, in process, sim mode."""

    name = 'ros'

    def limits(self, problem):
        why = []
        d = np.asarray(problem.delay, dtype=float)
        if d.ndim and d.size and np.any(d != d.flat[0]):
            why.append('one delay per run: the relay is one link and a message has one stamp '
                       '(the time its samples were taken)')
        a = np.asarray(problem.alpha, dtype=float)
        kind = history_kind(problem.history)
        if a.ndim and a.size and np.any(a != a.flat[0]) and kind != 'constant':
            why.append(f'per-member alphas with history {kind!r}: the relay builds the iota '
                       "slopes with one alpha; use history 'constant'")
        if not isinstance(problem.history, str):
            why.append('a History object: the relay builds its history from a name')
        unknown = set(problem.options) - set(OPTIONS)
        if unknown:
            why.append(f'options {sorted(unknown)} are not options of the graph '
                       f'(it takes {", ".join(OPTIONS)})')
        return why

    def simulate(self, problem):
        self.check(problem)
        a = np.asarray(problem.alpha, dtype=float)
        alphas = None if a.ndim == 0 else [float(v) for v in a]
        alpha = float(a) if a.ndim == 0 else float(a.flat[0])
        delay = float(np.ravel(problem.delay)[0])
        opts = problem.options
        read = bool(opts.get('read', True))
        run = run_ensemble(problem.initial_states, delay=delay, alpha=alpha, alphas=alphas,
                           step=problem.sampling_step, duration=float(problem.t_final),
                           system=problem.system.family, n=problem.system.n,
                           history=problem.history, order=problem.order,
                           record_members=int(opts.get('record_members', problem.batch)),
                           record_every=int(opts.get('record_every', 1)),
                           fit_window=tuple(opts.get('fit_window', ())), read=read)
        s = run.summary
        final = np.asarray(s['final_state'], dtype=float).reshape(problem.batch, -1)
        y = np.moveaxis(run.trajectories, 1, 2) if read else np.zeros((0, 0, 0))
        rates = None
        if opts.get('fit_window'):
            rates = np.array([np.nan if r is None else float(r) for r in s['rate']])
        complete = bool(s.get('complete', True))
        switches = None
        if read:
            # The monitor logs when an entry of Y changed sign in the state; the
            # control switches one effective delay later (as the other engines count).
            d, t_final = run.effective_delay, float(problem.t_final)
            switches = [s[s <= t_final + 1e-9] for s in
                        (run.member_switch_times(m) + d for m in range(problem.batch))]
        return Solution(t=run.t if read else None, y=y, final_state=final,
                        n_switches=np.asarray(s['switches'], dtype=int).reshape(-1),
                        switch_times=switches,
                        step=run.step, engine=self.name,
                        converged=np.asarray(s['converged'], dtype=bool).reshape(-1),
                        fitted_rate=rates, status=0 if complete else -1,
                        message='ok' if complete else f"record not complete: {s.get('status')}",
                        raw=run)
