"""Validate the model on the measured Ha & Dupont robot: writes results/validation/.

    python scripts/validate_measured.py [--data data/ha_dupont/measured_train.txt]

Three robots on the same contiguous time split (first 70 % of the rows train, last 30 %
held out; the held-out rows are solved after the training rows, continuing the physical
history):

1. ``ha_dupont`` (nominal) in the data's own frame;
2. the nominal robot with only its base registered (6 rigid DOF fitted on the training rows);
3. ``ha_dupont_calibrated`` as shipped (written by ``ctr calibrate``; see its header): its
   mechanics alone, then with the tables of its robot file added one at a time
   (``[actuation]`` rotational backlash, translational play, ``[sensor]`` offset,
   ``[loads]``), the last of these rows being the shipped robot with all of them;
4. alternatives calibrated the same way but not shipped (robot files in results/validation/,
   e.g. ``ha_dupont_calibrated_sensor_axial.toml``), with all their tables.

Figures: cumulative tip-error distributions on the held-out rows, measured against predicted
tips for the calibrated robot, error along the rows. README.md: the table, the literature
figures of the data README, and what limits the error. Public API only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from ctr_casadi import load_robot
from ctr_casadi.description.measurement import Backlash
from ctr_casadi.calibration.fit import calibrate
from ctr_casadi.calibration.validation import error_stats, validate_split
from ctr_casadi.calibration.datasets import load_dataset
from ctr_casadi.description.robot_file import load_measurement_model
from ctr_casadi.io.reports import json_text
from ctr_casadi.io.validation_figures import (plot_error_distributions, plot_tips_3d,
                                         plot_validation)

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "ha_dupont" / "measured_train.txt"


def evaluate(robot, train, test, **extra):
    t0 = time.perf_counter()
    return *validate_split(robot, train, test, **extra), time.perf_counter() - t0


def revisits(data, tol=0.02, min_gap=20, delay=0.0):
    """Pairs of rows at (nearly) the same actuation but far apart in time: the measured tip
    difference is what no history-free model can reproduce. With ``delay``, the actuation
    is that of ``delay`` before each row (what its measured tip belongs to)."""
    from scipy.spatial import cKDTree
    act = Backlash((0.0,) * data.n, delay=delay)
    alpha, beta = act.effective_alpha(data)[0], act.effective_beta(data)[0]
    q = np.c_[np.cos(alpha[:, 1:]), np.sin(alpha[:, 1:]), beta[:, 2:] / 0.05]
    pairs = [(i, j) for i, j in cKDTree(q).query_pairs(tol) if abs(i - j) > min_gap]
    diff = np.array([np.linalg.norm(data.tip[i] - data.tip[j]) for i, j in pairs])
    return pairs, diff


def mm(stats):
    return " | ".join(f"{1e3 * stats[k]:.2f}" for k in ("mean", "median", "rms", "max"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--out", default=str(REPO / "runs" / "validate_measured"),
                    help="output folder (default runs/validate_measured, ignored by git; --out results/validation regenerates the committed results)")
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
    meas = load_measurement_model("ha_dupont_calibrated")
    steps = []  # the robot file's tables, added one at a time
    bl = meas.backlash
    if bl is not None and any(bl.alpha):
        steps.append(("rotational backlash", {"backlash": Backlash(bl.alpha)}))
    if bl is not None and any(bl.beta):
        steps.append(("translational play", {"backlash": Backlash(bl.alpha, bl.beta)}))
    if bl is not None and bl.delay:
        steps.append(("measurement delay", {"backlash": bl}))
    if meas.sensor is not None:
        steps.append(("sensor offset", {"sensor": meas.sensor}))
    if meas.loads is not None:
        steps.append(("distributed force", {"loads": meas.loads}))
    rows["calibrated, mechanics only"] = evaluate(calibrated, train, test)
    extra, label = {}, "calibrated"
    for k, (what, add) in enumerate(steps):
        extra = {**extra, **add}
        label += f" + {what}"
        rows[label + (" (shipped)" if k == len(steps) - 1 else "")] = \
            evaluate(calibrated, train, test, **extra)
    backlash = meas.backlash
    shipped = list(rows)[-1]
    for path in sorted(out.glob("ha_dupont_calibrated_*.toml")):
        alt, alt_meas = load_robot(path), load_measurement_model(path)
        alt_bl = alt_meas.backlash
        what = [w for w, v in (("rotational backlash", alt_bl and any(alt_bl.alpha)),
                               ("measurement delay", alt_bl and alt_bl.delay),
                               ("sensor offset", alt_meas.sensor),
                               ("distributed force", alt_meas.loads)) if v]
        rows[f"not shipped: calibrated + {' + '.join(what)} (`{path.name}`)"] = evaluate(
            alt, train, test, backlash=alt_meas.backlash, sensor=alt_meas.sensor,
            loads=alt_meas.loads)
    for name, (_, _, seconds) in rows.items():
        if seconds is not None:
            timing[f"validation of all {len(data)} rows: {name}"] = seconds

    final = shipped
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
    delay = 0.0 if backlash is None else backlash.delay
    delayed = revisits(data, delay=delay)[1] if delay else None
    # the data file as a repository path, so that a regeneration elsewhere writes the same text
    shown = os.path.relpath(Path(args.data).resolve(), REPO)
    summary = {name: {"train": {**tr.summary(), "data": shown},
                      "heldout": {**te.summary(), "data": shown}}
               for name, (tr, te, _) in rows.items()}
    summary["revisits"] = {"pairs": len(pairs), "tip_difference_m": error_stats(diff)}
    if delay:
        summary["revisits_delayed"] = {"delay_s": delay, "pairs": len(delayed),
                                       "tip_difference_m": error_stats(delayed)}
    summary["timing_s"] = timing
    (out / "summary.json").write_text(json_text(summary) + "\n")
    _readme(out, data, train, test, rows, registered, calibrated, backlash, diff, pairs,
            delayed, timing, shipped)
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


def _choices(out) -> list[str]:
    """The README section on the inner-split choices (scripts/calibration_choices.py)."""
    files = sorted(out.glob("choices_fit_end_*.json"), key=lambda p: -int(p.stem.split("_")[-1]))
    lines = ["## Choices, on inner splits of the training rows", ""]
    if not files:
        return lines + ["(run `python scripts/calibration_choices.py` to fill this in)"]
    splits = [json.loads(p.read_text()) for p in files]
    lines += ["`python scripts/calibration_choices.py --fit-end K` (`" + "`, `".join(
        p.name for p in files) + "`): fitted on training rows 0..K-1 (every 4th row), "
        "validated on rows K-639, after the fitted rows; nothing here looks at the held-out "
        "rows 640-913. Mean tip position error (mm) and mean tip tangent error (deg) on the "
        "inner validation rows, and the fitted values that are not mechanics, with the inner "
        "tube's beta offset they trade with (+- standard error; first split).", ""]
    heads = ["K = " + p.stem.split("_")[-1] for p in files]
    lines += ["| variant | " + " | ".join(f"{h}: position | {h}: tangent" for h in heads)
              + " | fitted (first split) |", "|---|" + "---|---|" * len(splits) + "---|"]
    for tag, c in splits[0].items():
        par = c["parameters"]
        shown = []
        for name, p in par.items():
            if name.startswith(("sensor.", "distributed_force.")) or name in (
                    "inner.beta_offset", "delay") or name.split(".")[-1] in (
                    "play", "curved_length", "curvature_gradient", "backlash"):
                f, unit = {"N/m": (1.0, "N/m"), "1": (1.0, ""), "s": (1e3, "ms"),
                           "rad": (180 / math.pi, "deg")}.get(p["unit"], (1e3, "mm"))
                shown.append(f"{name} {f * p['value']:.2f} +- {f * p['std_error']:.2f} {unit}")
        errs = []
        for s_ in splits:
            if tag in s_:
                errs += [f"{1e3 * s_[tag]['inner_heldout_tip_error']['mean']:.2f}",
                         f"{s_[tag]['inner_heldout_tangent_error_deg']['mean']:.1f}"]
            else:
                errs += ["-", "-"]
        lines.append(f"| {c['label']} | " + " | ".join(errs) + f" | {'; '.join(shown)} |")
    first = splits[0]
    nominal_curved = load_robot("ha_dupont").tubes[-1].sections[-1].length

    def tan(tag):
        return first[tag]["inner_heldout_tangent_error_deg"]["mean"] if tag in first else math.nan

    def val(tag, name, key="value"):
        p = first.get(tag, {}).get("parameters", {}).get(name)
        return math.nan if p is None else 1e3 * p[key]

    def sd(tag, name):
        return val(tag, name, "std_error")

    def delta(tag, ref, which="inner_heldout_tip_error"):
        """The change of the mean error from ``ref`` to ``tag`` on each split: mm, or deg
        for the tangent errors (a ``which`` ending in ``_deg``)."""
        scale, digits, unit = (1, 1, "deg") if which.endswith("_deg") else (1e3, 2, "mm")
        return ", ".join(f"{scale * (s_[tag][which]['mean'] - s_[ref][which]['mean']):+.{digits}f}"
                         for s_ in splits if tag in s_ and ref in s_) + f" {unit}"

    tangent = "inner_heldout_tangent_error_deg"

    def deg(tag, name):
        p = first.get(tag, {}).get("parameters", {}).get(name)
        return math.nan if p is None else math.degrees(p["value"])

    lines += [
        "", "The delay of the measured tips behind the recorded commands (`delay`), fitted "
        f"instead of the rotational backlash, comes out {val('mechanics+delay', 'delay'):.0f} "
        f"+- {sd('mechanics+delay', 'delay'):.0f} ms on the first split (the rows are 100 ms "
        "apart) and changes the validation error against the mechanics with the backlash by "
        f"{delta('mechanics+delay', 'mechanics+backlash')} on the two splits, the tangents "
        f"{tan('mechanics+delay'):.1f} deg against {tan('mechanics+backlash'):.1f} (first "
        "split). Fitted together with the backlash, the delay is "
        f"{val('+delay', 'delay'):.0f} ms and the play half-widths shrink to "
        f"{deg('+delay', 'middle.backlash'):.1f} and {deg('+delay', 'inner.backlash'):.1f} deg "
        f"(from {deg('mechanics+backlash', 'middle.backlash'):.1f} and "
        f"{deg('mechanics+backlash', 'inner.backlash'):.1f}): the fitted backlash was mostly "
        "standing in for the delay, and the two together change the validation error "
        f"against the delay alone by {delta('+delay', 'mechanics+delay')}: not a gain for two "
        "more parameters. The variants below add one group each to the mechanics and the "
        "backlash (they were tried before the delay was found).",
        "", "Earlier checks on the first split (mechanics + rotational backlash): fitting "
        "everything jointly 2.48 mm; mechanics first, then the backlash alone 2.91 mm; the "
        "soft-l1 loss 2.39 mm; tangents weighted in (0.02 m/rad) 2.58 mm.",
        "",
        "Read with the tangents, the sensor offset along the tube is not what its name says. "
        f"Fitted on positions alone it comes out {-val('+sensor_axial', 'sensor.offset.z'):.1f} "
        "mm *behind* the tip, with the inner tube moved "
        f"{val('+sensor_axial', 'inner.beta_offset'):.1f} mm out (against "
        f"{val('mechanics+backlash', 'inner.beta_offset'):.1f} mm without it) and curved more: "
        "the measured point then lands closer, but the tip tangent is off the measured "
        f"sensor axis by {tan('+sensor_axial'):.1f} deg on the validation rows (against "
        f"{tan('mechanics+backlash'):.1f} deg without it). Fitted with the tangents weighted "
        f"in, the same offset is {val('+sensor_axial tangents', 'sensor.offset.z'):.2f} +- "
        f"{sd('+sensor_axial tangents', 'sensor.offset.z'):.2f} mm, zero within its standard "
        "error, and the position gain is gone (validation error against the shipped model: "
        f"{delta('+sensor_axial tangents', 'mechanics+backlash')} on the two splits). It trades "
        "geometry for position; it is not kept (the robot file fitted that way is kept as "
        "`ha_dupont_calibrated_sensor_axial.toml`, its held-out figures are in the table "
        "above). The 3D offset fits an unphysical lateral offset of several mm and "
        "generalises worse; the translational play fits to "
        f"{val('+play', 'inner.play'):.2f} +- {sd('+play', 'inner.play'):.2f} mm and changes the "
        f"validation error by {delta('+play', 'mechanics+backlash')}; the distributed force "
        "changes the error on the fitted rows by "
        f"{delta('+gravity', 'mechanics+backlash', 'fit_tip_error')} and on the validation "
        f"rows by {delta('+gravity', 'mechanics+backlash')} (added to the sensor offset: "
        f"{delta('+sensor_axial+gravity', '+sensor_axial')}): not a gain.",
        "",
        "The lengths of the curved sections (`lengths`; `transitions`: only where the "
        "straight/curved transition lies in front of the base, here the inner tube's, the "
        "tube's length held) lower the position error on both splits ("
        f"{delta('+transitions', 'mechanics+backlash')} for the transition), the inner "
        f"tube's curved section fitted {val('+transitions', 'inner.curved_length'):.1f} +- "
        f"{sd('+transitions', 'inner.curved_length'):.1f} mm long (nominal "
        f"{1e3 * nominal_curved:.1f} mm) and its beta offset down to "
        f"{val('+transitions', 'inner.beta_offset'):.1f} mm; but the tangents get worse on the "
        f"first split ({tan('+transitions'):.1f} against {tan('mechanics+backlash'):.1f} deg), "
        "and with the tangents weighted in the section comes out "
        f"{val('+transitions tangents', 'inner.curved_length'):.1f} mm with the position gain "
        f"gone ({delta('+transitions tangents', 'mechanics+backlash tangents')} against the "
        "shipped mechanics weighted the same way). Like the sensor offset, it trades geometry "
        "for position and is not shipped (its full calibration is kept as "
        "`ha_dupont_calibrated_transitions.toml`, its held-out figures in the table above). "
        "A precurvature that varies along the inner tube's curved section changes the "
        "tangent error against the mechanics with the backlash by "
        f"{delta('+inner curvature in 2 pieces', 'mechanics+backlash', tangent)} (2 free "
        "pieces) and "
        f"{delta('+inner curvature gradient', 'mechanics+backlash', tangent)} (a linear ramp "
        "over 4) on the two splits, the "
        f"position error by {delta('+inner curvature in 2 pieces', 'mechanics+backlash')} and "
        f"{delta('+inner curvature gradient', 'mechanics+backlash')}: not shipped.",
        "",
        "Shipped: the joint least-squares fit of the mechanics, the delay and the "
        "transmission stiffening, within the physical bounds; the unbounded fit of the "
        "mechanics and the delay is kept as `ha_dupont_calibrated_unconstrained.toml`, the "
        "earlier robot (mechanics and rotational backlash) as "
        "`ha_dupont_calibrated_backlash.toml`."]
    return lines


def _readme(out, data, train, test, rows, registered, calibrated, backlash, diff, pairs,
            delayed, timing, shipped):
    header = [line[2:] for line in
              (REPO / "ctr_casadi" / "robots" / "ha_dupont_calibrated.toml").read_text()
              .splitlines() if line.startswith("# ")]
    reg = {p["name"]: p for p in registered.parameters}
    rv = np.array([reg[f"base.rotation.{c}"]["value"] for c in "xyz"])
    tv = np.array([reg[f"base.position.{c}"]["value"] for c in "xyz"])
    length = 1e3 * np.mean([np.linalg.norm(t) for t in data.tip])
    te_mean = 1e3 * rows[shipped][1].summary()["tip_error"]["mean"]
    lines = [
        "# Validation on the measured Ha & Dupont robot",
        "",
        "Written by `python scripts/validate_measured.py` (public API only). Data: "
        f"`{Path(data.source).name}`, {len(data)} configurations in time order "
        "(`data/ha_dupont/README.md`).",
        "",
        "**Split**: contiguous in time, as the data's own held-out part is (the file's last "
        f"rows): data rows {train.rows[0]}-{train.rows[-1]} train ({len(train)}), rows "
        f"{test.rows[0]}-{test.rows[-1]} held out ({len(test)}). An every-k-th split would "
        "put each held-out row between two training rows 0.1 s apart (an interpolation "
        "test); the contiguous block is a later sweep of the workspace, like the unseen rows. "
        "The held-out rows are solved after the training rows, continuing the physical "
        "history (warm starts, and the actuation history the play and the delay read).",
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
    unconstrained = next((k for k in rows if "unconstrained" in k), None)
    if unconstrained is not None:
        te_free = 1e3 * rows[unconstrained][1].summary()["tip_error"]["mean"]
        lines += [
            "", "**Physical parameters.** The shipped robot is fitted within the physical range "
            "of every parameter (`parametrisation.BOUNDS`: the Poisson ratio in [0, 0.5], stiffness "
            "ratios within a factor 4 of nominal, ...). The Poisson ratio ends at its lower "
            "bound 0 (torsion as stiff as bending, no stiffer), and the `transmission` group "
            "carries what the earlier unbounded fit put into a Poisson ratio of -0.159: the "
            "tubes behind the base twist less than free tubes of that length (carriage, "
            "collets). The unbounded fit is kept as "
            "`ha_dupont_calibrated_unconstrained.toml`: held-out mean "
            f"{te_free:.3f} mm against the shipped {te_mean:.3f} mm; the bounds cost "
            f"{te_mean - te_free:+.3f} mm."]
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
        f"average: {0.015 * length:.1f}-{0.03 * length:.1f} mm). The shipped robot's "
        f"held-out mean is {100 * te_mean / length:.2f} % of it.",
        "",
        "## How the calibrated robot was made",
        "",
        "```",
        *header,
        "```",
        "",
        "The fit (`scipy.optimize.least_squares`, trust-region reflective, inside the "
        "parameters' physical bounds) is on the measured points of the training rows; the "
        "Jacobian comes from the IFT/AD sensitivities of every forward solution (tip "
        "position, tip frame and the inner tube's tip twist, `fit.point_sensitivity`) "
        "chained onto the fitted parameters (the map from fitted parameters to the robot's "
        "parameter vector is a CasADi expression, differentiated by AD; the delay's "
        "derivative is minus the slope of the interpolated actuation, the backlash's is "
        "carried through the play recursion): no finite differences. Standard "
        "errors are from sigma^2 (J^T J)^-1 and assume independent residuals; the residuals "
        "here are model error, correlated along the trajectory, so they are lower bounds.",
        "",
        "The delay is the robot file's `[actuation]` table (`delay`, s: the tip measured at "
        "time t is the model's at the commands of time t - delay, interpolated linearly "
        "between the rows; `ctr validate` applies it, `--no-actuation` switches it off). "
        "`ctr calibrate` can also fit a rotational backlash (`--fit ...,backlash`: the play "
        "operator on each tube's rotation, the same table), a sensor offset (`sensor` or "
        "`sensor_axial`: the tracker measures `p(L) + R(L) Rz(theta_3(L)) d`, `d` in the "
        "inner tube's frame at its tip; the `[sensor]` table), the inner tube's "
        "translational play (`play`; `[actuation] translational_play`) and a distributed "
        "force (`gravity`; `[loads]`). "
        "None of them is in the shipped robot; the next section says why.",
        "",
        *_choices(out),
        "",
        "## What limits the error",
        "",
        f"- **Hysteresis and delay.** The file revisits configurations: {len(pairs)} pairs of "
        "rows more than 2 s apart lie within 0.02 (rad, and 1 mm of inner-tube travel) of "
        f"each other in the recorded actuation, and their measured tips differ by "
        f"{1e3 * np.mean(diff):.1f} mm on average (median {1e3 * np.median(diff):.1f}, max "
        f"{1e3 * np.max(diff):.1f} mm), mostly where a sweep passes the same path in the "
        "other direction."
        + (f" Paired at the actuation {1e3 * backlash.delay:.0f} ms before each row (the "
           f"fitted delay), {len(delayed)} pairs differ by {1e3 * np.mean(delayed):.1f} mm on "
           f"average (median {1e3 * np.median(delayed):.1f}, max "
           f"{1e3 * np.max(delayed):.1f} mm), with no model involved: most of that "
           "'hysteresis' is the delay of the measured tips behind the recorded commands "
           "(a sweep in the other direction sees the lag with the opposite sign), which the "
           "shipped robot's `[actuation] delay` models. The rest (friction between the tubes,"
           " which depends on the shape) is not modelled, and a history-free model cannot be "
           "closer than about half of it to both rows of a pair."
           if delayed is not None else
           " A history-free model cannot be closer than about half that to both rows.")
        + (" The shipped rotational play: "
           + ", ".join(f"{math.degrees(v):.1f}" for v in backlash.alpha)
           + " deg half-width per tube." if backlash is not None and any(backlash.alpha) else "")
        + " A translational play of the inner tube is not supported by the data (it fits to "
          "0, see the choices above).",
        "- **Identifiability.** Curvatures, stiffness ratios and Poisson's ratio trade off "
        "against each other and against the base pose (see the standard errors and the "
        "correlations they imply); fits on different time blocks land on different, equally "
        "good combinations, so held-out errors vary by a few tenths of a mm with the split.",
        "- **Model.** The robot is solved unloaded: gravity on the tubes (of the order of a "
        "millimetre of sag at full extension for plausible tube stiffnesses; the data fix no "
        "absolute stiffness) was tried as a fitted distributed force and improved the fitted "
        "rows but not the inner held-out ones (see the choices above); the sensor's cable and "
        "clearance between the tubes are not modelled; each curved section has one constant "
        "precurvature. A sensor offset from the tube tip was tried (see the choices above) and "
        "is not supported by the measured orientations.",
        "- **Measurement.** The tangent error stays near 4 deg after calibration while the "
        "position error halves: the sensor's X axis is probably not mounted exactly along the "
        "tube. Tangents are therefore not fitted by default (weighting them in made the "
        "held-out position error worse), but they are the check on any fitted quantity that "
        "moves the tip along the tube (the sensor offset above).",
        "",
        "## Runtimes",
        "",
    ]
    report = out / "calibration_report.json"
    if report.is_file():  # the `ctr calibrate --json` output that wrote the shipped robot
        rep_ = json.loads(report.read_text())
        lines.append(f"- the shipped calibration (`ctr calibrate`, {rep_['fit_rows']} rows, "
                     f"{len(rep_['parameters'])} parameters): {rep_['seconds']:.0f} s, "
                     f"{rep_['iterations']} iterations (each: one warm-"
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
        "- `choices_fit_end_448.json`, `choices_fit_end_320.json`: the inner-split choices "
        "(`scripts/calibration_choices.py`).",
        "- `ha_dupont_calibrated_sensor_axial.toml`: the not-shipped calibration with the "
        "sensor offset along the tangent (`[sensor]` table), for comparison.",
        "- `ha_dupont_calibrated_transitions.toml`: the not-shipped calibration with the inner "
        "tube's straight/curved transition fitted (`--fit ...,transitions`), for comparison.",
        "- `ha_dupont_calibrated_backlash.toml`: the earlier shipped calibration (mechanics and "
        "rotational backlash, `--fit base,curvature,stiffness,poisson,offsets,backlash`), for "
        "comparison.",
        "- `ha_dupont_calibrated_unconstrained.toml`: the calibration shipped before the "
        "physical bounds (`--fit base,curvature,stiffness,poisson,offsets,delay`, Poisson "
        "ratio -0.159), for comparison.",
        "",
    ]
    (out / "README.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
