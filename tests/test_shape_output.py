"""`ctr solve --shape FILE.csv` and `--json --with-shape`: the shape sample by sample,
checked against the boundary conditions and the kinematics it must satisfy."""

import csv
import json

import numpy as np

from ctr_casadi.cli.main import main


def test_shape_csv_satisfies_the_tip_conditions_and_the_kinematics(tmp_path, capsys):
    out = tmp_path / "shape.csv"
    args = ["solve", "three_tube", "--alpha=0.2,1,2", "--beta=-0.04,-0.1,-0.13",
            "--tip-force=0.1,-0.05,0.02", "--tip-moment=0.002,0,0.001", "--json",
            "--with-shape", "--shape", str(out)]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)
    rows = list(csv.DictReader(out.open()))
    col = {k: np.array([float(r[k]) if r[k] else np.nan for r in rows]) for k in rows[0]}
    assert list(col) == list(report["shape"])  # the same columns in the JSON
    np.testing.assert_allclose(col["s"], report["shape"]["s"], rtol=1e-11)
    p = np.column_stack([col[f"p_{c}"] for c in "xyz"])
    t = np.column_stack([col[f"t_{c}"] for c in "xyz"])
    np.testing.assert_allclose(p[-1], report["tip"]["position"], atol=1e-12)
    np.testing.assert_allclose(t[-1], report["tip"]["tangent"], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1, atol=1e-9)
    # p' = t: the chord between samples is the mean tangent, to O((kappa ds)^2) ~ 1e-3
    ds = np.diff(col["s"])
    keep = ds > 1e-9
    chord = np.diff(p, axis=0)[keep] / ds[keep, None]
    mid = (t[1:] + t[:-1])[keep] / 2
    assert np.abs(chord - mid).max() < 2e-3
    # n(L) = F and m(L) = M (eq. 20; base-frame loads)
    np.testing.assert_allclose([col[f"n_{c}"][-1] for c in "xyz"], [0.1, -0.05, 0.02], atol=1e-9)
    np.testing.assert_allclose([col[f"m_{c}"][-1] for c in "xyz"], [0.002, 0, 0.001], atol=1e-9)
    # each tube's twist ends where the JSON says, and is empty once the tube has ended
    for tube in report["tubes"]:
        theta = col[f"theta_{tube['name']}"]
        inside = col["s"] <= tube["distal_end"] + 1e-12
        assert np.isnan(theta[~inside]).all()
        assert abs(theta[inside][-1] - tube["twist_tip"]) < 1e-9
