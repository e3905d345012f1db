"""PROVISIONAL world-side grasp model used only until the physical one lands (to be removed)."""

from __future__ import annotations

import numpy as np

from harvest_sim.sensing import GripperState


class ProvisionalGrasping:
    def __init__(self, world, profile) -> None:
        self.world, self.profile = world, profile
        self.robot = world.robot
        self.held: dict[str, int | None] = {"left": None, "right": None}
        self.events: list[dict] = []
        self.t = 0.0

    def _opening(self, side):
        names = self.profile.hands[side].fingers
        return float(np.sum(self.robot.read_q(list(names))))

    def update(self) -> None:
        self.t += 0.01
        for side in ("right",):
            opening = self._opening(side)
            held = self.held[side]
            if held is None and opening < 0.004:
                tcp = self.robot.link_pose(self.profile.hands[side].tcp_frame)[:3, 3]
                for b in self.world.bunches:
                    if b.attach_constraint is not None:
                        continue
                    cut = self.world.truth(b.index).cut_point
                    if np.linalg.norm(cut - tcp) < 0.02:
                        links = [self.robot.link_index(n) for n in
                                 self.profile.hand_links(self.robot.link_names, ("right",))]
                        self.world.attach(b.index, self.robot.body_id,
                                          self.robot.link_index(self.profile.hands[side].tcp_frame),
                                          collision_links=links)
                        self.held[side] = b.index
                        self.events.append({"t": self.t, "event": "hold", "side": side,
                                            "bunch": b.index})
                        break
            elif held is not None and opening > 0.01:
                self.world.release(held)
                self.held[side] = None
                self.events.append({"t": self.t, "event": "release", "side": side, "bunch": held})

    def gripper_state(self, side) -> GripperState:
        held = self.held[side]
        if held is None:
            return GripperState(self._opening(side), False, 0.0, 0.0)
        b = self.world.bunches[held]
        load = 0.0 if b.on_vine else b.mass * 9.81
        return GripperState(0.006, True, 10.0, load)

    def cut(self, side) -> bool:
        held = self.held[side]
        if held is None or not self.world.bunches[held].on_vine:
            return False
        self.world.cut(held)
        self.events.append({"t": self.t, "event": "cut", "side": side, "bunch": held})
        return True
