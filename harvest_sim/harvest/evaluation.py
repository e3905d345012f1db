"""Scoring a harvesting episode from the world's truth and the logs, after the fact.

Nothing here flows back into a decision: the evaluator reads the world (true bunch poses, the
grasp physics' event log: which bunch was held, cut, let go, when), the policy's candidates, the
runner's time series and the contact monitor, and writes the report.

- Candidates are matched to true bunches with the rule of ``harvest-sim perceive``: the scan
  estimate within 3 cm of the true cut point, one-to-one, nearest pairs first
  (harvest_sim.perception_eval.match_points). A candidate with no match is a false positive.
- ``in_box``: the true centroid of the bunch at rest inside the crate's inner volume.
- ``reachable``: the TRUE cut point has a collision-free IK plan (the same planning, safety
  constraints and crate) from the ready posture, whatever perception saw; a bunch in the crate
  was reachable by construction.
- ``success_rate_all`` = in crate / all bunches; ``success_rate_reachable`` = in crate / truly
  reachable bunches.
- Also: false-positive attempts and the time lost to them, grasp attempts per success, wrong-bunch
  cuts (a candidate cut another bunch than the one it was matched to), bunches dropped (cut, not
  in the crate), bunches knocked (moved more than KNOCK_DISTANCE_M while on the vine and never
  held).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harvest_sim.harvest.planning import PlanCache, Unreachable
from harvest_sim.perception_eval import match_points

log = logging.getLogger(__name__)

#: Candidate ↔ bunch match radius [m]: the same as ``harvest-sim perceive``.
MATCH_RADIUS_M = 0.03
#: A bunch on the vine that moved this far from where it hung, never held, was knocked [m]
#: (project's choice: a bunch swinging from a touch settles back within a centimetre).
KNOCK_DISTANCE_M = 0.03
#: Per-bunch failure labels of the report, in the order they are decided.
BUNCH_FAILURES = ("unreachable", "not_detected", "dropped", "knocked_off", "not_attempted",
                  "not_planned",
                  "grasp_missed", "not_confirmed", "cut_failed", "lost_in_transport", "timeout",
                  "solver_failure", "episode_timeout", "left_on_vine")


@dataclass
class BunchRow:
    """One row of the report's per-bunch table (truth side)."""

    id: int
    detected: bool = False
    reachable: bool | None = None
    grasped: bool = False
    cut: bool = False
    released: bool = False
    in_box: bool = False
    knocked: bool = False
    candidate: int | None = None
    cycle_time_s: float | None = None
    localization_error_m: float | None = None
    failure: str | None = None
    reason: str | None = None
    grasp_attempts: int = 0
    phase_times_s: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class Evaluator:
    """Score one episode (see the module docstring).

    Args:
        world: the harvest_sim.world.World of the episode.
        planning: a HarvestPlanning for the reachability check (a fresh PlanCache is used).
        ready_q: the ready posture (whole q).
        crate: ``f(spot) -> BoxTarget`` of the robot's crate.
        settle_speed_mps: a bunch slower than 5× this is at rest [m/s].
    """

    def __init__(self, world, planning, ready_q: np.ndarray, crate,
                 settle_speed_mps: float) -> None:
        self.world, self.planning, self.ready_q, self.crate = world, planning, ready_q, crate
        self.settle_speed_mps = float(settle_speed_mps)
        #: truth at the start (cut points and hang positions before the robot touched anything)
        self.start = {tr.index: tr for tr in world.ground_truth()}

    # ---- while running (read-only) ----------------------------------------------------------
    def bunch_speeds(self) -> np.ndarray:
        """Linear speed of every bunch [m/s] (the end-of-episode settling wait)."""
        return np.array([self.world.bunch_speed(b.index) for b in self.world.bunches])

    # ---- after the episode ------------------------------------------------------------------
    def truly_reachable(self, bunch_id: int) -> tuple[bool, str | None]:
        """Whether the true cut point of ``bunch_id`` (at the start) has a collision-free plan
        from the ready posture, and the reason when not."""
        tr = self.start[bunch_id]
        reach = self.planning.planner.check(tr.cut_point)
        if not reach.reachable:
            return False, reach.reason
        try:
            self.planning.plan(tr.cut_point, self.crate(0), tr.length, self.ready_q, PlanCache())
        except Unreachable as exc:
            return False, exc.reason
        return True, None

    def evaluate(self, candidates: list, events: list[dict]) -> tuple[list[BunchRow], list[dict],
                                                                      dict[str, Any]]:
        """Per-bunch rows, per-candidate rows (with ``matched_bunch``) and the scoring summary."""
        world = self.world
        ids = sorted(self.start)
        rows = {i: BunchRow(i) for i in ids}
        truth_pts = np.array([self.start[i].cut_point for i in ids]).reshape(-1, 3)
        est = np.array([c.estimate for c in candidates]).reshape(-1, 3)
        matched: dict[int, int] = {}
        for ci, ti, _ in match_points(est, truth_pts, MATCH_RADIUS_M):
            matched[ci] = ids[ti]
        cand_rows = []
        for k, cand in enumerate(candidates):
            row = cand.as_dict()
            row["matched_bunch"] = matched.get(k)
            row["bunches_held"] = sorted({e["bunch"] for e in events if e["event"] == "hold"
                                          and _within(e, cand)})
            row["bunches_cut"] = sorted({e["bunch"] for e in events if e["event"] == "cut"
                                         and _within(e, cand)})
            cand_rows.append(row)
        final = {tr.index: tr for tr in world.ground_truth()}
        for k, cand in enumerate(candidates):
            bid = matched.get(k)
            if bid is None:
                continue
            row = rows[bid]
            row.detected, row.candidate = True, cand.index
            row.grasp_attempts = cand.grasp_attempts
            used = cand.final_estimate if cand.final_estimate is not None else cand.estimate
            row.localization_error_m = float(np.linalg.norm(used - self.start[bid].cut_point))
        for e in events:
            row = rows.get(e["bunch"])
            if row is None:
                continue
            row.grasped |= e["event"] == "hold"
            row.cut |= e["event"] == "cut"
            row.released |= e["event"] == "release"
        by_index = {c.index: c for c in candidates}
        for bid, row in rows.items():
            tr = final[bid]
            # at rest: a bunch still rolling on the crate's rim is not counted
            row.in_box = bool(world.box.contains(world.client, tr.centroid)
                              and world.bunch_speed(bid) < 5 * self.settle_speed_mps)
            moved = float(np.linalg.norm(tr.cut_point - self.start[bid].cut_point))
            row.knocked = bool(tr.attached and not row.grasped and moved > KNOCK_DISTANCE_M)
            cutter = next((by_index[c["index"]] for c in cand_rows if bid in c["bunches_cut"]),
                          None)
            if row.in_box and cutter is not None:
                row.cycle_time_s = cutter.time_s
                row.phase_times_s = dict(cutter.phase_times_s)
        for bid, row in rows.items():
            if row.in_box:
                row.reachable = True
                continue
            row.reachable, why = self.truly_reachable(bid)
            row.failure, row.reason = self._failure(row, why, by_index)
        return [rows[i] for i in ids], cand_rows, self._summary(rows, cand_rows)

    @staticmethod
    def _failure(row: BunchRow, why: str | None, candidates: dict) -> tuple[str, str | None]:
        if not row.reachable:
            return "unreachable", why
        if row.cut:
            return "dropped", "cut but not at rest in the crate"
        if row.knocked and not row.detected:
            return "knocked_off", "knocked while the robot worked nearby"
        if not row.detected:
            return "not_detected", "no candidate within 3 cm of the cut point"
        cand = candidates.get(row.candidate)
        if cand is None or cand.outcome == "pending":
            return "not_attempted", None
        if cand.outcome == "released":
            return "left_on_vine", "its candidate released another bunch"
        if cand.outcome == "unreachable":
            # the robot's plan from its estimate and its posture then found nothing, while the
            # true cut point has a plan from the ready posture
            return "not_planned", f"the robot found no plan from its estimate: {cand.reason}"
        return cand.outcome, cand.reason

    @staticmethod
    def _summary(rows: dict[int, BunchRow], cand_rows: list[dict]) -> dict[str, Any]:
        all_rows = list(rows.values())
        n_all = len(all_rows)
        in_box = sum(r.in_box for r in all_rows)
        reachable = sum(bool(r.reachable) for r in all_rows)
        cycles = [r.cycle_time_s for r in all_rows if r.in_box and r.cycle_time_s is not None]
        errs = [r.localization_error_m for r in all_rows if r.localization_error_m is not None]
        fps = [c for c in cand_rows if c["matched_bunch"] is None]
        attempted_fps = [c for c in fps if c["outcome"] != "unreachable" and c["time_s"]]
        wrong = sum(1 for c in cand_rows for b in c["bunches_cut"] if b != c["matched_bunch"])
        attempts = sum(c["grasp_attempts"] for c in cand_rows)
        outcomes: dict[str, int] = {}
        for c in cand_rows:
            outcomes[c["outcome"]] = outcomes.get(c["outcome"], 0) + 1
        return {
            "bunches": n_all,
            "detected": sum(r.detected for r in all_rows),
            "reachable": reachable,
            "in_box": in_box,
            "success_rate_all": in_box / n_all if n_all else None,
            "success_rate_reachable": in_box / reachable if reachable else None,
            "candidates": len(cand_rows),
            "candidate_outcomes": dict(sorted(outcomes.items())),
            "false_positives": len(fps),
            "false_positive_attempts": len(attempted_fps),
            "false_positive_time_s": float(sum(c["time_s"] for c in attempted_fps)),
            "grasp_attempts": attempts,
            "grasp_attempts_per_success": attempts / in_box if in_box else None,
            "wrong_bunch_cuts": wrong,
            "dropped": sum(r.cut and not r.in_box for r in all_rows),
            "knocked": sum(r.knocked for r in all_rows),
            "cycle_time_mean_s": float(np.mean(cycles)) if cycles else None,
            "cycle_time_median_s": float(np.median(cycles)) if cycles else None,
            "cycle_time_max_s": float(np.max(cycles)) if cycles else None,
            "localization_error_mean_m": float(np.mean(errs)) if errs else None,
            "failures": {f: sum(r.failure == f for r in all_rows) for f in BUNCH_FAILURES},
        }


def _within(event: dict, cand) -> bool:
    """The event happened while the robot worked on ``cand``."""
    return (cand.t_start_s is not None and cand.t_end_s is not None
            and cand.t_start_s <= event["t"] <= cand.t_end_s)


def safety_summary(arrays: dict[str, np.ndarray], monitor, contacts: dict | None) -> dict[str, Any]:
    """Margins measured on the simulated robot over the run (the runner's monitor) and the
    contacts of the robot with the vine and with bunches it was not holding."""

    def minimum(key: str) -> float | None:
        a = arrays.get(key)
        return float(np.nanmin(a)) if a is not None and a.size else None

    wall = arrays.get("wall_distance")
    pairs = arrays.get("self_collision_distance")
    contacts_arr = arrays.get("self_contacts")
    self_contact_ticks = int(np.nansum(contacts_arr > 0)) if contacts_arr is not None else 0
    has_wall = wall is not None and wall.size
    has_pairs = pairs is not None and pairs.size
    # project's choice: 1 mm and 1 % tolerances for "violated" (discretization of the checks)
    violations = {
        "joint_limits": int(np.nansum(arrays["joint_margin"] < -1e-3)),
        "velocity_limits": int(np.nansum(arrays["velocity_ratio"] > 1.01)),
        "walls": int(np.nansum(wall < monitor.wall_d_min - 1e-3)) if has_wall else 0,
        "self_collision": int(np.nansum(pairs < monitor.pair_d_min - 1e-3)) if has_pairs else 0,
        "self_contacts": self_contact_ticks,
    }
    worst_pair = None
    if has_pairs:
        gaps = np.nanmin(pairs - monitor.pair_d_min, axis=0)
        worst_pair = monitor.pair_names[int(np.nanargmin(gaps))]
    out = {
        "min_joint_limit_margin": minimum("joint_margin"),
        "max_velocity_ratio": float(np.nanmax(arrays["velocity_ratio"]))
        if arrays["velocity_ratio"].size else None,
        "min_wall_distance_minus_d_min_m": float(np.nanmin(wall - monitor.wall_d_min))
        if has_wall else None,
        "min_self_collision_distance_minus_d_min_m": float(np.nanmin(pairs - monitor.pair_d_min))
        if has_pairs else None,
        "closest_self_collision_pair": worst_pair,
        "min_wall_distance_m": minimum("wall_distance"),
        "min_self_collision_distance_m": minimum("self_collision_distance"),
        "self_contact_ticks": self_contact_ticks,
        "violations": violations,
        "violations_count": int(sum(violations.values())),
    }
    if contacts is not None:
        out["contacts"] = contacts
    return out
