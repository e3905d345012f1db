"""The application's view of a robot: which joints and links it commands and senses.

Read from the ``profile:`` section of ``assets/robots/<name>/robot.yaml`` (written by
tools/make_robots.py), so the harvest names no joint of its own: the head's pan and tilt, the torso
lift, the base frame, and per hand its finger joints, finger pads, blade and the links that carry a
held object, and the palm centre. Every name is checked against the robot's kinematic model when the
profile is made.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from harvest_sim.exceptions import ScenarioError

SIDES = ("left", "right")


@dataclass(frozen=True)
class HandProfile:
    """One hand: finger joints (prismatic, 0 = closed), pad links, blade link (or None), the
    name prefixes of the links that carry what the hand holds, and the palm's centre in the arm
    flange frame [m] (the flange origin when robot.yaml gives none)."""

    side: str
    tcp_frame: str
    fingers: tuple[str, ...]
    pads: tuple[str, ...]
    blade: str | None
    hand_link_prefixes: tuple[str, ...]
    palm_centre_in_flange_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RobotProfile:
    """Joint and link names the application uses (see the module docstring)."""

    name: str
    base_frame: str
    camera_frame: str
    head_pan: str
    head_tilt: str
    lift: str | None
    torso_yaw: str | None
    hands: dict[str, HandProfile]

    @classmethod
    def load(cls, model, path: Path | None = None) -> RobotProfile:
        """The profile of ``model`` (a control.RobotModel) from its robot.yaml (or ``path``).

        Raises ScenarioError naming the file and field when a name is not in the model."""
        path = Path(path) if path is not None else Path(model.urdf_path).parent / "robot.yaml"
        try:
            data = (yaml.safe_load(path.read_text(encoding="utf-8")) or {}).get("profile") or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ScenarioError(f"{path}: cannot read the robot profile ({exc})") from exc
        joints, frames = set(model.q_names), set(model.frame_names)

        def name(field: str, value, kinds: set[str], optional: bool = False) -> str | None:
            if value is None and optional:
                return None
            if not isinstance(value, str) or value not in kinds:
                raise ScenarioError(f"{path}: profile.{field}: {value!r} is not a joint or link of "
                                    f"{model.name}; allowed: one of its names")
            return value

        hands = {}
        for side in SIDES:
            hand = (data.get("hands") or {}).get(side) or {}
            fingers = tuple(name(f"hands.{side}.fingers", f, joints)
                            for f in hand.get("fingers") or ())
            pads = tuple(name(f"hands.{side}.pads", f, frames) for f in hand.get("pads") or ())
            hands[side] = HandProfile(
                side=side, tcp_frame=model.tcp_frame(side), fingers=fingers, pads=pads,
                blade=name(f"hands.{side}.blade", hand.get("blade"), frames, optional=True),
                hand_link_prefixes=tuple(str(p) for p in hand.get("hand_link_prefixes") or ()),
                palm_centre_in_flange_m=_point(path, f"hands.{side}.palm_centre_in_flange_m",
                                               hand.get("palm_centre_in_flange_m")))
        return cls(
            name=model.name,
            base_frame=name("base_frame", data.get("base_frame", "base_link"), frames),
            camera_frame=model.camera_frame,
            head_pan=name("head_pan", data.get("head_pan"), joints),
            head_tilt=name("head_tilt", data.get("head_tilt"), joints),
            lift=name("lift", data.get("lift"), joints, optional=True),
            torso_yaw=name("torso_yaw", data.get("torso_yaw"), joints, optional=True),
            hands=hands,
        )

    def hand_links(self, link_names, sides=SIDES) -> list[str]:
        """The links among ``link_names`` that belong to the hands of ``sides``."""
        prefixes = tuple(p for s in sides for p in self.hands[s].hand_link_prefixes)
        return [n for n in link_names if n.startswith(prefixes)]


def _point(path: Path, field: str, value) -> tuple[float, float, float]:
    """A 3-vector field of the profile [m] (None: the origin); ScenarioError when malformed."""
    if value is None:
        return (0.0, 0.0, 0.0)
    try:
        point = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        point = ()
    if len(point) != 3 or not all(math.isfinite(v) for v in point):
        raise ScenarioError(f"{path}: profile.{field}: {value!r}; allowed: three finite numbers "
                            "[m]")
    return point
