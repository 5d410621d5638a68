"""Figures of a validation: error distribution and measured against predicted tips."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..description.errors import InputError  # noqa: E402
from .robot_figures import save_figure  # noqa: E402


def plot_validation(result, path, *, title: str | None = None) -> Path:
    """One figure of a `ValidationResult`: tip-error histogram, error along the rows,
    and the measured and predicted tips in two projections (mm), of the rows it validated
    (an invalid or unsolved row is left out, and counted in the title)."""
    err = 1e3 * result.tip_error
    used = np.isfinite(err)
    if not used.any():
        raise InputError("result", "has no validated row: nothing to draw")
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
    ax = axes[0, 0]
    ax.hist(err[used], bins=40, color="tab:blue", alpha=0.8)
    for value, style, label in ((np.mean(err[used]), "-", "mean"),
                                (np.median(err[used]), "--", "median")):
        ax.axvline(value, color="k", ls=style, lw=1, label=f"{label} {value:.2f} mm")
    ax.set_xlabel("tip position error (mm)")
    ax.set_ylabel("configurations")
    ax.legend()
    ax = axes[0, 1]
    ax.plot(np.asarray(result.data.rows)[used], err[used], ".", ms=3)
    ax.set_xlabel("data row (time order)")
    ax.set_ylabel("tip position error (mm)")
    meas = 1e3 * result.data.tip[used]
    pred = 1e3 * result.predicted[used]
    for ax, (i, j) in zip(axes[1], ((0, 1), (0, 2))):
        ax.plot(meas[:, i], meas[:, j], ".", ms=3, color="k", label="measured")
        ax.plot(pred[:, i], pred[:, j], ".", ms=3, color="tab:red", alpha=0.7, label="model")
        for a, b in zip(meas, pred):
            ax.plot([a[i], b[i]], [a[j], b[j]], "-", color="tab:gray", lw=0.4, alpha=0.5)
        ax.set_xlabel(f"{'xyz'[i]} (mm)")
        ax.set_ylabel(f"{'xyz'[j]} (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(loc="best")
    count = (f"{len(err)} configurations" if used.all() else
             f"{used.sum()} of {len(err)} configurations (the others could not be used)")
    fig.suptitle(title or f"{result.robot.name} on {Path(result.data.source).name}: {count}")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_error_distributions(named_errors: dict, path, *, title: str = "") -> Path:
    """Cumulative distributions and histograms of tip errors (m), one colour per name; one
    legend for both panels, below them (names of robot files are long)."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    errors = {name: np.sort(1e3 * np.asarray(err)[np.isfinite(err)])
              for name, err in named_errors.items()}
    largest = max((e[-1] for e in errors.values() if e.size), default=1.0)
    bins = np.linspace(0, largest * 1.0001, 65)  # (every error in a bin)
    for name, e in errors.items():
        (line,) = axes[0].plot(e, np.arange(1, e.size + 1) / e.size,
                               label=f"{name} (mean {e.mean():.2f} mm)")
        axes[1].hist(e, bins=bins, histtype="step", lw=1.5, color=line.get_color())
    axes[0].set_ylabel("fraction of configurations")
    axes[0].grid(alpha=0.3)
    axes[1].set_ylabel("configurations")
    for ax in axes:
        ax.set_xlabel("tip position error (mm)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), fontsize=8,
               ncol=1 if max(map(len, errors), default=0) > 40 else 2)
    return save_figure(fig, path)


def plot_tips_3d(result, path, *, title: str = "") -> Path:
    """Measured and predicted tips in 3D (mm), joined by error segments."""
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    meas = 1e3 * result.data.tip
    pred = 1e3 * result.predicted
    ax.scatter(*meas.T, s=4, c="k", label="measured")
    ax.scatter(*pred.T, s=4, c="tab:red", label="model")
    for a, b in zip(meas, pred):
        ax.plot(*np.c_[a, b], color="tab:gray", lw=0.4, alpha=0.5)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)
