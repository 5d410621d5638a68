"""Figures: the robot in 3D (each tube its own colour, loads as arrows), a plan, a snap map,
a design sweep."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from matplotlib.ticker import FuncFormatter, MaxNLocator  # noqa: E402

from ..analysis.snap import SnapMap  # noqa: E402
from ..description.checks import instance  # noqa: E402
from ..description.errors import InputError  # noqa: E402
from ..description.loads import Loads  # noqa: E402
from ..solvers.result import Solution  # noqa: E402
from .paths import check_output_path  # noqa: E402

TUBE_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def draw_robot(ax, sol: Solution, loads: Loads | None = None, *, label_tubes=True, alpha=1.0,
               box=None):
    """Draw ``sol`` on a 3D axis; returns the backbone's points and the arrows' ends (what
    the axes must show). ``box`` = (centre, half width): only the backbone inside that cube
    is drawn (3D axes do not clip)."""
    pts = sol.positions
    drawn = [pts]

    def arrow(start, d, **style):
        ax.quiver(*start, *d, arrow_length_ratio=0.25, **style)
        drawn.append(np.vstack([start, start + d]))
    if box is not None:
        pts = pts.copy()
        pts[np.any(np.abs(pts - box[0]) > box[1], axis=1)] = np.nan
    n = len(sol.tube_names)
    for i in range(n):  # outer tubes thicker, drawn first
        mask = sol.s <= sol.tube_ends[i] + 1e-12
        ax.plot(*pts[mask].T, color=TUBE_COLOURS[i % len(TUBE_COLOURS)], lw=2 + 2.5 * (n - i),
                alpha=alpha, solid_capstyle="round",
                label=sol.tube_names[i] if label_tubes else None)
    if loads is not None:
        length = float(sol.tube_ends.max())
        scale = 0.25 * length
        tip = pts[-1]
        rot = sol.tip_rotation if loads.tip_frame else np.asarray(sol.base_rotation)
        force = rot @ np.asarray(loads.tip_force)
        if np.linalg.norm(force) > 0:
            d = scale * force / np.linalg.norm(force)
            arrow(tip - d, d, color="k", lw=2, label=f"tip force {np.linalg.norm(force):.3g} N")
        moment = rot @ np.asarray(loads.tip_moment)
        if np.linalg.norm(moment) > 0:  # (its axis, right-hand rule)
            d = 0.6 * scale * moment / np.linalg.norm(moment)
            arrow(tip, d, color="tab:purple", lw=2,
                  label=f"tip moment {np.linalg.norm(moment):.3g} N m (axis)")
        for pf in loads.point_forces:
            k = int(np.argmin(np.abs(sol.s - pf.s)))
            f = np.asarray(sol.base_rotation) @ np.asarray(pf.force)
            if np.linalg.norm(f) > 0:
                d = scale * f / np.linalg.norm(f)
                arrow(pts[k] - d, d, color="tab:red", lw=1.5,
                      label=f"point force {np.linalg.norm(f):.3g} N at s = {1e3 * pf.s:.0f} mm")
        fd = np.asarray(sol.base_rotation) @ np.asarray(loads.distributed_force)
        if np.linalg.norm(fd) > 0:
            d = 0.4 * scale * fd / np.linalg.norm(fd)
            for j, k in enumerate(np.linspace(0, len(pts) - 1, 8).astype(int)[1:]):
                arrow(pts[k] - d, d, color="tab:gray", lw=1,
                      label=None if j else f"distributed force {np.linalg.norm(fd):.3g} N/m")
        if np.linalg.norm(loads.distributed_moment) > 0:
            ax.plot([], [], " ", label="distributed moment "
                    f"{np.linalg.norm(loads.distributed_moment):.3g} N m/m (not drawn)")
    return np.vstack(drawn)


def equal_axes(ax, points):
    """Axes of equal scale around ``points`` (m): equal ranges in a cubic box (matplotlib
    draws a 3D box 4:4:3 unless told), ticks in mm."""
    points = np.asarray(points).reshape(-1, 3)
    centre = (points.max(0) + points.min(0)) / 2
    half = max(float(np.ptp(points, axis=0).max()) / 2, 1e-3)
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        setter(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))
    for axis, name in zip((ax.xaxis, ax.yaxis, ax.zaxis), "xyz"):
        axis.set_major_locator(MaxNLocator(5))
        axis.set_major_formatter(FuncFormatter(lambda v, _: f"{1e3 * v:.4g}"))
        axis.set_label_text(f"{name} (mm)")


def plot_robot(sol: Solution, path: str | Path, loads: Loads | None = None, title: str = "",
               *, stability=None):
    """Write a 3D figure of ``sol`` to ``path``; with its ``stability`` (`stability`), an
    unstable equilibrium is marked so in the title."""
    instance(sol, Solution, "sol")
    if not sol.converged:
        raise InputError("sol", "did not converge: it has no shape to draw "
                                f"({sol.solver.message})")
    fig = plt.figure(figsize=(6, 6.6))
    ax = fig.add_subplot(projection="3d")
    drawn = draw_robot(ax, sol, loads)
    title = title or (f"{sol.model} model, tip at "
                      + ", ".join(f"{1e3 * v:.2f}" for v in sol.tip_position) + " mm")
    if stability is not None and not stability.stable:
        title += f"\nUNSTABLE equilibrium (margin {stability.margin:.3g})"
    _finish_axes(ax, np.vstack([np.zeros((1, 3)), drawn]), title)  # (the base in view)
    return save_figure(fig, path)


def _finish_axes(ax, points, title):
    """Equal axes around ``points``, labels, title, the legend below the box."""
    equal_axes(ax, points)
    ax.set_title(title)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.04), ncol=2, fontsize=8)


def save_figure(fig, path) -> Path:
    """``fig`` saved to ``path`` (checked first: a figure format, its folder made), then
    closed."""
    path = check_output_path(path, "path", figure=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_plan(result, path: str | Path, loads: Loads | None = None):
    """The plan in two panels: the robot at each waypoint, and a close-up of the contact,
    with the surface (the plane through the waypoints normal to ``result.normal``), its
    normal and the contact force on the robot at each waypoint (arrows, length by force)."""
    fig = plt.figure(figsize=(13, 6))
    wps = np.asarray(result.waypoints)
    normal = np.asarray(result.normal, dtype=float)
    centre = wps.mean(axis=0)
    span = max(float(np.ptp(wps, axis=0).max()), 0.005)  # m: the close-up's half width
    fmax = max(float(np.max(np.abs(result.forces))), 1e-12)
    panels = ((fig.add_subplot(1, 2, 1, projection="3d"), "the robot at each waypoint", None),
              (fig.add_subplot(1, 2, 2, projection="3d"), "close-up of the contact", span))
    for ax, title, zoom in panels:
        reach = zoom or float(result.solutions[0].tube_ends.max())
        arrow = 0.45 * (zoom or 0.4 * reach)  # length of the largest force's arrow
        pts = []
        for k, sol in enumerate(result.solutions):
            fade = 0.35 + 0.65 * k / max(len(result.solutions) - 1, 1)
            draw_robot(ax, sol, None, label_tubes=(k == 0 and zoom is None), alpha=fade,
                       box=None if zoom is None else (centre, zoom))
            pts.append(sol.positions if zoom is None else sol.positions[-1:])
        _surface(ax, centre, normal, 0.98 * zoom if zoom else 0.4 * reach)  # (in the box)
        for k, (wp, f, tip_force) in enumerate(zip(wps, result.forces, result.tip_forces)):
            d = arrow * np.asarray(tip_force) / fmax
            ax.quiver(*(wp - d), *d, color="k", lw=1.5, arrow_length_ratio=0.2,
                      label="contact force on the robot" if k == 0 else None)
            if zoom is not None:
                ax.text(*(wp - (1.1 + 0.3 * (k % 2)) * d), f"{k + 1}: {f:.3g} N", fontsize=8)
        ax.quiver(*centre, *(0.8 * arrow * normal), color="tab:green", lw=2,
                  arrow_length_ratio=0.2, label="surface normal")
        ax.plot(*wps.T, "kx", ms=8, label="waypoints")
        if zoom is None:
            _finish_axes(ax, np.vstack([np.zeros((1, 3))] + pts), title)
        else:
            _finish_axes(ax, np.vstack([centre - zoom, centre + zoom]), title)
    low, high = (f"{f:.3g}" for f in (np.min(result.forces), np.max(result.forces)))
    force = low if low == high else f"{low}-{high}"
    fig.suptitle(f"plan: {len(wps)} waypoints, contact force {force} N along the normal")
    return save_figure(fig, path)


def _surface(ax, centre, normal, half: float):
    """A square patch of the plane through ``centre`` normal to ``normal``."""
    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    u, v = np.meshgrid(np.linspace(-half, half, 2), np.linspace(-half, half, 2))
    patch = centre[:, None, None] + e1[:, None, None] * u + e2[:, None, None] * v
    ax.plot_surface(*patch, color="tab:pink", alpha=0.25, linewidth=0)
    ax.plot([], [], color="tab:pink", alpha=0.5, lw=6, label="surface")  # (its legend entry)


def plot_snap_map(snap: SnapMap, path: str | Path, title: str = ""):
    """A `SnapMap` drawn: tip twist against base twist (paper Fig. 7 style), unstable
    branches dashed, the warm-started sweeps and their snaps."""
    fig, ax = plt.subplots(figsize=(6.5, 5))
    deg = np.degrees
    a, tw, st = snap.base_twist, snap.tip_twist, snap.stable
    for mask, style, label in ((st, "-", "equilibria, stable"), (~st, "--", "equilibria, unstable")):
        y = np.where(mask, tw, np.nan)
        ax.plot(deg(a), deg(y), style, color="tab:blue" if style == "-" else "tab:red", lw=2,
                label=label)
    ax.plot(deg(snap.sweep_up[0]), deg(snap.sweep_up[1]), "^", ms=3, color="k",
            label="sweep up (warm-started)")
    ax.plot(deg(snap.sweep_down[0]), deg(snap.sweep_down[1]), "v", ms=3, color="tab:green",
            label="sweep down")
    for x in snap.snaps_up + snap.snaps_down:
        ax.axvline(deg(x), color="gray", lw=0.8, ls=":")
    rigid = deg(snap.start) + np.array([0, 360])
    ax.plot([0, 360], rigid, color="gray", lw=0.8, label="torsionally rigid")
    ax.set_xlabel(f"base rotation of tube {snap.tube + 1} from the start (deg)")
    ax.set_ylabel(f"tip relative twist, tube {snap.tube + 1} vs tube 1 (deg)")
    ax.set_title(title or ("snap-free" if not snap.hysteresis else
                           "snaps at " + ", ".join(f"{deg(x):.0f}" for x in
                                                   snap.snaps_up + snap.snaps_down) + " deg"))
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def _num(row, key):
    """A sweep row's cell as a number: True/False as 1/0, empty, missing or text as NaN."""
    v = row.get(key)
    if isinstance(v, str) and v in ("True", "False"):
        return float(v == "True")
    try:
        return float(v)
    except (TypeError, ValueError):  # (None, '', text)
        return np.nan


SWEEP_PANELS = (("workspace_volume_m3", "workspace volume (cm$^3$)", 1e6),
          ("min_margin", "smallest stability margin on the sweeps", 1.0),
          ("stiffness_min_N_per_m", "tip stiffness, smallest (N/m)", 1.0),
          ("reachable_fraction", "stable fraction of sampled actuations", 1.0))


def plot_sweep(rows, axes, path):
    """Heat maps (two varied parameters) or curves (one) of the sweep's metrics; for more
    parameters, heat maps over the first two with the others at their first value.
    Points that snap are marked with a cross; a failed point is a gap. Without a finished
    point, no figure (None)."""
    if not any(str(r.get("ok")) == "True" for r in rows):
        return None
    names = [v.name for v, _ in axes]
    fig, axs = plt.subplots(2, 2, figsize=(10, 8))
    note = ""
    if len(axes) == 1:
        x = np.array([_num(r, names[0]) for r in rows])
        order = np.argsort(x)
        snapped = np.array([_num(r, "snap_free") == 0 for r in rows])
        for ax, (key, label, scale) in zip(axs.flat, SWEEP_PANELS):
            y = np.array([_num(r, key) for r in rows]) * scale
            ax.plot(x[order], y[order], "o-")
            ax.plot(x[snapped], y[snapped], "rx", ms=10, label="snaps")
            ax.set_xlabel(axes[0][0].label)
            ax.set_title(label, fontsize=10)
            ax.grid(alpha=0.3)
        axs.flat[1].axhline(0, color="k", lw=0.8)
    else:
        (v1, g1), (v2, g2) = axes[0], axes[1]
        fixed = {v.name: vals[0] for v, vals in axes[2:]}
        if fixed:
            note = " (" + ", ".join(f"{k} = {x:g}" for k, x in fixed.items()) + ")"
        keep = [r for r in rows if all(np.isclose(_num(r, k), x) for k, x in fixed.items())]
        for ax, (key, label, scale) in zip(axs.flat, SWEEP_PANELS):
            Z = np.full((len(g2), len(g1)), np.nan)
            S = np.zeros_like(Z, dtype=bool)
            for r in keep:
                i = int(np.argmin(np.abs(g1 - _num(r, v1.name))))
                j = int(np.argmin(np.abs(g2 - _num(r, v2.name))))
                Z[j, i] = _num(r, key) * scale
                S[j, i] = _num(r, "snap_free") == 0
            ext = [*_edges(g1), *_edges(g2)]
            cmap = "RdBu" if key == "min_margin" else "viridis"
            kw = {}
            if key == "min_margin" and np.isfinite(Z).any():
                lim = np.nanmax(np.abs(Z)) or 1.0
                kw = {"vmin": -lim, "vmax": lim}
            im = ax.imshow(Z, origin="lower", aspect="auto", extent=ext, cmap=cmap, **kw)
            fig.colorbar(im, ax=ax)
            jj, ii = np.nonzero(S)
            ax.plot(g1[ii], g2[jj], "kx", ms=8)
            ax.set_xlabel(v1.label)
            ax.set_ylabel(v2.label)
            ax.set_title(label, fontsize=10)
    fig.suptitle(f"design sweep{note}; x = snaps over the actuation sweep", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def _edges(g):
    g = np.asarray(g, dtype=float)
    if g.size == 1:
        return [g[0] - 0.5, g[0] + 0.5]
    h = np.diff(g)
    return [g[0] - h[0] / 2, g[-1] + h[-1] / 2]
