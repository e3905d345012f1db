"""The harvest's Set-Based CLIK controller (seed §2.2, §3.2.1) behind the HQP's interface.

``control.controller: clik`` in a harvesting scenario swaps the whole-body HQP of
:class:`~harvest_sim.harvest.controller.HarvestController` for the Set-Based CLIK
(:class:`control.clik.SetBasedClik`, math.md §B.5-B.7) with the same inputs
(:class:`~harvest_sim.harvest.controller.ControlInput`), outputs (``HqpResult``), safety geometry
and planning helpers, so the skills, the policy and the planning run unchanged.

Priorities (highest first):

1. set-based joint limits of every arm joint and of the torso lift (σ = q_j in [q_m, q_M], the
   lift with its own thresholds in metres; continuous joints have none), the joint velocity
   limits (uniform scaling of ζ) and the locked base (and the left arm in the single-arm mode,
   DoF switching);
2. the set-based virtual wall over the base deck and the crate (elbows, wrists, tools) and the
   set-based self-collision distances (the seed's points, robots.md A.5);
3. the operational task: the right tool's pose (single arm), the uncoordinated or the coordinated
   absolute/relative task (dual arm), or a joint-space posture (the ready moves);
4. the rest posture towards each segment's IK reference.

A set-based task enters its level as an equality only while it is active (activation and
deactivation rules of the seed, :mod:`control.clik`). That activation is the controller's only
memory; it travels in the :class:`ControlInput` (``extra[STATE_KEY]``, carried by
:meth:`ClikHarvestController.next_input`), so :meth:`step` stays a function of its inputs and a
rollout on a copy of the input is exactly the motion the robot then commands.

The HQP of the parent class is built but never stepped: planning reads the safety level's
distances and Jacobians from it (:meth:`safety_margins`), the same numbers the CLIK's set tasks
use.
"""

from __future__ import annotations

import numpy as np

from control.clik import SetBasedClik, Thresholds
from control.hqp import Hierarchy, Level
from control.solution import HqpResult
from control.tasks import (
    Coordinated,
    DofSwitch,
    JointPositionLimits,
    JointVelocityLimits,
    PoseTask,
    Posture,
    SelfCollision,
    Uncoordinated,
    VirtualWall,
)
from harvest_sim.harvest.controller import ControlInput, HarvestController

#: Key of the CLIK's set-task activation in ``ControlInput.extra`` (not a problem parameter).
STATE_KEY = "clik.set_state"

__all__ = ["STATE_KEY", "ClikHarvestController", "build_harvest_controller"]


def build_harvest_controller(model, profile, harvest, control, deck_height_m: float,
                             crate_height_m: float):
    """The harvest controller the scenario chooses (``control.controller``): the HQP's
    :class:`HarvestController` or the Set-Based CLIK's :class:`ClikHarvestController` (same
    arguments, same interface)."""
    cls = ClikHarvestController if control.controller == "clik" else HarvestController
    return cls(model, profile, harvest, control, deck_height_m, crate_height_m)


class ClikHarvestController(HarvestController):
    """:class:`HarvestController`'s interface, stepped by the Set-Based CLIK (module docstring).

    Extra attributes: ``set_names`` (one label per set-based row: ``limit:<joint>:lo|hi``,
    ``wall:<point>``, ``self:<pair>``), ``last_active`` (the labels active at the last step sent
    to the robot) and ``activity`` (label → such steps)."""

    kind = "clik"

    def __init__(self, model, profile, harvest, control, deck_height_m: float,
                 crate_height_m: float) -> None:
        super().__init__(model, profile, harvest, control, deck_height_m, crate_height_m)
        gains, ctl, cc = control.gains, harvest.controller, control.clik
        g = self.geometry
        margin = harvest.safety.controller_margin_m
        wall = VirtualWall("deck_wall", g.wall_plane.tolist(), list(g.wall_points),
                           frame=profile.base_frame,
                           d_min=g.wall_d_min + margin, gain=gains.wall)
        self_col = SelfCollision("self_collision", [(a, b, d + margin) for (a, b), d
                                                    in zip(g.pairs, g.pair_d_min)],
                                 gain=gains.self_collision)
        lift = [n for n in self.joints if n == profile.lift]
        arm_joints = [n for n in self.joints if n not in lift]
        limits = [JointPositionLimits("joint_limits", joints=arm_joints, gain=gains.joint_limit)]
        if lift:  # the lift's range is metres: its own thresholds
            limits.append(JointPositionLimits("lift_limits", joints=lift, gain=gains.joint_limit))
        levels = [
            Level([*limits, JointVelocityLimits(scale=ctl.velocity_limit_scale),
                   DofSwitch(locked=("base",))], name="limits"),
            Level([wall, self_col], name="safety"),
            Level([PoseTask("right_pose", self.tcp["right"], gain=gains.task),
                   Uncoordinated("uncoordinated", gain=gains.task),
                   Coordinated("coordinated", alpha=harvest.dual_arm.alpha, gain=gains.task),
                   Posture("ready", joints=self.joints, gain=gains.task)], name="operational"),
            Level([Posture("rest", joints=self.joints, gain=ctl.rest_posture_gain)],
                  name="posture"),
        ]
        joint_th = Thresholds(cc.joint_limit_safety_margin_rad, cc.joint_limit_activation_margin_rad)
        dist_th = Thresholds(cc.wall_safety_margin_m, cc.wall_activation_margin_m)
        self.clik = SetBasedClik(model, Hierarchy(levels), dt=control.dt,
                                 thresholds={"joint_limits": joint_th, "deck_wall": dist_th,
                                             "self_collision": dist_th,
                                             "lift_limits": Thresholds(
                                                 cc.lift_safety_margin_m,
                                                 cc.lift_activation_margin_m)},
                                 set_gain=cc.set_gain, epsilon=control.damping.epsilon,
                                 lambda_max=control.damping.lambda_max)
        self._param_names = set(self.clik.param_names)
        lower, upper = model.q_lower, model.q_upper
        self._labels = {
            "joint_limits": [f"limit:{n}" for n in arm_joints],
            "lift_limits": [f"limit:{n}" for n in lift],
            "deck_wall": [f"wall:{p.label}" for p in g.wall_points],
            "self_collision": [f"self:{a.label}|{b.label}" for a, b in g.pairs],
        }
        finite = {n for n in self.joints if np.isfinite(lower[model.q_index(n)])
                  or np.isfinite(upper[model.q_index(n)])}
        self.set_names = ([f"limit:{n}:{e}" for n in self.joints if n in finite
                           for e in ("lo", "hi")]
                          + self._labels["deck_wall"] + self._labels["self_collision"])
        self._set_index = {n: i for i, n in enumerate(self.set_names)}
        self.last_active: list[str] = []
        self.activity: dict[str, int] = {}

    # ---- stepping ---------------------------------------------------------------------------
    def params(self, u: ControlInput) -> dict:
        """The CLIK's parameters for ``u`` (the HQP's, without those of levels it has not)."""
        return {k: v for k, v in super().params(u).items() if k in self._param_names}

    def step(self, q_d: np.ndarray, u: ControlInput) -> HqpResult:
        """One Set-Based CLIK step from ``q_d`` with input ``u`` (the set-task activation in
        ``u``); the result carries the activation after the step (``set_state``)."""
        self.clik.state = dict(u.extra.get(STATE_KEY, ()))
        res = self.clik.step(q_d, self.params(u))
        res.set_state = tuple(sorted((k, v) for k, v in self.clik.state.items() if v != 0))
        return res

    def next_input(self, u: ControlInput, result: HqpResult) -> None:
        super().next_input(u, result)
        u.extra[STATE_KEY] = getattr(result, "set_state", ())

    def count(self, result: HqpResult) -> None:
        super().count(result)
        active = []
        for (task, row), side in getattr(result, "set_state", ()):
            labels = self._labels.get(task)
            if labels is None:
                continue
            name = labels[row]
            if task in ("joint_limits", "lift_limits"):
                name += ":lo" if side < 0 else ":hi"
            active.append(name)
            self.activity[name] = self.activity.get(name, 0) + 1
        self.last_active = active

    def active_vector(self) -> np.ndarray:
        """1 for every set-based row active at the last step sent to the robot, else 0."""
        out = np.zeros(len(self.set_names))
        for name in self.last_active:
            i = self._set_index.get(name)
            if i is not None:
                out[i] = 1.0
        return out

