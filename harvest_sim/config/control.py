"""Scenario section ``control``: control rate, physics substeps, QP backend, gains (owner: sim).

Every default below is the project's own choice unless its description names a source; the seed
(CANOPIES D5.1) fixes only the 100 Hz command rate. The upper bounds are the project's choices
too (every gain is also checked against 1/T below). The suggested gains come from
``shared/reference/seed-scenarios.md`` ("Suggested defaults for the [GAP] items").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from harvest_sim.config.base import StrictModel

#: Command rate of the robot's velocity interface [Hz] (seed §2.1, §3: "100 Hz").
SEED_CONTROL_RATE_HZ = 100.0
#: Physics substeps per control tick (project's choice: 200 Hz physics, half the physics time of
#: 400 Hz. Measured on harvest_single_arm seed 1: a held bunch's cut point stays as close to the
#: tool as at 400 Hz (median 0.8 mm, max 7.4 mm); the motors' measured overshoot of a saturated
#: rate is up to 0.5 % in the stretched-arm test, but the wrist roll carrying a bunch reached
#: 1.027 × its limit for 3 ticks (below 1.01 at 400 Hz); harvest_sim.sim.robot.LOOP_SOLVER).
DEFAULT_PHYSICS_SUBSTEPS = 2
#: K of the intermediate controller for every joint a per-joint mapping does not name [1/s]
#: (project's choice).
DEFAULT_INTERMEDIATE_GAIN = 5.0


class GainsConfig(StrictModel):
    """Task and constraint gains of the high-level controller [1/s] (project's choices, ≤ 1/T)."""

    joint_limit: float = Field(
        5.0, gt=0.0, le=1000.0,
        description="K_q of q̇ ≤ K_q (q_M − q) [1/s] (project's choice; T·K_q ≤ 1)."
    )
    wall: float = Field(
        5.0, gt=0.0, le=1000.0,
        description="k_w of the virtual-wall rows [1/s] (project's choice).",
    )
    self_collision: float = Field(
        5.0, gt=0.0, le=1000.0,
        description="k_c of the self-collision rows [1/s] (project's choice)."
    )
    task: float = Field(
        5.0, gt=0.0, le=1000.0,
        description="Diagonal K of the operational (pose) tasks [1/s] (project's choice)."
    )
    swivel: float = Field(
        5.0, gt=0.0, le=1000.0,
        description="k_ψ of the swivel-angle task [1/s] (project's choice).",
    )


class DampingConfig(StrictModel):
    """Selective damped least squares (seed §2.4; values are the project's choices)."""

    epsilon: float = Field(
        0.05, gt=0.0, le=1.0,
        description="Singular value below which damping starts, ε [-] (project's choice)."
    )
    lambda_max: float = Field(
        0.05, ge=0.0, le=1.0,
        description="Largest damping factor λ_max at σ = 0 [-] (project's choice)."
    )


class ClikConfig(StrictModel):
    """The Set-Based CLIK of a harvest (``control.controller: clik``; math.md §B.5-B.7): safety
    and activation thresholds inside each set-based task's valid set, and the gain pulling an
    active one to its safety threshold (project's choices; the seed gives none)."""

    joint_limit_safety_margin_rad: float = Field(
        0.10, ge=0.0, le=1.0,
        description="Safety threshold of the arm joints' limit set tasks: this far inside each "
        "URDF limit [rad] (project's choice, as movo_tray_clik).")
    joint_limit_activation_margin_rad: float = Field(
        0.05, gt=0.0, le=1.0,
        description="An arm joint's limit set task becomes active this far before its safety "
        "threshold [rad] (project's choice).")
    lift_safety_margin_m: float = Field(
        0.03, ge=0.0, le=0.5,
        description="Safety threshold of the torso lift's set task: this far inside its limits "
        "[m] (project's choice).")
    lift_activation_margin_m: float = Field(
        0.02, gt=0.0, le=0.5,
        description="The lift's set task becomes active this far before its safety threshold "
        "[m] (project's choice).")
    wall_safety_margin_m: float = Field(
        0.01, ge=0.0, le=0.5,
        description="Safety threshold of the wall and self-collision set tasks: this far above "
        "their minima [m] (project's choice).")
    wall_activation_margin_m: float = Field(
        0.03, gt=0.0, le=0.5,
        description="A wall or self-collision set task becomes active this far above its safety "
        "threshold [m] (project's choice).")
    set_gain: float = Field(
        5.0, gt=0.0, le=1000.0,
        description="K_s pulling an active set task to its safety threshold [1/s] (project's "
        "choice; T·K_s ≤ 1).")


class ControlConfig(StrictModel):
    """Controller settings: rates, the intermediate controller and the high-level gains.

    The physics engine steps ``physics_substeps`` times per control tick, so the physics rate is an
    integer multiple of the control rate by construction; ``physics_rate_hz``, if given, must match.
    """

    rate_hz: float = Field(
        SEED_CONTROL_RATE_HZ, gt=0.0, le=1000.0,
        description="High-level and intermediate control rate [Hz] (seed: 100 Hz).",
    )
    physics_substeps: int = Field(
        DEFAULT_PHYSICS_SUBSTEPS, ge=1, le=50,
        description="Physics steps per control tick [-] (project's choice: 2, i.e. 200 Hz "
        "physics).",
    )
    physics_rate_hz: float | None = Field(
        None, gt=0.0, le=50_000.0,
        description="Optional physics rate [Hz]; must equal rate_hz × physics_substeps when given.",
    )
    solver_iterations: int | None = Field(
        None, ge=10, le=5000,
        description="Harvests: PyBullet constraint-solver iterations per physics step [-] (null: "
        "harvest_sim.sim.robot.LOOP_SOLVER's 60); its residual threshold (1e-6) stays, so a "
        "step whose motor rows converge stops early. More are needed where joints are nearly "
        "coaxial (the Jaco's joints 1 and 3 at joint 2 near 0: a motor row then converges "
        "slowly and the joint runs away from, or stalls against, its command).",
    )
    intermediate_gain: float | dict[str, float] = Field(
        DEFAULT_INTERMEDIATE_GAIN,
        description=(
            "K of the intermediate controller q̇_ref = q̇_d + K (q_d − q) [1/s]: one gain for "
            "every joint, or a mapping joint name → gain, the diagonal of the seed's gain matrix "
            "(Eq. 6; joints it does not name keep 5.0; names: the robot's q entries, base_x, "
            "base_y, base_yaw and URDF joints). Values are the project's choice, 0 ≤ K ≤ 1/T."
        ),
    )
    command_speed_fraction: float = Field(
        0.97, gt=0.0, le=1.0,
        description="The intermediate controller's command q̇_ref is clipped at this fraction of "
        "each joint's speed limit [-] (project's choice: PyBullet's velocity motors overshoot a "
        "command at the limit by up to 6 % when a swinging bunch pulls on the wrist; the HQP "
        "itself plans at harvest.controller.velocity_limit_scale of the limits).",
    )
    motor_force_scale: float = Field(
        1.0, gt=0.0, le=100.0,
        description="Scale on the URDF effort limits given to PyBullet's velocity motors [-] "
        "(project's choice).",
    )
    qp_solver: Literal["daqp", "qpoases", "osqp", "proxqp"] = Field(
        "daqp",
        description="QP solver of every HQP level (CasADi conic plugin; project's choice: DAQP).",
    )
    fallback_qp_solver: Literal["daqp", "qpoases", "osqp", "proxqp"] | None = Field(
        "qpoases",
        description="Backend that re-solves a control step when qp_solver fails a level (null: "
        "none; the step is then a safe stop). Project's choice: qpOASES, which solves the "
        "degenerate frozen-row QPs on which casadi's DAQP build occasionally fails. In "
        "harvesting episodes the swivel and posture levels are best effort: when the fallback "
        "does not solve every level either, a failed one keeps the operational level's "
        "solution.",
    )
    qp_regularization: float = Field(
        1e-6, gt=0.0, le=1.0,
        description="Tiny μ‖ζ‖² added to every QP level so it is strictly convex [-] "
        "(project's choice).",
    )
    controller: Literal["hqp", "clik"] = Field(
        "hqp",
        description="The harvest's high-level controller: hqp (the strict HQP cascade, seed "
        "§2.3) or clik (the Set-Based CLIK, seed §2.2: set-based joint limits, deck wall and "
        "self-collision, then the tool tasks; seed §3.2.1 harvests with it on the MOVO). Read by "
        "harvesting scenarios; the validation cases choose their own.")
    clik: ClikConfig = Field(default_factory=ClikConfig,
                             description="Set-Based CLIK thresholds (controller: clik).")
    gains: GainsConfig = Field(default_factory=GainsConfig, description="Gains [1/s].")
    damping: DampingConfig = Field(
        default_factory=DampingConfig,
        description="Singularity damping.",
    )

    @field_validator("intermediate_gain", mode="before")
    @classmethod
    def _gain_shape(cls, value):
        def number(x) -> bool:
            return isinstance(x, (int, float)) and not isinstance(x, bool)

        if number(value) or (isinstance(value, dict) and all(
                isinstance(k, str) and number(v) for k, v in value.items())):
            return value
        raise ValueError("not a gain; allowed: a number [1/s] or a mapping joint name → number")

    @model_validator(mode="after")
    def _rates_consistent(self) -> ControlConfig:
        if self.physics_rate_hz is not None:
            ratio = self.physics_rate_hz / self.rate_hz
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) != self.physics_substeps:
                raise ValueError(
                    f"physics_rate_hz {self.physics_rate_hz:g} is not rate_hz {self.rate_hz:g} × "
                    f"physics_substeps {self.physics_substeps}; allowed: "
                    f"{self.rate_hz * self.physics_substeps:g} (or omit physics_rate_hz)"
                )
        gain_limit = self.rate_hz  # T·K ≤ 1 keeps the discrete error decay monotone
        if self.clik.set_gain > gain_limit:
            raise ValueError(f"clik.set_gain = {self.clik.set_gain:g} 1/s exceeds 1/T = "
                             f"{gain_limit:g} 1/s; allowed: 0 < set_gain ≤ {gain_limit:g}")
        for name in ("joint_limit", "wall", "self_collision", "task", "swivel"):
            value = getattr(self.gains, name)
            if value > gain_limit:
                raise ValueError(
                    f"gains.{name} = {value:g} 1/s exceeds 1/T = {gain_limit:g} 1/s; "
                    f"allowed: 0 < gain ≤ {gain_limit:g}"
                )
        gains = self.intermediate_gain
        for name, value in (gains.items() if isinstance(gains, dict) else [(None, gains)]):
            field = "intermediate_gain" + (f".{name}" if name is not None else "")
            if not (math.isfinite(value) and 0.0 <= value <= gain_limit):
                raise ValueError(
                    f"{field} = {value:g} 1/s; allowed: 0 ≤ K ≤ 1/T = {gain_limit:g} 1/s"
                )
        return self

    def intermediate_gains(self, joint_names: Sequence[str]) -> np.ndarray:
        """K of the intermediate controller for each of ``joint_names`` (the robot's q entries)
        [1/s]. Raises ValueError naming the field when the mapping names a joint not in it."""
        gains = self.intermediate_gain
        if not isinstance(gains, dict):
            return np.full(len(joint_names), float(gains))
        unknown = sorted(set(gains) - set(joint_names))
        if unknown:
            raise ValueError(
                f"control.intermediate_gain: unknown joint{'s' if len(unknown) > 1 else ''} "
                f"{', '.join(unknown)}; allowed: {', '.join(joint_names)}"
            )
        return np.array([float(gains.get(n, DEFAULT_INTERMEDIATE_GAIN)) for n in joint_names])

    @property
    def dt(self) -> float:
        """Control period T [s]."""
        return 1.0 / self.rate_hz

    @property
    def physics_dt(self) -> float:
        """Physics step [s] (T / substeps)."""
        return self.dt / self.physics_substeps


def check_rate_ratio(control_rate_hz: float, physics_rate_hz: float) -> int:
    """Return the integer ratio physics/control rate, or raise ValueError naming the allowed "
    "rates."""
    ratio = physics_rate_hz / control_rate_hz
    n = round(ratio)
    if n < 1 or not math.isclose(ratio, n, rel_tol=0.0, abs_tol=1e-9):
        raise ValueError(
            f"physics rate {physics_rate_hz:g} Hz is not an integer multiple of the control rate "
            f"{control_rate_hz:g} Hz; allowed: "
            f"{', '.join(f'{control_rate_hz * k:g}' for k in (1, 2, 4, 8))} Hz, ..."
        )
    return n
