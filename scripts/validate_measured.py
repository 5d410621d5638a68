"""Validate the model on the measured Ha & Dupont robot: writes results/validation/.

    python scripts/validate_measured.py [--data ../shared/data/ha_dupont/measured_train.txt]

Three robots on the same contiguous time split (first 70 % of the rows train, last 30 %
held out; the held-out rows are solved after the training rows, continuing the physical
history):

1. ``ha_dupont`` (nominal) in the data's own frame;
2. the nominal robot with only its base registered (6 rigid DOF fitted on the training rows);
3. ``ha_dupont_calibrated`` as shipped (written by ``ctr calibrate``; see its header), with
   and without its rotational backlash file.

Figures: cumulative tip-error distributions on the held-out rows, measured against predicted
tips for the calibrated robot, error along the rows. README.md: the table, the literature
figures of the data README, and what limits the error. Public API only.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from ctr_casadi import load_robot
from ctr_casadi.actuation import actuation_path, load_actuation
from ctr_casadi.calibrate import calibrate, error_stats, validate
from ctr_casadi.data import load_dataset
from ctr_casadi.validation_plots import (plot_error_distributions, plot_tips_3d,
                                         plot_validation)

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "ha_dupont" / "measured_train.txt"


def evaluate(robot, train, test, backlash=None):
    t0 = time.perf_counter()
    tr = validate(robot, train, backlash=backlash, desc="train")
    last = next(s for s in reversed(tr.solutions) if s.converged)
    te = validate(robot, test, backlash=backlash, first_guess=last, desc="held-out")
    return tr, te, time.perf_counter() - t0


def revisits(data, tol=0.02, min_gap=20):
    """Pairs of rows at (nearly) the same actuation but far apart in time: the measured tip
    difference is what no history-free model can reproduce."""
    from scipy.spatial import cKDTree
    q = np.c_[np.cos(data.alpha[:, 1:]), np.sin(data.alpha[:, 1:]), data.beta[:, 2:] / 0.05]
    pairs = [(i, j) for i, j in cKDTree(q).query_pairs(tol) if abs(i - j) > min_gap]
    diff = np.array([np.linalg.norm(data.tip[i] - data.tip[j]) for i, j in pairs])
    return pairs, diff


def mm(stats):
    return " | ".join(f"{1e3 * stats[k]:.2f}" for k in ("mean", "median", "rms", "max"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--out", default=str(REPO / "results" / "validation"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = load_dataset(args.data, "ha-dupont")
    train, test = data.split(0.7)

    rows = {}
    timing = {}
    nominal = load_robot("ha_dupont")
    rows["nominal, data frame"] = evaluate(nominal, train, test)
    t0 = time.perf_counter()
    registered = calibrate(nominal, train, "base", test=test, name="ha_dupont_registered")
    timing["registration fit (base, 6 parameters, all training rows)"] = \
        time.perf_counter() - t0
    rows["nominal, base registered"] = (registered.train, registered.test, None)
    calibrated = load_robot("ha_dupont_calibrated")
    backlash_file = actuation_path("ha_dupont_calibrated")
    backlash = load_actuation(backlash_file) if backlash_file else None
    rows["calibrated, mechanics only (no backlash)"] = evaluate(calibrated, train, test)
    if backlash is not None:
        rows["calibrated + rotational backlash (shipped)"] = evaluate(calibrated, train, test,
                                                                      backlash)
    for name, (_, _, seconds) in rows.items():
        if seconds is not None:
            timing[f"validation of all {len(data)} rows: {name}"] = seconds

    final = list(rows)[-1]
    tr_final, te_final, _ = rows[final]
    plot_error_distributions({k: v[1].tip_error for k, v in rows.items()},
                             out / "error_distribution_heldout.png",
                             title=f"tip error on the {len(test)} held-out rows")
    plot_error_distributions({k: v[0].tip_error for k, v in rows.items()},
                             out / "error_distribution_train.png",
                             title=f"tip error on the {len(train)} training rows")
    plot_validation(te_final, out / "calibrated_heldout.png",
                    title=f"{final}: held-out rows {test.rows[0]}-{test.rows[-1]}")
    plot_validation(tr_final, out / "calibrated_train.png",
                    title=f"{final}: training rows {train.rows[0]}-{train.rows[-1]}")
    plot_tips_3d(te_final, out / "calibrated_heldout_3d.png",
                 title="measured (black) and predicted (red) tips, held-out rows")
    _rows_figure(rows, data, out / "error_along_rows.png")

    pairs, diff = revisits(data)
    summary = {name: {"train": tr.summary(), "heldout": te.summary()}
               for name, (tr, te, _) in rows.items()}
    summary["revisits"] = {"pairs": len(pairs), "tip_difference_m": error_stats(diff)}
    summary["timing_s"] = timing
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    _readme(out, data, train, test, rows, registered, calibrated, backlash, diff, pairs,
            timing)
    print(f"wrote {out}")


def _rows_figure(rows, data, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(12, 4))
    for name, (tr, te, _) in rows.items():
        err = 1e3 * np.r_[tr.tip_error, te.tip_error]
        ax.plot(np.r_[tr.data.rows, te.data.rows], err, lw=0.8, label=name)
    ax.axvline(rows[list(rows)[0]][1].data.rows[0] - 0.5, color="k", ls="--", lw=1)
    ax.text(rows[list(rows)[0]][1].data.rows[0] + 5, ax.get_ylim()[1] * 0.9, "held out ->")
    ax.set_xlabel("data row (time order)")
    ax.set_ylabel("tip error (mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _readme(out, data, train, test, rows, registered, calibrated, backlash, diff, pairs,
            timing):
    header = [line[2:] for line in
              (REPO / "ctr_casadi" / "robots" / "ha_dupont_calibrated.toml").read_text()
              .splitlines() if line.startswith("# ")]
    reg = {p["name"]: p for p in registered.parameters}
    rv = np.array([reg[f"base.rotation.{c}"]["value"] for c in "xyz"])
    tv = np.array([reg[f"base.position.{c}"]["value"] for c in "xyz"])
    length = 1e3 * np.mean([np.linalg.norm(t) for t in data.tip])
    te_mean = 1e3 * rows[list(rows)[-1]][1].summary()["tip_error"]["mean"]
    lines = [
        "# Validation on the measured Ha & Dupont robot",
        "",
        "Written by `python scripts/validate_measured.py` (public API only). Data: "
        f"`{Path(data.source).name}`, {len(data)} configurations in time order "
        "(`shared/data/ha_dupont/README.md`).",
        "",
        "**Split**: contiguous in time, as the data's own held-out part is (the file's last "
        f"rows): data rows {train.rows[0]}-{train.rows[-1]} train ({len(train)}), rows "
        f"{test.rows[0]}-{test.rows[-1]} held out ({len(test)}). An every-k-th split would "
        "put each held-out row between two training rows 0.1 s apart (an interpolation "
        "test); the contiguous block is a later sweep of the workspace, like the unseen rows. "
        "The held-out rows are solved after the training rows, continuing the physical "
        "history (warm starts, and the backlash state).",
        "",
        "## Tip position error (mm: mean | median | RMS | max)",
        "",
        "| robot | train mean | median | RMS | max | held-out mean | median | RMS | max | "
        "held-out tangent error (deg, mean) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, (tr, te, _) in rows.items():
        tan = te.summary()["tangent_error_deg"]["mean"]
        lines.append(f"| {name} | {mm(tr.summary()['tip_error'])} | "
                     f"{mm(te.summary()['tip_error'])} | {tan:.2f} |")
    lines += [
        "",
        f"Registration alone: rotation {math.degrees(np.linalg.norm(rv)):.2f} deg, translation "
        f"{1e3 * np.linalg.norm(tv):.2f} mm.",
        "",
        "For comparison (data README): an independent shooting solver with the nominal robot "
        "gets a mean tip error of 5.4 mm in the data's own frame and 4.4 mm after a rigid "
        "registration (rotation about 3 deg, translation about 8 mm), as does the authors' own "
        "model output; published calibrated mechanics models of concentric tube robots reach "
        f"about 1.5-3 % of robot length (here the tip is {length:.0f} mm from the base on "
        f"average: {0.015 * length:.1f}-{0.03 * length:.1f} mm). The last robot's held-out "
        f"mean is {100 * te_mean / length:.2f} % of it.",
        "",
        "## How the calibrated robot was made",
        "",
        "```",
        *header,
        "```",
        "",
        "The fit is Levenberg-Marquardt on the tip positions of the training rows; the "
        "Jacobian comes from the IFT/AD sensitivities of every forward solution "
        "(`sensitivity.tip_sensitivity`) chained onto the fitted parameters (the map from "
        "fitted parameters to the robot's parameter vector is a CasADi expression, "
        "differentiated by AD; the backlash derivative is carried through the play "
        "recursion): no finite differences. Standard errors are from sigma^2 (J^T J)^-1 and "
        "assume independent residuals; the residuals here are model error, correlated along "
        "the trajectory, so they are lower bounds.",
        "",
        "Choices checked on an inner split of the training rows only (rows 0-447 fitted on "
        "every 4th row, 448-639 validated; held-out mean tip error): fitting everything "
        "jointly 2.48 mm; mechanics first, then the backlash alone 2.91 mm; the soft-l1 loss "
        "2.39 mm; tangents weighted in (0.02 m/rad) 2.58 mm. The joint least-squares fit was "
        "kept (the soft-l1 gain is within the spread between splits).",
        "",
        "## What limits the error",
        "",
        f"- **Hysteresis.** The file revisits configurations: {len(pairs)} pairs of rows more "
        "than 2 s apart lie within 0.02 (rad, and 1 mm of inner-tube travel) of each other in "
        f"actuation, and their measured tips differ by {1e3 * np.mean(diff):.1f} mm on "
        f"average (median {1e3 * np.median(diff):.1f}, max {1e3 * np.max(diff):.1f} mm), "
        "mostly where a sweep passes the same path in the other direction. A history-free "
        "model cannot be closer than about half that to both rows. The rotational play "
        "(backlash of the tube rotations, fitted per tube) is the part of it that a "
        "one-parameter-per-tube model captures"
        + (f": {', '.join(f'{math.degrees(v):.1f}' for v in backlash.alpha)} deg half-width "
           "per tube" if backlash is not None else "")
        + "; the rest (friction between the tubes, which depends on the shape, and "
          "translational hysteresis) is not modelled.",
        "- **Identifiability.** Curvatures, stiffness ratios and Poisson's ratio trade off "
        "against each other and against the base pose (see the standard errors and the "
        "correlations they imply); fits on different time blocks land on different, equally "
        "good combinations, so held-out errors vary by a few tenths of a mm with the split.",
        "- **Model.** The robot is solved unloaded: gravity on the tubes (of the order of a "
        "millimetre of sag at full extension for plausible tube stiffnesses; the data fix no "
        "absolute stiffness), the sensor and its cable, and "
        "clearance between the tubes are not modelled; each curved section has one constant "
        "precurvature.",
        "- **Measurement.** The tangent error stays near 4 deg after calibration while the "
        "position error halves: the sensor's X axis is probably not mounted exactly along the "
        "tube. Tangents are therefore not fitted by default (weighting them in made the "
        "held-out position error worse).",
        "",
        "## Runtimes",
        "",
    ]
    report = out / "calibration_report.json"
    if report.is_file():  # the `ctr calibrate --json` output that wrote the shipped robot
        rep_ = json.loads(report.read_text())
        lines.append(f"- the shipped calibration (`ctr calibrate`, {rep_['fit_rows']} rows, "
                     f"{len(rep_['parameters'])} parameters): {rep_['seconds']:.0f} s, "
                     f"{rep_['iterations']} Levenberg-Marquardt iterations (each: one warm-"
                     "started solve and one sensitivity per row)")
    lines += [f"- {k}: {v:.1f} s" for k, v in timing.items()]
    lines += [
        "",
        "## Files",
        "",
        "- `error_distribution_heldout.png`, `error_distribution_train.png`: cumulative "
        "distributions and histograms of the tip error, every robot above.",
        "- `calibrated_heldout.png`, `calibrated_train.png`: the calibrated robot's error "
        "histogram, error along the rows, measured (black) and predicted (red) tips in two "
        "projections; `calibrated_heldout_3d.png` in 3D.",
        "- `error_along_rows.png`: tip error of every robot along the file.",
        "- `summary.json`: every number above (SI).",
        "- `calibration_report.json`: the `ctr calibrate --json` report that wrote the shipped "
        "robot (parameters, standard errors, iterations).",
        "",
    ]
    (out / "README.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
