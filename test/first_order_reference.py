"""
An independent reference for the first-order model: (eq:coupled_uv) solved numerically.

Shared by test_theory and test_errata; nothing here comes from the code under test.
"""
import numpy as np


def coupled_uv_residual(u, v, x, y, z, alpha, tau, sign=None):
    """Return u - RHS_u, v - RHS_v of (eq:coupled_uv); ``sign`` overrides the sign() term."""
    if sign is None:
        sign = np.sign(z - tau * (x * v - y * u))
    ru = u - (-x + tau * u + alpha * (y - tau * v) * sign)
    rv = v - (-y + tau * v - alpha * (x - tau * u) * sign)
    return np.array([ru, rv])


def solve_coupled_uv(x, y, alpha, tau, sign):
    """
    (u, v) solving (eq:coupled_uv) with the sign held at ``sign``.

    The residual is affine in (u, v), so its matrix is read off by probing it,
    without any hand algebra.
    """
    r0 = coupled_uv_residual(0.0, 0.0, x, y, 0.0, alpha, tau, sign)
    J = np.column_stack([coupled_uv_residual(1.0, 0.0, x, y, 0.0, alpha, tau, sign) - r0,
                         coupled_uv_residual(0.0, 1.0, x, y, 0.0, alpha, tau, sign) - r0])
    return np.linalg.solve(J, -r0)


def first_order_flow(alpha, tau, sign):
    """Right-hand side of the first-order model in the mode ``sign`` (for solve_ivp)."""
    def rhs(t, p):
        x, y, _ = p
        u, v = solve_coupled_uv(x, y, alpha, tau, sign)
        return [u, v, x * v - y * u]
    return rhs
