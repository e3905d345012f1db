"""Fuse bunch detections from several views (a head scan) into one estimate per bunch.

Association is greedy on 3D distance between peduncle points in the world frame: views are taken
in order; each view's detections are matched to the current fused bunches by increasing distance,
one-to-one (a bunch cannot appear twice in one view), within ``merge_radius_m``; unmatched
detections start new bunches. The fused peduncle, centroid and size are confidence-weighted means
of the observations, and every observation is kept. When every observation of a bunch carries a 3x3
covariance (``BunchDetection.covariance``), the fused cut point is the inverse-covariance
(information) weighted mean instead, and the fused bunch carries the fused covariance
``(sum C_i^-1)^-1``. Greedy nearest-first matching gives the same
result as an optimal (Hungarian) assignment whenever bunches are farther apart than twice the
merge radius, which is the case the radius should be chosen for (bunches hang >= 10 cm apart, a
peduncle estimate errs by about a centimetre).

Fragments: a leaf across a bunch can leave its lower part as a separate detection without a stem,
whose fallback cut point lies a bunch-length below the real one. After association, a fused
bunch that no view saw with a stem and whose cut point lies inside the hanging volume of a bunch
seen with a stem (below its cut point by at most its height, within half its width of its
vertical axis, plus ``FRAGMENT_MARGIN_M``; world z up, REP-103) is absorbed into it: its
observations are kept, but do not move the fused cut point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from perception.exceptions import PerceptionError
from perception.types import BunchDetection

__all__ = ["FusedBunch", "Observation", "fuse_detections"]

#: Default association radius [m] (project's choice: a few times the single-view peduncle error,
#: well under the spacing of bunches along a cane).
DEFAULT_MERGE_RADIUS_M = 0.05
# Weight floor so a zero-confidence observation still counts a little (project's choice).
_MIN_WEIGHT = 1e-3
#: Slack around a bunch's extent within which a stemless detection counts as a fragment of it [m]
#: (project's choice: about one berry diameter and a half).
FRAGMENT_MARGIN_M = 0.03
#: Added to the diagonal of each covariance before it is inverted [m^2] (project's choice: a
#: 0.1 mm standard deviation, so a perfect detector's zero covariance stays invertible).
COVARIANCE_FLOOR_M2 = 1e-8


@dataclass(frozen=True, eq=False)
class Observation:
    """One detection of a fused bunch: the view it came from and the detection itself."""

    view_index: int
    detection: BunchDetection


@dataclass(frozen=True, eq=False)
class FusedBunch:
    """One bunch seen in one or more views.

    Attributes:
        peduncle_world: (3,) confidence-weighted mean cut point [m], world frame.
        centroid_world: (3,) confidence-weighted mean bunch centre [m], world frame.
        size_m: confidence-weighted mean (width, height) [m].
        confidence: 1 - prod(1 - c_i) over the observations (independent evidence).
        variety: variety of the most confident observation.
        observations: every (view, detection) pair, in view order.
        spread_m: RMS distance of the observations' cut points from the fused one [m]
            (0 for a single view): a measure of how well the views agree.
        covariance: (3, 3) fused covariance of ``peduncle_world`` [m^2] when every observation
            had one (inverse-covariance fusion), else None.
    """

    peduncle_world: np.ndarray
    centroid_world: np.ndarray
    size_m: tuple[float, float]
    confidence: float
    variety: str
    observations: tuple[Observation, ...]
    spread_m: float
    covariance: np.ndarray | None = None

    @property
    def n_views(self) -> int:
        """Number of views the bunch was seen in."""
        return len(self.observations)

    @property
    def stem_found(self) -> bool:
        """True if any view saw the peduncle itself."""
        return any(o.detection.stem_found for o in self.observations)


def _weighted_fuse(observations: list[Observation]) -> FusedBunch:
    dets = [o.detection for o in observations]
    # A view that saw the stem is trusted over one that placed the cut point by the fallback.
    w = np.array([max(d.confidence, _MIN_WEIGHT) for d in dets])
    if any(d.stem_found for d in dets):
        w = w * np.array([1.0 if d.stem_found else 0.1 for d in dets])
    w = w / w.sum()
    ped = np.sum(w[:, None] * np.array([d.peduncle_world for d in dets]), axis=0)
    cov = None
    if all(d.covariance is not None for d in dets):
        info = [np.linalg.inv(d.covariance + COVARIANCE_FLOOR_M2 * np.eye(3)) for d in dets]
        cov = np.linalg.inv(np.sum(info, axis=0))
        cov = 0.5 * (cov + cov.T)
        ped = cov @ np.sum([i @ d.peduncle_world for i, d in zip(info, dets)], axis=0)
    cen = np.sum(w[:, None] * np.array([d.centroid_world for d in dets]), axis=0)
    size = np.sum(w[:, None] * np.array([d.size_m for d in dets]), axis=0)
    spread = float(np.sqrt(np.mean([np.sum((d.peduncle_world - ped) ** 2) for d in dets])))
    conf = 1.0 - float(np.prod([1.0 - d.confidence for d in dets]))
    best = max(dets, key=lambda d: d.confidence)
    return FusedBunch(
        peduncle_world=ped, centroid_world=cen, size_m=(float(size[0]), float(size[1])),
        confidence=conf, variety=best.variety, observations=tuple(observations),
        spread_m=spread, covariance=cov,
    )


def fuse_detections(
    views: Sequence[Sequence[BunchDetection]], merge_radius_m: float = DEFAULT_MERGE_RADIUS_M,
    absorb_fragments: bool = True,
) -> list[FusedBunch]:
    """Merge per-view detection lists into one list of bunches.

    Args:
        views: one list of detections per view (world-frame estimates must already be set, as the
            detector does from each frame's ``cam_to_world``). Empty views are fine.
        merge_radius_m: two cut points closer than this [m] can be the same bunch; > 0.
        absorb_fragments: fold stemless fragments into the bunch they hang inside (see the
            module docstring).

    Returns:
        Fused bunches ordered by first appearance (view, then order within the view).
    """
    r = float(merge_radius_m)
    if not (math.isfinite(r) and r > 0.0):
        raise PerceptionError(
            f"merge_radius_m must be a finite number > 0 m; got {merge_radius_m!r}"
        )
    if isinstance(views, BunchDetection) or not isinstance(views, Sequence):
        raise PerceptionError(
            "views must be a sequence of per-view detection lists, e.g. [detector.detect(f) for f "
            f"in frames]; got {type(views).__name__}"
        )
    groups: list[list[Observation]] = []
    centres: list[np.ndarray] = []
    for vi, dets in enumerate(views):
        if isinstance(dets, BunchDetection) or not isinstance(dets, Sequence):
            raise PerceptionError(
                f"views[{vi}] must be a list of BunchDetection; got {type(dets).__name__}"
            )
        for j, d in enumerate(dets):
            if not isinstance(d, BunchDetection):
                raise PerceptionError(
                    f"views[{vi}][{j}] must be a BunchDetection; got {type(d).__name__}"
                )
        if not dets:
            continue
        pts = np.array([d.peduncle_world for d in dets])
        matched_det: set[int] = set()
        if centres:
            cur = np.array(centres)
            dist = np.linalg.norm(pts[:, None, :] - cur[None, :, :], axis=2)
            pairs = np.argwhere(dist <= r)
            order = np.lexsort((pairs[:, 1], pairs[:, 0], dist[pairs[:, 0], pairs[:, 1]]))
            matched_grp: set[int] = set()
            for di, gi in pairs[order]:
                if di in matched_det or gi in matched_grp:
                    continue
                matched_det.add(int(di))
                matched_grp.add(int(gi))
                groups[gi].append(Observation(vi, dets[di]))
            for gi in matched_grp:
                centres[gi] = _weighted_fuse(groups[gi]).peduncle_world
        for di, d in enumerate(dets):
            if di not in matched_det:
                groups.append([Observation(vi, d)])
                centres.append(np.array(d.peduncle_world))
    fused = [_weighted_fuse(g) for g in groups]
    return _absorb_fragments(fused, r) if absorb_fragments else fused


def _is_fragment_of(frag: FusedBunch, host: FusedBunch, merge_radius_m: float) -> bool:
    """True if ``frag``'s cut point lies in the volume ``host`` hangs in (world z up)."""
    d = frag.peduncle_world - host.peduncle_world
    drop = -float(d[2])
    lateral = math.hypot(float(d[0]), float(d[1]))
    m = FRAGMENT_MARGIN_M
    return (merge_radius_m < drop <= host.size_m[1] + m
            and lateral <= 0.5 * host.size_m[0] + m)


def _absorb_fragments(fused: list[FusedBunch], merge_radius_m: float) -> list[FusedBunch]:
    hosts = [i for i, f in enumerate(fused) if f.stem_found]
    absorbed: dict[int, list[Observation]] = {i: [] for i in hosts}
    keep = []
    for j, f in enumerate(fused):
        if not f.stem_found:
            host = next((i for i in hosts if _is_fragment_of(f, fused[i], merge_radius_m)), None)
            if host is not None:
                absorbed[host].extend(f.observations)
                continue
        keep.append(j)
    out = []
    for j in keep:
        f = fused[j]
        extra = absorbed.get(j)
        if extra:
            obs = tuple(sorted((*f.observations, *extra), key=lambda o: o.view_index))
            f = replace(f, observations=obs)
        out.append(f)
    return out
