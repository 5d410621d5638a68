"""Helpers shared by the input-error and property tests: robot files as text, the CLI in-process."""

from __future__ import annotations

import copy
import json
import math

from ctr_casadi.cli.main import main

#: The shipped two_tube robot as plain data (outermost first).
TWO_TUBE = [
    dict(name="outer", length=0.20, curved_length=0.10, curvature=8.0, outer_diameter=2.0e-3,
         inner_diameter=1.6e-3, youngs_modulus=50e9, poisson_ratio=0.3),
    dict(name="inner", length=0.30, curved_length=0.12, curvature=12.0, outer_diameter=1.4e-3,
         inner_diameter=1.0e-3, youngs_modulus=50e9, poisson_ratio=0.3),
]


class Raw(str):
    """A TOML value written verbatim (e.g. a malformed one)."""


def toml_value(v) -> str:
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return repr(v)  # 'inf', '-inf' and every finite repr are TOML floats
    if isinstance(v, int):
        return str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def robot_toml(tubes, top: dict | None = None) -> str:
    """A robot file: ``top`` keys, then one [[tube]] table per dict (a 'section' key holds a
    list of section dicts, written as [[tube.section]] tables)."""
    lines = [f"{k} = {toml_value(v)}" for k, v in (top or {}).items()]
    for tube in tubes:
        lines += ["", "[[tube]]"]
        sections = tube.get("section")
        lines += [f"{k} = {toml_value(v)}" for k, v in tube.items() if k != "section"]
        for sec in sections or ():
            lines += ["[[tube.section]]"] + [f"{k} = {toml_value(v)}" for k, v in sec.items()]
    return "\n".join(lines) + "\n"


def two_tube(**changes) -> list[dict]:
    """TWO_TUBE with changes {'2.length': value} (tube index 1-based; value None deletes)."""
    tubes = copy.deepcopy(TWO_TUBE)
    for key, value in changes.items():
        i, field = key.split(".", 1)
        if value is None:
            del tubes[int(i) - 1][field]
        else:
            tubes[int(i) - 1][field] = value
    return tubes


def run_cli(argv, capsys) -> tuple[int, str, str]:
    """``ctr ARGV`` in-process: (exit code, stdout, stderr). argparse exits via SystemExit."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def counting_solve(fail_at=None):
    """A spy on a batch's per-row solve (`ctr_casadi.cli.solve.solve_tip`, which it still
    calls): the list of calls, and KeyboardInterrupt at call number ``fail_at``."""
    import ctr_casadi.cli.solve
    real = ctr_casadi.cli.solve.solve_tip
    calls = []

    def spy(*args, **kwargs):
        calls.append(args)
        if fail_at is not None and len(calls) == fail_at:
            raise KeyboardInterrupt
        return real(*args, **kwargs)
    return spy, calls
