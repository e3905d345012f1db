"""Per-tick recording of a run, written as ``DIR/timeseries.npz`` (keys of ARCHITECTURE.md).

A :class:`Recorder` buffers one row per control tick. Fixed keys (``t``, ``q``, ``zeta``, ``q_d``,
solver status and time, phase labels) have their own methods; any other series is a named group of
columns, e.g. ``recorder.series("wall_distance", names, values)``, written as the array
``wall_distance`` (ticks × columns) plus ``wall_distance_names``. Groups may appear after the first
tick; earlier ticks are filled with NaN so every array has one row per tick.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim.exceptions import SimulationError
from harvest_sim.report import write_npz

#: File name of the time series inside a run directory.
TIMESERIES_FILE = "timeseries.npz"


_OK, _SOLVE_TIME = ("ok",), ("solve_time_s",)  # column names of the solver series
#: Rows allocated up front (10 s at 100 Hz); buffers double when full (project's choice).
INITIAL_CAPACITY = 1024


class _Series:
    """One named group of columns: a NaN-filled (capacity, m) buffer, one row per tick."""

    __slots__ = ("buffer", "checked", "m", "names")

    def __init__(self, names: list[str], capacity: int) -> None:
        self.names = names
        self.m = len(names)
        self.buffer = np.full((capacity, self.m), np.nan)
        #: the names tuple found equal to ``names`` (the loop passes the same tuple every tick)
        self.checked: object = None


class Recorder:
    """Buffer per-tick arrays and write them atomically.

    Rows live in preallocated NaN-filled arrays (a tick that skips a series keeps NaN there),
    so a tick costs one row write per series, with no per-tick allocation of names or rows.

    Args:
        q_names: names of the configuration entries (columns of ``q`` and ``q_d``).
        zeta_names: names of the system-velocity entries (columns of ``zeta``).
    """

    def __init__(self, q_names: Sequence[str], zeta_names: Sequence[str]) -> None:
        self.q_names = list(q_names)
        self.zeta_names = list(zeta_names)
        self._q_key, self._zeta_key = tuple(self.q_names), tuple(self.zeta_names)
        self._capacity = INITIAL_CAPACITY
        self._t = np.empty(self._capacity)
        self._n = 0                     # ticks begun
        self._series: dict[str, _Series] = {}
        self._labels: dict[str, list[str]] = {}
        self._slack_names: dict[int, tuple[str, ...]] = {}
        self._open = False
        self._derived: list[Callable[[dict[str, np.ndarray]], None]] = []

    # -- ticks ---------------------------------------------------------------------------------
    def begin_tick(self, t: float) -> None:
        """Start the row of the control tick at simulated time ``t`` [s]."""
        if self._n == self._capacity:
            self._grow()
        self._t[self._n] = t
        self._n += 1
        self._open = True

    def _grow(self) -> None:
        cap = 2 * self._capacity
        t = np.empty(cap)
        t[: self._n] = self._t[: self._n]
        self._t = t
        for s in self._series.values():
            buf = np.full((cap, s.m), np.nan)
            buf[: self._n] = s.buffer[: self._n]
            s.buffer = buf
        self._capacity = cap

    @property
    def n_ticks(self) -> int:
        """Number of ticks begun so far."""
        return self._n

    # -- values --------------------------------------------------------------------------------
    def state(self, q: np.ndarray, q_d: np.ndarray, zeta: np.ndarray, qdot: np.ndarray) -> None:
        """Measured q, high-level q_d, the command ζ and the measured q̇ of this tick."""
        self.series("q", self._q_key, q)
        self.series("q_d", self._q_key, q_d)
        self.series("qdot", self._q_key, qdot)
        self.series("zeta", self._zeta_key, zeta)

    def solver(self, status: str, ok: bool, solve_time_s: float,
               level_slack_norms: Sequence[float] | None = None) -> None:
        """Solver outcome of this tick: status label, success flag, time [s], slack per level."""
        self.label("solver_status", status)
        self.series("solver_ok", _OK, (1.0 if ok else 0.0,))
        self.series("solve_time", _SOLVE_TIME, (solve_time_s,))
        if level_slack_norms is not None:
            n = len(level_slack_norms)
            names = self._slack_names.get(n)
            if names is None:
                names = self._slack_names[n] = tuple(f"level_{i}" for i in range(n))
            self.series("level_slack_norms", names, level_slack_norms)

    def label(self, key: str, value: str) -> None:
        """A string label of this tick (e.g. ``phase``, ``solver_status``).

        A tick that sets no label repeats the previous tick's label ("" before the first one).
        """
        self._require_open()
        labels = self._labels.get(key)
        if labels is None:
            labels = self._labels[key] = [""] * (self._n - 1)
        elif len(labels) < self._n - 1:
            labels.extend([labels[-1] if labels else ""] * (self._n - 1 - len(labels)))
        if len(labels) == self._n:
            labels[-1] = str(value)
        else:
            labels.append(str(value))

    def series(self, key: str, names: Sequence[str], values: Any) -> None:
        """A named group of columns for this tick; ``names`` must stay the same every tick
        (compared each tick, except a tuple found equal once: callers on the hot path pass the
        same tuple every tick)."""
        if not self._open:
            self._require_open()
        s = self._series.get(key)
        if s is None:
            s = self._new_series(key, names)
        elif names is not s.checked:
            if names != s.names and [str(n) for n in names] != s.names:
                raise SimulationError(
                    f"recorder series {key!r}: names changed from {s.names[:3]}... to "
                    f"{[str(n) for n in names][:3]}...; a series keeps its columns for the "
                    "whole run"
                )
            if isinstance(names, tuple):   # immutable: equal from now on
                s.checked = names
        row = values if type(values) is np.ndarray else np.asarray(values, dtype=float)
        if row.size != s.m:
            raise SimulationError(
                f"recorder series {key!r}: {row.size} values for {s.m} names"
            )
        s.buffer[self._n - 1] = row if row.ndim == 1 else row.reshape(-1)

    def _new_series(self, key: str, names: Sequence[str]) -> _Series:
        s = _Series([str(n) for n in names], self._capacity)
        if isinstance(names, tuple):
            s.checked = names
        self._series[key] = s
        return s

    def _require_open(self) -> None:
        if not self._open:
            raise SimulationError("recorder: call begin_tick(t) before recording values")

    def derive(self, convert: Callable[[dict[str, np.ndarray]], None]) -> None:
        """Register ``convert(arrays)``, called on every :meth:`arrays` after the buffers are
        copied: it replaces raw columns recorded per tick by the series computed from them
        (work moved off the tick, done once per output for the whole run)."""
        self._derived.append(convert)

    # -- output --------------------------------------------------------------------------------
    def _labels_array(self, key: str) -> np.ndarray:
        labels = self._labels[key]
        pad = self._n - len(labels)
        fill = [labels[-1] if labels else ""] * pad if pad > 0 else []
        return np.asarray(labels + fill, dtype=str)

    def arrays(self) -> dict[str, np.ndarray]:
        """All buffered data as arrays: ``t`` (n,), each series (n, m) with ``<key>_names`` (m,)."""
        n = self._n
        out: dict[str, np.ndarray] = {"t": self._t[:n].copy()}
        for key, s in self._series.items():
            out[key] = s.buffer[:n].copy()
            out[f"{key}_names"] = np.asarray(s.names, dtype=str)
        for key in self._labels:
            out[key] = self._labels_array(key)
        for convert in self._derived:
            convert(out)
        return out

    def get(self, key: str) -> np.ndarray:
        """One buffered series as an (n, m) array (or labels as (n,), or ``t``)."""
        if key == "t":
            return self._t[: self._n].copy()
        if key in self._series and not self._derived:
            return self._series[key].buffer[: self._n].copy()
        if key in self._labels:
            return self._labels_array(key)
        return self.arrays()[key]  # "<key>_names", or the KeyError naming the key

    def names(self, key: str) -> list[str]:
        """Column names of a series."""
        return list(self._series[key].names)

    def write(self, run_dir: Path) -> Path:
        """Write ``run_dir/timeseries.npz`` atomically and return its path."""
        path = Path(run_dir) / TIMESERIES_FILE
        write_npz(path, self.arrays())
        return path
