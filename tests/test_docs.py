"""Documentation that must match the code."""

from __future__ import annotations

from pathlib import Path

from harvest_sim.scenario_docs import render

ROOT = Path(__file__).resolve().parents[1]


def test_scenario_field_reference_is_current() -> None:
    committed = (ROOT / "docs" / "scenario-fields.md").read_text(encoding="utf-8")
    assert committed == render(), (
        "docs/scenario-fields.md is stale: run "
        "`python -m harvest_sim.scenario_docs > docs/scenario-fields.md`"
    )


def test_every_scenario_field_has_a_description() -> None:
    missing = [line for line in render().splitlines() if line.startswith("| `") and line.endswith("|  |")]
    assert not missing, "fields without a description:\n" + "\n".join(missing)


def test_readme_starts_with_the_two_commands() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    head = text[: text.index("## ")]
    assert "harvest-sim run" in head
    assert "pytest" in head


def test_readme_python_example_runs_and_reaches_its_target(capsys) -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start = text.index("## Python\n\n```python\n") + len("## Python\n\n```python\n")
    code = text[start : text.index("```", start)]
    exec(compile(code, "README.md (Python example)", "exec"), {})  # noqa: S102
    last_line = capsys.readouterr().out.strip().splitlines()[-1]
    status, error = last_line.split()[0], last_line.split()[-1]
    assert status == "ok"
    assert float(error) < 1e-3  # the tool reached the target [m]
