"""Scoring perception against the simulator's ground truth, and overlay images.

Matching rule (task brief): a detection matches a bunch when its peduncle point is within
``MATCH_RADIUS_M`` (3 cm) of the ground-truth cut point; matching is one-to-one, nearest pairs
first (greedy over all detection–bunch distances, ascending). Recall counts the bunches visible
in at least one view (rule in :mod:`harvest_sim.world.ground_truth`); a detection matched to a
bunch that no view showed by that rule is a true positive but not in the recall denominator;
every unmatched detection is a false positive.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from harvest_sim.report import write_npz
from harvest_sim.world.ground_truth import BunchTruth, BunchViewTruth, view_truth

#: Largest distance between a detected peduncle point and the true cut point for a match [m]
#: (task brief: 3 cm).
MATCH_RADIUS_M = 0.03
#: Field 3D errors of peduncle / cut-point localization for the report's comparison
#: (shared/reference/simulation-and-perception.md §2: Luo et al. 2016 X 9 mm, Z 12 mm;
#: CANOPIES depth MSE 2.66 cm within 1 m, Coll-Ribes et al. 2023).
FIELD_ERROR_NOTE = (
    "field systems report 9-27 mm 3D error for grape cut points: Luo et al. 2016 (binocular "
    "stereo) X 9 mm / Z 12 mm; CANOPIES RGB-D (Coll-Ribes et al. 2023) depth error 2.66 cm within "
    "1 m. Simulated colours and ground truth are clean, so sim errors are a lower bound."
)


def frame_truths(truths: Sequence[BunchTruth], frame) -> list[BunchViewTruth]:
    """Per-bunch visibility and occlusion in one :class:`~harvest_sim.sim.camera.CameraFrame`."""
    return [view_truth(t, frame.seg_body, frame.depth_clean, frame.K, frame.cam_to_world,
                       frame.seg_link) for t in truths]


def frame_arrays(frame, truths: Sequence[BunchTruth],
                 views: Sequence[BunchViewTruth]) -> dict[str, np.ndarray]:
    """The arrays of one sample frame for the perception engineer's tests (``.npz`` keys)."""
    return {
        "rgb": frame.rgb.astype(np.uint8),
        "depth": frame.depth.astype(np.float32),
        "depth_clean": frame.depth_clean.astype(np.float32),
        "seg": frame.seg_body.astype(np.int32),
        "seg_link": frame.seg_link.astype(np.int32),
        "K": frame.K.astype(np.float64),
        "cam_to_world": frame.cam_to_world.astype(np.float64),
        "gt_peduncles": np.array([t.cut_point for t in truths], dtype=np.float64).reshape(-1, 3),
        "gt_centroids": np.array([t.centroid for t in truths], dtype=np.float64).reshape(-1, 3),
        "gt_visible": np.array([v.visible for v in views], dtype=bool),
        "gt_occluded_fraction": np.array([v.occluded_fraction for v in views], dtype=np.float64),
        "gt_variety": np.array([t.variety for t in truths], dtype=str),
        "gt_body": np.array([t.body for t in truths], dtype=np.int32),
        "gt_length": np.array([t.length for t in truths], dtype=np.float64),
    }


def write_frame_npz(path: Path, frame, truths: Sequence[BunchTruth],
                    views: Sequence[BunchViewTruth]) -> None:
    """Write one frame with its ground truth as a compressed ``.npz``."""
    write_npz(Path(path), frame_arrays(frame, truths, views))


def match_points(detected: np.ndarray, truth: np.ndarray,
                 radius: float = MATCH_RADIUS_M) -> list[tuple[int, int, float]]:
    """One-to-one matches (detection index, truth index, distance [m]), nearest pairs first."""
    det = np.asarray(detected, dtype=float).reshape(-1, 3)
    gt = np.asarray(truth, dtype=float).reshape(-1, 3)
    if len(det) == 0 or len(gt) == 0:
        return []
    dist = np.linalg.norm(det[:, None, :] - gt[None, :, :], axis=2)
    order = np.argsort(dist, axis=None, kind="stable")
    used_d, used_g = set(), set()
    matches = []
    for flat in order:
        i, j = divmod(int(flat), len(gt))
        if dist[i, j] > radius:
            break
        if i in used_d or j in used_g:
            continue
        used_d.add(i)
        used_g.add(j)
        matches.append((i, j, float(dist[i, j])))
    return matches


def _stats(values: np.ndarray) -> dict[str, float | None]:
    if values.size == 0:
        return {"median": None, "p95": None, "max": None, "mean": None}
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95)),
            "max": float(np.max(values)), "mean": float(np.mean(values))}


def score(detected_peduncles: np.ndarray, truths: Sequence[BunchTruth],
          views_per_frame: Sequence[Sequence[BunchViewTruth]],
          radius: float = MATCH_RADIUS_M) -> dict:
    """Detection and localization scores of fused detections against ground truth.

    Args:
        detected_peduncles: (M, 3) fused peduncle points in the world [m].
        truths: ground truth of every bunch. views_per_frame: per frame, per bunch view truth.

    Returns:
        A JSON-ready dict: counts, precision, recall, localization_error_m, per-bunch rows.
    """
    det = np.asarray(detected_peduncles, dtype=float).reshape(-1, 3)
    gt = np.array([t.cut_point for t in truths], dtype=float).reshape(-1, 3)
    matches = match_points(det, gt, radius)
    by_gt = {j: (i, d) for i, j, d in matches}
    visible = [any(v[j].visible for v in views_per_frame) for j in range(len(truths))]
    tp_visible = sum(1 for j in by_gt if visible[j])
    n_visible = int(sum(visible))
    fp = len(det) - len(matches)
    fn = n_visible - tp_visible
    errors = np.array([det[i] - gt[j] for j, (i, _) in sorted(by_gt.items())]).reshape(-1, 3)
    norms = np.linalg.norm(errors, axis=1) if len(errors) else np.zeros(0)
    rows = []
    for j, t in enumerate(truths):
        seen = [v[j] for v in views_per_frame]
        best = max(seen, key=lambda v: v.pixels) if seen else None
        match = by_gt.get(j)
        rows.append({
            "gt_id": t.index, "variety": t.variety, "visible": visible[j],
            "matched": match is not None,
            "detection": None if match is None else int(match[0]),
            "error_m": None if match is None else float(match[1]),
            "error_xyz_m": None if match is None else (det[match[0]] - gt[j]).tolist(),
            "camera_distance_m": None if best is None else best.camera_distance_m,
            "occluded_fraction": None if best is None else min(v.occluded_fraction for v in seen),
            "views_visible": int(sum(v.visible for v in seen)),
            "cut_point": gt[j].tolist(), "length_m": t.length, "mass_kg": t.mass,
        })
    n_det = len(det)
    return {
        "bunches_total": len(truths),
        "bunches_visible": n_visible,
        "detections": n_det,
        "true_positives": len(matches),
        "true_positives_visible": tp_visible,
        "false_positives": fp,
        "false_negatives": fn,
        "precision": (len(matches) / n_det) if n_det else None,
        "recall": (tp_visible / n_visible) if n_visible else None,
        "match_radius_m": radius,
        "localization_error_m": {
            **_stats(norms),
            "per_axis": {axis: _stats(np.abs(errors[:, k])) for k, axis in enumerate("xyz")},
        },
        "bunches": rows,
    }


def draw_overlay(frame, detections: Sequence, truths: Sequence[BunchTruth],
                 views: Sequence[BunchViewTruth], fused_points: np.ndarray | None = None,
                 matches: dict[int, tuple[np.ndarray, float]] | None = None) -> np.ndarray:
    """RGB overlay: detection mask outlines (yellow), detected peduncle pixels (red cross),
    ground-truth cut points (green circle if visible, grey if not) and the matched error in mm.

    Args:
        frame: a CameraFrame. detections: that frame's BunchDetection list.
        truths, views: ground truth and its view truth for this frame.
        matches: gt index -> (fused detected world point, error [m]) for the error labels.
    """
    img = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)
    for det in detections:
        mask = np.asarray(det.mask, dtype=np.uint8)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, contours, -1, (0, 230, 255), 1)
        u, v = det.peduncle_px
        cv2.drawMarker(img, (int(u), int(v)), (0, 0, 255), cv2.MARKER_CROSS, 12, 2)
    world_to_cam = np.linalg.inv(frame.cam_to_world)
    k = frame.K
    for t, view in zip(truths, views):
        if view.cut_px is None:
            continue
        u, v = view.cut_px
        if not (0 <= u < img.shape[1] and 0 <= v < img.shape[0]):
            continue
        colour = (0, 200, 0) if view.visible else (160, 160, 160)
        cv2.circle(img, (int(u), int(v)), 6, colour, 1)
        label = f"#{t.index}"
        if matches and t.index in matches:
            point, err = matches[t.index]
            pc = world_to_cam[:3, :3] @ point + world_to_cam[:3, 3]
            if pc[2] > 0:
                pu = k[0, 0] * pc[0] / pc[2] + k[0, 2]
                pv = k[1, 1] * pc[1] / pc[2] + k[1, 2]
                cv2.drawMarker(img, (int(pu), int(pv)), (255, 0, 255), cv2.MARKER_TILTED_CROSS, 8,
                               1)
            label += f" {err * 1000:.1f} mm"
        elif view.visible:
            label += " missed"
        cv2.putText(img, label, (int(u) + 8, int(v) - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (255, 255, 255), 2, cv2.LINE_AA)
        cv2.putText(img, label, (int(u) + 8, int(v) - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1,
                    cv2.LINE_AA)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
