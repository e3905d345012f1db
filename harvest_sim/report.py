"""Run directories and ``report.json``: atomic writes, package versions, JSON-safe values."""

from __future__ import annotations

import json
import math
import os
import platform
import secrets
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

REPORT_SCHEMA = "harvest-sim/report/1"
_VERSIONED_PACKAGES = (
    "harvest-sim", "pybullet", "numpy", "casadi", "ruckig", "opencv-python-headless", "trimesh",
    "pydantic", "daqp",
)


def package_versions() -> dict[str, str | None]:
    """Installed versions of the packages that shape a run's results (None when absent)."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in _VERSIONED_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def to_jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays, paths and non-finite floats into plain JSON values.

    NaN and infinities become ``None`` so the report stays valid JSON (RFC 8259 has no NaN).
    """
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


def _create_temporary(path: Path) -> tuple[int, Path]:
    """A new file beside ``path`` (hidden, unique name), opened for writing.

    Unlike :func:`tempfile.mkstemp` (mode 0600) the file is created with mode 0666 less the
    process umask, as ``open()`` would create it (0644 with the usual umask 022), so the renamed
    output is readable by whoever may read the folder.
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"{path.parent}: no free temporary name for {path.name}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temporary(path)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_figure_png(fig: Any, path: Path, dpi: int) -> Path:
    """Atomically write a laid-out matplotlib figure to ``path`` as PNG and close it."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)


def write_json(path: Path, payload: dict[str, Any]) -> None:
    """Atomically write a JSON document (numpy values converted, NaN as null)."""
    text = json.dumps(to_jsonable(payload), indent=2, allow_nan=False) + "\n"
    atomic_write_bytes(Path(path), text.encode("utf-8"))


def write_npz(path: Path, arrays: dict[str, Any]) -> None:
    """Atomically write a compressed ``.npz`` of the given arrays."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temporary(path)
    try:
        with os.fdopen(fd, "wb") as handle:
            np.savez_compressed(handle, **{k: np.asarray(v) for k, v in arrays.items()})
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def base_report(kind: str, scenario: Any | None, seed: int | None) -> dict[str, Any]:
    """The fields every report starts with; ``outcome`` is ``running`` until the run ends."""
    resolved = None
    if scenario is not None:
        resolved = scenario.model_dump(mode="json", by_alias=True)
    return {
        "schema": REPORT_SCHEMA,
        "kind": kind,
        "scenario": resolved,
        "scenario_name": getattr(scenario, "name", None),
        "seed": seed,
        "versions": package_versions(),
        "outcome": "running",
        "error": None,
    }
