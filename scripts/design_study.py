"""Worked pre-curvature study: the shipped two_tube pair redesigned to reach a target set
without snapping.

The targets are tips of a less curved pair (2.5 and 9 1/m). The shipped pair (8 and 12 1/m)
snaps when its inner tube is rotated at full overlap. Two designs by
`ctr_casadi.tasks.design.design` (``--vary curvature``, closest to the shipped curvatures):

- A: every target reached by a stable equilibrium (the default constraints);
- B: as A, and the counter-rotated equilibrium at full overlap stable too
  (``snap_free_beta``, `ctr design --snap-free-at`): the pair rotates without snapping.

Each design is re-solved by the independent scipy solver of the test suite
(tests/reference.py) and swept for snapping (`ctr_casadi.tasks.sweep`); a grid sweep over
both curvatures maps the snap-free region. Writes results/design/: README.md, designs.md,
designs.csv, targets.csv, design_map.png, snap_sweeps.png, shapes.png, sweep/ (sweep.csv,
sweep.png) and the designed robot files. About 3-4 minutes on two cores.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ctr_casadi import load_robot, robot_to_toml, solve
from ctr_casadi.analysis.stability import stability
from ctr_casadi.backend.progress import progress
from ctr_casadi.io.batch_files import write_table
from ctr_casadi.io.benchmark import load_test_oracle
from ctr_casadi.io.reports import json_text, markdown_table
from ctr_casadi.tasks.design import design, design_robot, design_variables
from ctr_casadi.tasks.ik import inverse_kinematics
from ctr_casadi.io.sweep_files import sweep
from ctr_casadi.tasks.sweep import SweepOptions, nominal_beta, rotation_sweep, snap_sweeps

ROOT = Path(__file__).resolve().parents[1]
_ORACLE = load_test_oracle(ROOT)  # the test suite's scipy solver: the designs' FK check
solve_reference, to_reference = _ORACLE.solve_reference, _ORACLE.to_reference

TRUTH = (2.5, 9.0)
QS = [([0.0, 0.0], [-0.03, -0.10]), ([0.0, 1.2], [-0.05, -0.12]),
      ([2.0, 2.6], [-0.02, -0.09]), ([-1.5, -2.3], [-0.06, -0.11])]


def snap_curves(robot, beta, steps=36):
    """Relative tip twist over warm-started base rotations of the inner tube, up and down."""
    opts = SweepOptions(tuple(beta), snap_steps=steps)
    path = np.linspace(0, 2 * np.pi, steps + 1)
    up = rotation_sweep(robot, beta, opts, 1, path, None)
    down = rotation_sweep(robot, beta, opts, 1, path[::-1], up[4])
    return up, down


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(ROOT / "runs" / "design_study"),
                    help="output folder (default runs/design_study, ignored by git; --out results/design regenerates the committed results)")
    ap.add_argument("--grid", type=int, default=5, help="points per curvature in the sweep")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    timing = {}

    robot = load_robot("two_tube")
    variables = design_variables(robot, ["curvature"])
    beta_snap = nominal_beta(robot)
    truth = design_robot(robot, variables, TRUTH)
    targets = np.array([solve(truth, a, b).tip_position for a, b in QS])
    write_table(out / "targets.csv", dict(zip("xyz", targets.T)))

    # The shipped pair: which targets it reaches, and whether it snaps.
    t0 = time.perf_counter()
    shipped_ik = [inverse_kinematics(robot, t, starts=2) for t in targets]
    timing["shipped IK"] = time.perf_counter() - t0

    designs = {}
    for key, kwargs in (("A", {}), ("B", {"snap_free_beta": beta_snap})):
        t0 = time.perf_counter()
        designs[key] = design(robot, targets, ["curvature"], **kwargs)
        timing[f"design {key}"] = time.perf_counter() - t0
        res = designs[key]
        print(f"design {key}: converged={res.converged} curvatures={np.round(res.values, 4)} "
              f"in {timing[f'design {key}']:.1f} s {res.message}")
        if res.converged:
            (out / f"two_tube_design_{key}.toml").write_text(robot_to_toml(res.robot))

    # Independent checks: scipy reference solves, Jacobi stability, snap sweeps.
    t0 = time.perf_counter()
    rows = []
    candidates = [("shipped", robot, None)] + [(k, r.robot, r) for k, r in designs.items()]
    curves = {}
    for name, rob, res in progress(candidates, desc="checks of each design", unit="robot"):
        snaps = snap_sweeps(rob, beta_snap, SweepOptions(tuple(beta_snap), max_turns=2))
        curves[name] = snap_curves(rob, beta_snap)
        row = {"design": name, "kappa_1": float(np.hypot(*rob.tubes[0].sections[-1].curvature)),
               "kappa_2": float(np.hypot(*rob.tubes[1].sections[-1].curvature)),
               "strain_max_pct": 100 * max(np.hypot(*t.sections[-1].curvature) * t.outer_diameter
                                           / 2 for t in rob.tubes),
               "snap_free": snaps["snap_free"], "snap_up_deg": snaps["snap_up_deg"],
               "snap_down_deg": snaps["snap_down_deg"], "sweep_min_margin": snaps["min_margin"]}
        pi_sol = solve(rob, [0, np.pi], beta_snap)
        row["counter_rotated_margin"] = stability(pi_sol).margin
        errs, ref_errs, margins = [], [], []
        for k, target in enumerate(targets):
            if res is None:
                ik = shipped_ik[k]
                alpha, beta, err, sol = ik.alpha, ik.beta, ik.error, ik.solution
                margin = stability(sol).margin
            else:
                cfg = res.configurations[k] if res.converged else None
                if cfg is None:
                    errs.append(np.nan), ref_errs.append(np.nan), margins.append(np.nan)
                    continue
                alpha, beta, err, sol = cfg.alpha, cfg.beta, cfg.error, cfg.solution
                margin = cfg.stability.margin
            # The independent solver, started from our base unknowns: the same equilibrium.
            ref = solve_reference(to_reference(rob), alpha, beta, guess=sol.w[:rob.n + 5])
            errs.append(err)
            ref_errs.append(float(np.linalg.norm(ref["p_tip"] - target)) if ref["converged"]
                            else np.nan)
            margins.append(margin)
        row["max_tip_error_m"] = float(np.nanmax(errs)) if np.isfinite(errs).any() else np.nan
        row["max_reference_error_m"] = float(np.nanmax(ref_errs)) \
            if np.isfinite(ref_errs).any() else np.nan
        row["min_target_margin"] = float(np.nanmin(margins)) if np.isfinite(margins).any() \
            else np.nan
        row["targets_reached"] = int(sum(e <= 1e-5 for e in ref_errs if np.isfinite(e)))
        rows.append(row)
    timing["checks and snap sweeps"] = time.perf_counter() - t0

    # Grid sweep over both curvatures.
    t0 = time.perf_counter()
    g = args.grid
    grid = sweep(robot, [f"t1.curvature=1:13:{g}", f"t2.curvature=6:26:{g}"], out / "sweep",
                 beta=beta_snap, workers=args.workers, samples_alpha=6, samples_beta=2,
                 snap_steps=18, max_turns=1.5)
    timing[f"sweep ({g} x {g} points, {args.workers} workers)"] = time.perf_counter() - t0

    _figures(out, grid.rows, rows, designs, robot, targets, curves, g)
    _write_tables(out, rows)
    timing["total"] = time.perf_counter() - t_start
    _readme(out, rows, designs, targets, beta_snap, timing, g, shipped_ik)
    (out / "summary.json").write_text(json_text(
        {"designs": {k: r.to_dict() for k, r in designs.items()}, "table": rows,
         "timing_s": timing}, indent=1))
    print(f"wrote {out} in {timing['total']:.0f} s")
    ok = all(r.converged for r in designs.values()) and rows[2]["snap_free"]
    return 0 if ok else 1


def _figures(out, grid_rows, rows, designs, robot, targets, curves, g):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k1 = np.array([float(r["outer.curvature"]) for r in grid_rows])
    k2 = np.array([float(r["inner.curvature"]) for r in grid_rows])
    g1, g2 = np.unique(k1), np.unique(k2)
    fig, axs = plt.subplots(1, 2, figsize=(12, 5))
    for ax, key, label, scale in ((axs[0], "workspace_volume_m3", "workspace volume (cm$^3$)",
                                   1e6),
                                  (axs[1], "min_margin", "smallest stability margin met on the "
                                                         "rotation sweeps", 1.0)):
        Z = np.full((len(g2), len(g1)), np.nan)
        S = np.zeros_like(Z, dtype=bool)
        for r, a, b in zip(grid_rows, k1, k2):
            i, j = np.searchsorted(g1, a), np.searchsorted(g2, b)
            try:
                Z[j, i] = float(r.get(key, "nan")) * scale
            except ValueError:
                Z[j, i] = np.nan
            S[j, i] = str(r.get("snap_free")) == "False"
        ext = [g1[0] - (g1[1] - g1[0]) / 2, g1[-1] + (g1[1] - g1[0]) / 2,
               g2[0] - (g2[1] - g2[0]) / 2, g2[-1] + (g2[1] - g2[0]) / 2]
        im = ax.imshow(Z, origin="lower", aspect="auto", extent=ext,
                       cmap="viridis" if scale != 1.0 else "RdBu",
                       **({} if scale != 1.0 else {"vmin": -1, "vmax": 1}))
        fig.colorbar(im, ax=ax)
        jj, ii = np.nonzero(S)
        ax.plot(g1[ii], g2[jj], "kx", ms=9, label="snaps (rotation sweep)")
        kk = np.linspace(0.5, 13.5, 200)
        for r in rows:
            ax.plot(r["kappa_1"], r["kappa_2"], "o", ms=9, mec="k",
                    label=f"{r['design']} ({r['kappa_1']:.2f}, {r['kappa_2']:.2f})")
        c_star = rows[2]["kappa_1"] * rows[2]["kappa_2"]
        ax.plot(kk, c_star / kk, "w--", lw=1, label=r"$\kappa_1 \kappa_2$ of design B")
        ax.set_ylim(ext[2], ext[3])
        ax.set_xlim(ext[0], ext[1])
        ax.set_xlabel(r"outer tube curvature $\kappa_1$ (1/m)")
        ax.set_ylabel(r"inner tube curvature $\kappa_2$ (1/m)")
        ax.set_title(label, fontsize=10)
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(out / "design_map.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 5))
    colors = {"shipped": "tab:red", "A": "tab:orange", "B": "tab:blue"}
    for name, (up, down) in curves.items():
        ax.plot(np.degrees(up[0]), np.degrees(up[3]), "-", color=colors[name],
                label=f"{name}: rotating up")
        ax.plot(np.degrees(down[0]), np.degrees(down[3]), ":", color=colors[name],
                label=f"{name}: rotating down")
    ax.set_xlabel("base rotation of the inner tube (deg)")
    ax.set_ylabel("relative tip twist of the tubes (deg)")
    ax.set_title("warm-started rotation sweeps at full overlap (beta = 0, -0.099 m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "snap_sweeps.png", dpi=110)
    plt.close(fig)

    res = designs["B"] if designs["B"].converged else designs["A"]
    fig, axs = plt.subplots(1, 2, figsize=(11, 5))
    for c in res.configurations:
        p = c.solution.positions
        for ax, (i, j) in zip(axs, ((0, 2), (1, 2))):
            ax.plot(p[:, i] * 1e3, p[:, j] * 1e3, lw=2)
    for ax, (i, j), lab in zip(axs, ((0, 2), (1, 2)), (("x", "z"), ("y", "z"))):
        ax.plot(targets[:, i] * 1e3, targets[:, j] * 1e3, "k*", ms=12, label="targets")
        ax.set_xlabel(f"{lab[0]} (mm)")
        ax.set_ylabel(f"{lab[1]} (mm)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axs[0].legend()
    fig.suptitle(f"design {'B' if res is designs['B'] else 'A'} at the four targets")
    fig.tight_layout()
    fig.savefig(out / "shapes.png", dpi=110)
    plt.close(fig)


COLUMNS = [("design", "design", ""), ("kappa_1", "kappa_1 (1/m)", ".3f"),
           ("kappa_2", "kappa_2 (1/m)", ".3f"), ("strain_max_pct", "max strain (%)", ".2f"),
           ("targets_reached", "targets reached", ""),
           ("max_tip_error_m", "tip error (m)", ".1e"),
           ("max_reference_error_m", "scipy FK error (m)", ".1e"),
           ("min_target_margin", "min margin at targets", ".3f"),
           ("counter_rotated_margin", "margin, counter-rotated", ".3f"),
           ("snap_free", "snap-free", ""), ("snap_up_deg", "snap up (deg)", ".0f"),
           ("snap_down_deg", "snap down (deg)", ".0f")]


def _write_tables(out, rows):
    write_table(out / "designs.csv", rows)
    (out / "designs.md").write_text(markdown_table(rows, COLUMNS) + "\n")


def _story(rows):
    shipped, a, b = rows
    say = lambda r: "does not snap" if r["snap_free"] else (  # noqa: E731
        f"snaps (up at {r['snap_up_deg']:.0f} deg, down at {r['snap_down_deg']:.0f} deg)")
    return (f"Design A (curvatures {a['kappa_1']:.2f}, {a['kappa_2']:.2f} 1/m) reaches "
            f"{a['targets_reached']} of 4 targets with stable equilibria (smallest margin "
            f"{a['min_target_margin']:.2f}) and {say(a)} when rotated at full overlap "
            f"(counter-rotated margin {a['counter_rotated_margin']:.2f}). Design B adds one "
            f"constraint, the stability of the counter-rotated equilibrium there; it lowers "
            f"the curvature product to kappa_1 kappa_2 = {b['kappa_1'] * b['kappa_2']:.1f} "
            f"(1/m)^2 (shipped: {shipped['kappa_1'] * shipped['kappa_2']:.0f}, A: "
            f"{a['kappa_1'] * a['kappa_2']:.1f}), reaches {b['targets_reached']} of 4 targets "
            f"(smallest margin {b['min_target_margin']:.2f}) and {say(b)}. In "
            "`design_map.png` the snap-free region of the grid sweep is bounded by a curve of "
            "nearly constant kappa_1 kappa_2, as the two-tube closed form "
            "c = kappa_1 kappa_2 (1 + nu) predicts (the dashed line is design B's product). "
            "Robot files: `two_tube_design_A.toml`, `two_tube_design_B.toml`; all numbers in "
            "`summary.json` and `designs.csv`.")


def _readme(out, rows, designs, targets, beta_snap, timing, g, shipped_ik):
    table = (out / "designs.md").read_text()
    t_lines = "\n".join(f"| {k} | {v:.1f} |" for k, v in timing.items())
    shipped = [f"{ik.error:.1e}" for ik in shipped_ik]
    reached = sum(ik.error <= 1e-5 for ik in shipped_ik)
    text = f"""# Pre-curvature design study: a two-tube pair redesigned to reach targets snap-free

Written by `python scripts/design_study.py` (about {timing['total'] / 60:.0f} min on two cores).

**Question.** The shipped `two_tube` pair (outer tube curved 8 1/m over its distal 0.10 m,
inner tube 12 1/m over 0.12 m) has to reach the four targets of `targets.csv` (tips of a pair
curved {TRUTH[0]:g} and {TRUTH[1]:g} 1/m). Which curvatures reach them, with a stable
equilibrium at every target, and without snapping when the inner tube is rotated at full
overlap (`beta = {np.round(beta_snap, 3).tolist()}` m, the distal ends 1 mm apart: the
configuration where a pair snaps first)?

The shipped pair does not do it. Inverse kinematics reaches {reached} of the 4 targets (tip
errors {', '.join(shipped)} m; its answers include unstable equilibria, smallest margin
{rows[0]['min_target_margin']:.2f}), and the pair snaps: rotating the inner tube up, the
relative tip twist jumps at {rows[0]['snap_up_deg']:.0f} deg, and back at
{rows[0]['snap_down_deg']:.0f} deg (`snap_sweeps.png`).

## Designs

`ctr design two_tube --targets targets.csv --vary curvature` (design A) and the same with
`--snap-free-at={beta_snap[0]:g},{beta_snap[1]:.3f}` (design B); objective: the curvatures
closest to the shipped ones. Each design is re-solved by the independent scipy solver of the
test suite (`tests/reference.py`, DOP853) at the returned actuations, started from the
design's base unknowns so that it finds the same equilibrium ("scipy FK error"),
classified by the Jacobi test at every target ("min margin at targets", > 0 stable) and swept
for snapping: the inner tube rotated up until the tips have turned a full turn relative to
each other and back down, warm-started (`ctr sweep`'s test).

{table}
{_story(rows)}

![design map](design_map.png)

![snap sweeps](snap_sweeps.png)

![shapes](shapes.png)

## The sweep

`ctr sweep two_tube --vary t1.curvature=1:13:{g} --vary t2.curvature=6:26:{g}
--beta={beta_snap[0]:g},{beta_snap[1]:.3f} --samples 6 --samples-beta 2 --snap-steps 18
--max-turns 1.5` (`sweep/sweep.csv`, `sweep/sweep.png`): workspace volume (convex hull of the
stable tips of 12 seeded actuations: a coarse sample, for comparing designs), snap-freedom,
the smallest stability margin met on the rotation sweeps and the tip stiffness per grid
point. The sweep's rotation steps (20 deg) are coarser than those of the table's checks
(10 deg), so near the boundary the two can disagree. On a snapping design the smallest
margin met usually stays positive: a warm-started sweep follows stable branches and snaps
at their folds; it is negative where a sweep landed on an unstable equilibrium.

## How the stability constraint works

The NLP (`ctr_casadi/tasks/design.py`) has the design parameters and, per target, the BVP unknowns
and the actuation as variables, the BVP residual and the tip position as equality
constraints, joint limits, event order and the strain limit (`kappa * OD / 2 <= 8 %`). The
Jacobi test of an equilibrium is an eigenvalue minimum over arc length: not smooth. The NLP
constrains a smooth proxy computed symbolically from the same graph: the ratios
`r_j = det J(s_j) / det J(0)` of the shooting Jacobian of the boundary conditions at every
integration node `s_j` (by AD of the node states and an exact determinant), combined by a
soft minimum `sigma = -log(sum exp(-100 r_j)) / 100 <= min r_j`, must be `>= 0.02` (0.25 for
the counter-rotated check, whose equilibrium is known exactly for every design of an
unloaded robot: no torsion, no internal force or moment, so it adds a constraint on the
curvatures only). `det J(s)` cannot change sign between nodes without a conjugate
point, so the proxy rules out simple conjugate points; it cannot see a double one, so every
configuration the NLP returns is re-solved by the forward model and classified by the full
Jacobi test, and an unstable one gets a tighter bound and the NLP is solved again. For two
equal fully curved tubes at relative rotation pi, `det J(s) / det J(0) = cos(sqrt(c) s)` (the
Jacobi field of `psi'' = c sin psi`): a test in `tests/test_design.py`.

## Runtimes (s)

| step | s |
|---|---|
{t_lines}
"""
    (out / "README.md").write_text(text)


if __name__ == "__main__":
    sys.exit(main())
