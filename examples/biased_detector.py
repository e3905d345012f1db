"""A user's detector, outside the package: the built-in detector with a constant bias added.

A worked example of the detector interface (docs/CONTRACTS.md §4a). Run it with

    harvest-sim run --detector examples/biased_detector.py:make_detector
    harvest-sim perceive --detector examples/biased_detector.py:make_detector

and set the bias in the scenario (``perception.detector_options``), e.g. 2 cm along the camera's
optical axis (the approach, roughly) and 1 cm down in the world:

    perception:
      detector: examples/biased_detector.py:make_detector
      detector_options: {bias_cam_m: [0.0, 0.0, 0.02], bias_world_m: [0.0, 0.0, -0.01]}

The factory receives the scenario's perception section (a pydantic model; its
``to_detector_config()`` gives ``perception.DetectorConfig``) and the options as keyword
arguments, and returns any object with ``detect(frame: perception.RgbdFrame) ->
list[perception.BunchDetection]``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from perception import BunchDetection, GrapeDetector, RgbdFrame


def _vector(name: str, value: object) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be 3 finite numbers [m]; got {value!r}")
    return v


class BiasedDetector:
    """Wraps a detector and shifts every cut point (and centroid) by a fixed offset.

    Args:
        inner: the detector to wrap (anything with ``detect(frame)``).
        bias_cam_m: offset along the camera optical axes x right, y down, z forward [m].
        bias_world_m: offset along the world axes (z up) [m].
    """

    def __init__(self, inner, bias_cam_m=(0.0, 0.0, 0.0), bias_world_m=(0.0, 0.0, 0.0)) -> None:
        self.inner = inner
        self.bias_cam = _vector("bias_cam_m", bias_cam_m)
        self.bias_world = _vector("bias_world_m", bias_world_m)

    def detect(self, frame: RgbdFrame) -> list[BunchDetection]:
        rot, t = frame.cam_to_world[:3, :3], frame.cam_to_world[:3, 3]
        k = frame.intrinsics
        out = []
        for det in self.inner.detect(frame):
            p_cam = det.peduncle_cam + self.bias_cam + rot.T @ self.bias_world
            p_world = rot @ p_cam + t
            z = p_cam[2] if abs(p_cam[2]) > 1e-9 else math.copysign(1e-9, p_cam[2])
            pixel = (k.fx * p_cam[0] / z + k.cx, k.fy * p_cam[1] / z + k.cy)
            out.append(dataclasses.replace(
                det, peduncle_cam=p_cam, peduncle_world=p_world, peduncle_px=pixel,
                centroid_world=det.centroid_world + (p_world - det.peduncle_world)))
        return out


def make_detector(perception_config, bias_cam_m=(0.0, 0.0, 0.0),
                  bias_world_m=(0.0, 0.0, 0.0)) -> BiasedDetector:
    """The factory named in ``perception.detector``: the built-in detector plus a bias."""
    return BiasedDetector(GrapeDetector(perception_config.to_detector_config()),
                          bias_cam_m=bias_cam_m, bias_world_m=bias_world_m)
