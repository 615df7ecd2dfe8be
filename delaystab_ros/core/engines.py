"""
The engine table: one problem description, one ``simulate`` per engine.

Like ``scipy.integrate.solve_ivp``'s ``METHODS``, :data:`ENGINES` maps a name
to an engine, and every engine takes the same :class:`Problem` and returns the
same :class:`Solution`:

* ``'reference'`` -- the continuous DDE engine (:func:`.dde.solve_dde`):
  switches located on every entry of Y, order ``degree + 1``.
* ``'sampled'`` -- the sampled-data twin (:func:`.sampled.simulate_sampled`):
  the zero-order-hold loop with sampling ``step``, what the node graph
  computes.
* ``'ros'`` -- the node graph itself in sim mode
  (:mod:`delaystab_ros.graph.engine`, loaded on first use so that this module
  imports nothing from rclpy).

An engine says what it cannot do (:meth:`Engine.limits`) instead of callers
branching on its name: one delay per run, tau = 0, per-member alphas with an
iota history, output times.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
import importlib

import numpy as np

from .convergence import converged
from .dde import solve_dde
from .history import History
from .sampled import simulate_sampled

DEFAULT_SAMPLED_STEP = 1e-3


@dataclass(frozen=True)
class Problem:
    """
    One delayed-feedback run of a batch of members.

    Attributes
    ----------
    system : CartanSystem
    initial_states : ndarray (batch, dim)
        phi(0) of every member.
    alpha : float or ndarray (batch,)
        The law's gain; one per member allowed.
    delay : float or ndarray (batch,)
        tau; per member only where an engine allows it.
    t_final : float
    history : str or History
        'iota+', 'iota-', 'iota', 'constant' (:mod:`.history`), or a History.
    order : {'consistent', 'printed'}
    step : float, optional
        Sampling step of 'sampled' and 'ros' (default 1e-3); the reference
        engine's accuracy is set by ``options`` (steps_per_delay, degree).
    t_eval : ndarray, optional
        Output times (the reference engine); the others record their grid.
    options : dict
        Engine-specific options, passed on as they are.

    """

    system: object
    initial_states: np.ndarray
    alpha: object
    delay: object
    t_final: float
    history: object = 'iota+'
    order: str = 'consistent'
    step: float | None = None
    t_eval: np.ndarray | None = None
    options: dict = field(default_factory=dict)

    def __post_init__(self):
        p = np.atleast_2d(np.asarray(self.initial_states, dtype=float))
        self.system.check_state(p)
        object.__setattr__(self, 'initial_states', p)

    @property
    def batch(self) -> int:
        return self.initial_states.shape[0]

    @property
    def sampling_step(self) -> float:
        return DEFAULT_SAMPLED_STEP if self.step is None else float(self.step)

    def with_options(self, **changes):
        return replace(self, **changes)


@dataclass
class Solution:
    """
    What every engine returns (fields after ``scipy.integrate.OdeResult``).

    Attributes
    ----------
    t : ndarray (n_points,)
    y : ndarray (batch, dim, n_points)
    final_state : ndarray (batch, dim)
    n_switches : ndarray of int (batch,)
        Control switches in [0, t_final] ('ros': the monitor's count of sign
        changes of Y in the recorded states, every member).
    switch_times : list of ndarray or None
        Per member, the times in [0, t_final] the control switched ('ros': the
        monitor's sign changes plus the effective delay, for the members it
        records, empty for the others; None when the record was not read).
    y : for 'ros' only the members the monitor records (``record_members``).
    step : float or None
        The engine's step (sampling step, or the reference grid's).
    engine : str
    converged : ndarray of bool (batch,)
        The monitor's convergence rule (:func:`.convergence.converged`), with
        the largest ||state|| the engine recorded as its scale; the graph's
        own monitor decides for 'ros'.
    fitted_rate : ndarray (batch,) or None
        The decay rate an engine measured in flight (the monitor's fit over
        every step of its ``fit_window``); None where the caller fits ``y``.
    status : int
        0 when every member stayed finite.
    message : str
    raw : object
        The engine's own result (DDEResult, SampledResult, GraphRun).

    """

    t: np.ndarray
    y: np.ndarray
    final_state: np.ndarray
    n_switches: np.ndarray
    switch_times: list
    step: float | None
    engine: str
    converged: np.ndarray = None
    fitted_rate: np.ndarray = None
    status: int = 0
    message: str = 'ok'
    raw: object = None

    @property
    def success(self) -> bool:
        return self.status == 0


class Engine:
    """An entry of :data:`ENGINES`; subclasses implement :meth:`simulate`."""

    name = ''

    def limits(self, problem: Problem) -> list[str]:
        """Why this engine cannot run ``problem`` (empty when it can)."""
        return []

    def check(self, problem: Problem):
        """Raise a ValueError naming every limit ``problem`` runs into."""
        why = self.limits(problem)
        if why:
            raise ValueError(f'engine {self.name!r} cannot run this problem: ' + '; '.join(why))

    def simulate(self, problem: Problem) -> Solution:
        raise NotImplementedError


def _converged(problem, y, final_state):
    scale = np.linalg.norm(y, axis=1).max(axis=-1) if y.size else None
    return converged(problem.system, problem.initial_states, final_state, scale)


def _one_delay(problem):
    d = np.asarray(problem.delay, dtype=float)
    return d.ndim == 0 or d.size == 0 or bool(np.all(d == d.flat[0]))


class ReferenceEngine(Engine):
    """The continuous DDE engine (:func:`.dde.solve_dde`)."""

    name = 'reference'

    def limits(self, problem):
        why = []
        if not _one_delay(problem):
            why.append('one delay per run (its grid is aligned with the delay): group the '
                       'members by delay')
        elif float(np.ravel(problem.delay)[0]) == 0.0 and \
                (problem.system.n_x, problem.system.n_y) != (2, 1):
            why.append(f'tau = 0 has a closed form only for the planar system, not '
                       f'{problem.system.name} (use the sampled engine)')
        return why

    def simulate(self, problem):
        self.check(problem)
        res = solve_dde(problem.system, problem.alpha, problem.delay, problem.initial_states,
                        problem.t_final, history=problem.history, order=problem.order,
                        t_eval=problem.t_eval, **problem.options)
        t_final = float(problem.t_final)
        switches = [s[s <= t_final] for s in res.switch_times]
        return Solution(t=res.t, y=res.y, final_state=res.final_state,
                        n_switches=np.array([s.size for s in switches]), switch_times=switches,
                        step=res.step, engine=self.name,
                        converged=_converged(problem, res.y, res.final_state),
                        status=res.status, message=res.message, raw=res)


class SampledEngine(Engine):
    """The sampled-data twin (:func:`.sampled.simulate_sampled`)."""

    name = 'sampled'

    def simulate(self, problem):
        self.check(problem)
        h = problem.sampling_step
        res = simulate_sampled(problem.system, problem.alpha, problem.delay,
                               problem.initial_states, problem.t_final, h,
                               history=problem.history, order=problem.order, **problem.options)
        return Solution(t=res.t, y=res.y, final_state=res.final_state,
                        n_switches=res.switch_counts, switch_times=res.switch_times, step=h,
                        engine=self.name,
                        converged=_converged(problem, res.y, res.final_state),
                        status=res.status, message=res.message, raw=res)


class _Deferred(Engine):
    """An engine whose module is imported on first use (the graph needs rclpy)."""

    def __init__(self, name, module, attribute):
        self.name, self._where = name, (module, attribute)
        self._engine = None

    def _load(self):
        if self._engine is None:
            module, attribute = self._where
            self._engine = getattr(importlib.import_module(module), attribute)()
        return self._engine

    def limits(self, problem):
        return self._load().limits(problem)

    def simulate(self, problem):
        return self._load().simulate(problem)


ENGINES = {
    'reference': ReferenceEngine(),
    'sampled': SampledEngine(),
    'ros': _Deferred('ros', 'delaystab_ros.graph.engine', 'GraphEngine'),
}


def get_engine(name: str) -> Engine:
    """Return the engine called ``name``; ValueError listing the names otherwise."""
    try:
        return ENGINES[name]
    except (KeyError, TypeError):
        raise ValueError(f'unknown engine {name!r}; expected one of {", ".join(ENGINES)}') \
            from None


def simulate(problem: Problem, engine: str = 'reference') -> Solution:
    """Run ``problem`` on the engine called ``engine``."""
    return get_engine(engine).simulate(problem)


def history_kind(history) -> str:
    """Return the name of a history (a History's kind, or the string itself)."""
    return history.kind if isinstance(history, History) else str(history)
