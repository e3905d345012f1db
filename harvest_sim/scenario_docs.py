"""Generate the scenario-field reference (``docs/scenario-fields.md``) from the pydantic models.

Run ``python -m harvest_sim.scenario_docs > docs/scenario-fields.md``; a test checks that the
committed file matches, so the documentation cannot drift from the validated models.
"""

from __future__ import annotations

import sys
import types
import typing
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from harvest_sim.scenario import Scenario

_HEADER = """# Scenario fields

Generated from the validated models in `harvest_sim/config/` by
`python -m harvest_sim.scenario_docs > docs/scenario-fields.md` (a test keeps it current).
Units are in each description; "project's choice" marks numbers that the seed (CANOPIES D5.1)
lost and this project chose. Unknown fields are errors.
"""


def _type_name(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if annotation is type(None):
        return "null"
    if origin is typing.Annotated:
        return _type_name(args[0])
    if origin is typing.Literal:
        return " \\| ".join(repr(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args)
    if origin is not None:
        inner = ", ".join(_type_name(a) for a in args if a is not Ellipsis)
        return f"{getattr(origin, '__name__', str(origin))}[{inner}]"
    if isinstance(annotation, type):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


def _default(field: Any) -> str:
    if field.default is not PydanticUndefined:
        value = field.default
    elif field.default_factory is not None:
        try:
            value = field.default_factory()
        except TypeError:
            return "(computed)"
    else:
        return "required"
    if isinstance(value, BaseModel):
        return "(section)"
    if isinstance(value, tuple):
        value = list(value)
    return f"`{value!r}`" if value is not None else "`null`"


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    found: list[type[BaseModel]] = []
    for arg in typing.get_args(annotation):
        for model in _models_in(arg):
            if model not in found:
                found.append(model)
    return found


def _table(model: type[BaseModel], prefix: str, out: list[str], seen: set[str]) -> None:
    doc = (model.__doc__ or "").strip().splitlines()
    out.append(f"\n## `{prefix or '(top level)'}` — {model.__name__}\n")
    if doc:
        out.append(" ".join(line.strip() for line in doc if line.strip()) + "\n")
    out.append("| field | type | default | description |")
    out.append("|---|---|---|---|")
    nested: list[tuple[str, type[BaseModel]]] = []
    for name, field in model.model_fields.items():
        key = field.alias or name
        sections = _models_in(field.annotation)
        description = field.description or ""
        if not description and len(sections) == 1:  # a section: its model's first docstring line
            description = (sections[0].__doc__ or "").strip().splitlines()[0] if sections[0].__doc__ else ""
        description = description.replace("|", "\\|").replace("\n", " ")
        out.append(f"| `{key}` | {_type_name(field.annotation)} | {_default(field)} | {description} |")
        for sub in _models_in(field.annotation):
            nested.append((f"{prefix}.{key}" if prefix else key, sub))
    for path, sub in nested:
        tag = f"{path}:{sub.__name__}"
        if tag not in seen:
            seen.add(tag)
            _table(sub, path, out, seen)


def render() -> str:
    """The whole reference as Markdown."""
    out = [_HEADER]
    _table(Scenario, "", out, set())
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
