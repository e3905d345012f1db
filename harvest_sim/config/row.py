"""Scenario section ``harvest.row``: a whole row (issue 17): the drive, the stations, the crate's
capacity and a worker walking in the inter-row.

Layout (world frame, harvest_sim/world/vineyard.py): the row runs along x, its trunk line is
``y = 0`` and the robot works from ``y < 0``. The inter-row is the strip between the trunk line and
the next row, ``inter_row_width_m`` away. Every number is the project's choice unless a source is
named; the bounds too.

Cross-field checks (:func:`check_row`, called by :func:`harvest_sim.scenario.load_scenario`): the
drive path must stay inside the inter-row (``vine_clearance_m`` from either trunk line) and inside
the built row, the worker's path must not pass through the robot's start pose, a crate capacity
must not be zero, and a station rescan needs its lift offset. Each error names the file and the
field.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from harvest_sim.config.base import StrictModel, real, vector
from harvest_sim.exceptions import ScenarioError

#: Radius of the robot's footprint for the start-pose check of the worker path [m] (the
#: farming robot's base is 0.6 m × 0.5 m; project's choice, with its crate).
ROBOT_FOOTPRINT_RADIUS_M = 0.45


class DriveConfig(StrictModel):
    """The unicycle path follower (pure pursuit, Coulter 1992, CMU-RI-TR-92-01)."""

    speed_mps: float = Field(0.3, gt=0.0, le=1.0, description="Cruise speed along the row [m/s].")
    accel_mps2: float = Field(0.3, gt=0.0, le=2.0, description="Speed ramp [m/s²].")
    turn_rate_rad_s: float = Field(0.5, gt=0.0, le=1.5,
                                   description="Largest yaw rate, turning on the spot [rad/s].")
    turn_accel_rad_s2: float = Field(0.8, gt=0.0, le=5.0, description="Yaw rate ramp [rad/s²].")
    lookahead_m: float = Field(0.5, gt=0.05, le=3.0,
                               description="Pure-pursuit look-ahead distance L_d [m].")
    position_tolerance_m: float = Field(0.02, gt=0.0, le=0.2,
                                        description="A stop is reached within this distance [m].")
    yaw_tolerance_rad: float = Field(0.02, gt=0.0, le=0.3,
                                     description="A heading is reached within this angle [rad].")
    timeout_s: float = Field(60.0, gt=1.0, le=600.0, description="Longest drive between stops [s].")


class StationConfig(StrictModel):
    """Where the robot stops, decided from its detections (robot side)."""

    window_m: vector(2, -2.0, 2.0) = Field(
        (-0.45, 0.75),
        description="Along-row window, relative to the base, that the right arm harvests from one "
        "stop [m] (the robot's own number: where its planner reaches; +x is the robot's right "
        "when it faces the row).")
    scan_ahead_m: vector(2, 0.0, 5.0) = Field(
        (1.0, 2.2), description="Look-ahead views after a station: look-at points this far ahead "
        "of the base along the row [m] (two views).")
    margin_m: float = Field(0.05, ge=0.0, le=0.5,
                            description="The first new detection sits this far inside the next "
                            "window's near end [m].")
    blind_step_m: float = Field(1.2, gt=0.1, le=5.0,
                                description="Advance when the look-ahead saw nothing [m].")
    scan_views: int = Field(3, ge=1, le=9, description="Views of a station's scan [-].")
    go_back: bool = Field(
        True, description="A candidate first seen behind the station's window, out of the "
        "arm's reach from there, is harvested from a stop the robot drives back to (then it "
        "goes on where it was going); false: such candidates are left (unreachable).")
    max_stations: int = Field(30, ge=1, le=200, description="Most stops of one row [-].")


class CrateCapacity(StrictModel):
    """How much the crate holds; the run ends cleanly when it is full."""

    bunch_count: int | None = Field(None, description="Bunches the crate holds [-] (null: no limit; "
                                "0 is an error).")
    kg: float | None = Field(None, description="Mass the crate holds [kg] (estimated from the "
                             "wrist load at each release; null: no limit; 0 is an error).")
    exchange_s: float | None = Field(
        None, gt=0.0, le=600.0, description="A full crate is exchanged for an empty one by a "
        "worker, taking this long [s] (the bunches at rest in it count as harvested; the time "
        "is waiting for the worker); null: a full crate ends the row.")


class PauseConfig(StrictModel):
    """A pause of the worker on its path."""

    at_m: float = Field(..., ge=0.0, le=100.0, description="Distance along the path [m].")
    duration_s: float = Field(..., ge=0.0, le=3600.0, description="Standing time [s].")


class WorkerConfig(StrictModel):
    """A person walking in the inter-row: a capsule on a polyline path."""

    path: list[vector(2, -50.0, 50.0)] = Field(
        ..., min_length=2, description="Path points (x, y) on the ground, world [m].")
    speed_mps: float = Field(1.0, gt=0.0, le=3.0, description="Walking speed [m/s].")
    start_s: float = Field(0.0, ge=0.0, le=3600.0, description="Start time [s].")
    pauses: list[PauseConfig] = Field(default_factory=list, description="Stops along the path.")
    side: Literal["aisle", "vine"] = Field(
        "aisle", description="Label of which side of the robot the path passes (aisle: the far "
        "side of the inter-row; vine: between the robot and the vine) (report only).")
    radius_m: float = Field(0.25, gt=0.05, le=0.6, description="Capsule radius [m].")
    height_m: float = Field(1.75, gt=0.5, le=2.2, description="Height [m].")


class PersonSafetyConfig(StrictModel):
    """What the robot does when a person is near (seed §1.3: base and torso still)."""

    freeze_distance_m: float = Field(
        1.5, gt=0.0, le=10.0, description="Within this range the base and torso DoFs switch off "
        "and the arms slow down [m].")
    stop_distance_m: float = Field(0.6, gt=0.0, le=10.0,
                                   description="Within this range the arms stop too [m].")
    resume_hysteresis_m: float = Field(0.1, ge=0.0, le=2.0,
                                       description="Resume beyond the distance plus this [m].")
    arm_speed_fraction: float = Field(0.4, gt=0.0, le=1.0,
                                      description="Arm speed inside the freeze range [-].")
    timeout_s: float = Field(30.0, gt=0.0, le=3600.0,
                             description="A person standing inside the stop range longer than "
                             "this ends the station (or the row) with a reason [s].")


class RowPlanConfig(StrictModel):
    """A whole row: drive, stations, crate, worker."""

    end_x_m: float = Field(..., ge=-50.0, le=50.0,
                           description="Along-row x where the drive ends (world) [m].")
    lateral_m: float | None = Field(
        None, gt=0.0, le=5.0, description="Drive line distance from the trunk line [m] (null: "
        "world.placement.distance_from_row_m). The robot picks at the placement's distance and "
        "backs out to the drive line to turn on the spot (its base reaches 0.86 m ahead of its "
        "centre: 1.55 m keeps the turn clear of the posts).")
    path: list[vector(2, -50.0, 50.0)] | None = Field(
        None, description="Explicit drive path (x, y) world [m] (null: a straight line from the "
        "start pose to end_x_m at lateral_m).")
    inter_row_width_m: float = Field(2.8, gt=1.0, le=6.0,
                                     description="Trunk line to the next row's trunk line [m].")
    vine_clearance_m: float = Field(0.6, gt=0.0, le=2.0,
                                    description="Least distance of the drive path from a trunk "
                                    "line [m].")
    drive: DriveConfig = Field(default_factory=DriveConfig, description="The path follower.")
    stations: StationConfig = Field(default_factory=StationConfig,
                                    description="Where the robot stops.")
    crate_capacity: CrateCapacity = Field(default_factory=CrateCapacity,
                                          description="What the crate holds.")
    worker: WorkerConfig | None = Field(None, description="A worker in the row (null: none).")
    person: PersonSafetyConfig = Field(default_factory=PersonSafetyConfig,
                                       description="Near a person: freeze, stop, timeout.")
    rescan: bool = Field(
        False, description="Scan each station again after its candidates, with the torso lift "
        "moved by harvest.recovery.rescan_lift_m (required then) from the ready pose, and "
        "harvest the new detections in the station's window (new ones ahead wait for their "
        "station).")


def _seg_point_distance(a, b, p) -> float:
    a, b, p = (tuple(map(float, v)) for v in (a, b, p))
    dx, dy = b[0] - a[0], b[1] - a[1]
    n2 = dx * dx + dy * dy
    s = 0.0 if n2 == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / n2))
    return math.hypot(a[0] + s * dx - p[0], a[1] + s * dy - p[1])


def drive_path(scenario) -> list[tuple[float, float]]:
    """The row's drive path (x, y) world [m] (explicit, or the default straight line)."""
    row = scenario.harvest.row
    place = scenario.world.placement
    if row.path is not None:
        return [(float(x), float(y)) for x, y in row.path]
    y = -lateral(scenario)
    return [(place.along_row_m, y), (row.end_x_m, y)]


def lateral(scenario) -> float:
    """The drive line's distance from the trunk line [m]."""
    row = scenario.harvest.row
    if row.path is not None:
        return -float(row.path[0][1])
    return row.lateral_m if row.lateral_m is not None else \
        scenario.world.placement.distance_from_row_m


def check_row(path, scenario) -> None:
    """The cross-field checks of ``harvest.row`` (module docstring); raises ScenarioError."""
    h = scenario.harvest
    if h is None or h.row is None:
        return
    row, world = h.row, scenario.world
    cap = row.crate_capacity
    if cap.bunch_count is not None and cap.bunch_count <= 0:
        raise ScenarioError(f"{path}: harvest.row.crate_capacity.bunch_count: {cap.bunch_count}; "
                            "allowed: an integer >= 1 or null (no limit)")
    if cap.kg is not None and cap.kg <= 0:
        raise ScenarioError(f"{path}: harvest.row.crate_capacity.kg: {cap.kg}; allowed: > 0 kg "
                            "or null (no limit)")
    if row.rescan and h.recovery.rescan_lift_m is None:
        raise ScenarioError(f"{path}: harvest.row.rescan: true needs "
                            "harvest.recovery.rescan_lift_m; allowed: a lift offset in "
                            "[-0.5, 0.5] m, or rescan: false")
    pers = row.person
    if pers.stop_distance_m > pers.freeze_distance_m:
        raise ScenarioError(f"{path}: harvest.row.person.stop_distance_m: "
                            f"{pers.stop_distance_m} m; allowed: <= freeze_distance_m "
                            f"({pers.freeze_distance_m} m)")
    field = "harvest.row.path" if row.path is not None else "harvest.row.lateral_m"
    lo, hi = -(row.inter_row_width_m - row.vine_clearance_m), -row.vine_clearance_m
    x_lo = world.placement.along_row_m + world.row.centre_offset_m - 0.5 * world.row.length_m
    x_hi = x_lo + world.row.length_m
    pts = drive_path(scenario)
    for k, (x, y) in enumerate(pts):
        where = f"{field}.{k}" if row.path is not None else field
        if not lo <= y <= hi:
            raise ScenarioError(
                f"{path}: {where}: the drive path leaves the inter-row at (x = {x:.2f}, y = "
                f"{y:.2f}) m; allowed: y in [{lo:.2f}, {hi:.2f}] m (vine_clearance_m "
                f"{row.vine_clearance_m} m from either trunk line, inter_row_width_m "
                f"{row.inter_row_width_m} m)")
        if not x_lo <= x <= x_hi:
            raise ScenarioError(
                f"{path}: {where if row.path is not None else 'harvest.row.end_x_m'}: the drive "
                f"path leaves the built row at x = {x:.2f} m; allowed: x in [{x_lo:.2f}, "
                f"{x_hi:.2f}] m (world.row)")
    start = (world.placement.along_row_m, -world.placement.distance_from_row_m)
    if lateral(scenario) < world.placement.distance_from_row_m:
        raise ScenarioError(f"{path}: harvest.row.lateral_m: {lateral(scenario)} m; allowed: >= "
                            f"world.placement.distance_from_row_m "
                            f"({world.placement.distance_from_row_m} m: the robot backs out from "
                            "its picking distance to the drive line)")
    w = row.worker
    if w is not None:
        reach = ROBOT_FOOTPRINT_RADIUS_M + w.radius_m
        for k in range(len(w.path) - 1):
            d = _seg_point_distance(w.path[k], w.path[k + 1], start)
            if d < reach:
                raise ScenarioError(
                    f"{path}: harvest.row.worker.path.{k}: the worker's path passes {d:.2f} m "
                    f"from the robot's start pose ({start[0]:.2f}, {start[1]:.2f}); allowed: at "
                    f"least {reach:.2f} m (robot footprint {ROBOT_FOOTPRINT_RADIUS_M} m + "
                    f"worker radius {w.radius_m} m)")
        length = sum(math.dist(w.path[k], w.path[k + 1]) for k in range(len(w.path) - 1))
        for k, pause in enumerate(w.pauses):
            if pause.at_m > length:
                raise ScenarioError(f"{path}: harvest.row.worker.pauses.{k}.at_m: {pause.at_m} m; "
                                    f"allowed: <= the path's length {length:.2f} m")


__all__ = ["CrateCapacity", "DriveConfig", "PauseConfig", "PersonSafetyConfig", "RowPlanConfig",
           "StationConfig", "WorkerConfig", "check_row", "drive_path", "real"]
