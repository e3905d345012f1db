"""Classical grape-bunch and peduncle detector on RGB-D frames (numpy + OpenCV).

Pipeline of :meth:`GrapeDetector.detect`, one pass for every configured variety:

1. **Colour and depth gate.** The image is converted to OpenCV's 8-bit Lab once; lookup tables
   built from the configured CIE L*C*h regions (:class:`_ColourLut`) give every pixel its colour
   classes (one bit per variety, one for the stem) in three ``cv2.LUT`` calls. A berry candidate
   is a pixel of any variety's colour, with enough local lightness texture (standard deviation of
   L* over about one berry) for the varieties that ask for it, and a depth inside
   ``[min_range_m, max_range_m]``. Hue separates white-green berries from leaves; texture rejects
   flat surfaces of a similar colour (berries are round and shiny, leaves flat). The union of the
   varieties runs through the steps below once; a blob holding two colours is split by colour,
   and each bunch takes the variety of most of its berry pixels (so one bunch is never reported
   twice under two colour models).
2. **Morphology.** Opening removes speckles, closing joins the berries of one bunch (kernel sizes
   from the berry radius in pixels at the measured depth; the closing runs at half resolution),
   holes are filled.
3. **Occlusion bridging.** Pixels clearly in front of the nearby berries (a leaf, another bunch)
   that lie inside a closing of the berry mask are added, so a bunch cut in two by a leaf stays one
   bunch (Ciarfuglia et al. 2023 and Coll-Ribes et al. 2023 note occlusion by leaves as the main
   failure of bunch detection in table-grape vineyards). Computed at half resolution.
4. **Connected components**, filtered by their metric area (pixels times (z/f)^2); a blob
   smaller than ``min_bunch_area_m2`` (down to ``stem_area_fraction`` of it) is kept only if a
   stem is found on it (a bunch mostly behind a leaf, its shoulders and stem showing).
5. **Splitting touching bunches**: in depth (a gap in the berry depth distribution), then in the
   image plane by the distance transform: two peaks are two bunches when the distance drops along
   the line between them (a waist), and the pixels are shared out by a watershed from the peaks.
6. **Peduncle.** In a window above each bunch's top, pixels of stem colour at the bunch's depth,
   minus wide horizontal structures (the cane), form thin components; those whose lower end
   touches the bunch's top (within about a berry radius) are stems (two of them on one blob split
   it into two bunches). A stem that ends above the bunch with the gap to the berries filled by a
   nearer surface (a leaf across the bunch's shoulders, up to ``_STEM_GAP_M``) is the bunch's stem
   too, unless other berries lie in that gap (then it is theirs); its cut point is measured
   down from its visible top with the nominal length. The cut
   point is ``cut_fraction`` of the stem's visible length down from its top, or of a nominal
   length when its top is hidden. Without a visible stem it is placed that far above the top
   centre of the bunch (fallback), with a lower confidence when the bunch's outline is partly
   under a nearer surface (the stem is then probably hidden, and the guess unreliable). The depth
   of the cut point is the median of the valid stem depths around it plus (pi/4) of the stem
   radius (surface to axis); with too few of them, the bunch's centre depth.
7. **3D.** Back-projection with K, camera to world with the frame's pose; centroid (visible surface
   mean pushed back by pi/4 of the half width: the mean depth of the front half of a cylinder),
   size, and a confidence from colour fill, stem found, depth validity and plausible size.

Everything is vectorised per image or per bunch window; no randomness (the result is a function of
the input only).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from perception import depth as pdepth
from perception.config import ColorRange, ConfigError, DetectorConfig, StemModel, VarietyModel
from perception.exceptions import InvalidFrameError
from perception.types import BunchDetection, RgbdFrame

__all__ = ["GrapeDetector"]

_LOG = logging.getLogger(__name__)

# Project's choices (internal; geometry-free constants of the algorithm):
_MIN_CANDIDATE_PX = 30  # fewer berry pixels in the image: nothing to detect
_TOP_BAND_FRACTION = 0.12  # top part of a bunch whose columns define its top centre
_STEM_TOUCH_PX = 3  # a stem component must come this close to the bunch mask [px] ...
_STEM_TOUCH_BERRY_RADII = 1.0  # ... or this many berry radii, whichever is larger
_STEM_GAP_TOP_FRACTION = 0.5  # ... and end above this fraction of the blob's height
_STEM_GAP_M = 0.14  # longest hidden stretch between a stem's end and the berries below [m]
# (a leaf across the shoulders: the simulated leaves are 10-17 cm across)
_DUPLICATE_OVERLAP = 0.3  # mask overlap (of the smaller mask) that makes two detections one
_HIDDEN_TOP_FRACTION = 0.5  # this much of the bunch top under a nearer surface: top is hidden
_OCCLUDED_BORDER_FRACTION = 0.2  # this much of the outline under a nearer surface: partly hidden
_HIDDEN_TOP_PENALTY = 0.5  # confidence factor of a fallback cut point under a hidden top
_MIXED_COLOUR_FRACTION = 0.2  # a second colour with this share of a blob's berries: split it


@dataclass
class _Blob:
    """Working state of one bunch candidate (internal)."""

    mask: np.ndarray  # (H, W) bool, full image
    bbox: tuple[int, int, int, int]  # u0, v0, u1, v1 (max exclusive)
    z: float  # median depth of its berry pixels [m]


@dataclass
class _Stem:
    """A peduncle candidate (internal); crop pixel coordinates, continuous u/v."""

    rows: np.ndarray
    cols: np.ndarray
    attach_u: float  # where it meets the bunch
    attach_v: float  # bottom edge of its lowest row
    top_v: float  # top edge of its highest visible row
    top_occluded: bool  # its upper end is hidden (by a nearer surface or the window)
    bottom_hidden: bool = False  # its lower end is behind a nearer surface (a leaf)


_STEM_BIT = np.uint8(1 << 7)  # class bit of the stem colour; bits 0..6 are the varieties
_MAX_VARIETIES = 7
_MAX_COLOUR_RANGES = 16  # range bits of the lookup tables (uint16)


def _range_pass(ranges: list[ColorRange]) -> tuple[np.ndarray, np.ndarray]:
    """Per colour range, which 8-bit L codes (256,) and which (a, b) codes (256, 256) pass.

    OpenCV's 8-bit Lab: L* = L * 100 / 255, a* = a - 128, b* = b - 128 (sRGB, D65)."""
    lum = np.arange(256, dtype=np.float32) * np.float32(100.0 / 255.0)
    ab = np.arange(256, dtype=np.float32) - 128.0
    a, b = np.meshgrid(ab, ab, indexing="ij")
    chroma, hue = cv2.cartToPolar(a, b, angleInDegrees=True)
    l_pass = np.zeros((len(ranges), 256), dtype=bool)
    ab_pass = np.zeros((len(ranges), 256, 256), dtype=bool)
    for j, c in enumerate(ranges):
        l_pass[j] = (lum >= c.lightness[0]) & (lum <= c.lightness[1])
        h0, h1 = c.hue_deg
        mh = (hue >= h0) & (hue <= h1) if h0 <= h1 else (hue >= h0) | (hue <= h1)
        if c.achromatic_below > 0.0:
            mh |= chroma < c.achromatic_below
        ab_pass[j] = mh & (chroma >= c.chroma[0]) & (chroma <= c.chroma[1])
    return l_pass, ab_pass


class _ColourLut:
    """Lookup tables from OpenCV 8-bit Lab to colour-class bits (bit i: variety i, bit 7: stem).

    A pixel is in a colour range when its L code passes the range's lightness and its (a, b)
    code passes chroma and hue; tables hold one bit per range, so one pass over the image
    classifies it for every variety and the stem at once (no per-variety L*C*h arithmetic)."""

    def __init__(self, varieties: tuple[VarietyModel, ...], stem: StemModel):
        if len(varieties) > _MAX_VARIETIES:
            raise ConfigError(
                f"at most {_MAX_VARIETIES} varieties can be detected at once; got "
                f"{len(varieties)}"
            )
        ranges: list[ColorRange] = []
        owner: list[int] = []
        for i, v in enumerate(varieties):
            ranges.extend(v.colors)
            owner.extend([1 << i] * len(v.colors))
        ranges.extend(stem.colors)
        owner.extend([int(_STEM_BIT)] * len(stem.colors))
        if len(ranges) > _MAX_COLOUR_RANGES:
            raise ConfigError(
                f"at most {_MAX_COLOUR_RANGES} colour ranges (varieties and stem together); got "
                f"{len(ranges)}"
            )
        l_pass, ab_pass = _range_pass(ranges)
        # Range bits in uint8 when they fit (the usual case), else uint16; cv2.LUT takes 256- and
        # 65536-entry tables.
        dtype = np.uint8 if len(ranges) <= 8 else np.uint16
        weights = (1 << np.arange(len(ranges), dtype=np.int64))
        self.l_bits = (weights @ l_pass.astype(np.int64)).astype(dtype)
        ab = np.tensordot(weights, ab_pass.astype(np.int64), 1)
        self.ab_bits = ab.astype(dtype).reshape(-1)
        codes = np.arange(256 if dtype == np.uint8 else 65536, dtype=np.int64)
        to_class = np.zeros(codes.shape, dtype=np.uint8)
        for j, o in enumerate(owner):
            to_class |= np.where((codes >> j) & 1, o, 0).astype(np.uint8)
        self.to_class = to_class
        self.berry_bits = np.uint8((1 << len(varieties)) - 1)

    def classify(self, lab: np.ndarray) -> np.ndarray:
        """(H, W) uint8 class bits of an (H, W, 3) uint8 Lab image."""
        lum, a, b = cv2.split(lab)
        ab = (a.astype(np.uint16) << 8) | b
        rb = cv2.bitwise_and(cv2.LUT(lum, self.l_bits), cv2.LUT(ab, self.ab_bits))
        return cv2.LUT(rb, self.to_class)


def _ellipse(radius_px: float) -> np.ndarray:
    d = max(1, int(round(2.0 * radius_px)) | 1)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))


def _close_half(m8: np.ndarray, radius_px: float) -> np.ndarray:
    """Morphological closing by an ellipse of ``radius_px`` (full-resolution px), computed at half
    resolution (2x2 max-pooling, half radius) for speed; the input pixels are always kept.

    The closing only joins the berries of a bunch, so its outline may be a pixel coarser."""
    if radius_px < 3.0:
        return cv2.morphologyEx(m8, cv2.MORPH_CLOSE, _ellipse(radius_px))
    h, w = m8.shape
    pooled = cv2.dilate(m8, np.ones((2, 2), np.uint8), anchor=(0, 0))[::2, ::2]
    closed = cv2.morphologyEx(np.ascontiguousarray(pooled), cv2.MORPH_CLOSE,
                              _ellipse(0.5 * radius_px))
    # Only where the pooled mask grew: those cells are filled at full resolution.
    grown = cv2.resize(closed & ~pooled, (2 * closed.shape[1], 2 * closed.shape[0]),
                       interpolation=cv2.INTER_NEAREST)[:h, :w]
    return m8 | grown


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """Fill the holes of a binary mask (background not connected to the image border)."""
    m8 = mask.astype(np.uint8)
    padded = np.pad(m8, 1)
    flood = padded.copy()
    ff_mask = np.zeros((padded.shape[0] + 2, padded.shape[1] + 2), np.uint8)
    cv2.floodFill(flood, ff_mask, (0, 0), 1)
    holes = flood[1:-1, 1:-1] == 0
    return mask | holes


def _suppress_duplicates(dets: list[BunchDetection]) -> list[BunchDetection]:
    """Keep the most confident of detections whose masks overlap by more than
    ``_DUPLICATE_OVERLAP`` of the smaller one (the same bunch found by two colour models)."""
    if len(dets) < 2:
        return dets
    kept: list[BunchDetection] = []
    for d in sorted(dets, key=lambda x: -x.confidence):
        u0, v0, u1, v1 = d.bbox_px
        area = max(1, int(np.count_nonzero(d.mask[v0:v1, u0:u1])))
        dup = False
        for e in kept:
            a0, b0, a1, b1 = e.bbox_px
            x0, y0, x1, y1 = max(u0, a0), max(v0, b0), min(u1, a1), min(v1, b1)
            if x0 >= x1 or y0 >= y1:
                continue
            inter = int(np.count_nonzero(d.mask[y0:y1, x0:x1] & e.mask[y0:y1, x0:x1]))
            e_area = max(1, int(np.count_nonzero(e.mask[b0:b1, a0:a1])))
            if inter > _DUPLICATE_OVERLAP * min(area, e_area):
                dup = True
                break
        if not dup:
            kept.append(d)
    return kept


class GrapeDetector:
    """Detect grape bunches and their peduncle cut points in an :class:`RgbdFrame`.

    Args:
        config: detector settings; :meth:`DetectorConfig.for_variety` gives the presets.

    ``detect(frame)`` returns a list of :class:`BunchDetection` sorted left to right (by peduncle
    u); an image without grapes gives ``[]``.
    """

    def __init__(self, config: DetectorConfig | None = None):
        self.config = config if config is not None else DetectorConfig()
        if not isinstance(self.config, DetectorConfig):
            raise InvalidFrameError(
                f"config must be a DetectorConfig; got {type(self.config).__name__}"
            )
        self._lut = _ColourLut(self.config.varieties, self.config.stem)
        # OpenCV builds its RGB->Lab tables on the first conversion (~50 ms, once per
        # process): do it here, at start-up, rather than inside the first frame's detect.
        cv2.cvtColor(np.zeros((1, 1, 3), np.uint8), cv2.COLOR_RGB2Lab)

    # ------------------------------------------------------------------------------------------
    def detect(self, frame: RgbdFrame) -> list[BunchDetection]:
        """Bunches of every configured variety in ``frame`` (see the module docstring)."""
        if not isinstance(frame, RgbdFrame):
            raise InvalidFrameError(f"frame must be an RgbdFrame; got {type(frame).__name__}")
        cfg = self.config
        if not np.any(frame.valid_depth):
            _LOG.warning("frame has no valid depth pixel (all NaN): no detection possible")
            return []
        lab = cv2.cvtColor(np.ascontiguousarray(frame.rgb), cv2.COLOR_RGB2Lab)
        depth = frame.depth
        with np.errstate(invalid="ignore"):
            in_range = (depth >= cfg.min_range_m) & (depth <= cfg.max_range_m)
        # Colour classes of every pixel in one pass: a lookup table over OpenCV's 8-bit Lab.
        classes = self._lut.classify(lab) * in_range.view(np.uint8)
        out = self._detect_all(frame, lab, classes, depth)
        out = _suppress_duplicates(out)
        out.sort(key=lambda d: (d.peduncle_px[0], d.peduncle_px[1]))
        return out

    # ------------------------------------------------------------------------------------------
    def _detect_all(
        self, frame: RgbdFrame, lab: np.ndarray, classes: np.ndarray, depth: np.ndarray
    ) -> list[BunchDetection]:
        """One pipeline for every variety: the berry mask is the union of the varieties' colour
        classes; each bunch takes the variety most of its berry pixels have (a bunch of two
        colours is split by colour first)."""
        cfg = self.config
        k = frame.intrinsics
        f = 0.5 * (k.fx + k.fy)
        n_var = len(cfg.varieties)
        berry = (classes & self._lut.berry_bits) > 0
        if np.count_nonzero(berry) < _MIN_CANDIDATE_PX:
            return []
        zb = depth[berry]
        z_near = float(np.percentile(zb, 2.0))
        # Work inside the bounding box of the candidates, grown by the widest reach of the later
        # steps (stem search above a bunch, occlusion bridging): the rest cannot matter.
        reach = max(cfg.stem.search_height_m, cfg.occlusion_bridge_m, cfg.stem.search_half_width_m)
        margin = int(math.ceil(reach * f / z_near)) + 2
        rows = np.flatnonzero(np.any(berry, axis=1))
        cols = np.flatnonzero(np.any(berry, axis=0))
        ov, ou = max(0, int(rows[0]) - margin), max(0, int(cols[0]) - margin)
        v_end = min(k.height, int(rows[-1]) + margin + 1)
        u_end = min(k.width, int(cols[-1]) + margin + 1)
        win = (slice(ov, v_end), slice(ou, u_end))
        depth, berry, classes = depth[win], berry[win], classes[win]
        stem_colour = (classes & _STEM_BIT) > 0
        # Berry radius in pixels at the far end of the candidates (90th percentile of depth), so
        # that the morphology keeps the smallest (farthest) berries.
        z_far = float(np.percentile(zb, 90.0))
        z_ref = float(np.median(zb))
        r_px = max(1.0, min(v.berry_radius_m for v in cfg.varieties) * f / z_far)
        textured = [i for i, v in enumerate(cfg.varieties) if v.min_texture > 0.0]
        if textured:
            # Only inside the bounding box of the textured varieties' pixels (+ the window).
            bits = np.uint8(sum(1 << i for i in textured))
            tmask = (classes & bits) > 0
            if np.any(tmask):
                tw = max(3, int(round(2.0 * r_px)) | 1)
                tr = np.flatnonzero(np.any(tmask, axis=1))
                tc = np.flatnonzero(np.any(tmask, axis=0))
                r0, r1 = max(0, tr[0] - tw), min(tmask.shape[0], tr[-1] + tw + 1)
                c0, c1 = max(0, tc[0] - tw), min(tmask.shape[1], tc[-1] + tw + 1)
                lum = lab[win][r0:r1, c0:c1, 0].astype(np.float32) * np.float32(100.0 / 255.0)
                mu = cv2.blur(lum, (tw, tw))
                var = cv2.blur(lum * lum, (tw, tw)) - mu * mu
                sub = classes[r0:r1, c0:c1].copy()
                for i in textured:
                    bit = np.uint8(1 << i)
                    flat = ((sub & bit) > 0) & (var < cfg.varieties[i].min_texture ** 2)
                    sub[flat] &= ~bit
                classes = classes.copy()
                classes[r0:r1, c0:c1] = sub
                berry = (classes & self._lut.berry_bits) > 0
        # Morphology: speckles out, berries of a bunch joined, holes filled.
        m8 = berry.view(np.uint8)
        m8 = cv2.morphologyEx(m8, cv2.MORPH_OPEN, _ellipse(0.6 * r_px))
        if np.count_nonzero(m8) < _MIN_CANDIDATE_PX:
            return []
        berry_clean = m8.view(bool) & berry
        mask = _fill_holes(_close_half(m8, 1.2 * r_px).view(bool))
        mask = self._bridge_occlusions(mask, berry_clean, depth, f, z_ref)
        blobs = self._components(mask, berry_clean, depth, k.fx, k.fy)
        if n_var > 1:
            blobs = [s for blob in blobs for s in self._split_colours(blob, classes, berry_clean,
                                                                     r_px)]
        blobs = [s for blob in blobs for s in self._split_depth(blob, berry_clean, depth)]
        dets = []
        for blob in blobs:
            stems = self._find_stems(blob, stem_colour, berry_clean, depth, f)
            for part in self._split_touching(blob, stems, f, k.fx, k.fy):
                if part is not blob:
                    stems = self._find_stems(part, stem_colour, berry_clean, depth, f)
                variety = cfg.varieties[self._majority(part, classes, berry_clean)]
                det = self._make_detection(frame, part, berry_clean, stems, depth, (ou, ov),
                                           variety)
                if det is not None:
                    dets.append(det)
        return dets

    def _majority(self, blob: _Blob, classes: np.ndarray, berry: np.ndarray) -> int:
        """Index of the variety most berry pixels of the blob belong to."""
        u0, v0, u1, v1 = blob.bbox
        sel = blob.mask[v0:v1, u0:u1] & berry[v0:v1, u0:u1]
        c = classes[v0:v1, u0:u1][sel]
        n_var = len(self.config.varieties)
        counts = [int(np.count_nonzero(c & np.uint8(1 << i))) for i in range(n_var)]
        return int(np.argmax(counts))

    def _split_colours(
        self, blob: _Blob, classes: np.ndarray, berry: np.ndarray, r_px: float
    ) -> list[_Blob]:
        """Split a blob holding two varieties (neighbouring bunches of different colours joined
        by the closing) into one blob per colour; a minority colour below
        ``_MIXED_COLOUR_FRACTION`` of the berry pixels is noise and stays."""
        u0, v0, u1, v1 = blob.bbox
        sub = blob.mask[v0:v1, u0:u1]
        sel = sub & berry[v0:v1, u0:u1]
        c = classes[v0:v1, u0:u1]
        counts = np.array([np.count_nonzero(sel & ((c & np.uint8(1 << i)) > 0))
                           for i in range(len(self.config.varieties))])
        total = max(1, int(counts.sum()))
        major = [i for i in range(len(counts)) if counts[i] >= _MIXED_COLOUR_FRACTION * total]
        if len(major) < 2:
            return [blob]
        out = []
        for i in major:
            part = (sel & ((c & np.uint8(1 << i)) > 0)).view(np.uint8)
            part = cv2.morphologyEx(part, cv2.MORPH_CLOSE, _ellipse(1.2 * r_px))
            part = _fill_holes(part.view(bool)) & sub
            n, labels, stats, _ = cv2.connectedComponentsWithStats(part.view(np.uint8), 8)
            for j in range(1, n):
                x0, y0, bw, bh, area = (int(s) for s in stats[j])
                if area < _MIN_CANDIDATE_PX:
                    continue
                full = np.zeros(blob.mask.shape, dtype=bool)
                full[v0:v1, u0:u1] = labels == j
                out.append(_Blob(full, (u0 + x0, v0 + y0, u0 + x0 + bw, v0 + y0 + bh), blob.z))
        return out or [blob]

    # ------------------------------------------------------------------------------------------
    def _bridge_occlusions(
        self, mask: np.ndarray, berry: np.ndarray, depth: np.ndarray, f: float, z_ref: float
    ) -> np.ndarray:
        """Add occluder pixels (in front of nearby berries) that a closing of the mask covers."""
        cfg = self.config
        # At half resolution: the local berry depth is a wide mean and the bridged gaps are
        # several berries across, so the full grid buys nothing here (and costs 4x).
        bridge_px = 0.5 * cfg.occlusion_bridge_m * f / z_ref
        if bridge_px < 2.0:
            return mask
        berry_h = berry[::2, ::2]
        depth_h = depth[::2, ::2]
        mask_h = mask[::2, ::2]
        # Local berry depth by normalised box filtering (mean depth of berries nearby).
        win = max(3, int(round(bridge_px)) | 1)
        w = berry_h.astype(np.float32)
        dz = np.where(berry_h, depth_h, np.float32(0.0)).astype(np.float32)
        num = cv2.blur(dz, (win, win))
        den = cv2.blur(w, (win, win))
        with np.errstate(invalid="ignore", divide="ignore"):
            occluder = (den > 1e-3) & (depth_h * den < num - cfg.occlusion_margin_m * den)
        # Rectangular kernel (separable, so cheap): tall, since a leaf across a hanging bunch
        # leaves a vertical gap; narrower across, so neighbouring bunches are not joined.
        kh = max(3, int(round(bridge_px)) | 1)
        kw = max(3, int(round(0.5 * bridge_px)) | 1)
        closed = cv2.morphologyEx(np.ascontiguousarray(mask_h).view(np.uint8), cv2.MORPH_CLOSE,
                                  np.ones((kh, kw), np.uint8))
        added_h = (closed.view(bool) & occluder & ~mask_h).view(np.uint8)
        if not np.any(added_h):
            return mask
        added = cv2.resize(added_h, (2 * added_h.shape[1], 2 * added_h.shape[0]),
                           interpolation=cv2.INTER_NEAREST)[: mask.shape[0], : mask.shape[1]]
        return _fill_holes(mask | added.view(bool))

    def _components(
        self, mask: np.ndarray, berry: np.ndarray, depth: np.ndarray, fx: float, fy: float
    ) -> list[_Blob]:
        cfg = self.config
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), 8)
        blobs = []
        for i in range(1, n):
            u0, v0, bw, bh, area = (int(x) for x in stats[i])
            sub = labels[v0:v0 + bh, u0:u0 + bw] == i
            zb = depth[v0:v0 + bh, u0:u0 + bw][sub & berry[v0:v0 + bh, u0:u0 + bw]]
            zb = zb[np.isfinite(zb)]
            if zb.size == 0:
                continue
            z = float(np.median(zb))
            area_m2 = area * (z / fx) * (z / fy)
            # Smaller blobs pass only when a stem is found on them (checked in _make_detection).
            if area_m2 < cfg.stem_area_fraction * cfg.min_bunch_area_m2:
                continue
            full = np.zeros(mask.shape, dtype=bool)
            full[v0:v0 + bh, u0:u0 + bw] = sub
            blobs.append(_Blob(mask=full, bbox=(u0, v0, u0 + bw, v0 + bh), z=z))
        return blobs

    def _split_depth(self, blob: _Blob, berry: np.ndarray, depth: np.ndarray) -> list[_Blob]:
        """Split a blob whose berry depths have a gap > depth_split_m (bunch behind a bunch)."""
        cfg = self.config
        u0, v0, u1, v1 = blob.bbox
        sub = blob.mask[v0:v1, u0:u1]
        dsub = depth[v0:v1, u0:u1]
        sel = sub & berry[v0:v1, u0:u1] & np.isfinite(dsub)
        zs = np.sort(dsub[sel])
        if zs.size < 2 * _MIN_CANDIDATE_PX:
            return [blob]
        # Ignore the 2 % tails (mixed pixels at the silhouette) when looking for the gap.
        lo, hi = int(0.02 * zs.size), int(0.98 * zs.size)
        core = zs[lo:hi]
        gaps = np.diff(core)
        j = int(np.argmax(gaps)) if gaps.size else 0
        if gaps.size == 0 or gaps[j] < cfg.depth_split_m:
            return [blob]
        z_cut = 0.5 * (core[j] + core[j + 1])
        near = sel & (dsub <= z_cut)
        far = sel & (dsub > z_cut)
        out = []
        for part in (near, far):
            # Grow the berry pixels of each layer back over the blob (closing), keep the layer.
            grown = cv2.morphologyEx(part.astype(np.uint8), cv2.MORPH_CLOSE, _ellipse(3.0))
            grown = _fill_holes(grown.astype(bool)) & sub
            n, labels, stats, _ = cv2.connectedComponentsWithStats(grown.astype(np.uint8), 8)
            for i in range(1, n):
                comp = labels == i
                zc = dsub[comp & part]
                if zc.size < _MIN_CANDIDATE_PX:
                    continue
                full = np.zeros(blob.mask.shape, dtype=bool)
                full[v0:v1, u0:u1] = comp
                x0, y0, bw, bh = (int(s) for s in stats[i, :4])
                out.append(_Blob(full, (u0 + x0, v0 + y0, u0 + x0 + bw, v0 + y0 + bh),
                                 float(np.median(zc))))
        return out or [blob]

    def _split_touching(
        self, blob: _Blob, stems: list[_Stem], f: float, fx: float, fy: float
    ) -> list[_Blob]:
        """Split side-by-side bunches: seeded by their stems when a blob carries several,
        otherwise at a waist of the distance transform; pixels shared out by a watershed."""
        cfg = self.config
        u0, v0, u1, v1 = blob.bbox
        min_peak = cfg.split_min_peak_m * f / blob.z
        if len(stems) >= 2:
            seeds = sorted(stems, key=lambda st: st.attach_u)
            spread = seeds[-1].attach_u - seeds[0].attach_u
            if spread >= 2.0 * min_peak:
                pts = [(st.attach_u - u0, st.attach_v - v0 + min_peak) for st in seeds]
                return self._watershed(blob, pts, [0.5 * min_peak] * len(pts), fx, fy)
        sub = np.pad(blob.mask[v0:v1, u0:u1], 2).astype(np.uint8)
        dist = cv2.distanceTransform(sub, cv2.DIST_L2, 5)
        if float(dist.max()) < 2.0 * min_peak:
            return [blob]  # too small to hold two bunches side by side
        ksz = max(3, int(round(2.0 * min_peak)) | 1)
        dil = cv2.dilate(dist, np.ones((ksz, ksz), np.uint8))
        peaks = (dist >= dil - 1e-6) & (dist >= min_peak)
        n, _, _, cents = cv2.connectedComponentsWithStats(peaks.astype(np.uint8), 8)
        if n <= 2:
            return [blob]
        pts = [(float(c[0]), float(c[1])) for c in cents[1:]]
        vals = [float(dist[int(round(y)), int(round(x))]) for x, y in pts]
        # Peaks in decreasing height; one joins an earlier peak unless a waist separates them.
        kept: list[int] = []
        for i in np.argsort(vals)[::-1]:
            separate = True
            for j in kept:
                m = max(2, int(math.hypot(pts[i][0] - pts[j][0], pts[i][1] - pts[j][1])))
                xs = np.linspace(pts[i][0], pts[j][0], m).round().astype(int)
                ys = np.linspace(pts[i][1], pts[j][1], m).round().astype(int)
                if float(dist[ys, xs].min()) >= cfg.split_saddle_ratio * min(vals[i], vals[j]):
                    separate = False
                    break
            if separate:
                kept.append(int(i))
        if len(kept) <= 1:
            return [blob]
        seeds = [(pts[i][0] - 2, pts[i][1] - 2) for i in kept]  # undo the padding
        return self._watershed(blob, seeds, [0.5 * vals[i] for i in kept], fx, fy)

    def _watershed(
        self, blob: _Blob, seeds: list[tuple[float, float]], radii: list[float], fx: float,
        fy: float,
    ) -> list[_Blob]:
        """Share the blob's pixels among seed discs (blob-local (x, y) px) by a watershed on the
        distance transform (fronts meet at the waists)."""
        cfg = self.config
        u0, v0, u1, v1 = blob.bbox
        pad = 2
        sub = np.pad(blob.mask[v0:v1, u0:u1], pad).astype(np.uint8)
        dist = cv2.distanceTransform(sub, cv2.DIST_L2, 5)
        markers = np.zeros(sub.shape, np.int32)
        markers[sub == 0] = 1  # background label
        yy, xx = np.ogrid[: sub.shape[0], : sub.shape[1]]
        for lab, ((x, y), r) in enumerate(zip(seeds, radii), start=2):
            disc = (xx - (x + pad)) ** 2 + (yy - (y + pad)) ** 2 <= max(1.0, r) ** 2
            markers[disc & (sub > 0)] = lab
        land = cv2.normalize(-dist, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        cv2.watershed(cv2.merge([land, land, land]), markers)
        out = []
        for lab in range(2, 2 + len(seeds)):
            part = (markers == lab)[pad:-pad, pad:-pad].astype(np.uint8)
            part = cv2.morphologyEx(part, cv2.MORPH_OPEN, _ellipse(1.0))
            ys, xs = np.nonzero(part)
            if ys.size * (blob.z / fx) * (blob.z / fy) < cfg.min_bunch_area_m2:
                continue
            full = np.zeros(blob.mask.shape, dtype=bool)
            full[v0:v1, u0:u1] = part.astype(bool)
            out.append(_Blob(full, (u0 + int(xs.min()), v0 + int(ys.min()),
                                    u0 + int(xs.max()) + 1, v0 + int(ys.max()) + 1), blob.z))
        return out or [blob]

    def _top_hidden(
        self, sub: np.ndarray, depth: np.ndarray, u0: int, v0: int, z: float
    ) -> bool:
        """True when most of the central top edge of the blob lies under a nearer surface."""
        cols_any = np.flatnonzero(np.any(sub, axis=0))
        if cols_any.size == 0:
            return False
        lo, hi = np.percentile(cols_any, [25.0, 75.0])
        cols = cols_any[(cols_any >= lo) & (cols_any <= hi)]
        top_rows = np.argmax(sub[:, cols], axis=0) + v0
        probe = top_rows - 3  # a few pixels above the edge
        ok = probe >= 0
        if not np.any(ok):
            return False
        dz = depth[probe[ok], cols[ok] + u0]
        with np.errstate(invalid="ignore"):
            nearer = dz < z - self.config.occlusion_margin_m
        return float(np.mean(nearer)) >= _HIDDEN_TOP_FRACTION

    def _occluded_border(self, blob: _Blob, depth: np.ndarray, z: float) -> float:
        """Fraction of the pixels just outside the blob's outline that are nearer surfaces."""
        u0, v0, u1, v1 = blob.bbox
        h, w = depth.shape
        pad = 4
        y0, y1, x0, x1 = max(0, v0 - pad), min(h, v1 + pad), max(0, u0 - pad), min(w, u1 + pad)
        m = blob.mask[y0:y1, x0:x1].view(np.uint8)
        kernel = np.ones((2 * pad + 1, 2 * pad + 1), np.uint8)
        ring = cv2.dilate(m, kernel).view(bool) & ~m.view(bool)
        dz = depth[y0:y1, x0:x1][ring]
        dz = dz[np.isfinite(dz)]
        if dz.size == 0:
            return 0.0
        return float(np.mean(dz < z - self.config.occlusion_margin_m))

    # ------------------------------------------------------------------------------------------
    def _find_stems(
        self, blob: _Blob, stem_colour: np.ndarray, berry: np.ndarray, depth: np.ndarray,
        f: float,
    ) -> list[_Stem]:
        """Thin stem-coloured components above the blob whose lower end touches it."""
        cfg, st = self.config, self.config.stem
        h, w = depth.shape
        s = f / blob.z
        u0, v0, u1, v1 = blob.bbox
        v_lo = max(0, int(v0 - st.search_height_m * s))
        v_hi = min(h, int(v0 + 0.5 * (v1 - v0)) + 1)
        m = int(st.search_half_width_m * s * 0.5)
        u_lo, u_hi = max(0, u0 - m), min(w, u1 + m)
        if v_hi - v_lo < 3 or u_hi - u_lo < 3:
            return []
        win = (slice(v_lo, v_hi), slice(u_lo, u_hi))
        with np.errstate(invalid="ignore"):
            near = np.abs(depth[win] - blob.z) <= st.max_depth_offset_m
        bmask = blob.mask[win]
        cand = stem_colour[win] & near & ~bmask & ~berry[win]
        if np.count_nonzero(cand) < 3:
            return []
        width_px = max(2.0, st.max_width_m * s)
        # Wide horizontal structures (the cane) out: what survives a horizontal opening is wide.
        hlen = int(round(1.5 * width_px)) | 1
        c8 = cand.view(np.uint8)
        wide = cv2.morphologyEx(c8, cv2.MORPH_OPEN, np.ones((1, hlen), np.uint8))
        wide = cv2.dilate(wide, np.ones((3, 3), np.uint8))
        thin = cand & ~wide.view(bool)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(thin.view(np.uint8), 8)
        if n <= 1:
            return []
        # Touch tolerance about one berry radius: the topmost berries under the stem are often in
        # the shade of the shoulders and fall out of the colour mask.
        r_berry = min(v.berry_radius_m for v in cfg.varieties)
        touch_px = max(_STEM_TOUCH_PX, int(round(_STEM_TOUCH_BERRY_RADII * r_berry * s)))
        t = 2 * touch_px + 1
        touch = cv2.dilate(bmask.view(np.uint8), np.ones((t, t), np.uint8)).view(bool)
        # The stem must meet the bunch in the blob's top part (not along its side).
        top_rows = int(v0 + max(3.0, 0.3 * (v1 - v0))) - v_lo
        touch[max(0, top_rows):] = False
        min_len = st.min_length_m * s
        occl = cfg.occlusion_margin_m
        gap_px = _STEM_GAP_M * s
        # Highest blob row per column (window coordinates; -1 where the column is empty).
        has = np.any(bmask, axis=0)
        first = np.where(has, np.argmax(bmask, axis=0), -1)
        out = []
        for i in range(1, n):
            x0, y0, bw, bh, area = (int(x) for x in stats[i])
            if bh < min_len or area / max(bh, 1) > width_px:
                continue
            comp = labels[y0:y0 + bh, x0:x0 + bw] == i
            rows, cols = np.nonzero(comp)
            rows, cols = rows + y0, cols + x0
            touching = bool(np.any(comp & touch[y0:y0 + bh, x0:x0 + bw]))
            low = rows >= rows.max() - 2
            bottom_hidden = False
            if not touching:
                # A leaf across the top of the bunch: the stem shows above it, the berries
                # below it. Accept when the stem ends above the blob, within its columns, the gap
                # is short and a nearer surface fills it.
                c_low = int(np.median(cols[low]))
                r_low = int(rows.max())
                lo_c, hi_c = max(0, c_low - 2), min(bmask.shape[1], c_low + 3)
                tops = first[lo_c:hi_c]
                tops = tops[tops >= 0]
                if tops.size == 0:
                    continue
                gap = int(tops.min()) - r_low - 1
                top_limit = v0 - v_lo + _STEM_GAP_TOP_FRACTION * (v1 - v0)
                if not (0 <= gap <= gap_px) or tops.min() > top_limit:
                    continue
                zs_c = depth[win][rows, cols]
                zs_c = zs_c[np.isfinite(zs_c)]
                if zs_c.size < st.min_depth_samples:
                    continue
                z_c = float(np.median(zs_c))
                if gap > 0:
                    g = depth[win][r_low + 1:r_low + 1 + gap, lo_c:hi_c]
                    # Explained gap: a nearer surface, or the stem itself in the shade (its depth).
                    with np.errstate(invalid="ignore"):
                        if float(np.mean(g < z_c + occl)) < 0.5:
                            continue
                    # Other berries in the gap (the upper part of a bunch split by a leaf, seen
                    # as its own blob): the stem hangs from those, not from this blob.
                    g_berry = berry[win][r_low + 1:r_low + 1 + gap, lo_c:hi_c]
                    if np.count_nonzero(g_berry) >= g_berry.shape[1]:
                        continue
                bottom_hidden = True
            rows, cols = rows + v_lo, cols + u_lo
            top = rows <= rows.min() + 2
            zs = depth[rows, cols]
            zs = zs[np.isfinite(zs)]
            z_stem = float(np.median(zs)) if zs.size else blob.z
            # Is the stem's upper end hidden (a nearer surface right above it)?
            r_top, c_top = int(rows.min()), int(np.median(cols[top]))
            above = depth[max(0, r_top - 4):max(0, r_top - 1), max(0, c_top - 1):c_top + 2]
            with np.errstate(invalid="ignore"):
                occluded = bool(above.size and np.any(above < z_stem - occl))
            out.append(_Stem(
                rows=rows, cols=cols, attach_u=float(np.median(cols[low])) + 0.5,
                attach_v=float(rows.max()) + 1.0, top_v=float(rows.min()),
                top_occluded=occluded or r_top <= v_lo, bottom_hidden=bottom_hidden,
            ))
        return out

    def _make_detection(
        self, frame: RgbdFrame, blob: _Blob, berry: np.ndarray, stems: list[_Stem],
        depth: np.ndarray, offset: tuple[int, int], variety: VarietyModel,
    ) -> BunchDetection | None:
        """Peduncle, 3D and confidence of one blob; arrays are the crop at ``offset`` (u, v)."""
        cfg, st = self.config, self.config.stem
        k = frame.intrinsics
        f = 0.5 * (k.fx + k.fy)
        ou, ov = offset
        u0, v0, u1, v1 = blob.bbox
        sub = blob.mask[v0:v1, u0:u1]
        dsub = depth[v0:v1, u0:u1]
        bsub = berry[v0:v1, u0:u1] & sub
        valid = sub & np.isfinite(dsub)
        zsel = bsub & np.isfinite(dsub)
        if np.count_nonzero(zsel) < _MIN_CANDIDATE_PX:
            return None
        z = float(np.median(dsub[zsel]))
        width_m = (u1 - u0) * z / k.fx
        height_m = (v1 - v0) * z / k.fy
        area_m2 = np.count_nonzero(sub) * (z / k.fx) * (z / k.fy)
        # A bunch mostly behind a leaf shows little berry area; its stem vouches for it.
        min_area = cfg.min_bunch_area_m2 * (cfg.stem_area_fraction if stems else 1.0)
        if not (min_area <= area_m2 <= cfg.max_bunch_area_m2):
            return None
        s = f / z  # pixels per metre at the bunch
        # Bunch centre: mean of the visible berry surface, pushed back by (pi/4) * half width.
        rows, cols = np.nonzero(zsel)
        surf = pdepth.deproject(cols + (u0 + ou + 0.5), rows + (v0 + ov + 0.5), dsub[rows, cols], k)
        centre_cam = surf.mean(axis=0)
        centre_cam = centre_cam + np.array([0.0, 0.0, 0.25 * math.pi * 0.5 * width_m])
        # Top centre of the bunch.
        ys, xs = np.nonzero(sub)
        v_top = int(ys.min())
        band = ys <= v_top + max(2, int(_TOP_BAND_FRACTION * (v1 - v0)))
        u_top = float(xs[band].mean()) + u0 + 0.5
        nominal_px = st.nominal_length_m * s
        stem = max(stems, key=lambda c: (c.attach_v - c.top_v) - 0.5 * abs(c.attach_u - u_top),
                   default=None)
        z_ped = None
        if stem is not None:
            # Cut point: cut_fraction of the stem's length down from its top. The length is the
            # visible one unless the top is hidden or the visible part is implausibly long.
            visible = stem.attach_v - stem.top_v
            length = visible - (0.0 if stem.top_occluded else st.top_overlap_m * s)
            if visible > st.max_length_m * s or (stem.top_occluded and visible < nominal_px):
                length = nominal_px
            v_cut = stem.attach_v - (1.0 - st.cut_fraction) * length
            if stem.bottom_hidden:
                # Lower end behind a leaf: measure down from the visible top (or, if that is
                # hidden too, take the middle of what is seen).
                if stem.top_occluded:
                    v_cut = 0.5 * (stem.top_v + stem.attach_v)
                else:
                    v_cut = stem.top_v + st.top_overlap_m * s + st.cut_fraction * nominal_px
            near_rows = np.abs(stem.rows + 0.5 - v_cut) <= max(2.0, 0.1 * length)
            if not np.any(near_rows):  # cut point above the visible stem: follow its top
                near_rows = stem.rows <= stem.rows.min() + 2
            u_cut = float(np.median(stem.cols[near_rows])) + 0.5
            # Robust stem depth: median of valid stem depths near the cut row (+ radius: axis).
            win_rows = np.abs(stem.rows + 0.5 - v_cut) <= max(3.0, 0.25 * length)
            if np.count_nonzero(win_rows) < st.min_depth_samples:
                win_rows = np.ones(stem.rows.shape, dtype=bool)
            zs = depth[stem.rows[win_rows], stem.cols[win_rows]]
            zs = zs[np.isfinite(zs) & (np.abs(zs - z) <= st.max_depth_offset_m)]
            if zs.size >= st.min_depth_samples:
                z_ped = float(np.median(zs)) + 0.25 * math.pi * st.radius_m
        else:
            u_cut, v_cut = u_top, v_top + v0 - (1.0 - st.cut_fraction) * nominal_px
        top_hidden = stem is None and (
            self._top_hidden(sub, depth, u0, v0, z)
            or self._occluded_border(blob, depth, z) >= _OCCLUDED_BORDER_FRACTION
        )
        if z_ped is None:
            z_ped = float(centre_cam[2])
        u_cut, v_cut = u_cut + ou, v_cut + ov  # crop -> image coordinates
        ped_cam = pdepth.deproject(u_cut, v_cut, z_ped, k)
        t = frame.cam_to_world
        ped_world = pdepth.transform_points(t, ped_cam)
        centroid_world = pdepth.transform_points(t, centre_cam)
        # Confidence (weights: project's choice, in the config).
        w_fill, w_stem, w_depth, w_size = cfg.confidence_weights
        n_mask = max(1, int(np.count_nonzero(sub)))
        c_fill = min(1.0, np.count_nonzero(bsub) / n_mask / 0.8)  # 80 % berry pixels = full
        c_depth = np.count_nonzero(valid) / n_mask
        c_size = float(
            cfg.plausible_width_m[0] <= width_m <= cfg.plausible_width_m[1]
            and cfg.plausible_height_m[0] <= height_m <= cfg.plausible_height_m[1]
        )
        conf = w_fill * c_fill + w_stem * float(stem is not None) + w_depth * c_depth
        conf += w_size * c_size
        if top_hidden:  # the fallback cut point is a guess behind an occluder
            conf *= _HIDDEN_TOP_PENALTY
        conf = float(np.clip(conf, 0.0, 1.0))
        if conf < cfg.min_confidence:
            _LOG.debug("bunch at u=%.0f dropped: confidence %.2f", u_top + ou, conf)
            return None
        full_mask = np.zeros(k.shape, dtype=bool)
        full_mask[ov:ov + blob.mask.shape[0], ou:ou + blob.mask.shape[1]] = blob.mask
        return BunchDetection(
            mask=full_mask,
            peduncle_px=(u_cut, v_cut),
            peduncle_cam=ped_cam,
            peduncle_world=ped_world,
            centroid_world=centroid_world,
            size_m=(width_m, height_m),
            confidence=conf,
            variety=variety.name,
            stem_found=stem is not None,
            bbox_px=(u0 + ou, v0 + ov, u1 + ou, v1 + ov),
        )
