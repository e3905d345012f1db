"""Base model for every scenario section: strict, immutable, documented, finite fields.

One mechanism for every number of a scenario file, instead of per-field checks:

* :class:`StrictModel` rejects NaN and ±infinity in every float it holds, in tuples, lists and
  dicts too (pydantic's ``allow_inf_nan=False``): the error names the field, e.g.
  ``world.lighting.ambient.0: Input should be a finite number``. No field of a scenario gives
  infinity a meaning, so the copy of the scenario in ``report.json`` (JSON has no NaN or
  infinity) holds every value as it was read, never a ``null`` in place of one.
* :func:`real`, :func:`vector` and :func:`interval` give bounded floats, vectors and closed
  intervals ``[low, high]`` (``low <= high``), so a size, an offset or a duration always has
  a sensible range. The bounds are the project's choices, stated where each field is declared.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field


class StrictModel(BaseModel):
    """A scenario section: unknown fields are errors, every float is finite, values are
    validated on assignment."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True,
                              allow_inf_nan=False)


def _bounds(lo: float | None, hi: float | None, *, open_lo: bool = False) -> Any:
    """A pydantic ``Field`` with the bounds (``open_lo``: ``lo`` itself is not allowed)."""
    kwargs: dict[str, float] = {}
    if lo is not None:
        kwargs["gt" if open_lo else "ge"] = lo
    if hi is not None:
        kwargs["le"] = hi
    return Field(**kwargs)


def real(lo: float | None, hi: float | None, *, open_lo: bool = False) -> Any:
    """A finite float in ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``), for tuple entries."""
    return Annotated[float, _bounds(lo, hi, open_lo=open_lo)]


def vector(n: int, lo: float, hi: float) -> Any:
    """A tuple of ``n`` finite floats, each in ``[lo, hi]``."""
    item = real(lo, hi)
    return tuple[(item,) * n]  # type: ignore[misc]


def _ordered(value: tuple[float, float]) -> tuple[float, float]:
    low, high = value
    if not (math.isfinite(low) and math.isfinite(high)):  # also outside a StrictModel
        raise ValueError(f"range must be finite; got [{low}, {high}]")
    if low > high:
        raise ValueError(f"range must be [low, high] with low <= high; got [{low}, {high}]")
    return value


def interval(lo: float | None, hi: float | None, *, open_lo: bool = False,
             integer: bool = False) -> Any:
    """A closed interval ``[low, high]``: finite, ``lo <= low <= high <= hi`` (``lo < low``
    with ``open_lo``), of integers with ``integer``."""
    item = Annotated[int if integer else float, _bounds(lo, hi, open_lo=open_lo)]
    return Annotated[tuple[item, item], AfterValidator(_ordered)]
