"""The vineyard world: trellis, leaves, grape bunches, the harvest box, grasping and ground truth."""

from harvest_sim.world.box import HarvestBox
from harvest_sim.world.grasping import ContactMonitor, Grasping, GraspSettings
from harvest_sim.world.ground_truth import (
    VISIBILITY_RULE,
    BunchTruth,
    BunchViewTruth,
    view_truth,
)
from harvest_sim.world.scene import Bunch, World

__all__ = [
    "VISIBILITY_RULE",
    "Bunch",
    "BunchTruth",
    "BunchViewTruth",
    "ContactMonitor",
    "GraspSettings",
    "Grasping",
    "HarvestBox",
    "World",
    "view_truth",
]
