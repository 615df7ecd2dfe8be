"""
The unicycle (a differential-drive robot) parked by the Brockett law, under delay.

A pose p = (x, y, theta) moves as

    dx/dt = v cos theta,   dy/dt = v sin theta,   dtheta/dt = omega

under the forward speed v and the turn rate omega.  In the coordinates

    x1 = theta,  x2 = x cos theta + y sin theta,  q = x sin theta - y cos theta,
    x3 = theta x2 - 2 q,

with the inputs u1 = omega, u2 = v - omega q (so v = u2 + u1 q), it is the
package's planar system (:func:`.systems.planar`, dx3/dt = x1 u2 - x2 u1):
dq/dt = omega x2, so dx2/dt = v - omega q = u2 and
dx3/dt = omega x2 + theta u2 - 2 omega x2 = x1 u2 - x2 u1.  The map is a
diffeomorphism for theta in R; the law sees the heading error wrapped into
(-pi, pi], so its input jumps when the heading error crosses pi.

Parking at a goal pose g = (xg, yg, thg) applies the maps to the pose in the
goal frame: e = R(-thg) (p - pg), heading error wrap(theta - thg).  v and
omega are body-frame rates, the same in every frame.

:class:`ParkingLaw` is the controller: the Brockett state of the (delayed)
pose it was sent, u = :func:`.feedback.feedback` (the package's one law), and
back to (v, omega) with the q of THE SAME pose: the controller knows no other.
Under a delay tau that q is tau old, so the loop is not the delayed Brockett
DDE of the other engines: in the present coordinates it applies
u1 = u1(t - tau), u2 = u2(t - tau) + u1(t - tau) (q(t - tau) - q(t)).  The
difference is of third order in the distance (q - q_d ~ tau omega x2), so near
the goal the two loops agree and the basin of the unicycle is no longer a cone
(:mod:`delaystab_ros.experiments.parking` measures how much).

Two engines:

* :func:`simulate_parking_sampled`, the sampled twin of the robot graph (the
  robot plant integrates held commands exactly, :func:`arc_step`; a relay
  delays the odometry by d = ceil(delay / step) steps in integer nanoseconds;
  the controller reads each pose back from its quaternion, :func:`read_back`);
* :func:`simulate_parking_reference`, the continuous delayed loop
  v(t), omega(t) = law(pose(t - tau)), pose(s) = pose(0) for s <= 0, by the
  method of steps with DOP853 and the switches located (docstring there).

Nothing here imports ROS.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field, fields
import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from .convergence import converged
from .dde import undelayed_planar_state
from .feedback import check_order, feedback, law_gain, law_matrix
from .sampled import round_half_up, SwitchLog
from .systems import planar

PLANAR = planar()
TWO_PI = 2.0 * math.pi
NS_PER_S = 10 ** 9
DEFAULT_OUTPUT_STEP = 0.01
ALPHA_RANGE = (0.0, 100.0)
# |a| below this: sin(a)/a by its series (error a^6/5040 < 1e-25), no 0/0 and no cancellation.
_SINC_SERIES = 1e-3


# --------------------------------------------------------------------------
# Angles and quaternions
# --------------------------------------------------------------------------

def wrap_angle(theta):
    """
    Return theta wrapped into (-pi, pi] (same shape; a float for a scalar).

    An angle already in (-pi, pi] is returned unchanged, bit for bit: the
    read-back of a pose must not move a heading that needed no wrapping.
    """
    th = np.asarray(theta, dtype=float)
    inside = (th > -math.pi) & (th <= math.pi)
    out = np.where(inside, th, math.pi - np.mod(math.pi - th, TWO_PI))
    return out[()]


def yaw_to_quaternion(theta):
    """Return (qz, qw) = (sin(theta/2), cos(theta/2)), the rotation about z by theta."""
    half = 0.5 * np.asarray(theta, dtype=float)
    return np.sin(half)[()], np.cos(half)[()]


def quaternion_to_yaw(qz, qw):
    """Return the yaw 2 atan2(qz, qw) of a rotation about z, wrapped into (-pi, pi]."""
    return wrap_angle(2.0 * np.arctan2(np.asarray(qz, dtype=float), np.asarray(qw, dtype=float)))


def read_back(pose):
    """
    Return the pose as a reader of its Odometry message gets it.

    (x, y, quaternion_to_yaw(*yaw_to_quaternion(theta))): the position as
    sent, the heading through the quaternion and wrapped, as the parking
    controller of the graph reads it.  Shape (..., 3).
    """
    p = np.asarray(pose, dtype=float)
    out = p.copy()
    out[..., 2] = quaternion_to_yaw(*yaw_to_quaternion(p[..., 2]))
    return out


# --------------------------------------------------------------------------
# Poses and Brockett coordinates
# --------------------------------------------------------------------------

def check_goal(goal):
    """Return the goal pose as a float array (3,); ValueError unless three finite numbers."""
    g = np.asarray(goal, dtype=float)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError(f'goal must be a pose (x, y, theta) of three finite numbers, '
                         f'got {goal!r}')
    return g


def check_poses(pose, name='pose'):
    """Return ``pose`` as a float array (..., 3); ValueError unless finite poses."""
    p = np.asarray(pose, dtype=float)
    if p.ndim == 0 or p.shape[-1] != 3:
        raise ValueError(f'{name} must have shape (..., 3) (x, y, theta), got shape {p.shape}')
    if not np.all(np.isfinite(p)):
        raise ValueError(f'{name} contains NaN or infinite values')
    return p


def goal_error(pose, goal=(0.0, 0.0, 0.0)):
    """
    Return the pose in the goal frame: (e_x, e_y, heading error in (-pi, pi]), (..., 3).

    e = R(-thg) (p - pg); the position error is hypot(e_x, e_y).
    """
    p = np.asarray(pose, dtype=float)
    g = check_goal(goal)
    c, s = math.cos(g[2]), math.sin(g[2])
    dx, dy = p[..., 0] - g[0], p[..., 1] - g[1]
    return np.stack([c * dx + s * dy, c * dy - s * dx, wrap_angle(p[..., 2] - g[2])], axis=-1)


def _frame(pose, goal):
    """(heading error, x2, q) of the pose in the goal frame."""
    e = goal_error(pose, goal)
    th = e[..., 2]
    ct, st = np.cos(th), np.sin(th)
    return th, e[..., 0] * ct + e[..., 1] * st, e[..., 0] * st - e[..., 1] * ct


def to_brockett(pose, goal=(0.0, 0.0, 0.0)):
    """
    Return the Brockett state (x1, x2, x3) of a pose, in the goal frame, shape (..., 3).

    x1 = heading error (wrapped into (-pi, pi]), x2 = e_x cos x1 + e_y sin x1,
    x3 = x1 x2 - 2 q with q = e_x sin x1 - e_y cos x1.
    """
    th, x2, q = _frame(pose, goal)
    return np.stack([th, x2, th * x2 - 2.0 * q], axis=-1)


def _pose_of(state, goal, theta_offset=0.0):
    """Return the pose of a Brockett state, heading x1 + thg + theta_offset (x1 not wrapped)."""
    X = np.asarray(state, dtype=float)
    g = check_goal(goal)
    x1, x2 = X[..., 0], X[..., 1]
    q = 0.5 * (x1 * x2 - X[..., 2])
    c1, s1 = np.cos(x1), np.sin(x1)
    ex, ey = x2 * c1 + q * s1, x2 * s1 - q * c1
    c, s = math.cos(g[2]), math.sin(g[2])
    return np.stack([g[0] + c * ex - s * ey, g[1] + s * ex + c * ey,
                     x1 + g[2] + theta_offset], axis=-1)


def from_brockett(state, goal=(0.0, 0.0, 0.0)):
    """
    Return the pose of a Brockett state (the inverse of :func:`to_brockett`), shape (..., 3).

    q = (x1 x2 - x3) / 2, e = (x2 cos x1 + q sin x1, x2 sin x1 - q cos x1),
    p = pg + R(thg) e, theta = wrap(x1) + thg.  to_brockett(from_brockett(X))
    is X for x1 in (-pi, pi] (up to rounding).
    """
    X = np.asarray(state, dtype=float)
    p = _pose_of(X, goal)
    p[..., 2] = wrap_angle(X[..., 0]) + check_goal(goal)[2]
    return p


def inputs_to_brockett(pose, v, omega, goal=(0.0, 0.0, 0.0)):
    """Return the Brockett inputs (u1, u2) = (omega, v - omega q) at a pose, shape (..., 2)."""
    _, _, q = _frame(pose, goal)
    v, omega = np.asarray(v, dtype=float), np.asarray(omega, dtype=float)
    u1, u2 = np.broadcast_arrays(omega, v - omega * q)
    return np.stack([u1, u2], axis=-1)


def brockett_to_inputs(pose, u, goal=(0.0, 0.0, 0.0)):
    """Return (v, omega) = (u2 + u1 q, u1) for Brockett inputs u (..., 2) at a pose."""
    _, _, q = _frame(pose, goal)
    u = np.asarray(u, dtype=float)
    v, omega = np.broadcast_arrays(u[..., 1] + u[..., 0] * q, u[..., 0])
    return v[()], omega[()]


def _sinc(a):
    """sin(a) / a, accurate for every a (its series where |a| is tiny)."""
    a = np.asarray(a, dtype=float)
    small = np.abs(a) < _SINC_SERIES
    safe = np.where(small, 1.0, a)
    a2 = a * a
    return np.where(small, 1.0 - a2 / 6.0 + a2 * a2 / 120.0, np.sin(safe) / safe)


def arc_step(pose, v, omega, dt):
    """
    Return the pose after ``dt`` under (v, omega) held constant: the exact arc, (..., 3).

    Written as x += v dt S cos(theta + omega dt / 2), y += v dt S sin(..),
    S = sin(omega dt / 2) / (omega dt / 2): the same numbers as
    v / omega (sin(theta + omega dt) - sin theta) etc. without their
    cancellation, and the straight line (S = 1) at omega = 0.  theta is not
    wrapped.
    """
    p = np.asarray(pose, dtype=float)
    v, omega = np.asarray(v, dtype=float), np.asarray(omega, dtype=float)
    dt = np.asarray(dt, dtype=float)
    half = 0.5 * omega * dt
    th = p[..., 2]
    ds = v * dt * _sinc(half)
    mid = th + half
    x, y, th = np.broadcast_arrays(p[..., 0] + ds * np.cos(mid), p[..., 1] + ds * np.sin(mid),
                                   th + omega * dt)
    return np.stack([x, y, th], axis=-1)


# --------------------------------------------------------------------------
# Limits and the law
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class Limits:
    """
    Speed and acceleration limits of a robot base; 0 means no limit (so does inf).

    Attributes
    ----------
    v_max : float
        |v| <= v_max [m/s].
    omega_max : float
        |omega| <= omega_max [rad/s].
    accel_max : float
        |v_k - v_{k-1}| <= accel_max * step [m/s^2].
    angular_accel_max : float
        |omega_k - omega_{k-1}| <= angular_accel_max * step [rad/s^2].

    """

    v_max: float = 0.0
    omega_max: float = 0.0
    accel_max: float = 0.0
    angular_accel_max: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            raw = getattr(self, f.name)
            try:
                value = float(raw)
            except (TypeError, ValueError):
                value = math.nan
            if isinstance(raw, bool) or not value >= 0:
                raise ValueError(f'{f.name} must be a number >= 0 (0 = no limit), got {raw!r}')
            object.__setattr__(self, f.name, value)

    @property
    def active(self) -> bool:
        """Tell whether any limit is on."""
        return any(0 < getattr(self, f.name) < math.inf for f in fields(self))

    @property
    def accelerations(self) -> bool:
        """Tell whether an acceleration limit is on (it needs the previous command)."""
        return any(0 < a < math.inf for a in (self.accel_max, self.angular_accel_max))

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def apply(self, v, omega, previous=None, step=None):
        """
        Return (v, omega) clipped to the speeds, then their change from ``previous`` limited.

        Parameters
        ----------
        v, omega : float or ndarray
            The command the law asks for.
        previous : (v, omega) pair or None
            The command sent before (each entry shaped like ``v``); None: the
            first command, whose change is not limited.
        step : float, optional
            The time between the two commands; needed when an acceleration
            limit is on and ``previous`` is given.

        """
        v, omega = np.asarray(v, dtype=float), np.asarray(omega, dtype=float)
        if 0 < self.v_max < math.inf:
            v = np.clip(v, -self.v_max, self.v_max)
        if 0 < self.omega_max < math.inf:
            omega = np.clip(omega, -self.omega_max, self.omega_max)
        if previous is not None and self.accelerations:
            if step is None or not float(step) > 0:
                raise ValueError(f'an acceleration limit needs the step between commands '
                                 f'(> 0), got {step!r}')
            pv, pw = (np.asarray(a, dtype=float) for a in previous)
            if 0 < self.accel_max < math.inf:
                dv = self.accel_max * float(step)
                v = np.clip(v, pv - dv, pv + dv)
            if 0 < self.angular_accel_max < math.inf:
                dw = self.angular_accel_max * float(step)
                omega = np.clip(omega, pw - dw, pw + dw)
        return v[()], omega[()]


class ParkingLaw:
    """
    The parking controller: the Brockett law on the pose it was sent, back to (v, omega).

    Parameters
    ----------
    alpha : float
        Gain of the switching term, in (0, 100] (the law parks only for alpha > 0).
    goal : (x, y, theta)
        The goal pose.
    order : {'consistent', 'printed'}
        :data:`.feedback.ORDERS` ('printed' is the law with -alpha).
    limits : Limits
        Applied after the law (:meth:`Limits.apply`); none by default.

    """

    def __init__(self, alpha=1.0, goal=(0.0, 0.0, 0.0), order='consistent', limits=None):
        try:
            a = float(alpha)
        except (TypeError, ValueError):
            a = math.nan
        if isinstance(alpha, bool) or not ALPHA_RANGE[0] < a <= ALPHA_RANGE[1]:
            raise ValueError(f'alpha must be a number in ({ALPHA_RANGE[0]:g}, '
                             f'{ALPHA_RANGE[1]:g}], got {alpha!r}')
        self.alpha = a
        self.goal = check_goal(goal)
        self.order = check_order(order)
        limits = Limits() if limits is None else limits
        if not isinstance(limits, Limits):
            raise ValueError(f'limits must be a Limits, got {type(limits).__name__}')
        self.limits = limits

    def __repr__(self):
        return (f'ParkingLaw(alpha={self.alpha!r}, goal={tuple(self.goal.tolist())!r}, '
                f'order={self.order!r}, limits={self.limits!r})')

    def evaluate(self, pose, previous=None, step=None):
        """
        Return (v, omega, X): the command and the Brockett state X it was computed from.

        X = to_brockett(pose, goal); u = feedback(planar(), X, alpha, order);
        (v, omega) = brockett_to_inputs(pose, u, goal), then the limits.
        """
        th, x2, q = _frame(pose, self.goal)
        X = np.stack([th, x2, th * x2 - 2.0 * q], axis=-1)
        u = feedback(PLANAR, X, self.alpha, self.order)
        v, omega = self.limits.apply(u[..., 1] + u[..., 0] * q, u[..., 0], previous, step)
        return v, omega, X

    def command(self, pose, previous=None, step=None):
        """
        Compute (v, omega) for ``pose``: floats for one pose, arrays for a batch.

        Parameters
        ----------
        pose : array_like (..., 3)
            The pose the controller was sent (delayed or not).
        previous : (v, omega) or None
            The command sent before, for the acceleration limits.
        step : float, optional
            Time since ``previous`` (the sampling step).

        """
        v, omega, _ = self.evaluate(pose, previous, step)
        return v, omega

    def brockett_command(self, state, signs=None):
        """
        Return (v, omega) for a Brockett state (x1 wrapped), optionally with fixed sign(x3).

        The reference engine's form of :meth:`command`: the same law (with
        ``signs``, the law for that sign pattern, :func:`.feedback.law_matrix`),
        q taken from the state, the speed limits applied.
        """
        X = np.asarray(state, dtype=float)
        if signs is None:
            u = feedback(PLANAR, X, self.alpha, self.order)
        else:
            A = law_matrix(PLANAR, np.asarray(signs, dtype=float)[..., None],
                           law_gain(PLANAR, self.alpha, self.order))
            u = (A @ X[..., :2, None])[..., 0]
        q = 0.5 * (X[..., 0] * X[..., 1] - X[..., 2])
        return self.limits.apply(u[..., 1] + u[..., 0] * q, u[..., 0])


def check_law(law):
    """Return ``law``; ValueError unless it is a ParkingLaw."""
    if not isinstance(law, ParkingLaw):
        raise ValueError(f'law must be a ParkingLaw, got {type(law).__name__}')
    return law


def delay_steps_ns(delay, step):
    """
    Return (d, step_ns, delay_ns): the delay in steps of the robot graph, in integer ns.

    d = ceil(delay_ns / step_ns) with delay_ns = round(delay 1e9),
    step_ns = round(step 1e9): the relay releases a pose once its stamp is at
    least delay_ns old, so the controller's pose is d steps old.
    """
    step, delay = float(step), float(delay)
    if not math.isfinite(step) or round(step * NS_PER_S) < 1:
        raise ValueError(f'step must be at least 1 ns (and finite), got {step!r}')
    if not math.isfinite(delay) or delay < 0:
        raise ValueError(f'delay must be finite and >= 0, got {delay!r}')
    step_ns, delay_ns = round(step * NS_PER_S), round(delay * NS_PER_S)
    return -(-delay_ns // step_ns), step_ns, delay_ns


# --------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------

@dataclass
class ParkingResult:
    """
    A run of the parking loop (fields after ``scipy.integrate.OdeResult``).

    For one initial pose the arrays have no batch axis; for a batch of B
    poses they lead with it.

    Attributes
    ----------
    t : ndarray (n,)
        Output times.
    initial_pose : ndarray ([B,] 3)
    poses : ndarray ([B,] n, 3)
        The true poses at ``t`` (theta not wrapped).
    commands : ndarray ([B,] n_c, 2)
        (v, omega) applied from ``t_commands``: the twin's held commands, the
        reference's command at each output time.
    t_commands : ndarray (n_c,)
    final_pose : ndarray ([B,] 3)
    switch_times : ndarray or list of ndarray
        Times the law's sign(x3) changed (twin: at a step, against the step
        before; reference: zeros of x3 plus tau; tau = 0: the start of the
        sliding mode).
    n_switches : int or ndarray (B,)
    engine : str
        'twin' or 'reference'.
    delay : float
        Requested tau.
    effective_delay : float
        The delay the loop applies (twin: d step; reference: tau).
    delay_steps : int or None
    step : float or None
        The twin's step h.
    max_norm : ndarray ([B,])
        Largest ||Brockett state|| seen, the floor's scale of the convergence rule.
    status : int
        0 when every member stayed finite and the integration succeeded.
    message : str
    info : dict
        Engine facts (reference: segments, right-hand-side evaluations, wrap times).

    """

    t: np.ndarray
    initial_pose: np.ndarray
    poses: np.ndarray
    commands: np.ndarray
    t_commands: np.ndarray
    final_pose: np.ndarray
    switch_times: object
    n_switches: object
    engine: str
    law: ParkingLaw
    delay: float
    effective_delay: float
    delay_steps: int | None
    step: float | None
    max_norm: np.ndarray
    status: int = 0
    message: str = 'ok'
    info: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status == 0

    @property
    def goal(self):
        return self.law.goal

    def brockett(self):
        """Brockett states of ``poses`` in the goal frame, ([B,] n, 3)."""
        return to_brockett(self.poses, self.law.goal)

    def converged(self):
        """
        Apply the package's convergence rule (:func:`.convergence.converged`) to the run.

        The initial and final poses in Brockett coordinates, with the largest
        ||state|| of the run as the floor's scale; bool or ndarray (B,).
        """
        X0 = to_brockett(self.initial_pose, self.law.goal)
        XT = to_brockett(self.final_pose, self.law.goal)
        out = converged(PLANAR, X0, XT, np.atleast_1d(self.max_norm))
        return bool(out[0]) if np.ndim(self.final_pose) == 1 else out


def _batch(initial_pose):
    P = check_poses(initial_pose, 'initial_pose')
    if P.ndim > 2:
        raise ValueError(f'initial_pose must be one pose (3,) or a batch (B, 3), got shape '
                         f'{P.shape}')
    return np.atleast_2d(P), P.ndim == 1


def _check_t_final(t_final):
    t_final = float(t_final)
    if not (math.isfinite(t_final) and t_final >= 0):
        raise ValueError(f't_final must be finite and >= 0, got {t_final!r}')
    return t_final


# --------------------------------------------------------------------------
# The sampled twin
# --------------------------------------------------------------------------

def simulate_parking_sampled(initial_pose, law, delay, t_final, step, *, record_every=1,
                             initial_command=None) -> ParkingResult:
    """
    Run the sampled twin of the delayed robot graph for one pose or a batch.

    With h = step_ns / 1e9, d = ceil(delay_ns / step_ns) (:func:`delay_steps_ns`)
    and N = round(t_final / h) steps (ties up):

        pose_{k+1} = arc_step(pose_k, cmd_k, h),
        cmd_k = law.command(read_back(pose_{max(k - d, 0)}), previous=cmd_{k-1}, step=h),

    pose_0 standing for every k < d (the relay's constant pre-history) and
    cmd_{-1} = ``initial_command`` (None: the controller has sent nothing,
    its first command is not acceleration-limited).  d = 0 is the undelayed
    loop (cmd_k from pose_k).  This is the arithmetic of the graph (robot
    plant, relay on odom, parking controller) step for step.

    Parameters
    ----------
    initial_pose : array_like (3,) or (B, 3)
        pose_0 of each member.
    law : ParkingLaw
        The controller.
    delay : float
        tau >= 0 [s].
    t_final : float
        Duration [s].
    step : float
        h > 0, at least 1 ns.
    record_every : int
        Record pose_k (and cmd_k) when k is a multiple of this, and pose_N.
    initial_command : (v, omega) or None
        cmd_{-1}, the previous command of the first one.

    Returns
    -------
    ParkingResult

    """
    law = check_law(law)
    P, single = _batch(initial_pose)
    t_final = _check_t_final(t_final)
    d, step_ns, _ = delay_steps_ns(delay, step)
    record_every = int(record_every)
    if record_every < 1:
        raise ValueError(f'record_every must be >= 1, got {record_every}')
    h = step_ns / NS_PER_S
    N = int(round_half_up(t_final / h))
    B = P.shape[0]
    rec = list(range(0, N + 1, record_every))
    if rec[-1] != N:
        rec.append(N)
    rec_cmd = [k for k in rec if k < N]
    poses = np.empty((B, len(rec), 3))
    commands = np.empty((B, len(rec_cmd), 2))
    poses[:, 0] = P
    ring = np.empty((d + 1, B, 3))            # read-back pose_j in slot j mod (d + 1)
    ring[0] = read_back(P)
    pose = P.copy()
    previous = initial_command
    log = SwitchLog(B)
    prev_sign = None
    max_sq = np.zeros(B)
    r_i, c_i = 1, 0      # next recorded pose, next recorded command
    for k in range(N):
        sample = ring[max(k - d, 0) % (d + 1)]
        v, omega, X = law.evaluate(sample, previous, h)
        v, omega = np.broadcast_to(v, (B,)), np.broadcast_to(omega, (B,))
        sign = np.sign(X[:, 2])
        if prev_sign is not None:
            log.add(sign != prev_sign, k * step_ns / NS_PER_S)
        prev_sign = sign
        np.maximum(max_sq, np.einsum('bi,bi->b', X, X), out=max_sq)
        if c_i < len(rec_cmd) and rec_cmd[c_i] == k:
            commands[:, c_i, 0], commands[:, c_i, 1] = v, omega
            c_i += 1
        pose = arc_step(pose, v, omega, h)
        ring[(k + 1) % (d + 1)] = read_back(pose)
        if r_i < len(rec) and rec[r_i] == k + 1:
            poses[:, r_i] = pose
            r_i += 1
        previous = (v.copy(), omega.copy())
    XT = to_brockett(pose, law.goal)
    max_norm = np.sqrt(np.maximum(max_sq, np.einsum('bi,bi->b', XT, XT)))
    bad = ~np.all(np.isfinite(pose), axis=-1)
    status, message = (0, 'ok') if not bad.any() else \
        (-1, f'{int(bad.sum())} members became non-finite')
    switches = log.per_member()
    t = np.asarray(rec, dtype=float) * step_ns / NS_PER_S
    tc = np.asarray(rec_cmd, dtype=float) * step_ns / NS_PER_S
    out = ParkingResult(t=t, initial_pose=P, poses=poses, commands=commands, t_commands=tc,
                        final_pose=pose, switch_times=switches, n_switches=log.counts.copy(),
                        engine='twin', law=law, delay=float(delay), effective_delay=d * h,
                        delay_steps=d, step=h, max_norm=max_norm, status=status, message=message,
                        info={'n_steps': N, 'step_ns': step_ns})
    return _squeeze(out) if single else out


_PER_MEMBER = ('segments', 'rhs_evaluations', 'zero_times', 'wrap_times', 'wrap_slides')


def _squeeze(res):
    """Return a batch of one as a single run: no batch axis."""
    res.poses, res.commands, res.final_pose = res.poses[0], res.commands[0], res.final_pose[0]
    res.initial_pose = res.initial_pose[0]
    res.switch_times = res.switch_times[0]
    res.n_switches = int(res.n_switches[0])
    res.max_norm = res.max_norm[0]
    res.info = {k: v[0] if k in _PER_MEMBER else v for k, v in res.info.items()}
    return res


# --------------------------------------------------------------------------
# The continuous reference
# --------------------------------------------------------------------------

def _wrap_index(x1):
    """Return the k with x1 - 2 pi k in (-pi, pi]."""
    return round((x1 - float(wrap_angle(x1))) / TWO_PI)


class _Segment:
    """
    One piece [a, b] of the solution: a DOP853 dense output of the Brockett state.

    ``at(s)`` is ``sol(s)`` at one time, in plain floats: the delayed state is
    read at every right-hand side evaluation (~120,000 times in a basin's
    reference check), and numpy's per-call cost on 3-vectors was most of the
    check.  It does scipy's arithmetic operation for operation (so it is bitwise
    ``sol(s)``), from the dense output's attributes; a scipy whose dense output
    has other attributes, or gives another value in the check made once per
    process (:func:`_plain_dense_agrees`), is called as it is.
    """

    __slots__ = ('a', 'b', 'sol', '_pieces', '_ts')

    def __init__(self, a, b, sol):
        self.a, self.b, self.sol = a, b, sol
        self._pieces, self._ts = {}, None

    def at(self, s):
        """X(s) as a tuple of 3 floats (``sol(s)``)."""
        sol = self.sol
        if PLAIN_DENSE[0] is False:
            return sol(s)
        try:
            # OdeSolution._call_single's choice of piece (np.searchsorted on ts_sorted).
            ind = (bisect.bisect_left if sol.side == 'left' else bisect.bisect_right)(
                self._knots(), s)
            seg = min(max(ind - 1, 0), sol.n_segments - 1)
            if not sol.ascending:
                seg = sol.n_segments - 1 - seg
        except (AttributeError, TypeError):   # another scipy's solution object
            PLAIN_DENSE[0] = False
            return sol(s)
        piece = self._pieces.get(seg)
        if piece is None:
            piece = self._pieces[seg] = _plain_piece(sol.interpolants[seg])
            if piece is None:
                return sol(s)
        return _plain_eval(piece, s)

    def _knots(self):
        if self._ts is None:
            self._ts = self.sol.ts_sorted.tolist()
        return self._ts


#: [None] until the process's first piece is checked, then [True] while the reference
#: reads its past in plain floats (:class:`_Segment`); [False] from the first piece whose
#: dense output is not scipy's DOP853 one of this version, or not bitwise equal to it.
PLAIN_DENSE = [None]


def _plain_piece(interpolant):
    """(t_old, h, reversed F as tuples, y_old) of a DOP853 dense output of 3 components."""
    try:
        F = [tuple(float(v) for v in f) for f in reversed(interpolant.F)]
        piece = (float(interpolant.t_old), float(interpolant.h), F,
                 tuple(float(v) for v in interpolant.y_old))
    except (AttributeError, TypeError, ValueError):
        PLAIN_DENSE[0] = False
        return None
    if len(piece[3]) != 3 or any(len(f) != 3 for f in F) or \
            type(interpolant).__name__ != 'Dop853DenseOutput':
        PLAIN_DENSE[0] = False
        return None
    if PLAIN_DENSE[0] is None:
        PLAIN_DENSE[0] = _plain_dense_agrees(interpolant, piece)
    return piece if PLAIN_DENSE[0] else None


def _plain_eval(piece, s):
    """X(s) of one DOP853 step: scipy's Dop853DenseOutput._call_impl, in the same order."""
    t_old, h, F, y_old = piece
    x = (s - t_old) / h
    y0 = y1 = y2 = 0.0
    for i, (f0, f1, f2) in enumerate(F):
        y0 += f0
        y1 += f1
        y2 += f2
        m = x if i % 2 == 0 else 1 - x
        y0 *= m
        y1 *= m
        y2 *= m
    return (y0 + y_old[0], y1 + y_old[1], y2 + y_old[2])


def _plain_dense_agrees(interpolant, piece):
    """Tell whether :func:`_plain_eval` of ``piece`` is bitwise scipy's, at 9 times."""
    t_old, h = piece[0], piece[1]
    for frac in np.linspace(0.0, 1.0, 9).tolist():
        s = t_old + frac * h
        if _plain_eval(piece, s) != tuple(np.asarray(interpolant(s), dtype=float).tolist()):
            return False
    return True


class _Past:
    """The solution on the previous delay interval (or the constant pre-history)."""

    def __init__(self, X0, segments=()):
        self.X0 = np.asarray(X0, dtype=float)
        self.segments = list(segments)
        self.starts = [s.a for s in self.segments]

    def __call__(self, s):
        """X(s), 3 floats (a tuple or an array); the pre-history X0 for s <= 0."""
        if s <= 0.0 or not self.segments:
            return self.X0
        i = max(bisect.bisect_right(self.starts, s) - 1, 0)
        return self.segments[i].at(s)

    def many(self, s):
        """X at increasing times ``s`` (n,), shape (n, 3)."""
        s = np.asarray(s, dtype=float)
        out = np.empty((s.size, 3))
        out[:] = self.X0
        if not self.segments:
            return out
        idx = np.clip(np.searchsorted(self.starts, s, side='right') - 1, 0, None)
        for i in np.unique(idx[s > 0.0]):
            sel = (idx == i) & (s > 0.0)
            out[sel] = self.segments[i].sol(s[sel]).T
        return out


def _law_state(X):
    """Return the state the law sees, (X1 - 2 pi k, X2, X3 - 2 pi k X2), and k."""
    k = _wrap_index(float(X[0]))
    return np.array([X[0] - TWO_PI * k, X[1], X[2] - TWO_PI * k * X[1]]), k


def _zeros(past: _Past, samples_per_step: int):
    """
    Find where in the last interval the law's input jumps: zeros of its x3, heading +-pi.

    Each DOP853 step of each piece is sampled at ``samples_per_step`` points;
    a sign change between neighbours is refined by brentq on the dense output.
    Two zeros closer than the sample spacing are not resolved.
    """
    if not past.segments:
        return [], []
    ts = []
    for seg in past.segments:
        grid = np.asarray(seg.sol.ts, dtype=float)
        fine = (grid[:-1, None] + (grid[1:] - grid[:-1])[:, None]
                * np.linspace(0.0, 1.0, samples_per_step, endpoint=False)[None, :]).ravel()
        ts.append(np.append(fine, grid[-1]))
    s = np.concatenate(ts)
    X = past.many(s)
    k = np.round((X[:, 0] - wrap_angle(X[:, 0])) / TWO_PI)
    g = X[:, 2] - TWO_PI * k * X[:, 1]
    w = np.cos(0.5 * X[:, 0])

    def x3(t):
        return float(_law_state(past(t))[0][2])

    def heading(t):
        return math.cos(0.5 * float(past(t)[0]))

    out = []
    for values, func, keep in ((g, x3, True), (w, heading, False)):
        prod = values[:-1] * values[1:]
        for i in np.flatnonzero(prod < 0):
            if s[i + 1] > s[i]:
                out.append((brentq(func, s[i], s[i + 1], xtol=1e-15, maxiter=200), keep))
        # an exact zero at a sample between two samples of opposite signs
        exact = np.flatnonzero(values[1:-1] == 0) + 1
        for i in exact:
            if values[i - 1] * values[i + 1] < 0:
                out.append((float(s[i]), keep))
    zeros = sorted(t for t, keep in out if keep)
    wraps = sorted(t for t, keep in out if not keep)
    return zeros, wraps


def _merge(points, tol):
    """Sorted (time, generation) with points closer than ``tol`` merged (lowest generation)."""
    out = []
    for t, gen in sorted(points):
        if out and t - out[-1][0] <= tol:
            out[-1] = (out[-1][0], min(out[-1][1], gen))
        else:
            out.append((t, gen))
    return out


def _rhs(law, tau, past, sign, k):
    """dX/dt on a piece where the law's sign(x3) and wrap index are ``sign`` and ``k``."""
    A = law_matrix(PLANAR, np.array([float(sign)]), law_gain(PLANAR, law.alpha, law.order))
    a00, a01, a10, a11 = (float(a) for a in A.ravel())
    shift = TWO_PI * k
    lim = law.limits
    vmax = lim.v_max if lim.v_max > 0 else math.inf
    wmax = lim.omega_max if lim.omega_max > 0 else math.inf
    counter = [0]

    def f(t, X):
        counter[0] += 1
        d1, d2, d3 = past(t - tau)
        w1 = d1 - shift
        u1 = a00 * w1 + a01 * d2
        u2 = a10 * w1 + a11 * d2
        omega = u1
        v = u2 + u1 * 0.5 * (d1 * d2 - d3)
        if v > vmax or v < -vmax:
            v = math.copysign(vmax, v)
        if omega > wmax or omega < -wmax:
            omega = math.copysign(wmax, omega)
        x1, x2, x3 = X
        dx2 = v - omega * 0.5 * (x1 * x2 - x3)
        return [omega, dx2, x1 * dx2 - x2 * omega]

    return f, counter


def _reference_delayed(p0, law, tau, t_final, t_eval, rtol, generations, samples_per_step):
    X0 = to_brockett(p0, law.goal)
    offset = float((p0[2] - law.goal[2]) - X0[0])
    past = _Past(X0)
    X = X0.copy()
    carried = []          # (time, generation) breakpoints handed on to the next interval
    zeros_all, wraps_all = [], []
    poses = np.empty((t_eval.size, 3))
    commands = np.empty((t_eval.size, 2))
    max_sq = float(X0 @ X0)
    n_segments = n_rhs = 0
    status, message = 0, 'ok'
    j = 0
    n_intervals = max(1, math.ceil(t_final / tau - 1e-12))
    while j < n_intervals:
        t0, t1 = j * tau, min((j + 1) * tau, t_final)
        if j == n_intervals - 1:
            t1 = t_final
        zeros, wraps = _zeros(past, samples_per_step) if j > 0 else ([], [])
        zeros_all += zeros
        wraps_all += wraps
        inner = [(z + tau, 0) for z in zeros + wraps] + \
            [(b + tau, g + 1) for b, g in carried if g + 1 <= generations]
        tol = 1e-13 * max(1.0, t1)
        points = _merge([(t0, -1), (t1, -1)] + [(b, g) for b, g in inner if t0 < b < t1], tol)
        if points[-1][0] < t1:
            points[-1] = (t1, -1)
        segments = []
        for (a, _), (b, _) in zip(points[:-1], points[1:]):
            if not b > a:
                continue
            Xm, k = _law_state(past(0.5 * (a + b) - tau))
            f, counter = _rhs(law, tau, past, np.sign(Xm[2]), k)
            r = max(abs(X[0]), abs(X[1]), math.sqrt(abs(X[2])), 1e-150)
            sol = solve_ivp(f, (a, b), X, method='DOP853', rtol=rtol,
                            atol=[rtol * r, rtol * r, rtol * r * r], dense_output=True)
            n_rhs += counter[0]
            n_segments += 1
            if sol.status != 0:
                status, message = -1, f'DOP853 failed at t = {a:.6g}: {sol.message}'
                break
            X = sol.y[:, -1].copy()
            max_sq = max(max_sq, float(np.max(np.sum(sol.y ** 2, axis=0))))
            segments.append(_Segment(a, b, sol.sol))
        if status:
            break
        here = _Past(X0, segments)
        sel = (t_eval >= t0) & ((t_eval < t1) | (t1 == t_final))
        if sel.any():
            Xt = here.many(t_eval[sel])
            poses[sel] = _pose_of(Xt, law.goal, offset)
            Xd = np.array([_law_state(x)[0] for x in past.many(t_eval[sel] - tau)])
            v, omega = law.brockett_command(Xd)
            commands[sel, 0], commands[sel, 1] = v, omega
        carried = [(b, g) for b, g in points[1:-1] if g >= 0]
        past = here
        j += 1
    switch = np.array([z + tau for z in zeros_all if z + tau <= t_final])
    final = _pose_of(X, law.goal, offset)
    return {'poses': poses, 'commands': commands, 'final_pose': final, 'switch_times': switch,
            'zero_times': np.array(zeros_all), 'wrap_times': np.array(wraps_all),
            'max_norm': math.sqrt(max_sq), 'status': status, 'message': message,
            'segments': n_segments, 'rhs_evaluations': n_rhs}


def _side(law, x1, x2, q):
    """(v, omega) of the law at the law-frame heading error x1 (+-pi on a wrap), x2, q."""
    v, omega = law.brockett_command(np.array([x1, x2, x1 * x2 - 2.0 * q]))
    return float(v), float(omega)


def _wrap_slide(law, s, x2, q, t0, t_final):
    """
    Filippov sliding on the heading error s pi: the heading held, v the convex combination.

    On either side of the wrap the law turns the robot back onto it
    (s omega_A > 0 below, s omega_B < 0 beyond); the sliding motion keeps
    omega = 0, so q is constant and dx2/dt = v_eq = lam v_A + (1 - lam) v_B
    with lam omega_A + (1 - lam) omega_B = 0.  It ends when one side stops
    pushing (omega_A = 0: back inside; omega_B = 0: across) or when a side's
    x3 reaches 0 (a corner of two discontinuities: not followed).  For this law
    omega_B = -omega_A on the wrap (x1 = +-pi with sign(x3) opposite on the two
    sides), so lam = 1/2 and the slide ends where both sides turn away at once:
    there the continuation is not unique (on a robot, noise decides; the twin's
    choice depends on h).  The reference continues inside (the event listed first).
    """
    pi = s * math.pi

    def rates(y):
        vA, wA = _side(law, pi, y, q)
        vB, wB = _side(law, -pi, y, q)
        # wA = wB only past an exit (the events look there): any lam will do.
        lam = wB / (wB - wA) if wB != wA else 0.5
        return lam * vA + (1.0 - lam) * vB, wA, wB

    def f(t, y):
        return [rates(y[0])[0]]

    def inside(t, y):
        return s * rates(y[0])[1]

    def across(t, y):
        return s * rates(y[0])[2]

    def corner_a(t, y):
        return pi * y[0] - 2.0 * q

    def corner_b(t, y):
        return -pi * y[0] - 2.0 * q

    events = (inside, across, corner_a, corner_b)
    for e in events:
        e.terminal = True
    sol = solve_ivp(f, (t0, t_final), [x2], method='DOP853', rtol=1e-12,
                    atol=1e-12 * max(abs(x2), abs(q), 1e-150), events=events,
                    dense_output=True)
    ends = [ev.size > 0 for ev in sol.t_events]
    how = 'end' if not any(ends) else ('inside', 'across', 'corner', 'corner')[ends.index(True)]
    return sol, how, rates


_MAX_PIECES = 64


def _reference_undelayed(p0, law, t_final, t_eval):
    """
    Solve tau = 0: the Filippov solution of the planar law in closed form, mapped to poses.

    The loop is then exactly the undelayed planar system (q is current),
    solved by :func:`.dde.undelayed_planar_state` (sliding on x3 = 0 once
    reached), as long as the heading error stays inside (-pi, pi).  It can
    reach +-pi only while |(x1, x2)| > pi; there the wrapped law jumps: the
    solution crosses (restarted with the wrapped state) or, where both sides
    turn the robot back, slides on the wrap (:func:`_wrap_slide`; its end is a
    point of non-uniqueness, listed in ``info['wrap_slides']``).
    """
    g = law.goal
    X = to_brockett(p0, g)
    offset = float((p0[2] - g[2]) - X[0])
    poses = np.empty((t_eval.size, 3))
    commands = np.empty((t_eval.size, 2))
    t_s, wraps, zeros, slides = 0.0, [], [], []
    status, message = 0, 'ok'
    max_norm = float(np.linalg.norm(X))
    for _ in range(_MAX_PIECES):
        def at(t, X=X, t_s=t_s):
            return undelayed_planar_state(law.alpha, X[None], np.atleast_1d(t) - t_s,
                                          law.order)[0][0].T
        hit = float(undelayed_planar_state(law.alpha, X[None], np.zeros(1), law.order)[1][0])
        crossing = None
        R = math.hypot(X[0], X[1])
        if R > math.pi:
            t_hi = min(t_final, t_s + math.log(R / math.pi), t_s + hit)
            probe = np.linspace(t_s, t_hi, 2001)
            out = np.flatnonzero(np.abs(at(probe)[:, 0]) > math.pi)
            if out.size and out[0] > 0:
                i = out[0]
                crossing = brentq(lambda t: abs(float(at(t)[0, 0])) - math.pi,
                                  probe[i - 1], probe[i], xtol=1e-15)
        end = t_final if crossing is None else crossing
        sel = (t_eval >= t_s) & (t_eval <= end)
        if sel.any():
            states = at(t_eval[sel])
            poses[sel] = _pose_of(states, g, offset)
            v, omega = law.brockett_command(states)
            commands[sel, 0], commands[sel, 1] = v, omega
            max_norm = max(max_norm, float(np.max(np.linalg.norm(states, axis=-1))))
        if math.isfinite(hit) and 0 < hit and t_s + hit <= end:
            zeros.append(t_s + hit)
        if crossing is None:
            X = at(t_final)[0]
            break
        Xc = at(crossing)[0]
        s = math.copysign(1.0, Xc[0])
        q = 0.5 * (Xc[0] * Xc[1] - Xc[2])
        beyond = np.array([Xc[0] - TWO_PI * s, Xc[1], Xc[2] - TWO_PI * s * Xc[1]])
        wraps.append(crossing)
        if s * _side(law, beyond[0], beyond[1], q)[1] >= 0:
            X, offset, t_s = beyond, offset + TWO_PI * s, crossing
            continue
        sol, how, rates = _wrap_slide(law, s, float(Xc[1]), q, crossing, t_final)
        t_end, x2 = float(sol.t[-1]), float(sol.y[0, -1])
        slides.append((crossing, t_end))
        sel = (t_eval >= crossing) & (t_eval <= t_end)
        if sel.any():
            x2s = sol.sol(t_eval[sel])[0]
            pi = s * math.pi
            poses[sel] = _pose_of(np.stack([np.full_like(x2s, pi), x2s, pi * x2s - 2.0 * q],
                                           axis=-1), g, offset)
            commands[sel, 0] = [rates(x)[0] for x in x2s]
            commands[sel, 1] = 0.0
        X = np.array([s * math.pi, x2, s * math.pi * x2 - 2.0 * q])
        t_s = t_end
        if how == 'across':
            X, offset = np.array([-s * math.pi, x2, -s * math.pi * x2 - 2.0 * q]), \
                offset + TWO_PI * s
        elif how != 'inside':
            if how == 'corner':
                status, message = -1, (f'the heading error slides on +-pi until x3 reaches 0 '
                                       f'(t = {t_end:.6g}): a corner of two discontinuities, '
                                       'not followed by the tau = 0 reference (use the twin)')
            break
    else:
        status, message = -1, f'more than {_MAX_PIECES} wrap crossings at tau = 0'
    return {'poses': poses, 'commands': commands, 'final_pose': _pose_of(X, g, offset),
            'switch_times': np.array(zeros), 'zero_times': np.array(zeros),
            'wrap_times': np.array(wraps), 'wrap_slides': slides, 'max_norm': max_norm,
            'status': status, 'message': message, 'segments': len(wraps) + 1,
            'rhs_evaluations': 0}


def simulate_parking_reference(initial_pose, law, delay, t_final, t_eval=None, rtol=1e-12, *,
                               breakpoint_generations=4, samples_per_step=8) -> ParkingResult:
    """
    Solve the continuous delayed parking loop for one pose or a batch (one at a time).

    The loop: v(t), omega(t) = law(pose(t - tau)) (the law's q is that of the
    delayed pose), pose(s) = pose(0) for s <= 0.  The Brockett structure that
    makes :func:`.dde.solve_dde` exact does not hold here, so this is a
    general method.

    Method.  The state integrated is the Brockett state X of the pose in the
    goal frame (heading error not wrapped): there the accuracy is relative to
    the homogeneous scale (x1, x2 ~ r, x3 ~ r^2), which the pose coordinates,
    where x3 is a difference of O(r) terms, would lose near the goal.  Method
    of steps, one delay interval [j tau, (j + 1) tau] at a time: on it the
    command is a known function of the previous interval's solution, so
    dX/dt = f(X, law(X(t - tau))) is an ODE, integrated by DOP853
    (``solve_ivp``, ``rtol``, atol = rtol (r, r, r^2) with r the scale of X at
    the piece's start) with dense output.  The law jumps where, one delay
    earlier, its x3 changed sign or the heading error crossed pi: these times
    are located as roots of the previous interval's dense output (sampled at
    ``samples_per_step`` points per DOP853 step, refined by brentq to 1e-15 s)
    and used as breakpoints, so the integrator never steps across a jump.  A
    jump at t0 leaves a kink at t0 + tau (a jump of the second derivative),
    and so on: these are breakpoints too for ``breakpoint_generations``
    generations, beyond which they are smooth enough for DOP853's error
    control.  Speed clipping (``law.limits`` v_max, omega_max) is allowed: its
    kinks are not breakpoints, the step control crosses them (less accurate
    near them).  Acceleration limits need a previous command, a sampled notion:
    refused here (use :func:`simulate_parking_sampled`).

    tau = 0: the loop is then exactly the undelayed planar system, solved in
    closed form (Filippov sliding on x3 = 0; :func:`_reference_undelayed`), as
    long as the heading error stays inside (-pi, pi); far from the goal
    (|(x1, x2)| > pi) it can reach pi, where the solution crosses or slides on
    the wrap with the heading held, and leaves the slide at a point where the
    continuation is not unique (``info['wrap_slides']``, (start, end) pairs).

    Accuracy, measured (test_unicycle.py), on a run with 19 switches by t = 5
    (the Brockett state (1, 0, 0.3), tau = 0.1): against jitcdde (an adaptive
    DDE solver, rtol 1e-12, written from the pose equations, not from these
    coordinates) the poses agree to 2e-12 (asserted: 1e-10); against its own
    tight run (rtol 1e-13, 8 breakpoint generations) to 1.4e-13 (with no
    kinks followed, generations 0: 7e-12); the switch times to 2e-13.  The
    sampled twin converges to it at first order in h.  Cost: about 0.15 s for
    that run, 0.6-0.9 s to t = 20 (some 600 pieces), one pose at a time.

    Parameters
    ----------
    initial_pose : array_like (3,) or (B, 3)
        pose(0) = the constant history, per member.
    law : ParkingLaw
        The controller.
    delay : float
        tau >= 0.
    t_final : float
        Duration.
    t_eval : array_like, optional
        Output times in [0, t_final], increasing (default: every 0.01 s).
    rtol : float
        DOP853's relative tolerance, in [1e-13, 1e-3].
    breakpoint_generations : int
        How many delays a jump's kinks are followed as breakpoints.
    samples_per_step : int
        Samples per DOP853 step when looking for sign changes.

    Returns
    -------
    ParkingResult

    """
    law = check_law(law)
    if law.limits.accelerations:
        raise ValueError('the reference engine has no acceleration limits (they limit the '
                         'change between two sampled commands): use the sampled twin, or '
                         'accel_max = angular_accel_max = 0')
    P, single = _batch(initial_pose)
    t_final = _check_t_final(t_final)
    tau = float(delay)
    if not (math.isfinite(tau) and tau >= 0):
        raise ValueError(f'delay must be finite and >= 0, got {delay!r}')
    rtol = float(rtol)
    if not 1e-13 <= rtol <= 1e-3:
        raise ValueError(f'rtol must be in [1e-13, 1e-3], got {rtol!r}')
    generations = int(breakpoint_generations)
    if generations < 0:
        raise ValueError(f'breakpoint_generations must be >= 0, got {breakpoint_generations!r}')
    samples = int(samples_per_step)
    if samples < 2:
        raise ValueError(f'samples_per_step must be >= 2, got {samples_per_step!r}')
    if t_eval is None:
        t_eval = np.linspace(0.0, t_final, int(round(t_final / DEFAULT_OUTPUT_STEP)) + 1)
    t_eval = np.atleast_1d(np.asarray(t_eval, dtype=float))
    if t_eval.ndim != 1 or np.any(np.diff(t_eval) < 0) or (t_eval.size and (
            t_eval[0] < 0 or t_eval[-1] > t_final)):
        raise ValueError('t_eval must be increasing and lie in [0, t_final]')
    if tau == 0.0 and law.limits.active:
        raise ValueError('the reference engine at tau = 0 is the closed-form Filippov solution '
                         'of the unlimited law: no speed limits there (use the sampled twin)')
    runs = []
    for p in P:
        if tau == 0.0:
            runs.append(_reference_undelayed(p, law, t_final, t_eval))
        else:
            runs.append(_reference_delayed(p, law, tau, t_final, t_eval, rtol, generations,
                                           samples))
    status = min(r['status'] for r in runs)
    message = next((r['message'] for r in runs if r['status']), 'ok')
    poses = np.stack([r['poses'] for r in runs])
    if status == 0 and not np.all(np.isfinite(poses)):
        status, message = -1, 'a member became non-finite'
    out = ParkingResult(
        t=t_eval, initial_pose=P, poses=poses, commands=np.stack([r['commands'] for r in runs]),
        t_commands=t_eval, final_pose=np.stack([r['final_pose'] for r in runs]),
        switch_times=[r['switch_times'] for r in runs],
        n_switches=np.array([r['switch_times'].size for r in runs]), engine='reference',
        law=law, delay=tau, effective_delay=tau, delay_steps=None, step=None,
        max_norm=np.array([r['max_norm'] for r in runs]), status=status, message=message,
        info={'segments': [r['segments'] for r in runs],
              'rhs_evaluations': [r['rhs_evaluations'] for r in runs],
              'zero_times': [r['zero_times'] for r in runs],
              'wrap_times': [r['wrap_times'] for r in runs],
              'wrap_slides': [r.get('wrap_slides', []) for r in runs], 'rtol': rtol,
              'breakpoint_generations': generations})
    return _squeeze(out) if single else out


ENGINES = {
    'twin': simulate_parking_sampled,
    'reference': simulate_parking_reference,
}
