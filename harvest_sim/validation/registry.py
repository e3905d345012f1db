"""The validation cases: case kind (``validation.case`` in a scenario, = its file stem) → class.

Adding a case: a config model in :mod:`harvest_sim.config.validation` (its ``case`` literal), a
module in this package with a :class:`~harvest_sim.validation.base.ValidationCase` subclass, a
scenario file ``scenarios/<case>.yaml``, and one line here.
"""

from __future__ import annotations

from harvest_sim.validation.base import ValidationCase
from harvest_sim.validation.coordinated_motion import CoordinatedCase
from harvest_sim.validation.movo_tray_clik import MovoTrayCase
from harvest_sim.validation.safety_tasks_hqp import SafetyTasksCase
from harvest_sim.validation.swivel_angle import SwivelCase
from harvest_sim.validation.uncoordinated_motion import UncoordinatedCase

VALIDATION_CASES: dict[str, type[ValidationCase]] = {
    "safety_tasks_hqp": SafetyTasksCase,
    "uncoordinated_motion": UncoordinatedCase,
    "coordinated_motion": CoordinatedCase,
    "swivel_angle": SwivelCase,
    "movo_tray_clik": MovoTrayCase,
}
"""Case name (= scenario file stem and ``validation.case``) → implementation."""
