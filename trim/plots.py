"""Figures of the optimisation results (matplotlib, no display needed)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_corridor"]


def plot_corridor(res, path, title="transition corridor", ax=None, save=True):
    """Speed on x, tilt on y; the feasible region shaded with its power, infeasible cells marked
    by the limit that closes them, in the style of the tilt-rotor corridor literature."""
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7.5, 5))
    v, t = res.speeds, res.tilts
    p = np.where(res.feasible, res.power_W, np.nan)
    if np.any(res.feasible):
        pc = ax.pcolormesh(v, t, p / 1000.0, shading="nearest", cmap="viridis")
        plt.colorbar(pc, ax=ax, label="trimmed shaft power [kW]")
        ax.contour(v, t, res.feasible.astype(float), levels=[0.5], colors="k", linewidths=1.5)
    limits = sorted({x for x in res.limit.ravel() if x})
    markers = "xs^vdo+"
    for k, lim in enumerate(limits):
        ii, jj = np.nonzero(res.limit == lim)
        ax.scatter(v[jj], t[ii], marker=markers[k % len(markers)], s=12, alpha=0.6,
                   label=f"closed by {lim}")
    ax.set_xlabel("airspeed [m/s]")
    ax.set_ylabel("tilt-rotor tilt [deg] (0 = forward, 90 = up)")
    ax.set_title(title)
    if limits:
        ax.legend(fontsize=7, loc="upper right")
    if own and save:
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return ax
