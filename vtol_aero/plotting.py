"""Pictures a user looks at to check an aircraft file: lattice, rotors, slipstream tubes and the
spanwise loading at one operating point."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

from .files import save_figure  # noqa: E402
from .model import Loads, LowFidelityModel, OperatingPoint  # noqa: E402
from .slipstream import contraction_ratio  # noqa: E402

__all__ = ["plot_aircraft", "plot_rmse_bars", "plot_scatter", "plot_histories",
           "plot_corrections"]


def _disk(hub, axis, radius, n=48):
    """Points on a rotor disk's rim (n, 3)."""
    a = axis / np.linalg.norm(axis)
    t = np.cross(a, [0.0, 0.0, 1.0] if abs(a[2]) < 0.9 else [1.0, 0.0, 0.0])
    t /= np.linalg.norm(t)
    u = np.cross(a, t)
    ang = np.linspace(0, 2 * np.pi, n)
    return hub + radius * (np.outer(np.cos(ang), t) + np.outer(np.sin(ang), u))


def plot_aircraft(model: LowFidelityModel, op: OperatingPoint, loads: Loads, path,
                  tube_length: float = 1.5):
    """Top and side views with rotors and slipstream tubes, and the spanwise loading c*cl."""
    geom = model.geometry
    fig = plt.figure(figsize=(13, 8.5))
    ax_top = fig.add_subplot(2, 2, 1)
    ax_side = fig.add_subplot(2, 2, 2)
    ax_load = fig.add_subplot(2, 1, 2)
    axes = np.asarray(model.rotor_axes(op.tilt)) if model.n_rotors else np.zeros((0, 3))
    for ax, (i, j), title in ((ax_top, (1, 0), "top view (y right, x aft)"),
                              (ax_side, (0, 2), "side view (x aft, z up)")):
        if geom is not None:
            polys = geom.corners[:, :, [i, j]]
            ax.add_collection(PolyCollection(polys, facecolors="#cfe2f3", edgecolors="#3d6e9e",
                                             linewidths=0.4))
            ax.plot(geom.cp[:, i], geom.cp[:, j], ".", ms=1.5, color="#3d6e9e")
        rs = loads.rotors
        for k, rotor in enumerate(model.aircraft.rotors):
            hub, a, R = rotor.hub, axes[k], rotor.radius
            rim = _disk(hub, a, R)
            ax.plot(rim[:, i], rim[:, j], color="#c0392b", lw=1.2)
            ax.annotate(rotor.name, (hub[i], hub[j]), fontsize=7, ha="center")
            if abs(float(rs.va[k])) < 1e-9:
                continue  # stopped rotor: no slipstream
            x = np.linspace(0.0, tube_length, 30)
            v_ax = float(-a @ np.asarray(model.freestream(op)))
            rsr = np.asarray(contraction_ratio(x, R, v_ax, float(rs.va[k]))) * R
            centre = hub[None] - np.outer(x, a)
            side = np.cross(a, [0, 0, 1.0] if (i, j) == (1, 0) else [0, 1.0, 0])
            if np.linalg.norm(side) < 1e-6:
                side = np.cross(a, [1.0, 0, 0])
            side /= np.linalg.norm(side)
            for sgn in (1, -1):
                edge = centre + sgn * rsr[:, None] * side
                ax.plot(edge[:, i], edge[:, j], color="#e67e22", lw=0.8, ls="--")
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("xyz"[i] + " [m]")
        ax.set_ylabel("xyz"[j] + " [m]")
    ax_top.invert_yaxis()  # x aft drawn downwards, so the nose points up the page
    if geom is not None:
        strip_y = geom.strip_center[:, 1]
        ccl = np.asarray(loads.strip_cl) * geom.strip_chord
        for s, name in enumerate(geom.surface_names):
            sel = geom.strip_surface == s
            if abs(geom.strip_normal[sel][:, 2]).mean() < 0.5:
                continue  # vertical surface: no spanwise lift loading
            order = np.argsort(strip_y[sel])
            ax_load.plot(strip_y[sel][order], ccl[sel][order], "o-", ms=3, label=name)
        ax_load.axhline(0, color="k", lw=0.5)
        ax_load.set_xlabel("y [m]")
        ax_load.set_ylabel("c * cl [m]")
        ax_load.legend(fontsize=8)
    ax_load.set_title(
        f"spanwise loading at V = {float(op.speed):.1f} m/s, alpha = "
        f"{np.degrees(float(op.alpha)):.1f} deg (slipstream tubes drawn for this point)",
        fontsize=10)
    fig.suptitle(model.aircraft.name)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------ surrogate plots
def plot_rmse_bars(names, outputs, table, path, std=None):
    """Bar chart of RMSE per output (normalised by the data's spread when ``std`` is given)."""
    table = np.asarray(table, dtype=float)
    val = table / np.asarray(std)[None, :] if std is not None else table
    fig, ax = plt.subplots(figsize=(1.2 * len(outputs) + 3, 3.6))
    w = 0.8 / len(names)
    x = np.arange(len(outputs))
    for i, n in enumerate(names):
        ax.bar(x + (i - (len(names) - 1) / 2) * w, val[i], w, label=n)
    ax.set_xticks(x, outputs)
    ax.set_ylabel("RMSE / std of data" if std is not None else "RMSE")
    ax.set_title("validation error per output")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def plot_scatter(names, outputs, preds, truth, path):
    """Predicted against true, one panel per output, one colour per model."""
    n = len(outputs)
    cols = min(4, n)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.0 * rows), squeeze=False)
    truth = np.asarray(truth)
    for j, o in enumerate(outputs):
        ax = axes[j // cols][j % cols]
        for name, p in zip(names, preds):
            ax.plot(truth[:, j], np.asarray(p)[:, j], ".", label=name, alpha=0.8)
        lo, hi = truth[:, j].min(), truth[:, j].max()
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.8)
        ax.set_title(o)
        ax.set_xlabel("true")
        ax.set_ylabel("predicted")
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].axis("off")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_histories(histories: dict, path):
    """Training and early-stopping loss against step for each model."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    drawn = False
    for name, h in histories.items():
        if not h or not h.get("step"):
            continue
        line, = ax.semilogy(h["step"], h["train_loss"], label=f"{name} train")
        ax.semilogy(h["step"], h["stop_loss"], "--", color=line.get_color(),
                    label=f"{name} early-stop set")
        drawn = True
    ax.set_xlabel("step")
    ax.set_ylabel("MSE (normalised outputs)")
    ax.set_title("convergence")
    if drawn:
        ax.legend(fontsize=7)
    else:  # models passed as objects, or saved without a history
        ax.text(0.5, 0.5, "no training history saved with these models", ha="center",
                va="center", transform=ax.transAxes)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def plot_corrections(x_speed, labels, values, path, title, ylabel):
    """A surrogate's corrections (one column per label) against airspeed."""
    values = np.asarray(values)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for j, lab in enumerate(labels):
        ax.plot(x_speed, values[:, j], "o", ms=3, label=lab)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("speed [m/s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
