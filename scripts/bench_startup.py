"""Start-up benchmark: what a short `ctr` process costs, against the interpreter itself.

Measured in one run, each as the best of ``--repeats`` whole processes with a warm disk cache
(every family this work needs compiled beforehand, in a private cache directory):

- ``python -c "import numpy"``: the floor of any numpy program;
- a one-shot ``ctr solve three_tube ...`` under a tip force, which prints the tip pose and
  the stability report (the Jacobi test);
- the same with ``--json --jacobian`` (kinematic Jacobian and tip compliance);
- a 200-row ``ctr solve --batch`` along a path, with and without ``--jacobian``.

Writes results/bench/startup.md, startup.json and startup.png. About a minute (plus the
compilations of a cold cache).
"""

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ctr_casadi.io.benchmark import (CTR, run_process, wait_for_background_compiles,  # noqa: E402
                                     write_results)

ROOT = Path(__file__).resolve().parents[1]
SOLVE = ["solve", "three_tube", "--alpha=0,1,2", "--beta=-0.05,-0.1,-0.15",
         "--tip-force=0.1,0,0"]


def path_rows(count: int) -> str:
    """A smooth insertion-and-rotation path of ``three_tube`` as batch CSV text."""
    t = np.linspace(0.0, 1.0, count)
    lines = ["alpha_1,alpha_2,alpha_3,beta_1,beta_2,beta_3"]
    for v in t:
        lines.append(f"{0.2 * v:.9f},{1.0 + 2 * v:.9f},{2.0 - v:.9f},{-0.06 + 0.02 * v:.9f},"
                     f"{-0.11 + 0.03 * v:.9f},{-0.16 + 0.04 * v:.9f}")
    return "\n".join(lines) + "\n"


def timed(label, argv, env, workdir, repeats, results):
    best, rc, err = np.inf, None, ""
    for _ in range(repeats):
        wall, rc, err, _ = run_process(argv, env, workdir)
        best = min(best, wall)
    results[label] = {"seconds": best, "exit": rc, "stderr": err.strip().splitlines()[-2:]}
    print(f"  {label}: {best * 1e3:.0f} ms (exit {rc})", flush=True)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7, help="processes per measurement")
    ap.add_argument("--rows", type=int, default=200, help="rows of the batch")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_startup",
                    help="output folder (default runs/bench_startup, ignored by git; --out results/bench regenerates the committed results)")
    args = ap.parse_args(argv)
    workdir = Path(tempfile.mkdtemp(prefix="ctr_bench_startup_"))
    cache = workdir / "cache"
    env = {**os.environ, "CTR_CASADI_CACHE": str(cache), "CTR_CASADI_COMPILE": "always"}
    ctr = [sys.executable, *CTR]
    batch = workdir / "path.csv"
    batch.write_text(path_rows(args.rows))
    batch_argv = ctr + ["solve", "three_tube", "--batch", str(batch), "--out",
                        str(workdir / "out.csv"), "--tip-force=0.1,0,0"]
    runs = {"solve": ctr + SOLVE, "solve_jacobian": ctr + SOLVE + ["--json", "--jacobian"],
            "batch": batch_argv, "batch_jacobian": batch_argv + ["--jacobian"]}
    print("warming the cache (compiling what the runs need once)", flush=True)
    for cmd in runs.values():
        run_process(cmd, env, workdir)
    wait_for_background_compiles(cache)
    env["CTR_CASADI_COMPILE"] = "auto"
    results = {}
    print("measuring (best of %d processes each):" % args.repeats, flush=True)
    floor = timed("python -c 'import numpy'", [sys.executable, "-c", "import numpy"], env,
                  workdir, args.repeats, results)
    for label, cmd in runs.items():
        timed(label, cmd, env, workdir, args.repeats, results)
    shutil.rmtree(workdir, ignore_errors=True)
    solve_ratio = results["solve"]["seconds"] / floor
    jac = results["batch_jacobian"]["seconds"]
    summary = {"import_numpy_s": floor, "solve_s": results["solve"]["seconds"],
               "solve_over_import_numpy": solve_ratio,
               "solve_jacobian_s": results["solve_jacobian"]["seconds"],
               "batch_s": results["batch"]["seconds"], "batch_rows": args.rows,
               "batch_jacobian_s": jac,
               "batch_jacobian_over_batch": jac / results["batch"]["seconds"],
               "targets": {"solve_over_import_numpy": 3.0, "batch_jacobian_over_batch": 2.0},
               "runs": results}
    write_results(args.out, "startup", summary, write_markdown, write_figure)
    return 0


def write_markdown(s, path: Path):
    def ms(v):
        return f"{v * 1e3:.0f} ms"
    lines = [
        "# Start-up: whole `ctr` processes against the interpreter", "",
        "Written by `python scripts/bench_startup.py` (best of several processes each, warm "
        "private disk cache: every family compiled).", "",
        "| process | time | target |", "|---|---|---|",
        f"| `python -c \"import numpy\"` | {ms(s['import_numpy_s'])} | |",
        f"| `ctr {' '.join(SOLVE)}` (tip pose and stability) | {ms(s['solve_s'])} "
        f"({s['solve_over_import_numpy']:.1f}x import numpy) | at most 3x import numpy |",
        f"| the same with `--json --jacobian` | {ms(s['solve_jacobian_s'])} | |",
        f"| `ctr solve --batch` ({s['batch_rows']} path rows) | {ms(s['batch_s'])} | |",
        f"| the same batch with `--jacobian` | {ms(s['batch_jacobian_s'])} "
        f"({s['batch_jacobian_over_batch']:.2f}x the batch) | at most 2x the batch |", ""]
    path.write_text("\n".join(lines))


def write_figure(s, path: Path):
    labels = ["import numpy", "ctr solve\n(+ stability)", "ctr solve\n--jacobian",
              f"batch\n{s['batch_rows']} rows", "batch\n--jacobian"]
    values = [s["import_numpy_s"], s["solve_s"], s["solve_jacobian_s"], s["batch_s"],
              s["batch_jacobian_s"]]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    x = np.arange(len(values))
    ax.bar(x, [1e3 * v for v in values], color="#4477aa")
    for xi, v in zip(x, values):
        ax.text(xi, 1e3 * v, f"{1e3 * v:.0f}", ha="center", va="bottom", fontsize=8)
    ax.axhline(3e3 * s["import_numpy_s"], color="#cc6677", ls="--", lw=1,
               label="3x import numpy (one-shot solve target)")
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylabel("whole process, ms (best of runs)")
    ax.set_title("Start-up of short ctr processes (warm cache)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
