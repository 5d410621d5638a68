"""Figures: the robot in 3D (each tube its own colour, loads as arrows)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..description.loads import Loads  # noqa: E402
from ..solvers.result import Solution  # noqa: E402

TUBE_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def draw_robot(ax, sol: Solution, loads: Loads | None = None, *, label_tubes=True, alpha=1.0,
               arrow_scale: float | None = None):
    """Draw ``sol`` on a 3D axis; returns the axis."""
    pts = sol.positions
    n = len(sol.tube_names)
    for i in range(n):  # outer tubes thicker, drawn first
        mask = sol.s <= sol.tube_ends[i] + 1e-12
        ax.plot(*pts[mask].T, color=TUBE_COLOURS[i % len(TUBE_COLOURS)], lw=2 + 2.5 * (n - i),
                alpha=alpha, solid_capstyle="round",
                label=sol.tube_names[i] if label_tubes else None)
    if loads is not None:
        length = float(sol.tube_ends.max())
        scale = arrow_scale or 0.25 * length
        tip = pts[-1]
        rot = sol.tip_rotation if loads.tip_frame else np.asarray(sol.base_rotation)
        force = rot @ np.asarray(loads.tip_force)
        if np.linalg.norm(force) > 0:
            d = scale * force / np.linalg.norm(force)
            ax.quiver(*(tip - d), *d, color="k", lw=2, arrow_length_ratio=0.25,
                      label=f"tip force {np.linalg.norm(force):.3g} N")
        for pf in loads.point_forces:
            k = int(np.argmin(np.abs(sol.s - pf.s)))
            f = np.asarray(sol.base_rotation) @ np.asarray(pf.force)
            if np.linalg.norm(f) > 0:
                d = scale * f / np.linalg.norm(f)
                ax.quiver(*(pts[k] - d), *d, color="tab:red", lw=1.5, arrow_length_ratio=0.25)
        fd = np.asarray(sol.base_rotation) @ np.asarray(loads.distributed_force)
        if np.linalg.norm(fd) > 0:
            d = 0.4 * scale * fd / np.linalg.norm(fd)
            for k in np.linspace(0, len(pts) - 1, 8).astype(int)[1:]:
                ax.quiver(*(pts[k] - d), *d, color="tab:gray", lw=1, arrow_length_ratio=0.3)
    return ax


def equal_axes(ax, points):
    points = np.asarray(points).reshape(-1, 3)
    centre = (points.max(0) + points.min(0)) / 2
    half = max(float(np.ptp(points, axis=0).max()) / 2, 1e-3)
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        setter(c - half, c + half)


def plot_robot(sol: Solution, path: str | Path, loads: Loads | None = None, title: str = ""):
    """Write a 3D figure of ``sol`` to ``path``."""
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    draw_robot(ax, sol, loads)
    return _finish(fig, ax, [sol.positions], path, title or f"{sol.model} model, tip at "
                   + ", ".join(f"{1e3 * v:.2f}" for v in sol.tip_position) + " mm")


def _finish(fig, ax, point_sets, path, title):
    """Equal axes around the base and ``point_sets``, labels, legend; save and close."""
    equal_axes(ax, np.vstack([np.zeros((1, 3))] + list(point_sets)))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_plan(result, path: str | Path, loads: Loads | None = None):
    """The robot at each planned waypoint, with the contact force on it as an arrow."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    pts = []
    scale = 0.2 * float(result.solutions[0].tube_ends.max())
    fmax = max(float(np.max(np.abs(result.forces))), 1e-12)
    for k, (sol, tip_force) in enumerate(zip(result.solutions, result.tip_forces)):
        fade = 0.35 + 0.65 * k / max(len(result.solutions) - 1, 1)
        draw_robot(ax, sol, None, label_tubes=(k == 0), alpha=fade)
        d = scale * tip_force / fmax
        ax.quiver(*(sol.tip_position - d), *d, color="k", lw=1.5, arrow_length_ratio=0.25)
        pts.append(sol.positions)
    ax.plot(*result.waypoints.T, "kx", ms=8, label="waypoints")
    return _finish(fig, ax, pts, path, "planned waypoints, contact force on the robot (arrows)")
