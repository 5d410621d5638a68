#!/usr/bin/env python
"""Reproduce the model comparison of Lock et al. ("Quasistatic Modeling of Concentric Tube
Robots with External Loads"): its Figs. 7-9, Table 1 and an analogue of Table 3, on the
documented two-tube pair ``lock_pair`` (the paper's Table 2 is lost).

    python scripts/reproduce_paper.py            # writes results/paper/

Uses only the public API of ``ctr_casadi``. Conventions: MODEL.md (SI units, loads in the
base frame). The motor relative twist is ``alpha_m = alpha_2 - alpha_1`` (the motor angles;
``beta`` carries the paper's eq. 27), the tip relative twist is
``alpha(L) = theta_2(d_2) - theta_1(d_1)`` (inner minus outer tube at their distal ends,
which coincide at the robot's tip for ``lock_pair``; the paper's pointer in the inner tube
read against a disk on the outer tube's last 2 mm).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import ctr_casadi  # noqa: E402
from ctr_casadi import Loads, load_robot, solve  # noqa: E402
from ctr_casadi.analysis.path import follow_path  # noqa: E402
from ctr_casadi.backend.progress import progress  # noqa: E402
from ctr_casadi.io.batch_files import write_table  # noqa: E402
from ctr_casadi.io.benchmark import machine, machine_text  # noqa: E402
from ctr_casadi.io.reports import json_text, markdown_table  # noqa: E402

G = 9.81  # m/s^2
NITI_DENSITY = 6450.0  # kg/m^3 (self-weight check only)
DIRECTIONS = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
              "+z": (0, 0, 1), "-z": (0, 0, -1)}
#: The three directions of the Table 3 analogue (see README: the paper names only -y).
TABLE3_DIRECTIONS = ("-x", "-y", "+z")
MODELS = ("multi", "single", "rigid")


# --------------------------------------------------------------------------- solving

def motor_angles(alpha_m: float, rotate: str) -> list[float]:
    """Tube rotations (outer, inner) for a motor relative twist alpha_m (rad)."""
    if rotate == "both":  # symmetric: the robot's curvature plane stays the y-z plane
        return [-alpha_m / 2, alpha_m / 2]
    if rotate == "inner":
        return [0.0, alpha_m]
    return [-alpha_m, 0.0]  # "outer"


@dataclasses.dataclass
class Point:
    alpha_m: float  # rad
    converged: bool
    tip: np.ndarray  # (3,) m
    twist: float  # alpha(L), rad
    how: str


def sweep(robot, angles, beta, loads, model, cfg, guess=None, bar=None):
    """The equilibria along the motor twists ``angles`` (rad), each solve warm-started from
    the last converged one (`follow_path`; a point that does not converge is recorded so).
    Returns (points, last converged solution)."""
    points = []
    path = follow_path(robot, [motor_angles(am, cfg.rotate) for am in angles], beta, loads,
                       model=model, method=cfg.method, guess=guess, check_stability=False)
    for am, step in zip(angles, path):
        sol = step.solution
        points.append(Point(am, sol.converged, sol.tip_position.copy(),
                            float(sol.twist_tip[1] - sol.twist_tip[0]), sol.solver.method))
        if sol.converged:
            guess = sol
        if bar is not None:
            bar.update(1)
    return points, guess


def tip_load(mass_kg: float, direction: str) -> Loads:
    return Loads(tip_force=tuple(mass_kg * G * c for c in DIRECTIONS[direction]))


# ----------------------------------------------------------------------- experiments

def fig7_fig8(robot, beta, cfg, bar):
    """Tip relative twist vs motor relative twist, up 0 -> 360 deg then down 360 -> 0,
    unloaded and under the tip mass in -y; multi, rigid and single models."""
    up = np.radians(np.arange(0.0, 360.0 + 1e-9, cfg.fine_step))
    down = up[::-1]
    out = {}
    for case, loads in (("unloaded", Loads()), ("loaded", tip_load(cfg.mass, "-y"))):
        for model in MODELS:
            pts_up, last = sweep(robot, up, beta, loads, model, cfg, bar=bar)
            pts_down, _ = sweep(robot, down, beta, loads, model, cfg, guess=last, bar=bar)
            out[(case, model)] = (pts_up, pts_down)
    return out


def fig9(robot, beta, cfg, bar):
    """Tip positions every table_step deg, 0 -> 360, under the tip mass in -y."""
    angles = np.radians(np.arange(0.0, 360.0 + 1e-9, cfg.table_step))
    loads = tip_load(cfg.mass, "-y")
    return {"multi": sweep(robot, angles, beta, loads, "multi", cfg, bar=bar)[0],
            "single": sweep(robot, angles, beta, loads, "single", cfg, bar=bar)[0],
            "unloaded": sweep(robot, angles, beta, Loads(), "multi", cfg, bar=bar)[0]}


def table3(robot, beta, cfg, bar):
    """|p_multi - p_single| at the tip, every table_step deg through a full rotation in
    both directions (0 -> +360 and 0 -> -360), for 0, mass/2, mass in each direction."""
    step = cfg.table_step
    rotations = {"+": np.radians(np.arange(0.0, 360.0 + 1e-9, step)),
                 "-": -np.radians(np.arange(0.0, 360.0 + 1e-9, step))}
    masses = (0.0, cfg.mass / 2, cfg.mass)
    rows, raw = [], []
    cases = [("none", 0.0)] + [(d, m) for d in DIRECTIONS for m in masses[1:]]
    unloaded = {}
    for direction, mass in cases:
        loads = Loads() if mass == 0 else tip_load(mass, direction)
        diffs, defl, failed = [], [], 0
        for rot, angles in rotations.items():
            pm, _ = sweep(robot, angles, beta, loads, "multi", cfg, bar=bar)
            ps, _ = sweep(robot, angles, beta, loads, "single", cfg, bar=bar)
            if mass == 0:
                unloaded[rot] = pm
            for a, b, u in zip(pm, ps, unloaded[rot]):
                ok = a.converged and b.converged
                failed += not ok
                d = np.linalg.norm(a.tip - b.tip) if ok else np.nan
                diffs.append(d)
                defl.append(np.linalg.norm(a.tip - u.tip) if a.converged and u.converged
                            else np.nan)
                raw.append({"direction": direction, "mass_g": round(mass * 1e3), "rotation": rot,
                            "alpha_m_deg": np.degrees(a.alpha_m), "multi_converged": a.converged,
                            "single_converged": b.converged,
                            **{f"multi_{k}_mm": 1e3 * v for k, v in zip("xyz", a.tip)},
                            **{f"single_{k}_mm": 1e3 * v for k, v in zip("xyz", b.tip)},
                            "difference_mm": 1e3 * d})
        d = 1e3 * np.array(diffs)
        rows.append({"direction": direction, "mass_g": round(mass * 1e3), "points": len(d),
                     "failed": failed, "mean_mm": np.nanmean(d), "std_mm": np.nanstd(d),
                     "max_mm": np.nanmax(d),
                     "mean_deflection_mm": 1e3 * np.nanmean(defl)})
    return rows, raw


def timing(robot, beta, cfg):
    """Per-solve time of each model, measured in this run: the first call (builds and
    caches the symbolic graph), cold solves (no guess) and warm-started solves (guess = the
    solution 10 deg before), unloaded and under the tip mass in -y."""
    angles = np.radians(np.arange(0.0, 360.0, 30.0))
    rows = []
    for model in MODELS:
        t0 = time.perf_counter()
        first = solve(robot, motor_angles(0.3, cfg.rotate), beta, tip_load(cfg.mass, "-y"),
                      model=model, method=cfg.method, raise_on_failure=False)
        first_wall = time.perf_counter() - t0
        for case, loads in (("unloaded", Loads()), ("loaded", tip_load(cfg.mass, "-y"))):
            for start in ("cold", "warm"):
                walls, solver, iters = [], [], []
                for am in angles:
                    guess = None
                    if start == "warm":
                        guess = solve(robot, motor_angles(am - np.radians(10), cfg.rotate), beta,
                                      loads, model=model, method=cfg.method,
                                      raise_on_failure=False)
                    t0 = time.perf_counter()
                    sol = solve(robot, motor_angles(am, cfg.rotate), beta, loads, model=model,
                                method=cfg.method, guess=guess, raise_on_failure=False)
                    walls.append(time.perf_counter() - t0)
                    solver.append(sol.solver.seconds)
                    iters.append(sol.solver.iterations)
                rows.append({"model": model, "loads": case, "start": start, "solves": len(walls),
                             "median_wall_ms": 1e3 * np.median(walls),
                             "mean_wall_ms": 1e3 * np.mean(walls),
                             "median_solver_ms": 1e3 * np.median(solver),
                             "mean_iterations": float(np.mean(iters)),
                             "first_call_ms": 1e3 * first_wall,
                             "first_converged": first.converged,
                             "base_unknowns": int(np.size(first.w)) if cfg.method == "shooting"
                             else None})
    return rows


def with_curved_length(robot, curved_length):
    """The robot with every tube's distal (curved) section of length ``curved_length``."""
    tubes = []
    for tube in robot.tubes:
        secs = list(tube.sections)
        secs[-1] = dataclasses.replace(secs[-1], length=curved_length)
        tubes.append(dataclasses.replace(tube, sections=tuple(secs)))
    return dataclasses.replace(robot, tubes=tuple(tubes))


def sensitivity(robot, beta, cfg, bar):
    """The Fig. 8 - Fig. 7 twist difference and the tip deflection under the mass, for
    other curved lengths (the lost Table 2 fixes it; we assumed one)."""
    angles = np.radians(np.arange(0.0, 360.0 + 1e-9, cfg.table_step))
    rows = []
    for lc in cfg.curved_lengths:
        r = with_curved_length(robot, lc)
        unl, _ = sweep(r, angles, beta, Loads(), "multi", cfg, bar=bar)
        lod, _ = sweep(r, angles, beta, tip_load(cfg.mass, "-y"), "multi", cfg, bar=bar)
        sgl, _ = sweep(r, angles, beta, tip_load(cfg.mass, "-y"), "single", cfg, bar=bar)
        ok = [a.converged and b.converged and c.converged for a, b, c in zip(unl, lod, sgl)]
        diff = np.array([np.degrees(b.twist - a.twist) if k else np.nan
                         for a, b, k in zip(unl, lod, ok)])
        k = int(np.nanargmax(np.abs(diff)))
        i180 = int(np.argmin(np.abs(np.degrees(angles) - 180)))
        ms = [1e3 * np.linalg.norm(a.tip - b.tip) for a, b, k_ in zip(lod, sgl, ok) if k_]
        rows.append({"curved_length_mm": 1e3 * lc, "robot_length_mm": 1e3 * (lc + 0.018),
                     "failed": len(ok) - sum(ok),
                     "twist_diff_at_180_deg": diff[i180],
                     "max_abs_twist_diff_deg": abs(diff[k]),
                     "alpha_m_at_max_deg": np.degrees(angles[k]),
                     "aligned_tip_deflection_mm": 1e3 * np.linalg.norm(lod[0].tip - unl[0].tip),
                     "mean_multi_vs_single_mm": float(np.mean(ms))})
    return rows


# ---------------------------------------------------------------------------- output

def deg(points, attr="twist"):
    return np.array([np.degrees(getattr(p, attr)) if p.converged else np.nan for p in points])


def plot_twist(path, data, case, title):
    fig = plt.figure(figsize=(7.5, 7.0 if case == "loaded" else 5.6))
    if case == "loaded":
        ax, ax2 = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2.2, 1]})
    else:
        ax, ax2 = fig.subplots(1, 1), None
    up, down = data[(case, "multi")]
    am = deg(up, "alpha_m")
    ax.plot(am, deg(data[(case, "rigid")][0]), color="0.4", lw=1.5, ls="--",
            label="torsionally rigid model")
    ax.plot(am, deg(up), color="tab:blue", lw=2.2, label="multi-tube (torsionally compliant), "
            r"$\alpha_m$ increasing")
    ax.plot(deg(down, "alpha_m"), deg(down), color="tab:cyan", lw=0, marker="o", ms=3,
            markevery=5, label=r"multi-tube, $\alpha_m$ decreasing (continuation back)")
    if case == "loaded":
        unl = data[("unloaded", "multi")][0]
        ax.plot(am, deg(unl), color="tab:orange", lw=1.3, ls=":",
                label="multi-tube unloaded (Fig. 7) = single-tube model's twist")
    ax.set_ylabel(r"tip relative twist $\alpha(L) = \theta_2 - \theta_1$ at the tip (deg)")
    ax.set_title(title, fontsize=11)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8.5, loc="upper left")
    ax.set_xlim(0, 360)
    ax.set_ylim(0, 360)
    ax.set_xticks(np.arange(0, 361, 45))
    ax.set_yticks(np.arange(0, 361, 45))
    if ax2 is not None:
        unl = data[("unloaded", "multi")][0]
        diff = deg(up) - deg(unl)
        k = int(np.nanargmax(np.abs(diff)))
        ax2.plot(am, diff, color="tab:red", lw=2)
        ax2.axhline(0, color="0.5", lw=0.8)
        ax2.plot(am[k], diff[k], "ko", ms=5)
        ax2.annotate(f"max {diff[k]:+.1f} deg at {am[k]:.0f} deg", (am[k], diff[k]),
                     textcoords="offset points", xytext=(10, -4), fontsize=9)
        ax2.set_ylabel("Fig. 8 $-$ Fig. 7 (deg)")
        ax2.grid(alpha=0.3)
        ax2.set_xlabel(r"motor relative twist $\alpha_m = \alpha_2 - \alpha_1$ (deg)")
    else:
        ax.set_xlabel(r"motor relative twist $\alpha_m = \alpha_2 - \alpha_1$ (deg)")
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


def plot_fig9(path, tips, mass):
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 6.0),
                                  gridspec_kw={"width_ratios": [1, 1.25]})
    style = {"unloaded": dict(marker="D", color="tab:green", label="unloaded (multi-tube)"),
             "multi": dict(marker="o", color="tab:blue",
                           label=f"multi-tube, {mass * 1e3:.0f} g in -y"),
             "single": dict(marker="s", color="tab:red",
                            label=f"single-tube, {mass * 1e3:.0f} g in -y")}
    P = {k: np.array([p.tip if p.converged else np.full(3, np.nan) for p in v]) * 1e3
         for k, v in tips.items()}
    am = np.array([np.degrees(p.alpha_m) for p in tips["multi"]])
    for axis, (i, j) in ((ax, (0, 1)), (ax2, (2, 1))):
        for b, c in zip(P["multi"], P["single"]):  # associated loaded predictions
            axis.plot([b[i], c[i]], [b[j], c[j]], color="0.35", lw=0.9, zorder=1)
        for k, st in style.items():
            axis.plot(P[k][:, i], P[k][:, j], color=st["color"], lw=0.6, alpha=0.35, zorder=1)
            axis.scatter(P[k][:, i], P[k][:, j], s=24, zorder=2, facecolors="none",
                         edgecolors=st["color"], marker=st["marker"], label=st["label"])
        for a in (0, 90, 180, 270, 360):
            k = int(np.argmin(np.abs(am - a)))
            for key, dx in (("unloaded", 8), ("multi", -30)):
                axis.annotate(f"{a}\N{DEGREE SIGN}", (P[key][k, i], P[key][k, j]),
                              textcoords="offset points", xytext=(dx, -3), fontsize=7.5,
                              color=style[key]["color"])
        axis.grid(alpha=0.3)
    ax.set_xlabel("tip x (mm)  [note the stretched scale]")
    ax.set_ylabel("tip y (mm)")
    ax.set_title("x-y plane (the paper's Fig. 9 view)", fontsize=10)
    ax2.set_xlabel("tip z (mm)")
    ax2.set_ylabel("tip y (mm)")
    ax2.set_title("z-y plane (side view)", fontsize=10)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=9, frameon=False)
    fig.suptitle(r"Tip positions every 10$\degree$ of $\alpha_m$ from 0 to 360$\degree$ "
                 r"(labels: $\alpha_m$); dark lines join the two models' predictions",
                 fontsize=11)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=150)
    plt.close(fig)


def table1_rows(n: int, unknowns: dict):
    """State variables of each model: the paper's count and ours (MODEL.md, models.py)."""
    return [
        {"model": "multi-tube (Sec. II)",
         "paper": f"theta_i (n), theta_j' j=2..n (n-1), m0 (3), n0 (3): 2n+5 = {2 * n + 5}",
         "bc": "split: theta_i(0) at the base; u_iz(L), m0(L), n0(L) at the tip",
         "ours": f"theta_i, tau_i = kz_i u_iz (2n), n, m (6): 2n+6 = {2 * n + 6}",
         "unknowns": f"tau_i(0), mb_x(0), mb_y(0), n(0): n+5 = {unknowns['multi']}"},
        {"model": "single-tube (Sec. III)",
         "paper": "m0 (3), n0 (3): 6",
         "bc": "all at the tip (an initial value problem from the tip)",
         "ours": f"rod n, m (6) + the unloaded multi-tube model alongside "
                 f"(theta_i, tau_i, mb: 2n+3): 2n+9 = {2 * n + 9}",
         "unknowns": f"tau_i(0), mbu_x(0), mbu_y(0), n(0), m(0): n+8 = {unknowns['single']}"},
        {"model": "torsionally rigid",
         "paper": "(unloaded model of its ref. [6]; no states for twist)",
         "bc": "theta_i = alpha_i; with loads: n(L), m(L) at the tip",
         "ours": "n, m (6)",
         "unknowns": f"n(0), m(0): 6 = {unknowns['rigid']}"},
        {"model": "frame F0(s) (all models)",
         "paper": "not counted (integrated alongside on SE(3))",
         "bc": "p(0) = 0, R(0) = I", "ours": "p (3), R (9): 12", "unknowns": "none"},
    ]


# ------------------------------------------------------------------------------ main

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--robot", default="lock_pair", help="robot file or shipped robot name")
    ap.add_argument("--beta", default="0,-0.018",
                    help="tube translations (m): the paper's eq. 27 as beta (see the robot file)")
    ap.add_argument("--mass", type=float, default=0.2, help="tip mass (kg), gravity g = 9.81")
    ap.add_argument("--rotate", choices=("both", "inner", "outer"), default="both",
                    help="which motors realise alpha_m: both (alpha = -+alpha_m/2, the curvature "
                         "plane stays y-z), only the inner or only the outer tube")
    ap.add_argument("--method", choices=("shooting", "collocation"), default="shooting")
    ap.add_argument("--fine-step", type=float, default=2.0, help="alpha_m step of Figs 7-8 (deg)")
    ap.add_argument("--table-step", type=float, default=10.0,
                    help="alpha_m step of Fig. 9 and Table 3 (deg; the paper's 10)")
    ap.add_argument("--curved-lengths", default="0.06,0.08,0.10,0.11,0.12,0.15",
                    help="curved lengths (m) of the sensitivity sweep ('' skips it)")
    ap.add_argument("--out", default="runs/reproduce_paper",
                    help="output folder (default runs/reproduce_paper, ignored by git; --out results/paper regenerates the committed results)")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    cfg = ap.parse_args(argv)
    cfg.curved_lengths = [float(v) for v in cfg.curved_lengths.split(",") if v.strip()]
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    robot = load_robot(cfg.robot)
    beta = [float(v) for v in cfg.beta.split(",")]
    if robot.n != 2:
        ap.error("the paper's comparison is for a two-tube robot")

    n_fine = int(round(360 / cfg.fine_step)) + 1
    n_tab = int(round(360 / cfg.table_step)) + 1
    total = (2 * 3 * 2 * n_fine + 3 * n_tab + (1 + 6 * 2) * 2 * 2 * n_tab
             + 3 * n_tab * len(cfg.curved_lengths))
    print("timing each model ...")
    times = timing(robot, beta, cfg)
    with progress(total=total, desc="sweeps (solves)", unit="solve",
                  show=False if cfg.quiet else None) as bar:
        bar.set_postfix_str("Figs 7-8")
        twist = fig7_fig8(robot, beta, cfg, bar)
        bar.set_postfix_str("Fig 9")
        tips = fig9(robot, beta, cfg, bar)
        bar.set_postfix_str("Table 3")
        t3, t3_raw = table3(robot, beta, cfg, bar)
        bar.set_postfix_str("sensitivity")
        sens = sensitivity(robot, beta, cfg, bar) if cfg.curved_lengths else []

    # ---- self-weight check (paper: "gravity deflection due to robot mass (< 0.3mm)")
    self_weight_mm = None
    if all(tb.outer_diameter and tb.inner_diameter is not None for tb in robot.tubes):
        area = sum(np.pi / 4 * (tb.outer_diameter ** 2 - tb.inner_diameter ** 2)
                   for tb in robot.tubes)
        w = NITI_DENSITY * area * G  # N/m where both tubes are present (the whole robot here)
        a0 = motor_angles(0.0, cfg.rotate)
        heavy = solve(robot, a0, beta, Loads(distributed_force=(0.0, -w, 0.0)), model="multi",
                      method=cfg.method, raise_on_failure=False)
        light = solve(robot, a0, beta, model="multi", method=cfg.method)
        self_weight_mm = 1e3 * float(np.linalg.norm(heavy.tip_position - light.tip_position))

    # ---- figures
    plot_twist(out / "fig7_twist_unloaded.png", twist, "unloaded",
               "Fig. 7 analogue: no external load")
    plot_twist(out / "fig8_twist_loaded.png", twist, "loaded",
               f"Fig. 8 analogue: {cfg.mass * 1e3:.0f} g tip mass, gravity in -y "
               "(the plane of curvature)")
    plot_fig9(out / "fig9_tip_xy.png", tips, cfg.mass)

    # ---- numbers
    fine_rows = []
    for (case, model), (pts_up, pts_down) in twist.items():
        for direction, pts in (("up", pts_up), ("down", pts_down)):
            for p in pts:
                fine_rows.append({"loads": case, "model": model, "sweep": direction,
                                  "alpha_m_deg": np.degrees(p.alpha_m), "converged": p.converged,
                                  "tip_twist_deg": np.degrees(p.twist),
                                  **{f"tip_{k}_mm": 1e3 * v for k, v in zip("xyz", p.tip)},
                                  "solver": p.how})
    write_table(out / "fig7_fig8_twist.csv", fine_rows)
    fig9_rows = [{"series": k, "alpha_m_deg": np.degrees(p.alpha_m), "converged": p.converged,
                  **{f"tip_{c}_mm": 1e3 * v for c, v in zip("xyz", p.tip)}}
                 for k, pts in tips.items() for p in pts]
    write_table(out / "fig9_tips.csv", fig9_rows)
    write_table(out / "table3_multi_vs_single.csv", t3)
    write_table(out / "table3_points.csv", t3_raw)
    write_table(out / "timing.csv", times)
    if sens:
        write_table(out / "sensitivity_curved_length.csv", sens)

    am = deg(twist[("unloaded", "multi")][0], "alpha_m")
    unl = deg(twist[("unloaded", "multi")][0])
    lod = deg(twist[("loaded", "multi")][0])
    diff = lod - unl
    kmax = int(np.nanargmax(np.abs(diff)))
    i180 = int(np.argmin(np.abs(am - 180)))
    hyst = {case: float(np.nanmax(np.abs(deg(twist[(case, "multi")][0])
                                         - deg(twist[(case, "multi")][1])[::-1])))
            for case in ("unloaded", "loaded")}
    failures = [r for r in fine_rows if not r["converged"]] + \
        [r for r in t3_raw if not (r["multi_converged"] and r["single_converged"])]
    rigid_dev = float(np.nanmax(np.abs(deg(twist[("loaded", "rigid")][0]) - am)))
    single_dev = float(np.nanmax(np.abs(deg(twist[("loaded", "single")][0]) - unl)))
    lag = am - unl
    k_lag = int(np.nanargmax(lag[am <= 180]))
    t3_main = [r for r in t3 if r["direction"] in ("none",) + TABLE3_DIRECTIONS]
    loaded_main = [r for r in t3_main if r["mass_g"] > 0]
    mean_loaded = float(np.mean([r["mean_mm"] for r in loaded_main]))
    f9m = np.array([p.tip for p in tips["multi"]])
    f9s = np.array([p.tip for p in tips["single"]])
    f9d = 1e3 * np.linalg.norm(f9m - f9s, axis=1)
    f9u = np.array([p.tip for p in tips["unloaded"]])
    f9_defl = 1e3 * np.linalg.norm(f9m - f9u, axis=1)
    summary = {
        "robot": robot.name, "beta": beta, "mass_kg": cfg.mass, "rotate": cfg.rotate,
        "method": cfg.method,
        "fig7_max_lag_deg": float(lag[am <= 180][k_lag]),
        "fig7_max_lag_at_deg": float(am[am <= 180][k_lag]),
        "fig8_minus_fig7_max_abs_deg": float(abs(diff[kmax])),
        "fig8_minus_fig7_max_at_deg": float(am[kmax]),
        "fig8_minus_fig7_at_180_deg": float(diff[i180]),
        "fig8_minus_fig7_min_interior_deg": float(np.nanmin(diff[1:-1])),
        "fig9_aligned_deflection_mm": float(f9_defl[0]),
        "fig9_aligned_unloaded_y_mm": float(1e3 * f9u[0, 1]),
        "fig9_aligned_loaded_y_mm": float(1e3 * f9m[0, 1]),
        "hysteresis_up_vs_down_deg": hyst,
        "rigid_loaded_max_deviation_from_alpha_m_deg": rigid_dev,
        "single_loaded_max_deviation_from_unloaded_twist_deg": single_dev,
        "fig9_multi_vs_single_mm": {"mean": float(f9d.mean()), "max": float(f9d.max()),
                                     "at_alpha_m_deg": float(np.degrees(
                                         tips["multi"][int(np.argmax(f9d))].alpha_m))},
        "fig9_mean_deflection_mm": float(f9_defl.mean()),
        "table3_mean_of_loaded_means_mm": mean_loaded,
        "self_weight_tip_deflection_mm": self_weight_mm,
        "failures": len(failures),
        "seconds_total": None,
        "ctr_casadi": ctr_casadi.__version__, "machine": machine(),
    }

    # ---- tables (markdown)
    unknowns = {r["model"]: r["base_unknowns"] for r in times if r["base_unknowns"] is not None}
    unknowns = {m: unknowns.get(m, "?") for m in MODELS}
    t1 = markdown_table(table1_rows(robot.n, unknowns),
                        [("model", "model", ""), ("paper", "paper's states (excl. frame)", ""),
                         ("bc", "paper's boundary conditions", ""),
                         ("ours", "ctr_casadi states (excl. frame)", ""),
                         ("unknowns", "ctr_casadi base unknowns (shooting), checked", "")])
    (out / "table1_states.md").write_text(f"# Table 1: state variables (n = {robot.n})\n\n{t1}\n")
    t3_cols = [("direction", "load direction", ""), ("mass_g", "tip mass (g)", "d"),
               ("points", "points", "d"), ("failed", "failed", "d"),
               ("mean_mm", "mean (mm)", ".3f"), ("std_mm", "std (mm)", ".3f"),
               ("max_mm", "max (mm)", ".3f"),
               ("mean_deflection_mm", "mean deflection by the load (mm)", ".2f")]
    t3_md = markdown_table(t3_main, t3_cols)
    t3_all_md = markdown_table(t3, t3_cols)
    (out / "table3_multi_vs_single.md").write_text(
        "# Table 3 analogue: tip-position difference |p_multi - p_single|\n\n"
        f"Directions of the paper's analogue ({', '.join(TABLE3_DIRECTIONS)}):\n\n{t3_md}\n\n"
        f"All six signed directions:\n\n{t3_all_md}\n")
    tim_md = markdown_table(times, [("model", "model", ""), ("loads", "loads", ""),
                                    ("start", "start", ""), ("solves", "solves", "d"),
                                    ("median_wall_ms", "median wall (ms)", ".2f"),
                                    ("median_solver_ms", "median solver (ms)", ".2f"),
                                    ("mean_iterations", "mean iterations", ".1f"),
                                    ("first_call_ms", "first call incl. graph build (ms)", ".0f")])
    sens_md = markdown_table(sens, [("curved_length_mm", "curved length (mm)", ".0f"),
                                    ("robot_length_mm", "robot length (mm)", ".0f"),
                                    ("twist_diff_at_180_deg", "Fig. 8 - Fig. 7 at 180 deg (deg)", ".1f"),
                                    ("max_abs_twist_diff_deg", "max abs difference (deg)", ".1f"),
                                    ("alpha_m_at_max_deg", "at alpha_m (deg)", ".0f"),
                                    ("aligned_tip_deflection_mm", "tip deflection, aligned (mm)", ".1f"),
                                    ("mean_multi_vs_single_mm", "mean multi vs single, -y (mm)", ".2f"),
                                    ("failed", "failed", "d")]) if sens else "(skipped)"
    summary["seconds_total"] = time.perf_counter() - t_start
    (out / "summary.json").write_text(json_text(summary) + "\n")
    readme = render_readme(robot, beta, cfg, summary, t1, t3_md, t3_all_md, tim_md, sens_md,
                           t3, times, sens, failures)
    (out / "README.md").write_text(readme)
    print(f"wrote {out}/ in {summary['seconds_total']:.1f} s; "
          f"{len(failures)} unconverged point(s)")
    return 0


def render_readme(robot, beta, cfg, S, t1, t3_md, t3_all_md, tim_md, sens_md, t3, times, sens,
                  failures) -> str:
    outer, inner = robot.tubes
    k1, k2 = outer.sections[-1].bending_stiffness, inner.sections[-1].bending_stiffness
    z1, z2 = outer.sections[-1].torsional_stiffness, inner.sections[-1].torsional_stiffness
    u1, u2 = abs(outer.sections[-1].curvature[0]), abs(inner.sections[-1].curvature[0])
    lc = inner.sections[-1].length
    aligned = (k1 * u1 + k2 * u2) / (k1 + k2)
    opposed = (k1 * u1 - k2 * u2) / (k1 + k2)
    c = u1 * u2 * k1 * k2 * (1 / z1 + 1 / z2) / (k1 + k2)
    d180 = S["fig8_minus_fig7_at_180_deg"]
    dmax, dat = S["fig8_minus_fig7_max_abs_deg"], S["fig8_minus_fig7_max_at_deg"]
    tm = {(r["model"], r["loads"], r["start"]): r for r in times}
    row = {(r["direction"], r["mass_g"]): r for r in t3}
    m200 = [row[(d, round(cfg.mass * 1e3))] for d in TABLE3_DIRECTIONS]
    m100 = [row[(d, round(cfg.mass * 5e2))] for d in TABLE3_DIRECTIONS]
    agree15 = abs(dmax - 15) <= 3 and abs(dat - 180) <= 20
    bound = float(np.mean([r["mean_mm"] for r in m200 + m100]))
    sens_hit = ""
    if sens:
        ls = np.array([r["curved_length_mm"] for r in sens])
        ds = np.array([r["twist_diff_at_180_deg"] for r in sens])
        if np.all(np.isfinite(ds)) and ds.min() < 15 < ds.max():
            sens_hit = (f" Interpolating the sensitivity table, 15 deg at 180 deg would need a "
                        f"curved length of about {np.interp(15, ds, ls):.0f} mm with these "
                        f"stiffnesses.")
    fail_txt = ("none: every solve converged (residual <= 1e-10)." if not failures else
                f"{len(failures)} point(s) did not converge; they are NaN in the CSVs and "
                f"left out of the statistics (listed in the CSVs with converged = False).")
    return f"""# Reproducing Lock et al.'s model comparison

Written by `python scripts/reproduce_paper.py` (ctr_casadi {S['ctr_casadi']}); this run
took **{S['seconds_total']:.0f} s** in total. {machine_text(S['machine'])}
Everything here is a model-to-model comparison: the paper's measurements are not available,
so its Table 3 (model vs experiment) has only an analogue (multi-tube vs single-tube model).

## The tube pair (`ctr_casadi/robots/lock_pair.toml`)

The paper's Table 2 (tube properties) is lost. The pair below satisfies everything its text
states; the remaining numbers are assumptions, each documented in the robot file.

| | outer (tube 1) | inner (tube 2) | source |
|---|---|---|---|
| OD / ID (mm) | {1e3 * outer.outer_diameter:.2f} / {1e3 * outer.inner_diameter:.2f} | {1e3 * inner.outer_diameter:.2f} / {1e3 * inner.inner_diameter:.2f} | assumed (standard NiTi tubing) |
| E (GPa), nu (robot file) | 50, 0.3 | 50, 0.3 | E assumed; nu = 0.3: paper eq. 28 |
| bending stiffness kxy (N m^2) | {k1:.5f} | {k2:.5f} | E I, I = pi (OD^4 - ID^4)/64 |
| torsional stiffness kz (N m^2) | {z1:.5f} | {z2:.5f} | kxy / (1 + nu) (eq. 28) |
| straight length (mm) | {1e3 * outer.sections[0].length:.0f} | {1e3 * inner.sections[0].length:.0f} (18 behind the base) | paper: 18 mm collar, eq. 27 |
| curved length (mm) | {1e3 * outer.sections[-1].length:.0f} | {1e3 * lc:.0f} | assumed (see sensitivity) |
| precurvature (1/m) | {u1:.4f} (radius {1e3 / u1:.0f} mm) | {u2:.4f} (radius {1e3 / u2:.0f} mm) | balanced: kxy_1 kappa_1 = kxy_2 kappa_2 |
| beta (m) | {beta[0]} | {beta[1]} | eq. 27 through beta (MODEL.md) |

- Combined curvature aligned: {aligned:.4f} 1/m = 1/{1e3 / aligned:.1f} mm^-1 (paper: 1/241
  mm^-1, its maximum); opposed: {opposed:.2g} 1/m (paper: approximately zero).
- kxy_1 / kxy_2 = {k1 / k2:.3f}. Both curved sections overlap exactly (s in [18, 118] mm);
  both distal ends are at the tip, s = L = {1e3 * (beta[0] + robot.lengths[0]):.0f} mm.
- The inner tube's motor is 18 mm behind the base: theta_2(0) = alpha_2 + 0.018 u_2z(0).
  The OCR'd eq. 27 has a plus sign (theta_2m = theta_2(0) + 18 theta_2'(0)); integrating
  theta' = u_z over the transmission gives theta_2m = theta_2(0) - 18 theta_2'(0), which is
  what MODEL.md's beta convention does. Its size matters little here: the 18 mm add
  {0.018 / lc * 100:.0f} % of the curved length of torsional compliance to the inner tube.
- The pair is below the snapping threshold: for the curved overlap alone
  L_c sqrt(c) = {lc * np.sqrt(c):.2f} < pi/2 (MODEL.md's pendulum parameter c =
  {c:.1f} m^-2); the sweeps confirm it (no hysteresis, below).
- Precurvature is written as (-kappa, 0), so the aligned pair at alpha = 0 curves toward +y
  ("up" in the paper's Fig. 5), and gravity in -y straightens it, as the paper says.
- Its own weight (NiTi, {NITI_DENSITY:.0f} kg/m^3, as a distributed force in -y) deflects
  the aligned robot's tip by {S['self_weight_tip_deflection_mm'] or float('nan'):.3f} mm (multi-tube model), consistent with the
  paper's "< 0.3 mm", so it is neglected as there.

**How alpha_m is applied.** `--rotate {cfg.rotate}`: alpha = (-alpha_m/2, +alpha_m/2), so
alpha_m = alpha_2 - alpha_1 and the unloaded robot stays curved in the y-z plane, going from
curved up (alpha_m = 0) through straight (180 deg) to curved down (360 deg), which is what
the caption of the paper's Fig. 9 describes and what makes its -y load lie "in the plane of
robot curvature" (Fig. 8 caption) for every alpha_m. Rotating only one tube would turn that
plane by alpha_m/2 and never give a downward-curved robot. Unloaded, only alpha_m matters.

## Fig. 7: tip twist vs motor twist, no load

![Fig. 7](fig7_twist_unloaded.png)

The torsionally compliant (multi-tube) model lags the motor on 0 < alpha_m < 180 deg, by
at most {S['fig7_max_lag_deg']:.1f} deg at alpha_m = {S['fig7_max_lag_at_deg']:.0f} deg, and
leads it symmetrically on 180-360 deg: the tips stay nearer the aligned, lower-energy state,
as the paper explains ("smaller twist angles correspond to a lower energy state"). The
torsionally rigid model is the diagonal alpha(L) = alpha_m. Sweeping alpha_m back down
(continuation from 360 deg) retraces the curve: max up/down difference
{S['hysteresis_up_vs_down_deg']['unloaded']:.1e} deg, i.e. no fold and no snap.

## Fig. 8: the same under a {cfg.mass * 1e3:.0f} g tip mass in -y

![Fig. 8](fig8_twist_loaded.png)

The load "acts to straighten the tube pair" and increases the tip twist for nonzero motor
twist (paper, Sec. IV-B). The largest difference between our Fig. 8 and Fig. 7 curves is
**{dmax:.1f} deg at alpha_m = {dat:.0f} deg**; at 180 deg it is {d180:+.1f} deg (the
unloaded pair is straight there and the load makes the tubes turn toward curving
downward, with the load). Up/down hysteresis under load:
{S['hysteresis_up_vs_down_deg']['loaded']:.1e} deg. The rigid model stays on the diagonal
(max deviation {S['rigid_loaded_max_deviation_from_alpha_m_deg']:.1e} deg) and the single-tube
model's tube twist is the unloaded one (max deviation
{S['single_loaded_max_deviation_from_unloaded_twist_deg']:.1e} deg): it neglects exactly this
load-induced relative twisting, as the paper notes.

## Fig. 9: tip positions under {cfg.mass * 1e3:.0f} g in -y

![Fig. 9](fig9_tip_xy.png)

Multi-tube (circles) vs single-tube (squares) vs unloaded (diamonds, here the unloaded
multi-tube model instead of the paper's measurements), every {cfg.table_step:.0f} deg from
0 to 360 deg. The load deflects the tip by {S['fig9_mean_deflection_mm']:.1f} mm on average;
the two loaded models differ by {S['fig9_multi_vs_single_mm']['mean']:.2f} mm on average and
at most {S['fig9_multi_vs_single_mm']['max']:.2f} mm (at alpha_m =
{S['fig9_multi_vs_single_mm']['at_alpha_m_deg']:.0f} deg). The x-y view (left) is
nearly one-dimensional because the symmetric rotation keeps the robot in the y-z plane; the
side view (right) shows the sweep.

## Table 1: state variables

{t1}

The paper's multi-tube count 2n + 5 (= {2 * robot.n + 5} here) eliminates theta_1' through
eq. 10; ctr_casadi carries every tau_i = kz_i u_iz and the full base-frame moment instead
(2n + 6 states, n + 5 unknown base values), the same system. ctr_casadi's single-tube model
integrates the unloaded multi-tube model alongside the rod in one coupled BVP, so its state
is larger than the paper's 6 (which assumes the unloaded model precomputed, e.g. as the
paper's functional approximation).

## Table 3 analogue: multi-tube vs single-tube tip position

Tip loads 0, {cfg.mass * 5e2:.0f} and {cfg.mass * 1e3:.0f} g (gravity, world frame) in the
directions {', '.join(TABLE3_DIRECTIONS)}, every {cfg.table_step:.0f} deg of alpha_m through a
full rotation (0 to 360 deg inclusive) in both directions of rotation (0 -> +360 and
0 -> -360 deg), {2 * (int(round(360 / cfg.table_step)) + 1)} configurations per row. The paper
names only -y (Fig. 8, 9); the signs of x and z are our choice: -x (either sign is a mirror
image for this symmetric setup, see the full table), +z = a hanging mass pulling the tip
along the insertion axis (the natural way to load along z with gravity).

{t3_md}

With no load the two models coincide (the single-tube model's rod is the unloaded robot).
All six signed directions follow; opposite signs of x give identical statistics (mirror
symmetry in x of this setup), and so do opposite signs of y, because over a full rotation
the robot takes every curved-up shape also curved down (alpha_m -> 360 deg - alpha_m
mirrors it in y). Only z is not symmetric: +z pulls (tension), -z pushes.

{t3_all_md}

CSV: `table3_multi_vs_single.csv` (this table), `table3_points.csv` (every configuration).

## Time per solve (this run, this machine)

Shooting (RK4, default resolution), Newton on the residual. "cold": no initial guess;
"warm": guess = the solution 10 deg earlier. The first call also builds and caches the
symbolic CasADi graph of that model.

{tim_md}

The single-tube model is **not** cheaper here (warm, loaded: {tm[('single', 'loaded', 'warm')]['median_wall_ms']:.1f} ms vs
multi-tube {tm[('multi', 'loaded', 'warm')]['median_wall_ms']:.1f} ms; rigid
{tm[('rigid', 'loaded', 'warm')]['median_wall_ms']:.1f} ms), because ctr_casadi solves it as
one coupled BVP with the unloaded multi-tube model inside (n + 8 unknowns). The paper's
argument for its speed rests on the unloaded model being precomputed and the loaded rod
being an initial value problem from the tip, which ctr_casadi does not exploit.

## Sensitivity to the assumed curved length

The Fig. 8 - Fig. 7 twist difference scales with the load's bending effect (F L^2 / EI) and
with L sqrt(c); both depend on the lost Table 2. Same diameters, E, curvatures and 18 mm
straight sections, other curved lengths (every {cfg.table_step:.0f} deg, 0 to 360):

{sens_md}

## Agreement with the paper's text

- **Fig. 7, lag of the tip twist behind the motor**: agrees qualitatively (lag on 0-180 deg,
  zero at 0 and 180 deg). The paper gives no number to compare.
- **Fig. 8, "a tip force in the -y direction ... acts to straighten the tube pair and so
  produce a corresponding increase in twist angle at the tip for nonzero twist angles at the
  motors"**: {'agrees' if S['fig8_minus_fig7_min_interior_deg'] > 0 else 'does NOT agree'}: Fig. 8 - Fig. 7 is positive on all of 0 < alpha_m < 360 deg
  (smallest value {S['fig8_minus_fig7_min_interior_deg']:.2f} deg, next to 0 or 360 deg), and the loaded pair is
  straighter (aligned tip deflected by {S['fig9_aligned_deflection_mm']:.1f} mm, from
  {S['fig9_aligned_unloaded_y_mm']:.1f} mm to {S['fig9_aligned_loaded_y_mm']:.1f} mm in y).
- **"maximum difference between ... Fig. 7 and Fig. 8 is about 15 degrees at
  alpha_m = 180 deg"**: ours is {dmax:.1f} deg at {dat:.0f} deg ({d180:+.1f} deg at
  180 deg): {'the same place and a similar size (within 3 deg)' if agree15 else 'NOT the same: more than 3 deg off in size or 20 deg off in place'}.{sens_hit}
  That the maximum sits at (or next to) 180 deg, where the unloaded pair is straight and
  the load's bending moment acts on the tubes' opposed curvatures, does not depend on the
  tube data; its size does (see the sensitivity table: it grows steeply with the curved
  length, from {sens[0]['twist_diff_at_180_deg'] if sens else float('nan'):.0f} deg at {sens[0]['curved_length_mm'] if sens else float('nan'):.0f} mm to {sens[-1]['twist_diff_at_180_deg'] if sens else float('nan'):.0f} deg at {sens[-1]['curved_length_mm'] if sens else float('nan'):.0f} mm). Since the curved length was not tuned to this number, the agreement
  in size is a plausibility check of the chosen pair, not a validation; and the paper's
  15 deg is measured, ours is model output.
- **"the mean error for the single-tube model is only 0.3 mm larger than that of the
  multi-tube model"**: we cannot compute model errors without the measurements. What we can
  say: the two models' tip positions differ by {np.mean([r['mean_mm'] for r in m100]):.2f} mm
  (100 g) and {np.mean([r['mean_mm'] for r in m200]):.2f} mm ({cfg.mass * 1e3:.0f} g) on
  average over {', '.join(TABLE3_DIRECTIONS)} (max {max(r['max_mm'] for r in m200):.2f} mm), against load
  deflections of {np.mean([r['mean_deflection_mm'] for r in m200]):.1f} mm. Since
  |e_single - e_multi| <= |p_single - p_multi| for each configuration, the difference of the
  two models' mean errors can be at most our mean difference, {bound:.2f} mm over all loaded
  rows above. The paper's 0.3 mm is {'within' if bound >= 0.3 else 'LARGER than'} that
  bound{' (but close to it: it would need the single-tube error to exceed the multi-tube error by nearly the full model difference in most configurations)' if 0.3 <= bound < 0.45 else ''}.
  Both agree with the paper's conclusion that the single-tube model is nearly as
  accurate: the two models differ by much less than the paper's measured model errors (mean
  1.91-2.98 mm, max 8.54 mm) and much less than the load deflections. The size of the model
  difference depends strongly on the assumed pair (last column of the sensitivity table).
- **Direction dependence** (no text in the paper to compare): the difference is largest
  for loads in the plane of curvature (-y) and smallest along the insertion axis (+z); in
  every direction it is a few per cent of the deflection the load causes
  ({', '.join(f"{r['direction']}: {100 * r['mean_mm'] / r['mean_deflection_mm']:.1f} %" for r in m200)} at {cfg.mass * 1e3:.0f} g).
- **Not reproducible without the measurements**: the paper's model-vs-experiment numbers
  (mean error 1.91 mm unloaded -> 2.98 mm loaded, standard deviation 0.29 -> 1.97 mm,
  maximum 2.6 -> 8.54 mm) and "the differences between the standard deviation and maximum
  errors for the two models are even smaller". The same triangle inequality bounds the
  difference of the two models' maximum errors by our largest model difference,
  {max(r['max_mm'] for r in m200):.2f} mm at {cfg.mass * 1e3:.0f} g.
- **Computational cost**: the paper's claim that the single-tube model is cheaper is not
  reproduced by ctr_casadi's implementation (see timing), for the reason given there.
- **Unconverged solves**: {fail_txt}

## Files

`fig7_twist_unloaded.png`, `fig8_twist_loaded.png`, `fig9_tip_xy.png`; `fig7_fig8_twist.csv`
(every point of both sweep directions, all three models), `fig9_tips.csv`,
`table1_states.md`, `table3_multi_vs_single.{{md,csv}}`, `table3_points.csv`, `timing.csv`,
`sensitivity_curved_length.csv`, `summary.json` (the key numbers above).
"""


if __name__ == "__main__":
    raise SystemExit(main())
