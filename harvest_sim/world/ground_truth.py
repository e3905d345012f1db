"""Ground truth per bunch and per camera view, kept apart from perception.

Per bunch (:class:`BunchTruth`): peduncle cut point, bunch centroid, length, width, variety and
mass, read from the bunch body's current pose, so it stays right after a bunch moves.

Per view (:class:`BunchViewTruth`), the visibility rule (project's choice, stated here and in
every report):

    A bunch is *visible* in a view when
    (1) at least ``min_pixels`` pixels of its berries are in the full render's segmentation
        (``min_pixels = max(MIN_PIXELS_FLOOR, MIN_PIXEL_FRACTION · W · H)``, 614 px at 640×480), and
    (2) its cut point projects inside the image, at least ``EDGE_MARGIN_PX`` from the border, in
        front of the camera, and
    (3) at most ``MAX_PEDUNCLE_OCCLUSION`` (50 %) of ``PEDUNCLE_SAMPLES`` points along the
        peduncle axis are hidden, a point being hidden when the pixel it projects to shows another
        body more than ``OCCLUDER_GAP_M`` nearer than the point.

The occluded fraction of a bunch is ``1 − seen / silhouette`` where the silhouette is the union
of the berries' projected discs (centres and radii, drawn with OpenCV: a cheap stand-in for a
second render with only that body) clipped to the image, and ``seen`` the silhouette pixels where
the full render's segmentation shows that bunch.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MIN_PIXEL_FRACTION = 0.002
MIN_PIXELS_FLOOR = 20
EDGE_MARGIN_PX = 2.0
MAX_PEDUNCLE_OCCLUSION = 0.5
PEDUNCLE_SAMPLES = 7
OCCLUDER_GAP_M = 0.01
#: Sub-pixel precision of the silhouette discs (OpenCV ``shift``): 1/16 px.
_SHIFT = 4


@dataclass(frozen=True)
class BunchTruth:
    """Ground truth of one bunch in the world frame [m, kg].

    Attributes:
        index: bunch id in the world (0..n-1). body: PyBullet uid.
        cut_point: (3,) peduncle cut point. peduncle_top, peduncle_bottom: (3,) ends of the stem.
        centroid: (3,) mean berry centre. berry_centres: (N, 3); berry_radii: (N,).
        length, width: bunch size [m]. variety: colour variety. mass: [kg].
        attached: True while the bunch still hangs from the cane.
    """

    index: int
    body: int
    cut_point: np.ndarray
    peduncle_top: np.ndarray
    peduncle_bottom: np.ndarray
    centroid: np.ndarray
    berry_centres: np.ndarray
    berry_radii: np.ndarray
    length: float
    width: float
    variety: str
    mass: float
    attached: bool

    def as_dict(self) -> dict:
        """JSON-friendly summary (no per-berry arrays)."""
        return {
            "id": self.index, "body": self.body, "cut_point": self.cut_point.tolist(),
            "centroid": self.centroid.tolist(), "length_m": self.length, "width_m": self.width,
            "variety": self.variety, "mass_kg": self.mass, "attached": self.attached,
        }


@dataclass(frozen=True)
class BunchViewTruth:
    """What one camera view shows of one bunch (see the module docstring for the rule)."""

    index: int
    visible: bool
    pixels: int
    silhouette_pixels: int
    occluded_fraction: float
    in_image_fraction: float
    cut_px: tuple[float, float] | None
    cut_in_image: bool
    peduncle_occluded_fraction: float
    camera_distance_m: float
    cut_depth_m: float

    def as_dict(self) -> dict:
        """JSON-friendly values."""
        return {
            "id": self.index, "visible": self.visible, "pixels": self.pixels,
            "silhouette_pixels": self.silhouette_pixels,
            "occluded_fraction": self.occluded_fraction,
            "in_image_fraction": self.in_image_fraction,
            "cut_px": None if self.cut_px is None else list(self.cut_px),
            "cut_in_image": self.cut_in_image,
            "peduncle_occluded_fraction": self.peduncle_occluded_fraction,
            "camera_distance_m": self.camera_distance_m,
        }


def min_visible_pixels(width: int, height: int) -> int:
    """Pixel threshold of rule (1) for an image size."""
    return max(MIN_PIXELS_FLOOR, int(round(MIN_PIXEL_FRACTION * width * height)))


def _to_cam(cam_to_world: np.ndarray, points: np.ndarray) -> np.ndarray:
    rot, t = cam_to_world[:3, :3], cam_to_world[:3, 3]
    return (np.asarray(points, dtype=float) - t) @ rot


def silhouette(truth: BunchTruth, k: np.ndarray, cam_to_world: np.ndarray, width: int,
               height: int, pad: int = 0) -> np.ndarray:
    """Bool mask of the bunch's projected berry discs on an image padded by ``pad`` px."""
    mask = np.zeros((height + 2 * pad, width + 2 * pad), dtype=np.uint8)
    pc = _to_cam(cam_to_world, truth.berry_centres)
    front = pc[:, 2] > 1e-3
    if not np.any(front):
        return mask.astype(bool)
    pc, radii = pc[front], truth.berry_radii[front]
    u = k[0, 0] * pc[:, 0] / pc[:, 2] + k[0, 2] + pad
    v = k[1, 1] * pc[:, 1] / pc[:, 2] + k[1, 2] + pad
    r = k[0, 0] * radii / pc[:, 2]
    scale = 1 << _SHIFT
    # Pixel (i, j) covers [i, i+1): its centre is i + 0.5, so shift the disc by -0.5 px for OpenCV,
    # whose integer coordinates are pixel centres.
    for ui, vi, ri in zip(u - 0.5, v - 0.5, r):
        if -ri < ui < mask.shape[1] + ri and -ri < vi < mask.shape[0] + ri:
            cv2.circle(mask, (int(round(ui * scale)), int(round(vi * scale))),
                       max(int(round(ri * scale)), 1), 1, thickness=-1, lineType=cv2.LINE_8,
                       shift=_SHIFT)
    return mask.astype(bool)


def view_truth(truth: BunchTruth, seg_body: np.ndarray, depth_clean: np.ndarray, k: np.ndarray,
               cam_to_world: np.ndarray, seg_link: np.ndarray | None = None) -> BunchViewTruth:
    """Visibility and occlusion of one bunch in one rendered view.

    Args:
        truth: the bunch's ground truth at render time.
        seg_body: (H, W) body uid per pixel of the full render.
        depth_clean: (H, W) noise-free planar depth [m] of the full render (NaN = nothing).
        k: 3x3 camera matrix. cam_to_world: (4, 4) optical frame to world.
        seg_link: (H, W) link index per pixel; when given only berry pixels (the base link, -1)
            count for rule (1), not the peduncle's.
    """
    height, width = seg_body.shape
    pixels_mask = seg_body == truth.body
    if seg_link is not None:
        pixels_mask &= seg_link == -1
    pixels = int(np.count_nonzero(pixels_mask))
    pad = max(width, height) // 2
    sil_pad = silhouette(truth, k, cam_to_world, width, height, pad)
    sil = sil_pad[pad:pad + height, pad:pad + width]
    sil_total = int(np.count_nonzero(sil_pad))
    sil_in = int(np.count_nonzero(sil))
    seen = int(np.count_nonzero(sil & pixels_mask))
    occluded = 1.0 - seen / sil_in if sil_in else 1.0
    in_image = sil_in / sil_total if sil_total else 0.0

    cut_cam = _to_cam(cam_to_world, truth.cut_point[None, :])[0]
    distance = float(np.linalg.norm(cut_cam))
    cut_px = None
    cut_in = False
    if cut_cam[2] > 1e-3:
        u = k[0, 0] * cut_cam[0] / cut_cam[2] + k[0, 2]
        v = k[1, 1] * cut_cam[1] / cut_cam[2] + k[1, 2]
        cut_px = (float(u), float(v))
        cut_in = bool(EDGE_MARGIN_PX <= u <= width - EDGE_MARGIN_PX
                      and EDGE_MARGIN_PX <= v <= height - EDGE_MARGIN_PX)
    samples = np.linspace(0.0, 1.0, PEDUNCLE_SAMPLES)[:, None]
    stem = truth.peduncle_top * (1.0 - samples) + truth.peduncle_bottom * samples
    stem_cam = _to_cam(cam_to_world, stem)
    hidden = 0
    for pc in stem_cam:
        if pc[2] <= 1e-3:
            hidden += 1
            continue
        u = k[0, 0] * pc[0] / pc[2] + k[0, 2]
        v = k[1, 1] * pc[1] / pc[2] + k[1, 2]
        col, row = int(np.floor(u)), int(np.floor(v))
        if not (0 <= col < width and 0 <= row < height):
            hidden += 1
            continue
        d = depth_clean[row, col]
        if seg_body[row, col] != truth.body and np.isfinite(d) and d < pc[2] - OCCLUDER_GAP_M:
            hidden += 1
    ped_occ = hidden / PEDUNCLE_SAMPLES
    visible = bool(pixels >= min_visible_pixels(width, height) and cut_in
                   and ped_occ <= MAX_PEDUNCLE_OCCLUSION)
    return BunchViewTruth(
        index=truth.index, visible=visible, pixels=pixels, silhouette_pixels=sil_in,
        occluded_fraction=float(np.clip(occluded, 0.0, 1.0)), in_image_fraction=float(in_image),
        cut_px=cut_px, cut_in_image=cut_in, peduncle_occluded_fraction=float(ped_occ),
        camera_distance_m=distance, cut_depth_m=float(cut_cam[2]),
    )


VISIBILITY_RULE = (
    "visible = berry pixels >= max(20, 0.002*W*H) AND cut point projects inside the image "
    "(2 px margin, in front of the camera) AND <= 50 % of 7 points along the peduncle are hidden "
    "(another body > 1 cm nearer at their pixel); occluded_fraction = 1 - seen/silhouette of the "
    "projected berry discs"
)
