"""A design sweep's files (`ctr sweep`): ``sweep.csv``, a row appended as each grid point
finishes (flushed and fsync'ed: a crash loses no finished point; ``resume=True`` keeps
them), rewritten in grid order at the end, and the heat maps ``sweep.png``. Like a batch
output, ``sweep.csv`` has a record of the robot and options that wrote it, which a resume
checks, and a lock (`batch_record`). What a point computes, and where the points run:
`tasks.sweep`."""

from __future__ import annotations

import csv
import io
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..backend.progress import progress as show_progress
from ..description.checks import input_text
from ..description.errors import InputError
from ..description.loads import Loads
from ..description.robot import Robot
from ..tasks.sweep import Grid, evaluate_grid, grid_runner, sweep_grid
from .batch_files import table_line, write_table
from .batch_record import (batch_binding, check_binding, exclusive, read_record, remove_record,
                           write_record)
from .paths import check_output_dir
from .robot_figures import plot_sweep


@dataclass(frozen=True)
class SweepResult:
    rows: list
    """One dict per grid point, in grid order (those kept from an earlier run as read)."""
    csv_path: Path
    figure: Path | None
    seconds: float
    skipped: int
    """How many points were kept from an earlier run (``resume``)."""

    @property
    def failed(self) -> int:
        return sum(1 for r in self.rows if str(r.get("ok")) != "True")


def sweep(robot: Robot, axes, out_dir, *, beta=None, loads: Loads | None = None,
          workers: int = 2, scheduler=None, resume: bool = False, samples_alpha: int = 12,
          samples_beta: int = 4, seed: int = 0, snap_steps: int = 36, max_turns: float = 3.0,
          model: str = "multi", figures: bool = True, progress: bool | None = None) -> SweepResult:
    """Evaluate the grid ``axes`` (`tasks.sweep.sweep_grid`, which takes the options but
    ``out_dir``, ``workers``, ``scheduler``, ``resume``, ``figures`` and ``progress``) and
    write ``out_dir/sweep.csv`` and ``out_dir/sweep.png``."""
    t0 = time.perf_counter()
    grid = sweep_grid(robot, axes, beta=beta, loads=loads, samples_alpha=samples_alpha,
                      samples_beta=samples_beta, seed=seed, snap_steps=snap_steps,
                      max_turns=max_turns, model=model)
    with grid_runner(workers=workers, scheduler=scheduler) as run:  # (checked before --out)
        out = check_output_dir(out_dir, "out_dir")
        path = out / "sweep.csv"
        options = asdict(grid.options)
        binding = batch_binding("sweep", robot, grid.options.loads,
                                **{k: v for k, v in options.items() if k != "loads"})
        with exclusive(path):
            done = {}
            if resume and path.is_file():  # (the rows of another robot or options are refused)
                check_binding(read_record(path), binding, path)
                done = _finished(path, grid)
            else:
                remove_record(path)  # (a crash before the new record: nothing claims old rows)
            rows = evaluate_grid(robot, grid, run=run, skip=done)
            write_table(path, [done[k] for k in sorted(done)], fields=grid.columns)
            write_record(path, binding)
            found = dict(done)
            with path.open("a", newline="") as fh, \
                    show_progress(total=len(grid.points), initial=len(done), desc="sweep",
                                  unit="point", show=progress) as bar:
                for row in rows:
                    fh.write(table_line(grid.columns, row))
                    fh.flush()
                    os.fsync(fh.fileno())
                    found[row["index"]] = row
                    bar.update(1)
            ordered = [found[k] for k in sorted(found)]
            write_table(path, ordered, fields=grid.columns)
    figure = plot_sweep(ordered, grid.axes, out / "sweep.png") if figures else None
    if figures and figure is None:  # (no finished point: no figure, not an earlier run's)
        (out / "sweep.png").unlink(missing_ok=True)
    return SweepResult(ordered, path, figure, time.perf_counter() - t0, len(done))


def _finished(path: Path, grid: Grid) -> dict[int, dict]:
    """The rows of an earlier run of the same sweep, by index (a last row torn by a crash
    left out: it is evaluated again)."""
    reader = csv.DictReader(io.StringIO(input_text(path, "resume"), newline=""))
    try:
        same = reader.fieldnames == grid.columns
        rows = list(reader)
    except csv.Error:
        same = False
    if not same:
        raise InputError("resume", f"'{path}' was not written by this sweep (its columns "
                                   "differ); remove it or give another --out")
    if rows and None in rows[-1].values():
        rows.pop()
    done = {}
    for r in rows:
        try:
            k = int(r["index"])
            same = k < len(grid.points) and all(
                np.isclose(float(r[v.name]), grid.points[k][j], rtol=1e-9, atol=1e-12)
                for j, v in enumerate(grid.variables))
        except (TypeError, ValueError, KeyError):
            same = False
        if not same:
            raise InputError("resume", f"'{path}' row {r.get('index')} does not match this "
                                       "grid: it was written for another sweep")
        done[k] = r
    return done


__all__ = ["SweepResult", "sweep"]
