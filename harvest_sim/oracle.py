"""The oracle detector: the simulator's true cut points, with a configurable noise model.

For testing the controller without perception. It sits behind the same interface as any
detector (``detect(frame) -> list[BunchDetection]``, wrapped by
:class:`harvest_sim.detectors.GuardedDetector`), and it is the one place where ground truth
reaches detections: it is built with the :class:`~harvest_sim.world.World` and reads the world's
truth when ``detect`` is called. Every report of a run with it says so
(``GuardedDetector.stats()["oracle"]``).

Per call: the frame's segmentation is taken from the head camera's last renders (the frame whose
pose equals the given frame's; rendered again from that pose if none does), each bunch's view
truth is computed with the visibility rule of ``harvest-sim perceive``
(:func:`harvest_sim.world.ground_truth.view_truth`), and every visible bunch gives one detection
unless it is missed; false detections are added on leaf, trellis or berry pixels. The noise model
is :class:`harvest_sim.config.perception.OracleConfig`'s. Every draw comes from one generator
seeded from the episode seed (its own stream, so the world's draws do not change with it), and
the output is shuffled so that its order tells nothing about truth.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from harvest_sim.config.perception import OracleConfig
from harvest_sim.world.ground_truth import view_truth
from perception.types import BunchDetection, RgbdFrame

log = logging.getLogger(__name__)

#: Stream id mixed into the episode seed for the oracle's generator (project's choice).
ORACLE_STREAM = 0x0A_C1E
#: Confidence of a true detection: 1 - OCCLUSION_CONFIDENCE_DROP * occluded fraction, at least
#: MIN_CONFIDENCE (project's choice: a hidden bunch is reported less surely).
OCCLUSION_CONFIDENCE_DROP = 0.5
MIN_CONFIDENCE = 0.05
#: Radius of a false detection's mask [m] at the depth of its pixel (project's choice: a small
#: bunch).
FALSE_POSITIVE_RADIUS_M = 0.05
#: Size (width, height) reported for a false detection [m] (project's choice: mid-size bunch).
FALSE_POSITIVE_SIZE_M = (0.11, 0.18)
#: Two poses are the same view when their entries differ by less than this (float round-off).
_POSE_TOL = 1e-9


def sight_axes(point: np.ndarray, camera_position: np.ndarray) -> np.ndarray:
    """(3, 3) world matrix whose columns are the line-of-sight axes of ``point`` seen from
    ``camera_position``: approach (horizontal, camera → point), lateral (up × approach), vertical
    (world up). ``OracleConfig.bias_sight_m`` is given in these axes."""
    up = np.array([0.0, 0.0, 1.0])
    a = np.asarray(point, float) - np.asarray(camera_position, float)
    a[2] = 0.0
    n = float(np.linalg.norm(a))
    a = a / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    return np.column_stack([a, np.cross(up, a), up])


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows, cols = np.nonzero(mask)
    return int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1


class OracleDetector:
    """True cut points of the visible bunches, with bias, depth-dependent noise, misses and
    false positives (see the module docstring).

    Args:
        world: the episode's :class:`~harvest_sim.world.World` (truth, bodies, head camera).
        cfg: the noise model (scenario ``perception.oracle``).
        seed: the episode seed.
        varieties: labels a false detection may carry (the scenario's bunch varieties), so a
            label never tells a false detection from a true one.
    """

    def __init__(self, world, cfg: OracleConfig, seed: int,
                 varieties: tuple[str, ...] = ("white",)) -> None:
        self.world = world
        self.cfg = cfg
        self.rng = np.random.default_rng([int(seed), ORACLE_STREAM])
        self.varieties = tuple(varieties) or ("white",)
        self.counts = {"visible": 0, "detected": 0, "missed": 0, "false_positives": 0,
                       "rerendered_views": 0}

    # ---- truth of the view ------------------------------------------------------------------
    def _rendered(self, frame: RgbdFrame):
        camera = self.world.camera
        for rendered in reversed(camera.recent_frames):
            if (rendered.rgb.shape == frame.rgb.shape
                    and np.allclose(rendered.cam_to_world, frame.cam_to_world, atol=_POSE_TOL,
                                    rtol=0.0)):
                return rendered
        self.counts["rerendered_views"] += 1
        log.debug("oracle: no recent render at the frame's pose; rendering it again")
        return camera.render(cam_to_world=np.asarray(frame.cam_to_world), noise=False)

    def _sources(self, rendered) -> dict[str, np.ndarray]:
        """Pixels (rows, cols as an (N, 2) array) where a false detection may be put."""
        body, link = rendered.seg_body, rendered.seg_link
        valid = np.isfinite(rendered.depth_clean)
        bunch_bodies = [b.body for b in self.world.bunches]
        masks = {
            "leaf": (body == self.world.leaves) if self.world.leaves is not None else None,
            "trellis": body == self.world.trellis,
            "bunch": np.isin(body, bunch_bodies) & (link == -1),
        }
        out = {}
        for name in self.cfg.false_positive_sources:
            m = masks.get(name)
            if m is not None and np.any(m & valid):
                out[name] = np.argwhere(m & valid)
        return out

    # ---- detection --------------------------------------------------------------------------
    def _sigma(self, z: float) -> np.ndarray:
        ratio = max(z, 0.0) / self.cfg.reference_depth_m
        return np.array([s * ratio ** e for s, e in zip(self.cfg.sigma_m, self.cfg.depth_exponent)])

    def _covariance(self, rot: np.ndarray, sigma: np.ndarray) -> np.ndarray | None:
        if not self.cfg.report_covariance:
            return None
        return rot @ np.diag(np.square(sigma)) @ rot.T

    @staticmethod
    def _pixel(k: np.ndarray, p_cam: np.ndarray) -> tuple[float, float]:
        z = p_cam[2] if abs(p_cam[2]) > 1e-6 else 1e-6
        return float(k[0, 0] * p_cam[0] / z + k[0, 2]), float(k[1, 1] * p_cam[1] / z + k[1, 2])

    def detect(self, frame: RgbdFrame) -> list[BunchDetection]:
        """Detections of the bunches visible in ``frame`` (truth read now, noise drawn now)."""
        cfg, rng = self.cfg, self.rng
        rendered = self._rendered(frame)
        k = frame.intrinsics.matrix
        pose = np.asarray(frame.cam_to_world, dtype=float)
        rot, t = pose[:3, :3], pose[:3, 3]
        bias_cam = np.asarray(cfg.bias_m, float) + rot.T @ np.asarray(cfg.bias_world_m, float)
        sight = np.asarray(cfg.bias_sight_m, float)
        out: list[BunchDetection] = []
        for truth in self.world.ground_truth():
            view = view_truth(truth, rendered.seg_body, rendered.depth_clean, k, pose,
                              rendered.seg_link)
            if not view.visible:
                continue
            self.counts["visible"] += 1
            miss = min(1.0, cfg.miss_base + cfg.miss_per_occlusion * view.occluded_fraction)
            draw, noise = rng.random(), rng.standard_normal(3)
            if draw < miss:
                self.counts["missed"] += 1
                continue
            true_cam = rot.T @ (truth.cut_point - t)
            sigma = self._sigma(float(true_cam[2]))
            p_cam = true_cam + bias_cam + sigma * noise
            if np.any(sight):
                p_cam = p_cam + rot.T @ (sight_axes(truth.cut_point, t) @ sight)
            p_world = rot @ p_cam + t
            mask = rendered.seg_body == truth.body
            out.append(BunchDetection(
                mask=mask, peduncle_px=self._pixel(k, p_cam), peduncle_cam=p_cam,
                peduncle_world=p_world, centroid_world=truth.centroid + (p_world - truth.cut_point),
                size_m=(truth.width, truth.length),
                confidence=max(MIN_CONFIDENCE,
                               1.0 - OCCLUSION_CONFIDENCE_DROP * view.occluded_fraction),
                variety=truth.variety, stem_found=True, bbox_px=_bbox(mask),
                covariance=self._covariance(rot, sigma),
            ))
            self.counts["detected"] += 1
        out += self._false_positives(rendered, frame, k, pose)
        order = rng.permutation(len(out))
        return [out[i] for i in order]

    def _false_positives(self, rendered, frame: RgbdFrame, k: np.ndarray,
                         pose: np.ndarray) -> list[BunchDetection]:
        cfg, rng = self.cfg, self.rng
        if cfg.false_positives_per_view <= 0.0:
            return []
        n = int(rng.poisson(cfg.false_positives_per_view))
        sources = self._sources(rendered) if n else {}
        if not sources:
            return []
        names = sorted(sources)
        h, w = frame.shape
        out = []
        for _ in range(n):
            pixels = sources[names[int(rng.integers(len(names)))]]
            row, col = pixels[int(rng.integers(len(pixels)))]
            z = float(rendered.depth_clean[row, col])
            p_cam = np.array([(col + 0.5 - k[0, 2]) * z / k[0, 0],
                              (row + 0.5 - k[1, 2]) * z / k[1, 1], z])
            p_world = pose[:3, :3] @ p_cam + pose[:3, 3]
            radius = max(int(round(FALSE_POSITIVE_RADIUS_M * k[0, 0] / z)), 1)
            mask8 = np.zeros((h, w), np.uint8)
            cv2.circle(mask8, (int(col), int(row)), radius, 1, thickness=-1)
            mask = mask8.astype(bool)
            size = FALSE_POSITIVE_SIZE_M
            sigma = self._sigma(z)
            out.append(BunchDetection(
                mask=mask, peduncle_px=(col + 0.5, row + 0.5), peduncle_cam=p_cam,
                peduncle_world=p_world,
                centroid_world=p_world - np.array([0.0, 0.0, 0.5 * size[1]]), size_m=size,
                confidence=cfg.false_positive_confidence,
                variety=self.varieties[int(rng.integers(len(self.varieties)))], stem_found=True,
                bbox_px=_bbox(mask), covariance=self._covariance(pose[:3, :3], sigma),
            ))
            self.counts["false_positives"] += 1
        return out

    def stats(self) -> dict:
        """Counts over the episode: visible bunches, detected, missed, false positives."""
        return dict(self.counts, noise_model=self.cfg.model_dump(mode="json"))
