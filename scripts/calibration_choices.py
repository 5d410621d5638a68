"""Calibration choices on an inner split of the training rows only: writes
results/validation/choices_fit_end_<FIT_END>.json (read by scripts/validate_measured.py for
its README).

    python scripts/calibration_choices.py [--fit-end 448] [--tags A,B,..] [--data FILE]

The documented split trains on data rows 0-639 and holds out rows 640-913. To choose what to
fit without looking at the held-out rows, every variant here is fitted on training rows
0..FIT_END-1 (every 4th row, for speed) and validated on rows FIT_END-639, solved after the
fitted rows (continuing the physical history); FIT_END 448 (the default) and 320 are the two
inner splits the README reports (results/validation/choices_fit_end_<FIT_END>.json). Each variant adds one physically motivated group to the mechanics
and rotational backlash of the shipped calibration (`ctr_casadi.calibration`): the sensor's
offset along the tip tangent, its full 3D offset, the inner tube's translational play, a
distributed force (weight), the lengths of the curved sections (``lengths``: every tube;
``transitions``: only where the straight/curved transition lies in front of the base, the
tube lengths held), a precurvature that varies along the inner tube's curved section (cut
into pieces: free pieces, or a linear ramp, ``gradient``), the soft-l1 loss, or the tip
tangents weighted in (0.02 m/rad); and a delay of the measurement behind the recorded
commands, instead of the backlash or with it.
Both the tip position and the tip tangent errors are recorded: the tangents (the sensor's
measured X axis) are the check that a fitted quantity is what it is named. Variants already in the file are kept
unless named with --tags (so the file can be filled in several runs).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from ctr_casadi import load_robot
from ctr_casadi.backend.progress import progress
from ctr_casadi.calibration.fit import calibrate
from ctr_casadi.calibration.datasets import load_dataset

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "ha_dupont" / "measured_train.txt"
MECHANICS = "base,curvature,stiffness,poisson,offsets,backlash"
VARIANTS = {  # tag: (label, groups, loss[, tangent weight m/rad])
    "mechanics+backlash": ("mechanics + rotational backlash",
                           MECHANICS, "l2"),
    "mechanics+delay": ("mechanics + measurement delay",
                        MECHANICS.replace(",backlash", ",delay"), "l2"),
    "+delay": ("mechanics + rotational backlash + measurement delay",
               MECHANICS + ",delay", "l2"),
    "+lengths": ("+ curved section lengths", MECHANICS + ",lengths", "l2"),
    "+transitions": ("+ straight/curved transitions (curved lengths, tube lengths held)",
                     MECHANICS + ",transitions", "l2"),
    "mechanics+backlash tangents": ("mechanics + rotational backlash, tangents weighted in",
                                    MECHANICS, "l2", 0.02),
    "+lengths tangents": ("+ curved section lengths, tangents weighted in",
                          MECHANICS + ",lengths", "l2", 0.02),
    "+transitions tangents": ("+ straight/curved transitions, tangents weighted in",
                              MECHANICS + ",transitions", "l2", 0.02),
    "+sensor_axial": ("+ sensor offset along the tangent", MECHANICS + ",sensor_axial", "l2"),
    "+sensor": ("+ sensor offset, 3 components", MECHANICS + ",sensor", "l2"),
    "+play": ("+ translational play", MECHANICS + ",play", "l2"),
    "+gravity": ("+ distributed force", MECHANICS + ",gravity", "l2"),
    "+sensor_axial+gravity": ("+ sensor offset along the tangent + distributed force",
                              MECHANICS + ",sensor_axial,gravity", "l2"),
    "+sensor_axial+play": ("+ sensor offset along the tangent + translational play",
                           MECHANICS + ",sensor_axial,play", "l2"),
    "+sensor_axial soft-l1": ("+ sensor offset along the tangent, soft-l1 loss",
                              MECHANICS + ",sensor_axial", "soft-l1"),
    "+sensor_axial tangents": ("+ sensor offset along the tangent, tangents weighted in",
                               MECHANICS + ",sensor_axial", "l2", 0.02),
}
ROBOT_VARIANTS = {  # tag: (tube index, pieces): that tube's curved section cut into equal
    # pieces, each with its own (fitted) precurvature vector: a precurvature that varies along
    # the curved section (shape setting is not uniform near the transition), piecewise
    "+inner curvature in 2 pieces": (2, 2),
    "+inner curvature gradient": (2, 4),
}
VARIANTS["+inner curvature gradient"] = (
    "+ inner tube's precurvature varying linearly along its curved section (4 pieces)",
    MECHANICS + ",gradient", "l2")
VARIANTS["+inner curvature in 2 pieces"] = (
    "+ inner tube's precurvature in 2 pieces along its curved section", MECHANICS, "l2")
TEST_END, EVERY = 640, 4


def split_curved(robot, tube_index, pieces):
    """``robot`` with the distal (curved) section of tube ``tube_index`` cut into ``pieces``
    equal sections of the same precurvature and stiffness (the same robot, more sections)."""
    tube = robot.tubes[tube_index]
    last = tube.sections[-1]
    cut = tuple(replace(last, length=last.length / pieces) for _ in range(pieces))
    tubes = list(robot.tubes)
    tubes[tube_index] = replace(tube, sections=tube.sections[:-1] + cut)
    return replace(robot, tubes=tuple(tubes))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--tags", help=f"comma-separated subset of: {', '.join(VARIANTS)}")
    ap.add_argument("--fit-end", type=int, default=448,
                    help="fit on training rows 0..FIT_END-1, validate on FIT_END-639")
    ap.add_argument("--out", default=str(REPO / "runs" / "calibration_choices"),
                    help="output folder (default runs/calibration_choices, ignored by git; --out results/validation regenerates the committed results)")
    args = ap.parse_args()
    tags = args.tags.split(",") if args.tags else list(VARIANTS)
    FIT_END = args.fit_end
    out = Path(args.out) / f"choices_fit_end_{FIT_END}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    results = json.loads(out.read_text()) if out.is_file() else {}
    data = load_dataset(args.data, "ha-dupont")
    fit = data.subset(slice(0, FIT_END)).every(EVERY)
    test = data.subset(slice(FIT_END, TEST_END))
    for tag in progress(tags, desc="calibration variants", unit="fit"):
        label, groups, loss, *rest = VARIANTS[tag]
        weight = rest[0] if rest else 0.0
        t0 = time.perf_counter()
        robot = load_robot("ha_dupont")
        if tag in ROBOT_VARIANTS:
            robot = split_curved(robot, *ROBOT_VARIANTS[tag])
        res = calibrate(robot, fit, groups, test=test, loss=loss,
                        tangent_weight=weight, progress=False)
        results[tag] = {
            "label": label, "groups": groups, "loss": loss, "tangent_weight": weight,
            "split": f"fitted on data rows 0-{FIT_END - 1} (every {EVERY}th: {len(fit)} rows), "
                     f"validated on rows {FIT_END}-{TEST_END - 1}",
            "fit_tip_error": res.train.summary()["tip_error"],
            "inner_heldout_tip_error": res.test.summary()["tip_error"],
            "fit_tangent_error_deg": res.train.summary()["tangent_error_deg"],
            "inner_heldout_tangent_error_deg": res.test.summary()["tangent_error_deg"],
            "parameters": {p["name"]: {"value": p["value"], "std_error": p["std_error"],
                                       "unit": p["unit"]} for p in res.parameters},
            "iterations": len(res.history) - 1, "seconds": time.perf_counter() - t0}
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=1) + "\n")
        print(f"{tag}: fitted rows {1e3 * results[tag]['fit_tip_error']['mean']:.3f} mm, "
              f"inner held-out {1e3 * results[tag]['inner_heldout_tip_error']['mean']:.3f} mm "
              f"(mean tip error), tangent "
              f"{results[tag]['inner_heldout_tangent_error_deg']['mean']:.2f} deg", flush=True)


if __name__ == "__main__":
    main()
