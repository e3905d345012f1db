"""Checks on what a detector returns, before anything reaches fusion or the planner.

A detector is code the project does not control (a user's model, a wrapper, the oracle with its
noise). :func:`check_detections` takes what one ``detect(frame)`` call returned and keeps only
detections that a camera could have made: finite numbers, a cut point in front of the camera
within its depth range and inside (or just outside) its field of view, a world point that agrees
with the camera point and the frame's pose, a mask of the image's shape and a valid covariance.
Every refused detection comes back as a :class:`Rejection` with a reason code and a message.
A result that is not a list at all is a :class:`DetectorOutputError` (the caller drops the view).

Works on plain arrays (``perception.RgbdFrame``); no simulator involved.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.exceptions import InvalidFrameError, PerceptionError
from perception.types import BunchDetection, CutPointDetection, RgbdFrame, check_covariance

__all__ = [
    "REJECTION_REASONS",
    "DetectorOutputError",
    "Rejection",
    "check_detections",
]

#: How far outside the image a cut point may project, as a fraction of the image size (project's
#: choice: a stem above a bunch at the image's top edge is inferred above the border; a point a
#: quarter of the image beyond it was not seen by this camera).
VIEW_MARGIN_FRACTION = 0.25
#: Largest disagreement between ``peduncle_world`` and ``cam_to_world · peduncle_cam`` [m]
#: (project's choice: float round-off is far below; a wrong frame convention is far above).
FRAME_TOLERANCE_M = 0.005
#: Reason codes of a rejection, with what they mean.
REJECTION_REASONS = {
    "wrong_type": "not a BunchDetection or CutPointDetection",
    "not_finite": "a NaN or infinite coordinate, confidence or size",
    "out_of_range": "cut point depth outside the camera's [min, max] range (or behind it)",
    "outside_view": "cut point projects outside the camera's field of view",
    "frame_mismatch": "peduncle_world disagrees with cam_to_world · peduncle_cam",
    "bad_mask": "mask or box not of the image's shape, or empty",
    "bad_value": "a value outside its allowed range (confidence, covariance, size)",
}


class DetectorOutputError(PerceptionError):
    """``detect()`` returned something that is not a list of detections."""


@dataclass(frozen=True)
class Rejection:
    """One refused detection: its index in the returned list, a reason code, a message."""

    index: int
    reason: str
    message: str


class _Refused(Exception):
    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def _vector(value: object, name: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise _Refused("wrong_type", f"{name} is not a numeric vector ({exc})") from exc
    if v.shape != (3,):
        raise _Refused("wrong_type", f"{name} must have 3 coordinates; got {v.size}")
    if not np.all(np.isfinite(v)):
        raise _Refused("not_finite", f"{name} is not finite: {v.tolist()}")
    return v


def _check_point(p_cam: np.ndarray, frame: RgbdFrame, min_range_m: float,
                 max_range_m: float) -> tuple[float, float]:
    """Range and field-of-view checks of a camera-frame point; returns its pixel (u, v)."""
    z = float(p_cam[2])
    if not (min_range_m <= z <= max_range_m):
        raise _Refused("out_of_range", f"cut point depth {z:.3f} m outside the camera range "
                                       f"[{min_range_m:g}, {max_range_m:g}] m")
    k = frame.intrinsics
    u = k.fx * p_cam[0] / z + k.cx
    v = k.fy * p_cam[1] / z + k.cy
    mu, mv = VIEW_MARGIN_FRACTION * k.width, VIEW_MARGIN_FRACTION * k.height
    if not (-mu <= u <= k.width + mu and -mv <= v <= k.height + mv):
        raise _Refused("outside_view", f"cut point projects to pixel ({u:.0f}, {v:.0f}), outside "
                                       f"the {k.width}x{k.height} image")
    return float(u), float(v)


def _to_world(frame: RgbdFrame, p_cam: np.ndarray) -> np.ndarray:
    t = frame.cam_to_world
    return t[:3, :3] @ p_cam + t[:3, 3]


def _check_bunch(det: BunchDetection, frame: RgbdFrame, min_range_m: float,
                 max_range_m: float) -> BunchDetection:
    p_cam = _vector(det.peduncle_cam, "peduncle_cam")
    p_world = _vector(det.peduncle_world, "peduncle_world")
    _vector(det.centroid_world, "centroid_world")
    conf = float(det.confidence)
    if not math.isfinite(conf):
        raise _Refused("not_finite", f"confidence is not finite: {conf}")
    if not 0.0 <= conf <= 1.0:
        raise _Refused("bad_value", f"confidence {conf} outside [0, 1]")
    _check_point(p_cam, frame, min_range_m, max_range_m)
    gap = float(np.linalg.norm(_to_world(frame, p_cam) - p_world))
    if gap > FRAME_TOLERANCE_M:
        raise _Refused("frame_mismatch", f"peduncle_world is {gap * 1000:.1f} mm from "
                                         "cam_to_world · peduncle_cam (wrong frame?)")
    mask = np.asarray(det.mask)
    if mask.shape != frame.shape:
        raise _Refused("bad_mask", f"mask shape {mask.shape} differs from the image's "
                                   f"{frame.shape}")
    if det.covariance is not None:
        try:
            check_covariance(det.covariance)
        except InvalidFrameError as exc:
            raise _Refused("bad_value", str(exc)) from exc
    return det


def _mask_from(item: CutPointDetection, frame: RgbdFrame, px: tuple[float, float],
               z: float, size: tuple[float, float]) -> np.ndarray:
    h, w = frame.shape
    if item.mask is not None:
        mask = np.asarray(item.mask)
        if mask.shape != (h, w) or mask.dtype != np.bool_:
            raise _Refused("bad_mask", f"mask must be a bool array of shape {(h, w)}; got "
                                       f"{mask.shape} {mask.dtype}")
        if not mask.any():
            raise _Refused("bad_mask", "mask is empty")
        return mask
    if item.bbox_px is not None:
        try:
            u0, v0, u1, v1 = (float(x) for x in item.bbox_px)
        except (TypeError, ValueError) as exc:
            raise _Refused("wrong_type", f"bbox_px must be 4 numbers; got {item.bbox_px!r}") \
                from exc
        if not all(math.isfinite(x) for x in (u0, v0, u1, v1)):
            raise _Refused("not_finite", f"bbox_px is not finite: {item.bbox_px!r}")
    else:  # a box the bunch's size would fill, hanging below the cut point
        fx, fy = frame.intrinsics.fx, frame.intrinsics.fy
        half_w = 0.5 * size[0] * fx / z
        u0, u1, v0, v1 = px[0] - half_w, px[0] + half_w, px[1], px[1] + size[1] * fy / z
    iu0, iv0 = max(int(math.floor(u0)), 0), max(int(math.floor(v0)), 0)
    iu1, iv1 = min(int(math.ceil(u1)), w), min(int(math.ceil(v1)), h)
    if iu1 <= iu0 or iv1 <= iv0:
        raise _Refused("bad_mask", f"box ({u0:.0f}, {v0:.0f}, {u1:.0f}, {v1:.0f}) is empty "
                                   f"inside the {w}x{h} image")
    mask = np.zeros((h, w), dtype=bool)
    mask[iv0:iv1, iu0:iu1] = True
    return mask


def _from_cut_point(item: CutPointDetection, frame: RgbdFrame, min_range_m: float,
                    max_range_m: float) -> BunchDetection:
    p_cam = _vector(item.peduncle_cam, "peduncle_cam")
    try:
        conf = float(item.confidence)
        size = tuple(float(x) for x in item.size_m)
    except (TypeError, ValueError) as exc:
        raise _Refused("wrong_type", f"confidence / size_m not numeric ({exc})") from exc
    if not math.isfinite(conf) or len(size) != 2 or not all(math.isfinite(x) for x in size):
        raise _Refused("not_finite", f"confidence {conf} or size_m {size} is not finite")
    if not 0.0 <= conf <= 1.0 or min(size) < 0.0:
        raise _Refused("bad_value", f"confidence {conf} outside [0, 1] or size_m {size} < 0")
    px = _check_point(p_cam, frame, min_range_m, max_range_m)
    mask = _mask_from(item, frame, px, float(p_cam[2]), size)
    rows, cols = np.nonzero(mask)
    cov_world = None
    if item.covariance_cam is not None:
        try:
            cov_cam = check_covariance(item.covariance_cam, "covariance_cam")
        except InvalidFrameError as exc:
            raise _Refused("bad_value", str(exc)) from exc
        rot = frame.cam_to_world[:3, :3]
        cov_world = rot @ cov_cam @ rot.T
    p_world = _to_world(frame, p_cam)
    # world z is up (REP-103): the bunch hangs below its cut point
    centroid = p_world - np.array([0.0, 0.0, 0.5 * size[1]])
    return BunchDetection(
        mask=mask, peduncle_px=px, peduncle_cam=p_cam, peduncle_world=p_world,
        centroid_world=centroid, size_m=size, confidence=conf, variety=str(item.variety),
        stem_found=True,
        bbox_px=(int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1),
        covariance=cov_world,
    )


def check_detections(raw: object, frame: RgbdFrame, *, min_range_m: float,
                     max_range_m: float) -> tuple[list[BunchDetection], list[Rejection]]:
    """Keep the valid detections of one ``detect(frame)`` result; say why the others went.

    Args:
        raw: what the detector returned: a list (or tuple) of :class:`BunchDetection` or
            :class:`CutPointDetection` (the latter are completed from ``frame``).
        frame: the frame the detector saw.
        min_range_m, max_range_m: the camera's depth range [m] (planar depth of the cut point).

    Returns:
        (accepted detections in their original order, rejections).

    Raises:
        DetectorOutputError: ``raw`` is not a list or tuple.
    """
    if not isinstance(raw, (list, tuple)):
        raise DetectorOutputError(
            f"detect() returned {type(raw).__name__}; expected a list of BunchDetection or "
            "CutPointDetection")
    accepted: list[BunchDetection] = []
    rejected: list[Rejection] = []
    for i, item in enumerate(raw):
        try:
            if isinstance(item, BunchDetection):
                accepted.append(_check_bunch(item, frame, min_range_m, max_range_m))
            elif isinstance(item, CutPointDetection):
                accepted.append(_from_cut_point(item, frame, min_range_m, max_range_m))
            else:
                raise _Refused("wrong_type", f"item is a {type(item).__name__}; expected "
                                             "BunchDetection or CutPointDetection")
        except _Refused as exc:
            rejected.append(Rejection(i, exc.reason, f"detection {i}: {exc}"))
        except InvalidFrameError as exc:  # BunchDetection's own validation while completing
            rejected.append(Rejection(i, "bad_value", f"detection {i}: {exc}"))
    return accepted, rejected
