"""The one-way dependency rule and the package exports."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FORBIDDEN = {
    "control": {"pybullet", "harvest_sim", "perception", "cv2"},
    "perception": {"pybullet", "harvest_sim", "control", "casadi", "ruckig"},
}


def _imported_top_level_names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", None) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
        ):
            names.add(str(node.args[0].value).split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_leaf_packages_keep_the_dependency_rule(package: str) -> None:
    offenders = []
    for path in sorted((ROOT / package).rglob("*.py")):
        bad = _imported_top_level_names(path) & FORBIDDEN[package]
        if bad:
            offenders.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
    assert not offenders, "dependency rule broken:\n" + "\n".join(offenders)


def test_rule_checker_sees_a_forbidden_import(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import os\nfrom pybullet import connect\nimport harvest_sim.world\n")
    assert {"pybullet", "harvest_sim"} <= _imported_top_level_names(bad)


@pytest.mark.parametrize("package", ["control", "perception", "harvest_sim"])
def test_packages_resolve_inside_this_repository(package: str) -> None:
    # `control` and `perception` are also names of unrelated PyPI distributions (python-control,
    # a perceptual-hashing library): make sure ours are the ones imported.
    module = importlib.import_module(package)
    assert Path(module.__file__).resolve().parent == ROOT / package


@pytest.mark.parametrize("package", ["control", "perception", "harvest_sim"])
def test_every_exported_name_resolves(package: str) -> None:
    module = importlib.import_module(package)
    for name in module.__all__:
        assert hasattr(module, name), f"{package}.__all__ lists {name!r} but it does not exist"


@pytest.mark.parametrize(
    ("package", "root"),
    [
        ("control", "ControlError"),
        ("perception", "PerceptionError"),
        ("harvest_sim", "HarvestSimError"),
    ],
)
def test_one_exception_root_per_package(package: str, root: str) -> None:
    exceptions = importlib.import_module(f"{package}.exceptions")
    base = getattr(exceptions, root)
    classes = [
        obj
        for obj in vars(exceptions).values()
        if isinstance(obj, type)
        and issubclass(obj, Exception)
        and obj.__module__ == exceptions.__name__
    ]
    assert classes and all(issubclass(cls, base) for cls in classes)
