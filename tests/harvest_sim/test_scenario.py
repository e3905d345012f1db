"""Scenario files: bad input gives one-line errors naming the file, field and what is allowed."""

from __future__ import annotations

from pathlib import Path

import pytest

from harvest_sim.cli import main
from harvest_sim.exceptions import ScenarioError
from harvest_sim.scenario import load_scenario


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "case.yaml"
    path.write_text(text)
    return path


def test_minimal_scenario_loads_with_defaults(tmp_path: Path) -> None:
    scenario = load_scenario(_write(tmp_path, "schema: harvest-sim/scenario/1\nname: case\n"))
    assert scenario.robot == "farming_robot"
    assert scenario.source_path == tmp_path / "case.yaml"


def test_unknown_top_level_field_names_file_field_and_allowed(tmp_path: Path) -> None:
    path = _write(tmp_path, "name: case\nrobbot: farming_robot\n")
    expected = r"case\.yaml: robbot: unknown field; allowed: .*robot"
    with pytest.raises(ScenarioError, match=expected) as info:
        load_scenario(path)
    assert "\n" not in str(info.value)


def test_wrong_value_names_the_field(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"case\.yaml: seed: .*greater than or equal to 0"):
        load_scenario(_write(tmp_path, "name: case\nseed: -3\n"))


def test_wrong_schema_lists_the_allowed_one(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"schema: .*harvest-sim/scenario/1"):
        load_scenario(_write(tmp_path, "schema: other/9\nname: case\n"))


def test_unknown_robot_lists_known_robots(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"robot: unknown robot 'r2d2'; allowed: "):
        load_scenario(_write(tmp_path, "name: case\nrobot: r2d2\n"))


def test_invalid_yaml_gives_line_number(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"case\.yaml: invalid YAML at line \d+, column \d+"):
        load_scenario(_write(tmp_path, "name: case\nseed: {a: 1\nrobot: x\n"))


def test_missing_required_field(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"name: required field is missing"):
        load_scenario(_write(tmp_path, "seed: 1\n"))


def test_top_level_must_be_a_mapping(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"top level must be a mapping"):
        load_scenario(_write(tmp_path, "- a\n- b\n"))


def test_unknown_scenario_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ScenarioError, match=r"no_such_case: no such scenario; allowed: "):
        load_scenario("no_such_case")


def test_missing_file() -> None:
    with pytest.raises(ScenarioError, match=r"missing\.yaml: file not found"):
        load_scenario("missing.yaml")


def test_cli_without_command_prints_help_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_cli_unknown_flag_exits_2() -> None:
    with pytest.raises(SystemExit) as info:
        main(["--no-such-flag"])
    assert info.value.code == 2
