"""Figures of the optimisation results (matplotlib, no display needed)."""

from __future__ import annotations

import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vtol_aero.files import save_figure  # noqa: E402

__all__ = ["plot_corridor", "plot_transition"]


def plot_corridor(res, path, title="transition corridor", ax=None, save=True, checks=None):
    """Speed on x, tilt on y; the feasible region shaded with its power, infeasible cells marked
    by the limit that closes them, in the style of the tilt-rotor corridor literature.
    ``checks`` (a :class:`trim.verify.Verification` of the corridor's cells) rings each verified
    cell by its verdict on the oracle."""
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7.5, 5.6))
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
    styles = {"holds": dict(marker="o", s=40, facecolors="none", edgecolors="lime"),
              "fails": dict(marker="o", s=40, facecolors="none", edgecolors="red"),
              "oracle failed": dict(marker="o", s=40, facecolors="none", edgecolors="0.5")}
    for verdict, style in styles.items():
        pts = [p for p in (checks.points if checks else []) if p.verdict == verdict]
        if pts:
            ax.scatter([p.inputs[0] for p in pts], [p.inputs[4] for p in pts], linewidths=1.5,
                       label=f"{verdict} on {checks.oracle} ({len(pts)})", **style)
    ax.set_xlabel("airspeed [m/s]")
    ax.set_ylabel("tilt-rotor tilt [deg] (0 = forward, 90 = up)")
    ax.set_title(title)
    if limits or (checks and checks.points):  # below the axes: the corridor's cells stay clear
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2,
                  frameon=False)
    if own and save:
        fig.tight_layout()
        save_figure(fig, path, dpi=120)
        plt.close(fig)
    return ax


def plot_transition(res, path, title="transition", corridor=None):
    """Time histories (speed, altitude, tilt, alpha, RPMs, elevator, power) and the speed-tilt
    path, over the corridor when one is given."""
    t = res.time
    x = res.inputs
    fig, axes = plt.subplots(3, 3, figsize=(12, 8))
    panels = [
        ("speed [m/s]", [(x[:, 0], "airspeed")]),
        ("altitude [m]", [(res.h, "h")]),
        ("tilt [deg]", [(x[:, 4], "tilt")]),
        ("alpha [deg]", [(x[:, 1], "alpha")]),
        ("RPM", [(x[:, 2], "tilt rotors"), (x[:, 7], "hover rotors")]),
        ("elevator [deg]", [(x[:, 6], "elevator")]),
        ("shaft power [kW]", [(res.power_W / 1000.0, "power")]),
    ]
    for ax, (label, lines) in zip(axes.ravel(), panels):
        for y, name in lines:
            ax.plot(t, y, label=name)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if len(lines) > 1:
            ax.legend(fontsize=7)
    ax = axes.ravel()[7]
    if corridor is not None:
        plot_corridor(corridor, None, title="path in the corridor", ax=ax, save=False)
    ax.plot(x[:, 0], x[:, 4], "r.-", label="schedule")
    ax.set_xlabel("airspeed [m/s]")
    ax.set_ylabel("tilt [deg]")
    if ax.get_legend():
        ax.get_legend().remove()
    side = axes.ravel()[8]
    side.axis("off")
    side.legend(*ax.get_legend_handles_labels(), loc="lower left", fontsize=7, frameon=False)
    side.text(0.0, 1.0, f"{textwrap.fill(res.message, 48)}\n\n"
              f"duration {res.duration_s:.1f} s\n"
              f"energy {res.energy_J / 1000:.1f} kJ\nmax |a| {res.max_accel_g:.2f} g",
              fontsize=8, va="top")
    if res.ok:
        fig.suptitle(title)
    else:  # a failed schedule is marked on the figure, not only in the message
        fig.suptitle(f"{title}: FAILED ({res.status}); NOT a valid schedule", color="#b00000",
                     fontweight="bold")
        fig.text(0.5, 0.5, "FAILED", fontsize=90, color="#b00000", alpha=0.15, ha="center",
                 va="center", rotation=20)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
