"""
Figure 2: one undelayed trajectory inside R_1 and one outside; sliding on z = 0.

Closed-form Filippov solutions beside the graph run of figure 1's task.
"""
from __future__ import annotations

import os

import numpy as np

from . import fig01_undelayed_basin
from .common import FIG2_IN, FIG2_OUT, pyplot, save, section, table

KEY = 2
PNG = 'fig02_undelayed_trajectories.png'
TITLE = 'Two undelayed trajectories and the control field; sliding on z = 0'
CAPTION = ('One trajectory within the envelope and one outside. The (green) vector field '
           'indicates the control input. The plane {z = 0} is a sliding mode.')


def tasks(cfg):
    return fig01_undelayed_basin.undelayed_tasks(cfg)


def make(R, cfg, out):
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401
    from ..core.dde import undelayed_planar_state
    g = R['graph_undelayed']
    P = np.array([FIG2_IN, FIG2_OUT])
    t = np.linspace(0.0, 6.0, 1201)
    ys, t_hit = undelayed_planar_state(np.ones(2), P, t)
    V0 = P[:, 0] ** 2 + P[:, 1] ** 2
    zstar = P[1, 2] - 0.5 * V0[1]
    gt, gtraj = g['t'], g['traj']
    gz_final = np.asarray(g['z_final'][:2])
    # sliding in the graph: |z| / r^2 after the hit time
    r2g = gtraj[0, :, 0] ** 2 + gtraj[0, :, 1] ** 2
    after = gt > t_hit[0] + 0.05
    slide_ratio = float(np.max(np.abs(gtraj[0, after, 2]) / np.maximum(r2g[after], 1e-300)))
    plt = pyplot()
    fig = plt.figure(figsize=(12, 5.2))
    ax = fig.add_subplot(1, 2, 1, projection='3d')
    g1 = np.linspace(-1.2, 1.2, 5)
    gx, gy, gz = np.meshgrid(g1, g1, [-0.8, -0.4, 0.4, 0.8])
    sz = np.sign(gz)
    u = -gx + gy * sz
    v = -gy - gx * sz
    w = gx * v - gy * u
    ax.quiver(gx, gy, gz, u, v, w, length=0.18, normalize=True, color='g', lw=0.6,
              label='closed-loop field (u, v, xv - yu)')
    xx, yy = np.meshgrid([-1.3, 1.3], [-1.3, 1.3])
    ax.plot_surface(xx, yy, 0 * xx, alpha=0.15, color='b')
    ax.plot(*ys[0], 'b-', lw=2, label=f'inside {FIG2_IN} (reference)')
    ax.plot(*ys[1], 'r-', lw=2, label=f'outside {FIG2_OUT} (reference)')
    ax.plot(*gtraj[0].T, 'c--', lw=1, label='inside, graph (tau = 0)')
    ax.plot(*gtraj[1].T, 'm--', lw=1, label='outside, graph (tau = 0)')
    ax.set_xlabel('x')
    ax.set_ylabel('y')
    ax.set_zlabel('z')
    ax.legend(fontsize=6, loc='upper left')
    ax.set_title('alpha = 1, no delay: the plane z = 0 (blue) is a sliding mode', fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    rg = np.linspace(0.02, 1.4, 12)
    zg = np.linspace(-0.1, 0.95, 12)
    RG, ZG = np.meshgrid(rg, zg)
    dr, dz = -RG, -np.sign(ZG) * RG ** 2
    nrm = np.hypot(dr, dz)
    ax2.quiver(RG, ZG, dr / nrm, dz / nrm, color='g', alpha=0.6, width=0.003)
    rr = np.linspace(0, 1.4, 100)
    ax2.plot(rr, 0.5 * rr ** 2, 'k:', label='|z| = (alpha/2) r^2 (basin boundary)')
    for k, (c, name) in enumerate((('b', 'inside'), ('r', 'outside'))):
        r = np.hypot(ys[k, 0], ys[k, 1])
        ax2.plot(r, ys[k, 2], c + '-', lw=2, label=f'{name} (reference, closed form)')
        ax2.plot(np.hypot(gtraj[k, :, 0], gtraj[k, :, 1]), gtraj[k, :, 2], c + '--', lw=1,
                 label=f'{name} (graph, tau = 0)')
    ax2.axhline(0, color='b', lw=0.6)
    ax2.set_xlabel('r = sqrt(x^2 + y^2)')
    ax2.set_ylabel('z')
    ax2.set_title('(r, z) view: green = direction of the closed-loop field', fontsize=9)
    ax2.legend(fontsize=7)
    png = PNG
    save(fig, os.path.join(out, png))
    conv_g = np.asarray(g['converged'][:2], dtype=bool)
    holds = bool(np.isfinite(t_hit[0]) and not np.isfinite(t_hit[1]) and conv_g[0]
                 and not conv_g[1] and abs(gz_final[1] - zstar) < 0.01)
    computed = ('Closed-form Filippov solution (dde.solve_dde with delay 0 uses it) for one '
                'state inside and one outside R_1, the closed-loop field in green (3D and in the '
                '(r, z) half-plane, where dr/dt = -r, dz/dt = -alpha sign(z) r^2), and the same '
                f'two states through the node graph at tau = 0 (h = {cfg["h"]:g} s, where the '
                'sliding mode becomes a chatter of size O(h r^2)).')
    numbers = table(['quantity', 'inside ' + str(FIG2_IN), 'outside ' + str(FIG2_OUT)], [
        ['(alpha/2) V0 vs |z0|', f'{0.5 * V0[0]:.3g} > {P[0, 2]:g}',
         f'{0.5 * V0[1]:.3g} < {P[1, 2]:g}'],
        ['time z reaches 0 (closed form)', float(t_hit[0]), 'never'],
        ['z(inf) (closed form)', 0.0, zstar],
        ['graph z(T)', float(gz_final[0]), float(gz_final[1])],
        ['graph converged (monitor rule)', bool(conv_g[0]), bool(conv_g[1])],
        ['graph: max |z|/r^2 after reaching z = 0 (sliding chatter)', slide_ratio, '-'],
    ])
    verdict = ('**Holds.** The inside trajectory reaches z = 0 at t = '
               f'{t_hit[0]:.3f} and slides along it to the origin (in the graph z stays within '
               f'{slide_ratio:.2g} r^2 of the plane); the outside one never reaches the plane and '
               f'stops at z* = z0 - (alpha/2) V0 = {zstar:.3g} (graph: {gz_final[1]:.4g}).'
               if holds else '**Does not hold as computed** (see numbers).')
    return section(2, png, computed, numbers, verdict, holds,
                   {'t_hit_inside': float(t_hit[0]), 'z_star_outside': float(zstar),
                    'graph_z_final': gz_final.tolist(), 'slide_ratio': slide_ratio})
