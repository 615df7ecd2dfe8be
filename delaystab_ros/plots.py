"""PNG figures of recorded runs (matplotlib, Agg backend: no display needed)."""
from __future__ import annotations

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .core.systems import system_from_config  # noqa: E402
from .record import folder  # noqa: E402


def load_run(directory, member=0):
    """
    Read (names, t, states, switch times) of one member from a run folder.

    Whole lines only: a record cut by a kill or a full disk is read up to its
    last complete row.
    """
    names, t, states = folder.read_member(directory, member)
    sw = folder.read_switches(directory)
    return names, t, states, sw[sw[:, 1] == member][:, 0]


def plot_run(directory, png, title=None, member=0, reference=None):
    """
    Plot the state components, ||state|| (log) and the Y entries with their switches.

    ``reference``: optional ``(t, states)`` of the continuous engine, drawn dashed.
    """
    names, t, states, switches = load_run(directory, member)
    n_x = system_from_config(folder.read_config(directory)).n_x
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for i, name in enumerate(names):
        axes[0].plot(t, states[:, i], label=name)
    axes[0].set_ylabel('state')
    axes[0].legend(loc='upper right', ncol=min(len(names), 6), fontsize=8)
    norm = np.linalg.norm(states, axis=1)
    axes[1].semilogy(t, np.maximum(norm, 1e-300), label='graph (sampled)')
    if reference is not None:
        axes[1].semilogy(reference[0], np.linalg.norm(reference[1], axis=1), '--',
                         label='reference engine')
        axes[1].legend(fontsize=8)
    axes[1].set_ylabel('||state||')
    for i, name in enumerate(names[n_x:]):
        axes[2].plot(t, states[:, n_x + i], label=name)
    for s in switches[:400]:
        axes[2].axvline(s, color='0.8', lw=0.5, zorder=0)
    axes[2].axhline(0, color='k', lw=0.5)
    axes[2].set_ylabel(', '.join(names[n_x:]) + ' (grey: sign switches)')
    axes[2].set_xlabel('t [s]')
    # z ~ r^2 collapses fast; a symmetric log axis keeps the late switching visible.
    zmax = np.max(np.abs(states[:, n_x:])) if len(t) else 1.0
    axes[2].set_yscale('symlog', linthresh=max(zmax * 1e-12, 1e-300))
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png
