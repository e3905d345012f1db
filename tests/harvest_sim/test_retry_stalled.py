"""A candidate given up before the robot moved (its pre-grasp rollout stalled,
``motion.pre_grasp_stall_abandon_m``) is marked stalled, leaves no clean-up, and with
``recovery.retry_stalled_from_ready`` is tried once more from the ready posture."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from harvest_sim.harvest.policy import Candidate, HarvestPolicy
from harvest_sim.harvest.skills import StallPredicted
from harvest_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


class FakeSkills:
    def __init__(self) -> None:
        self.calls: list[str] = []
        self.t = 0.0
        self.phase = "release"
        self.ctl = SimpleNamespace(dual=True)
        self.phase_time: dict[str, float] = {}

    def move_ready(self) -> None:
        self.calls.append("ready")
        self.t += 1.0


def _policy(retry: bool) -> tuple[HarvestPolicy, FakeSkills]:
    cfg = load_scenario(ROOT / "scenarios" / "movo_harvest_coordinated.yaml").harvest
    cfg = cfg.model_copy(update={"recovery": cfg.recovery.model_copy(
        update={"retry_stalled_from_ready": retry})})
    skills = FakeSkills()
    return HarvestPolicy(skills, None, None, cfg, 0.05, [], None), skills


def test_a_stalled_candidate_is_marked_and_not_cleaned_up(monkeypatch) -> None:
    policy, skills = _policy(False)
    cand = Candidate(0, np.zeros(3), 1.0, 0.2)

    def stall(c):
        raise StallPredicted("pre_grasp: the controller's rollout stops 0.1 m short; not tried")

    monkeypatch.setattr(policy, "_harvest", stall)
    monkeypatch.setattr(policy, "_clean_up", lambda at_vine: skills.calls.append("clean_up"))
    policy._attempt(cand)
    assert cand.stalled and cand.outcome == "timeout" and skills.calls == []


def test_stalled_candidates_are_tried_again_from_the_ready_posture(monkeypatch) -> None:
    policy, skills = _policy(True)
    stalled = Candidate(0, np.zeros(3), 1.0, 0.2, outcome="timeout", stalled=True)
    done = Candidate(1, np.ones(3), 1.0, 0.2, outcome="released")
    tried: list[int] = []

    def attempt(c):
        tried.append(c.index)
        skills.calls.append(f"attempt {c.index}")
        c.t_start_s, c.t_end_s, c.outcome = skills.t, skills.t + 5.0, "released"

    monkeypatch.setattr(policy, "_attempt", attempt)
    policy._retry_stalled([stalled, done])
    assert skills.calls == ["ready", "attempt 0"] and not stalled.stalled
    assert stalled.t_start_s == 0.0  # its time counts from the move to the ready posture
    policy._retry_stalled([stalled, done])  # tried once only
    assert tried == [0]
