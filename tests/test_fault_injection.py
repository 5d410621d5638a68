"""Fault injection (issue 16), as a user's system would do it to the real `ctr` process:

- a batch SIGKILLed mid-way and then resumed writes the rows of an uninterrupted run, and
  loses or duplicates no finished row (also across the snap of its sweep);
- modules planted in the working directory (``shlex.py``, ``json.py``, ``numpy.py``) are
  never imported, neither by the console script nor by the compilations it starts;
- random damage to a valid robot file or batch file gives exit 0, 1 or 2 with a message,
  never a traceback (exit 3), and a batch writes every input row exactly once.

The corrupted, truncated and foreign cache entries are in `test_cache_integrity.py`, the
concurrent second writer and the binding of a batch in `test_batch_integrity.py`."""

from __future__ import annotations

import csv
import io
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from conftest import CTR, ROOT
from robot_text import TWO_TUBE, robot_toml, run_cli, two_tube

CC = shutil.which("gcc") or shutil.which("cc")


def _env(**changes) -> dict:
    """The environment of a `ctr` subprocess: this one's (no CTR_DEBUG), with ``changes``."""
    env = {k: v for k, v in os.environ.items() if k != "CTR_DEBUG"}
    env.update(changes)
    return env


def _rows(path: Path) -> list[dict]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


# --- SIGKILL mid-batch, then --resume --------------------------------------------------------

#: two_tube turning its inner tube a whole turn in 2000 rows: the warm-started sweep follows
#: its branch and snaps near alpha_2 = 3.55 rad (row ~1130); the batch is killed before that.
SWEEP_ROWS = 2000
KILL_AFTER = 500  # rows on file when the batch is killed (at least)


def test_sigkilled_batch_resumes_to_the_uninterrupted_rows(tmp_path):
    src = tmp_path / "sweep.csv"
    src.write_text("alpha_1,alpha_2,beta_1,beta_2\n" + "".join(
        f"0,{float(a)!r},-0.05,-0.1\n" for a in np.linspace(0, 2 * np.pi, SWEEP_ROWS)))
    # the family compiled first (or found in the cache, with the suite's flags, -O1: the
    # sweep about as fast as -O3's, twice -O0's): every run the same arithmetic
    env = _env(CTR_CASADI_COMPILE="always")
    clean, out = tmp_path / "clean.csv", tmp_path / "out.csv"
    solve = [*CTR, "solve", "two_tube", "--batch", str(src)]
    proc = subprocess.run([*solve, "--out", str(clean)], env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    want = _rows(clean)
    tips = np.array([[float(r[c]) for c in "xyz"] for r in want])
    jumps = np.linalg.norm(np.diff(tips, axis=0), axis=1)
    assert jumps.argmax() > KILL_AFTER + 100 and jumps.max() > 0.05  # the snap, after the kill

    batch = subprocess.Popen([*solve, "--out", str(out)], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and batch.poll() is None:
        if out.is_file() and out.read_bytes().count(b"\n") > KILL_AFTER:
            break
        time.sleep(0.02)
    assert batch.poll() is None, "the batch finished before it could be killed"
    batch.send_signal(signal.SIGKILL)
    assert batch.wait(timeout=60) == -signal.SIGKILL
    batch.stderr.close()
    killed = out.read_text()
    finished = killed[:killed.rfind("\n") + 1]  # whole lines (a torn last one is dropped)
    done = finished.count("\n") - 1
    assert KILL_AFTER <= done < SWEEP_ROWS

    proc = subprocess.run([*solve, "--out", str(out), "--resume"], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert f"({done} kept from the previous run)" in proc.stderr
    text = out.read_text()
    assert text.startswith(finished)  # no finished row lost or written again
    got = _rows(out)
    assert [r["alpha_2"] for r in got] == [r["alpha_2"] for r in want]  # each row once
    assert len(got) == SWEEP_ROWS and all(r["converged"] == "True" for r in got)
    assert [r.keys() for r in got] == [r.keys() for r in want]
    d = np.abs(np.array([[float(r[c]) for c in "xyz"] for r in got]) - tips).max(axis=1)
    assert d.max() <= 1e-9, f"row {d.argmax() + 1}: {1e3 * d.max():.3g} mm from the clean run"
    assert [r["stable"] for r in got] == [r["stable"] for r in want]


# --- hostile modules in the working directory ----------------------------------------------

#: Modules someone left in the directory a user runs `ctr` from: imported, each would run
#: its code (here: create a marker file) in the user's process or its compiler.
HOSTILE = ("shlex", "json", "numpy")


def _console_script(tmp_path: Path) -> Path:
    """The `ctr` console script as pip writes it (pyproject's ``ctr =
    "ctr_casadi.cli.main:entry"``), run by this interpreter: a script, so its own directory
    (not the working directory) is first on sys.path."""
    script = tmp_path / "bin" / "ctr"
    script.parent.mkdir()
    script.write_text(f"#!{sys.executable}\n# -*- coding: utf-8 -*-\nimport re\nimport sys\n"
                      "from ctr_casadi.cli.main import entry\nif __name__ == '__main__':\n"
                      "    sys.argv[0] = re.sub(r'(-script\\.pyw|\\.exe)?$', '', sys.argv[0])\n"
                      "    sys.exit(entry())\n")
    script.chmod(0o755)
    return script


@pytest.mark.skipif(CC is None, reason="no C compiler (nothing is compiled)")
@pytest.mark.parametrize("mode", ["always", "auto"])
def test_modules_in_the_working_directory_are_never_imported(mode, tmp_path):
    """``always``: the run compiles and waits (the compiler, then the library's digest and
    move into place by ``python -I``); ``auto``: after the run, the detached background
    compiler (`compiled.compile_in_background`) compiles what ran on the VM."""
    work, markers, cache = tmp_path / "work", tmp_path / "markers", tmp_path / "cache"
    work.mkdir()
    markers.mkdir()
    for name in HOSTILE:
        (work / f"{name}.py").write_text(
            f"open({str(markers / name)!r}, 'w').close()\n"
            "raise ImportError('a planted module: it must never be imported')\n")
    robot = work / "robot.toml"
    robot.write_text(robot_toml(TWO_TUBE[:1]))  # (one tube: a quick compile)
    env = _env(CTR_CASADI_CACHE=str(cache), CTR_CASADI_COMPILE=mode, CTR_CASADI_CFLAGS="-O0",
               PYTHONPATH=ROOT, CTR_CASADI_COMPILE_AFTER="1000")
    proc = subprocess.run([str(_console_script(tmp_path)), "solve", "robot.toml", "--alpha=0",
                           "--beta=0", "--json"], cwd=work, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    if mode == "auto":  # wait for the detached compiler to install what it compiled
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and not any(markers.iterdir()) and not (
                list(cache.glob("ctr_*_analysis_*.so")) and not list(cache.glob("tmp-*"))):
            time.sleep(0.2)
    assert sorted(p.name for p in markers.iterdir()) == []
    libraries = [p.name for p in cache.glob("ctr_*.so")]
    assert len(libraries) == 2, (libraries, proc.stderr)  # the family and its analyses


# --- random damage to robot files and batch files --------------------------------------------

#: CTR_PROPERTY_SCALE=20 multiplies the example counts (a longer, offline search).
HYPOTHESIS = dict(max_examples=25 * int(os.environ.get("CTR_PROPERTY_SCALE", "1")), deadline=None,
                  suppress_health_check=[HealthCheck.function_scoped_fixture,
                                         HealthCheck.too_slow])
#: Values a damaged file may hold where a number belongs (TOML text).
TOML_VALUES = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "1e308", "-1e308", "0", "0.0", "-1", "1e-300",
                     "1e6", "-0.0", "true", '"abc"', '""', "[1.0, 2.0]", "[]", "{}",
                     "99999999999999999999999", "0.2e3", "2.0e-6"]),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.text(st.characters(blacklist_categories=("Cs",)), max_size=12))
#: Values of a damaged batch cell.
CELLS = st.one_of(
    st.sampled_from(["", " ", "abc", "nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e400",
                     "1e-320", " 0.5 ", "0,5", "--1", "0x10", "1_0", "1\n2", "\x00", "True"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\r\n\x00"),
            max_size=8))


@pytest.fixture
def quiet_backend(monkeypatch):
    """The CLI in-process on the VM (no compilation started by a damaged robot's family)."""
    monkeypatch.setenv("CTR_CASADI_COMPILE", "never")


def _assert_clean_exit(code, out: str, err: str, what):
    event(f"exit {code}")
    assert code in (0, 1, 2), (code, what, err)
    assert "Traceback" not in out + err and "internal error" not in err, (what, err)
    if code == 2:
        assert err.startswith("error: ") or "\nerror: " in err, (what, err)


@st.composite
def damaged_robot_files(draw):
    """two_tube's robot file with 1-3 kinds of damage: a value replaced (or scaled as if in
    mm), a line deleted, doubled or inserted, a tube table doubled, the file truncated."""
    lines = robot_toml(TWO_TUBE).splitlines()
    done = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["value", "value", "scale", "delete", "double", "garbage",
                                     "tube", "truncate"]))
        k = draw(st.integers(0, len(lines) - 1)) if lines else 0
        if kind in ("value", "scale") and lines and " = " in lines[k]:
            key, value = lines[k].split(" = ", 1)
            try:
                new = repr(float(value) * 1e3) if kind == "scale" else draw(TOML_VALUES)
            except ValueError:
                new = draw(TOML_VALUES)
            lines[k] = f"{key} = {new}"
        elif kind == "delete" and lines:
            del lines[k]
        elif kind == "double" and lines:
            lines.insert(k, lines[k])
        elif kind == "garbage":
            lines.insert(k, draw(st.text(max_size=20)))
        elif kind == "tube":
            start = lines.index("[[tube]]") if "[[tube]]" in lines else None
            if start is not None:
                lines += lines[start:]
        elif kind == "truncate":
            text = "\n".join(lines)
            lines = text[:draw(st.integers(0, len(text)))].splitlines()
        done.append(kind)
    return "\n".join(lines) + "\n", done


@settings(**HYPOTHESIS)
@given(damaged=damaged_robot_files())
# found by this test: an internal error (OverflowError) computing the second moment of area
@example(damaged=(robot_toml(two_tube(**{"2.outer_diameter": 1.157920892373162e77})),
                  ["value"]))
# found by this test: a curvature in 1/mm (12000 /m) solves, and the stability test's
# Jacobi field overflows (LinAlgError, an internal error): now no answer (exit 1)
@example(damaged=(robot_toml(two_tube(**{"2.curvature": 12000.0})), ["scale"]))
def test_a_damaged_robot_file_gives_an_answer_or_a_message(damaged, quiet_backend, tmp_path,
                                                          capsys):
    import json
    import tomllib
    text, done = damaged
    path = tmp_path / "robot.toml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        tubes = tomllib.loads(text).get("tube")
        n = len(tubes) if isinstance(tubes, list) and tubes else 2
    except (tomllib.TOMLDecodeError, ValueError):
        n = 2
    zeros = ",".join(["0"] * n)
    code, out, err = run_cli(["solve", path, f"--alpha={zeros}", f"--beta={zeros}", "--json"],
                             capsys)
    _assert_clean_exit(code, out, err, (done, text))
    report = json.loads(out) if out else None
    if code == 0:
        assert report["converged"] is True and len(report["tip"]["position"]) == 3
    else:
        assert report is None or (report["converged"] is False and "tip" not in report)


BATCH_HEADER = ["alpha_1", "alpha_2", "beta_1", "beta_2"]


@st.composite
def damaged_batches(draw):
    """A five-row two_tube batch (CSV text) with 1-3 kinds of damage: bad cells, extra or
    missing cells, columns doubled, dropped or added (loads, outputs, unknown ones), empty rows."""
    header = list(BATCH_HEADER)
    rows = [["0", repr(float(a)), "-0.05", "-0.1"] for a in np.linspace(0, 1.5, 5)]
    done = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["cell", "cell", "cell", "extra", "short", "double",
                                     "drop", "column", "empty"]))
        k = draw(st.integers(0, len(rows) - 1)) if rows else 0
        if kind == "cell" and rows and rows[k]:
            rows[k][draw(st.integers(0, len(rows[k]) - 1))] = draw(CELLS)
        elif kind == "extra" and rows:
            rows[k].append(draw(CELLS))
        elif kind == "short" and rows and rows[k]:
            rows[k].pop()
        elif kind == "double" and header:
            j = draw(st.integers(0, len(header) - 1))
            header.append(header[j])
            for row in rows:
                row.append(row[j] if j < len(row) else "")
        elif kind == "drop" and header:
            j = draw(st.integers(0, len(header) - 1))
            del header[j]
            for row in rows:
                if j < len(row):
                    del row[j]
        elif kind == "column":
            header.append(draw(st.sampled_from(["tip_force_x", "tip_moment_z", "x", "converged",
                                                "error", "note", " alpha_1 ", ""])))
            for row in rows:
                row.append(draw(CELLS))
        elif kind == "empty":
            rows.insert(k, [""] * len(header))
        done.append(kind)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue(), done


def _one_line(value: str) -> str:
    """A cell as the batch writes it (one line)."""
    return " ".join(value.splitlines()) if ("\n" in value or "\r" in value) else value


@settings(**HYPOTHESIS)
@given(damaged=damaged_batches(), independent=st.booleans())
def test_a_damaged_batch_writes_every_row_once_or_is_refused(damaged, independent,
                                                            quiet_backend, tmp_path, capsys):
    text, done = damaged
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    src.write_text(text)
    for stale in (out, out.with_name(out.name + ".json")):
        stale.unlink(missing_ok=True)
    code, _, err = run_cli(["solve", "two_tube", "--batch", src, "--out", out]
                           + ["--independent"] * independent, capsys)
    _assert_clean_exit(code, "", err, (done, text))
    if code == 2:  # the file as a whole is refused (a column missing or doubled, ...)
        return
    with src.open(newline="") as fh:
        reader = csv.DictReader(fh)
        inputs = [name.strip() for name in reader.fieldnames or []]
        want = [{k.strip(): v for k, v in row.items() if k is not None} for row in reader]
    got = _rows(out)
    assert len(got) == len(want), (done, text)  # every input row once, in order
    outputs = {"x", "y", "z", "tx", "ty", "tz", "stable", "margin", "converged", "iterations",
               "error"}
    for k, (g, w) in enumerate(zip(got, want), start=1):
        assert g["converged"] in ("True", "False"), (k, g)
        assert (g["converged"] == "False") == bool(g["error"]), (k, g)
        for c in inputs:
            if c not in outputs:
                assert g[c] == _one_line(w.get(c) or ""), (k, c, g, w)
    assert code == (0 if all(g["converged"] == "True" for g in got) else 1)
