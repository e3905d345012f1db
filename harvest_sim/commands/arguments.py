"""Checks of command-line values that the commands share: output places and seeds.

Each raises :class:`~harvest_sim.exceptions.ScenarioError` with one line naming the flag, the
value and what is allowed, so the command exits 2 before anything is run or written.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from harvest_sim.exceptions import ScenarioError


def _existing_ancestor(path: Path) -> Path:
    """The nearest of ``path`` and its parents that exists (``.`` at worst)."""
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(".")


def _probe(folder: Path, flag: str, path: Path) -> None:
    """Create and remove a temporary folder in ``folder``: the only test of writability that
    also holds for root, read-only mounts and network file systems."""
    try:
        with tempfile.TemporaryDirectory(prefix=".harvest-sim-probe-", dir=folder):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ScenarioError(f"{flag} {path}: cannot write in {folder} ({reason}); allowed: a "
                            "directory you can write to") from exc


def check_out_dir(path: Path | str | None, flag: str = "--out") -> Path | None:
    """``path`` as an output directory: an existing directory or a new one that can be made.

    Nothing is created (a bad scenario found later must not leave an empty run directory).
    """
    if path is None:
        return None
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ScenarioError(f"{flag} {path}: exists and is not a directory; allowed: a "
                            "directory (existing or new)")
    base = _existing_ancestor(path)
    if not base.is_dir():
        raise ScenarioError(f"{flag} {path}: {base} is a file, not a directory; allowed: a "
                            "path inside a directory")
    _probe(base, flag, path)
    return path


def check_out_file(path: Path | str | None, flag: str = "--out") -> Path | None:
    """``path`` as an output file: not a directory, in a directory that exists or can be made."""
    if path is None:
        return None
    path = Path(path)
    if path.is_dir():
        raise ScenarioError(f"{flag} {path}: is a directory; allowed: a file path")
    base = _existing_ancestor(path.parent)
    if not base.is_dir():
        raise ScenarioError(f"{flag} {path}: {base} is a file, not a directory; allowed: a "
                            "path inside a directory")
    _probe(base, flag, path)
    return path


def check_seed(seed: int | None, flag: str = "--seed") -> int | None:
    """A seed of numpy's generators: an integer >= 0 (None: the scenario's own)."""
    if seed is not None and seed < 0:
        raise ScenarioError(f"{flag} {seed}: allowed: an integer >= 0")
    return seed


def add_executor_options(parser: argparse.ArgumentParser) -> None:
    """``--workers`` and ``--scheduler``: where a command's episodes run (local processes or a
    Dask cluster; sweep and envelope); ``--episode-plots``: each episode also draws its plots."""
    parser.add_argument("--workers", type=int, default=None,
                        help=f"local worker processes (default: os.cpu_count() = "
                             f"{os.cpu_count()})")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="Dask scheduler address tcp://HOST:PORT (needs the 'dask' extra)")
    parser.add_argument("--episode-plots", action="store_true",
                        help="also draw each episode's plots/ (seed Figs. 29-31; off by default: "
                             "about 3 s an episode, and each timeseries.npz keeps the data)")
