"""harvest-sim: a PyBullet simulation of a dual-arm grape-harvesting robot (CANOPIES D5.1).

The application layer: it owns the PyBullet world, scenarios, the episode loop, the CLI,
recording and reports, and composes :mod:`control` and :mod:`perception`.
"""

from harvest_sim.api import run_episode
from harvest_sim.exceptions import AssetNotFound, HarvestSimError, ScenarioError, SimulationError
from harvest_sim.scenario import Scenario, list_scenarios, load_scenario

__version__ = "0.1.0"

__all__ = [
    "AssetNotFound",
    "HarvestSimError",
    "Scenario",
    "ScenarioError",
    "SimulationError",
    "__version__",
    "list_scenarios",
    "load_scenario",
    "run_episode",
]
