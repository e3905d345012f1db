"""Figures of a run, redrawn after the seed's §3 plots (matplotlib, Agg backend, PNG).

Every function takes plain arrays (time [s] first), writes one PNG and returns its path. Limits and
minimum distances are dashed red lines, as in the seed's Figs. 11 and 13–16.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: never open a window

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from harvest_sim.report import write_figure_png  # noqa: E402

LIMIT_STYLE = {"color": "tab:red", "linestyle": "--", "linewidth": 1.2}
SAFETY_STYLE = {"color": "tab:orange", "linestyle": ":", "linewidth": 1.2}
COMPONENT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:gray")
DPI = 110


def _layout(fig, rows: int, cols: int, *, left: float = 0.95, right: float = 0.25,
            top: float = 0.75, bottom: float = 0.55, wgap: float = 0.95,
            hgap: float = 0.55) -> None:
    """Fixed margins in inches (much cheaper than tight_layout for many panels)."""
    w, h = fig.get_size_inches()
    cell_w = (w - left - right - (cols - 1) * wgap) / cols
    cell_h = (h - top - bottom - (rows - 1) * hgap) / rows
    fig.subplots_adjust(left=left / w, right=1 - right / w, top=1 - top / h, bottom=bottom / h,
                        wspace=wgap / max(cell_w, 1e-3), hspace=hgap / max(cell_h, 1e-3))


def _finish_grid(fig, axes, n: int, rows: int, cols: int, title: str, path: Path) -> Path:
    """Hide the unused panels of a rows × cols grid, label the time axis, title and save."""
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]", fontsize=9)
    fig.suptitle(title, fontsize=11)
    return _save(fig, path, (rows, cols))


def _save(fig, path: Path, grid: tuple[int, int] | None = None) -> Path:
    path = Path(path)
    if grid is None:
        fig.tight_layout()
    else:
        _layout(fig, *grid)
    return write_figure_png(fig, path, dpi=DPI)


def _grid(n: int, max_cols: int = 4) -> tuple[int, int]:
    cols = min(max_cols, max(1, n))
    return math.ceil(n / cols), cols


def _short(name: str) -> str:
    return name.replace("_joint", "").replace("arm_", "")


def joint_panels(
    path: Path, t: np.ndarray, values: np.ndarray, names: Sequence[str],
    lower: Sequence[float] | None, upper: Sequence[float] | None, *, title: str, unit: str,
    reference: np.ndarray | None = None, reference_label: str = "q_d",
    lower_label: str = "limits", safety_margin: float = 0.0,
) -> Path:
    """One panel per joint: measured values, optional reference, dashed red limit lines, and
    dotted orange safety thresholds ``safety_margin`` inside the limits when it is > 0."""
    rows, cols = _grid(len(names))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.5 * rows), squeeze=False,
                             sharex=True)
    for i, name in enumerate(names):
        ax = axes[i // cols][i % cols]
        ax.plot(t, values[:, i], color="tab:blue", linewidth=1.3, label="simulated")
        if reference is not None:
            ax.plot(t, reference[:, i], color="tab:green", linewidth=1.0, linestyle=":",
                    label=reference_label)
        for bound, lab, sign in ((lower, lower_label, 1.0), (upper, None, -1.0)):
            if bound is not None and np.isfinite(bound[i]):
                ax.axhline(bound[i], label=lab, **LIMIT_STYLE)
                if safety_margin > 0.0:
                    ax.axhline(bound[i] + sign * safety_margin,
                               label="safety thresholds" if lab else None, **SAFETY_STYLE)
        ax.set_title(_short(name), fontsize=9)
        ax.set_ylabel(unit, fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=7)
        if i == 0:
            ax.legend(fontsize=7, loc="best")
    for j in range(len(names), rows * cols):
        axes[j // cols][j % cols].axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]", fontsize=8)
    fig.suptitle(title, fontsize=11)
    return _save(fig, path, (rows, cols))


def component_panels(
    path: Path, t: np.ndarray, panels: Sequence[tuple[str, Sequence[str], np.ndarray, str]], *,
    title: str, cols: int = 2, hlines: Mapping[int, float] | None = None,
) -> Path:
    """Panels of vector signals: each ``(title, component labels, values (n, k), ylabel)``."""
    n = len(panels)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 2.8 * rows), squeeze=False,
                             sharex=True)
    for i, (ptitle, labels, values, ylabel) in enumerate(panels):
        ax = axes[i // cols][i % cols]
        values = np.asarray(values, dtype=float).reshape(len(t), -1)
        for k in range(values.shape[1]):
            label = labels[k] if k < len(labels) else f"c{k}"
            ax.plot(t, values[:, k], color=COMPONENT_COLORS[k % len(COMPONENT_COLORS)],
                    linewidth=1.3, label=label)
        if hlines and i in hlines:
            ax.axhline(hlines[i], label="limit", **LIMIT_STYLE)
        ax.axhline(0.0, color="black", linewidth=0.6, alpha=0.5)
        ax.set_title(ptitle, fontsize=10)
        ax.set_ylabel(ylabel, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        ax.tick_params(labelsize=8)
    return _finish_grid(fig, axes, n, rows, cols, title, path)


def distance_panels(
    path: Path, t: np.ndarray, values: np.ndarray, names: Sequence[str],
    d_min: Sequence[float], groups: Mapping[str, Sequence[int]], *, title: str, cols: int = 3,
    controller_values: np.ndarray | None = None,
) -> Path:
    """One panel per group of distances with their minimum as a dashed red line (Figs. 15–16)."""
    items = list(groups.items())
    rows = math.ceil(len(items) / cols)
    cols = min(cols, len(items))
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 2.8 * rows), squeeze=False,
                             sharex=True)
    for g, (gtitle, idx) in enumerate(items):
        ax = axes[g // cols][g % cols]
        mins = set()
        for k, i in enumerate(idx):
            ax.plot(t, values[:, i], color=COMPONENT_COLORS[k % len(COMPONENT_COLORS)],
                    linewidth=1.3, label=names[i])
            mins.add(round(float(d_min[i]), 6))
        for m in sorted(mins):
            ax.axhline(m, label=f"d_min = {m:g} m", **LIMIT_STYLE)
        ax.set_title(gtitle, fontsize=9)
        ax.set_ylabel("distance [m]", fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6, loc="best")
        ax.tick_params(labelsize=7)
    for j in range(len(items), rows * cols):
        axes[j // cols][j % cols].axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]", fontsize=8)
    fig.suptitle(title, fontsize=11)
    return _save(fig, path, (rows, cols))


def active_tasks(path: Path, t: np.ndarray, active: np.ndarray, names: Sequence[str], *,
                 title: str) -> Path:
    """Which set-based tasks are active over time (one row per task that was ever active)."""
    active = np.asarray(active, dtype=bool)
    ever = np.flatnonzero(active.any(axis=0))
    fig, ax = plt.subplots(figsize=(9, 1.0 + 0.35 * max(1, len(ever))))
    if ever.size == 0:
        ax.text(0.5, 0.5, "no set-based task became active", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_yticks([])
    for row, i in enumerate(ever):
        on = active[:, i]
        ax.fill_between(t, row - 0.35, row + 0.35, where=on, step="post", color="tab:red",
                        alpha=0.8)
    if ever.size:
        ax.set_yticks(range(len(ever)))
        ax.set_yticklabels([names[i] for i in ever], fontsize=8)
        ax.set_ylim(-0.6, len(ever) - 0.4)
    ax.set_xlim(t[0], t[-1])
    ax.set_xlabel("t [s]")
    ax.grid(True, axis="x", alpha=0.3)
    # centred on the figure, not on the axes: long task labels push the axes right and an
    # axes title ran off the image
    fig.suptitle(title, fontsize=11)
    return _save(fig, path)


def desired_vs_actual(
    path: Path, t: np.ndarray,
    panels: Sequence[tuple[str, Sequence[str], np.ndarray, np.ndarray, str]],
    *, title: str, cols: int = 2,
) -> Path:
    """Panels of ``(title, labels, desired (n, k), actual (n, k), ylabel)``: desired dashed."""
    n = len(panels)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 2.8 * rows), squeeze=False,
                             sharex=True)
    for i, (ptitle, labels, desired, actual, ylabel) in enumerate(panels):
        ax = axes[i // cols][i % cols]
        for k in range(desired.shape[1]):
            color = COMPONENT_COLORS[k % len(COMPONENT_COLORS)]
            ax.plot(t, actual[:, k], color=color, linewidth=1.3, label=f"{labels[k]}")
            ax.plot(t, desired[:, k], color=color, linewidth=1.0, linestyle="--",
                    label=f"{labels[k]} desired")
        ax.set_title(ptitle, fontsize=10)
        ax.set_ylabel(ylabel, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best", ncol=2)
        ax.tick_params(labelsize=8)
    return _finish_grid(fig, axes, n, rows, cols, title, path)


def box_panels(
    path: Path, t: np.ndarray, positions: np.ndarray, lower: Sequence[float],
    upper: Sequence[float], *, title: str, frame: str, safety_margin: float = 0.0,
) -> Path:
    """EE position components in an arm base frame with the virtual box walls (seed Fig. 11c–d).

    Walls are dashed red; the safety thresholds ``safety_margin`` [m] inside them dotted orange.
    """
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.0), squeeze=False)
    for k, axis in enumerate("xyz"):
        ax = axes[0][k]
        ax.plot(t, positions[:, k], color=COMPONENT_COLORS[k], linewidth=1.3, label=f"p_{axis}")
        ax.axhline(lower[k], label="walls", **LIMIT_STYLE)
        ax.axhline(upper[k], **LIMIT_STYLE)
        if safety_margin > 0.0:
            ax.axhline(lower[k] + safety_margin, label="safety thresholds", **SAFETY_STYLE)
            ax.axhline(upper[k] - safety_margin, **SAFETY_STYLE)
        ax.set_title(f"{axis} in {frame}", fontsize=10)
        ax.set_ylabel("position [m]", fontsize=9)
        ax.set_xlabel("t [s]", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(title, fontsize=11)
    return _save(fig, path)
