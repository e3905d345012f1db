"""Locate the project's data folders (``assets/``, ``scenarios/``) from a checkout or a wheel.

In a checkout (or an editable install) the folders sit beside the package directories. A wheel
ships them under ``harvest_sim_data/`` beside the packages in ``site-packages``. The environment
variables ``HARVEST_SIM_ASSETS`` and ``HARVEST_SIM_SCENARIOS`` override both.
"""

from __future__ import annotations

import os
from pathlib import Path

from control.exceptions import ControlError

_ROOT = Path(__file__).resolve().parents[1]


def _data_dir(name: str, env_var: str) -> Path:
    override = os.environ.get(env_var)
    if override:
        path = Path(override)
        if not path.is_dir():
            raise ControlError(f"{env_var}={override!r} is not a directory")
        return path
    for candidate in (_ROOT / name, _ROOT / "harvest_sim_data" / name):
        if candidate.is_dir():
            return candidate
    raise ControlError(
        f"cannot find the {name}/ folder beside {_ROOT} (checkout) or in harvest_sim_data/ "
        f"(wheel); set {env_var} to its path"
    )


def assets_dir() -> Path:
    """Return the ``assets/`` folder (robot URDFs, vine parameters)."""
    return _data_dir("assets", "HARVEST_SIM_ASSETS")


def scenarios_dir() -> Path:
    """Return the ``scenarios/`` folder (one YAML file per scenario)."""
    return _data_dir("scenarios", "HARVEST_SIM_SCENARIOS")


def robot_names() -> list[str]:
    """Names of the robots under ``assets/robots/`` (each a folder with ``<name>.urdf``)."""
    root = assets_dir() / "robots"
    return sorted(p.name for p in root.iterdir() if (p / f"{p.name}.urdf").is_file())


def robot_urdf(name: str) -> Path:
    """Path of ``assets/robots/<name>/<name>.urdf``; raises listing the known robots."""
    path = assets_dir() / "robots" / name / f"{name}.urdf"
    if not path.is_file():
        raise ControlError(f"unknown robot {name!r}; known robots: {', '.join(robot_names())}")
    return path
