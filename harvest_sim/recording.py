"""Per-tick recording of a run, written as ``DIR/timeseries.npz`` (keys of ARCHITECTURE.md).

A :class:`Recorder` buffers one row per control tick. Fixed keys (``t``, ``q``, ``zeta``, ``q_d``,
solver status and time, phase labels) have their own methods; any other series is a named group of
columns, e.g. ``recorder.series("wall_distance", names, values)``, written as the array
``wall_distance`` (ticks × columns) plus ``wall_distance_names``. Groups may appear after the first
tick; earlier ticks are filled with NaN so every array has one row per tick.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim.exceptions import SimulationError
from harvest_sim.report import write_npz

#: File name of the time series inside a run directory.
TIMESERIES_FILE = "timeseries.npz"


class Recorder:
    """Buffer per-tick arrays and write them atomically.

    Args:
        q_names: names of the configuration entries (columns of ``q`` and ``q_d``).
        zeta_names: names of the system-velocity entries (columns of ``zeta``).
    """

    def __init__(self, q_names: Sequence[str], zeta_names: Sequence[str]) -> None:
        self.q_names = list(q_names)
        self.zeta_names = list(zeta_names)
        self._t: list[float] = []
        self._rows: dict[str, list[np.ndarray]] = {}
        self._names: dict[str, list[str]] = {}
        self._first_tick: dict[str, int] = {}
        self._labels: dict[str, list[str]] = {}
        self._open = False

    # -- ticks ---------------------------------------------------------------------------------
    def begin_tick(self, t: float) -> None:
        """Start the row of the control tick at simulated time ``t`` [s]."""
        if self._open:
            self._close_tick()
        self._t.append(float(t))
        self._open = True

    def _close_tick(self) -> None:
        n = len(self._t)
        for key, rows in self._rows.items():
            if len(rows) < n:  # series skipped this tick: keep rows aligned with t
                rows.append(np.full(len(self._names[key]), np.nan))
        for labels in self._labels.values():
            if len(labels) < n:
                labels.append(labels[-1] if labels else "")
        self._open = False

    @property
    def n_ticks(self) -> int:
        """Number of ticks begun so far."""
        return len(self._t)

    # -- values --------------------------------------------------------------------------------
    def state(self, q: np.ndarray, q_d: np.ndarray, zeta: np.ndarray, qdot: np.ndarray) -> None:
        """Measured q, high-level q_d, the command ζ and the measured q̇ of this tick."""
        self.series("q", self.q_names, q)
        self.series("q_d", self.q_names, q_d)
        self.series("qdot", self.q_names, qdot)
        self.series("zeta", self.zeta_names, zeta)

    def solver(self, status: str, ok: bool, solve_time_s: float,
               level_slack_norms: Sequence[float] | None = None) -> None:
        """Solver outcome of this tick: status label, success flag, time [s], slack per level."""
        self.label("solver_status", status)
        self.series("solver_ok", ["ok"], [1.0 if ok else 0.0])
        self.series("solve_time", ["solve_time_s"], [solve_time_s])
        if level_slack_norms is not None:
            slacks = list(level_slack_norms)
            self.series("level_slack_norms", [f"level_{i}" for i in range(len(slacks))], slacks)

    def label(self, key: str, value: str) -> None:
        """A string label of this tick (e.g. ``phase``, ``solver_status``)."""
        self._require_open()
        labels = self._labels.setdefault(key, [""] * (len(self._t) - 1))
        if len(labels) == len(self._t):
            labels[-1] = str(value)
        else:
            labels.append(str(value))

    def series(self, key: str, names: Sequence[str], values: Any) -> None:
        """A named group of columns for this tick; ``names`` must stay the same every tick."""
        self._require_open()
        row = np.asarray(values, dtype=float).reshape(-1)
        names = [str(n) for n in names]
        if row.size != len(names):
            raise SimulationError(
                f"recorder series {key!r}: {row.size} values for {len(names)} names"
            )
        if key not in self._rows:
            self._rows[key] = [np.full(len(names), np.nan) for _ in range(len(self._t) - 1)]
            self._names[key] = names
            self._first_tick[key] = len(self._t) - 1
        elif names != self._names[key]:
            raise SimulationError(
                f"recorder series {key!r}: names changed from {self._names[key][:3]}... to "
                f"{names[:3]}...; a series keeps its columns for the whole run"
            )
        rows = self._rows[key]
        if len(rows) == len(self._t):
            rows[-1] = row
        else:
            rows.append(row)

    def _require_open(self) -> None:
        if not self._open:
            raise SimulationError("recorder: call begin_tick(t) before recording values")

    # -- output --------------------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        """All buffered data as arrays: ``t`` (n,), each series (n, m) with ``<key>_names`` (m,)."""
        if self._open:
            self._close_tick()
        out: dict[str, np.ndarray] = {"t": np.asarray(self._t, dtype=float)}
        for key, rows in self._rows.items():
            out[key] = np.vstack(rows) if rows else np.zeros((0, len(self._names[key])))
            out[f"{key}_names"] = np.asarray(self._names[key], dtype=str)
        for key, labels in self._labels.items():
            out[key] = np.asarray(labels, dtype=str)
        return out

    def get(self, key: str) -> np.ndarray:
        """One buffered series as an (n, m) array (or labels as (n,))."""
        return self.arrays()[key]

    def names(self, key: str) -> list[str]:
        """Column names of a series."""
        return list(self._names[key])

    def write(self, run_dir: Path) -> Path:
        """Write ``run_dir/timeseries.npz`` atomically and return its path."""
        path = Path(run_dir) / TIMESERIES_FILE
        write_npz(path, self.arrays())
        return path
