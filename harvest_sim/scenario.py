"""Scenario files: YAML in, a validated :class:`Scenario` out, with one-line errors.

A scenario names the robot, the world, the controller settings and what the episode does. Each
section is a pydantic model in :mod:`harvest_sim.config`; unknown fields are errors. A bad file
gives a :class:`~harvest_sim.exceptions.ScenarioError` whose message is one line:
``<file>: <field.path>: <problem>; allowed: <what is allowed>``.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import Field, PrivateAttr, ValidationError

from control.resources import robot_names, robot_urdf, scenarios_dir
from control.urdf import UrdfError, parse_urdf
from harvest_sim.config.base import StrictModel
from harvest_sim.config.camera import CameraConfig
from harvest_sim.config.control import ControlConfig
from harvest_sim.config.harvest import HarvestConfig
from harvest_sim.config.perception import PerceptionConfig
from harvest_sim.config.row import check_row
from harvest_sim.config.validation import ValidationConfig
from harvest_sim.config.world import WorldConfig
from harvest_sim.exceptions import ScenarioError

SCENARIO_SCHEMA = "harvest-sim/scenario/1"
DEFAULT_SCENARIO = "harvest_single_arm"


class ScenarioHeader(StrictModel):
    """Fields shared by every scenario file."""

    schema_: Literal["harvest-sim/scenario/1"] = Field(
        SCENARIO_SCHEMA, alias="schema", description="Scenario file format version."
    )
    name: str = Field(description="Scenario name (the file stem by convention).")
    description: str = Field("", description="What the scenario shows, in one or two sentences.")
    robot: str = Field("farming_robot", description="Robot folder under assets/robots/.")
    seed: int = Field(0, ge=0, description="Default episode seed; `--seed` overrides it.")


def list_scenarios() -> list[str]:
    """Names of the scenario files shipped in ``scenarios/``."""
    return sorted(p.stem for p in scenarios_dir().glob("*.yaml"))


def resolve_scenario_path(name_or_path: str | Path | None) -> Path:
    """Map a scenario name (``harvest_single_arm``) or a path to an existing YAML file."""
    if name_or_path is None:
        name_or_path = DEFAULT_SCENARIO
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml"):
        if not candidate.is_file():
            raise ScenarioError(f"{candidate}: file not found")
        return candidate
    path = scenarios_dir() / f"{name_or_path}.yaml"
    if not path.is_file():
        raise ScenarioError(
            f"{name_or_path}: no such scenario; "
            f"allowed: {', '.join(list_scenarios())} or a .yaml path"
        )
    return path


def read_yaml(path: Path) -> dict[str, Any]:
    """Read a YAML mapping, turning parser errors into a one-line ScenarioError."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read file ({exc.strerror})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ScenarioError(f"{path}: invalid YAML{where}: {problem}") from exc
    if not isinstance(data, dict):
        kind = type(data).__name__
        raise ScenarioError(f"{path}: top level must be a mapping of fields; got {kind}")
    return data


def format_validation_error(path: Path | str, exc: ValidationError) -> str:
    """One line for the first error of a pydantic ValidationError: file, field, problem, allowed."""
    err = exc.errors()[0]
    field = ".".join(str(part) for part in err.get("loc", ())) or "<top level>"
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        return f"{path}: {field}: unknown field; allowed: {_allowed_fields(exc, err)}"
    if kind == "missing":
        return f"{path}: {field}: required field is missing"
    message = err.get("msg", "invalid value")
    allowed = ""
    if "expected" in ctx:
        allowed = f"; allowed: {ctx['expected']}"
    elif kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        allowed = ""
    value = err.get("input")
    shown = "" if isinstance(value, (dict, list)) else f" (got {value!r})"
    extra = f" ({exc.error_count() - 1} more error(s))" if exc.error_count() > 1 else ""
    return f"{path}: {field}: {message}{shown}{allowed}{extra}"


def _allowed_fields(exc: ValidationError, err: dict[str, Any]) -> str:
    model = _model_at(Scenario, err.get("loc", ())[:-1])
    if model is None:
        return "see the scenario documentation"
    names = [f.alias or name for name, f in model.model_fields.items()]
    return ", ".join(names)


def _model_at(model: Any, loc: tuple[Any, ...]) -> Any:
    members: list[Any] = []  # the models of a discriminated union, when the last field was one
    for part in loc:
        tagged = [m for m in members if _tag(m) == part]
        if tagged:  # pydantic puts the union tag (e.g. "swivel_angle") in the error location
            model, members = tagged[0], []
            continue
        fields = getattr(model, "model_fields", None)
        if fields is None:
            return None
        field = next((f for n, f in fields.items() if part in (n, f.alias)), None)
        if field is None:
            return None
        model = _unwrap(field.annotation)
        members = _union_models(field.annotation)
    return model if hasattr(model, "model_fields") else None


def _union_models(annotation: Any) -> list[Any]:
    out = []
    for arg in getattr(annotation, "__args__", None) or ():
        out += [arg] if hasattr(arg, "model_fields") else _union_models(arg)
    return out


def _tag(model: Any) -> Any:
    field = getattr(model, "model_fields", {}).get("case")
    return None if field is None else field.default


def _unwrap(annotation: Any) -> Any:
    args = getattr(annotation, "__args__", None)
    if args:
        for arg in args:
            if hasattr(arg, "model_fields"):
                return arg
            inner = _unwrap(arg)
            if hasattr(inner, "model_fields"):
                return inner
    return annotation


class Scenario(ScenarioHeader):
    """A whole scenario file, validated. Sections default to the project's choices."""

    world: WorldConfig = Field(default_factory=WorldConfig, description="The vine row and the box.")
    camera: CameraConfig = Field(default_factory=CameraConfig, description="Head RGB-D camera.")
    perception: PerceptionConfig = Field(
        default_factory=PerceptionConfig, description="Detector settings."
    )
    control: ControlConfig = Field(default_factory=ControlConfig, description="Rates and gains.")
    validation: ValidationConfig | None = Field(None, description="A seed validation case.")
    harvest: HarvestConfig | None = Field(None, description="The harvesting plan.")
    _source_path: Path | None = PrivateAttr(None)

    @property
    def source_path(self) -> Path | None:
        """The YAML file this scenario was read from (None when built in code)."""
        return self._source_path


def load_scenario(
    name_or_path: str | Path | None = None, overrides: dict[str, Any] | None = None
) -> Scenario:
    """Load and validate a scenario by name or path; ``overrides`` replace top-level fields."""
    path = resolve_scenario_path(name_or_path)
    data = read_yaml(path)
    if overrides:
        data = {**data, **overrides}
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(format_validation_error(path, exc)) from exc
    if scenario.robot not in robot_names():
        known = ", ".join(robot_names())
        raise ScenarioError(f"{path}: robot: unknown robot {scenario.robot!r}; allowed: {known}")
    check_against_robot(path, scenario)
    check_row(path, scenario)
    scenario._source_path = path
    return scenario


@functools.cache
def robot_links_and_joints(robot: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(links, movable joints) of a shipped robot, read from its URDF (cached)."""
    urdf = parse_urdf(robot_urdf(robot))
    return tuple(urdf.links), tuple(j.name for j in urdf.joints if j.movable)


def check_against_robot(path: Path | str, scenario: Scenario) -> None:
    """The fields that name parts of the robot must name parts it has (the camera frame, the
    ready pose's joints): found here, at load, instead of while the episode is being built."""
    try:
        links, joints = robot_links_and_joints(scenario.robot)
    except UrdfError as exc:
        raise ScenarioError(f"{path}: robot: {scenario.robot!r} cannot be read ({exc})") from exc
    if scenario.camera.frame not in links:
        raise ScenarioError(
            f"{path}: camera.frame: {scenario.camera.frame!r} is not a link of robot "
            f"{scenario.robot!r}; allowed: {', '.join(links)}")
    if scenario.harvest is not None:
        unknown = [name for name in scenario.harvest.ready_pose if name not in joints]
        if unknown:
            raise ScenarioError(
                f"{path}: harvest.ready_pose.{unknown[0]}: not a movable joint of robot "
                f"{scenario.robot!r}; allowed: {', '.join(joints)}")
