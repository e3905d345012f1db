"""The rerun recording: the observer writes an .rrd that reads back with every stream on one
timeline; without rerun-sdk, --rerun says how to install it (exit 2)."""

from __future__ import annotations

import builtins
from pathlib import Path

import numpy as np
import pytest

from harvest_sim.cli import main
from perception.types import BunchDetection

rerun = pytest.importorskip("rerun")

from harvest_sim.rerun_log import TIMELINE, RerunRecorder, read_recording  # noqa: E402


def _pose(x: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = [x, 0.1, 1.2]
    return pose


def test_a_short_recording_reads_back(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    rec = RerunRecorder(path, "test seed 0", tick_every=2)
    phases = ["look"] * 4 + ["pre_grasp"] * 6
    for k, phase in enumerate(phases):
        rec.on_tick(0.01 * k, np.full(5, 0.1 * k), None, {"right": _pose(0.01 * k)},
                    {"right": _pose(0.5)}, phase)
    rgb = np.zeros((24, 32, 3), np.uint8)
    depth = np.full((24, 32), 0.9, np.float32)
    depth[0, 0] = np.nan
    det = BunchDetection(mask=np.ones((24, 32), bool), peduncle_px=(10.0, 5.0),
                         peduncle_cam=np.zeros(3), peduncle_world=np.array([1.0, 0.2, 1.5]),
                         centroid_world=np.zeros(3), size_m=(0.1, 0.2), confidence=0.7,
                         variety="white", bbox_px=(4, 5, 20, 22))
    k = np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]])
    rec.on_view(0.04, rgb, depth, [det], k, _pose(0.0))
    rec.on_truth(0.04, np.array([[1.0, 0.21, 1.5], [1.3, 0.2, 1.5]]), ["#0", "#1"])
    rec.on_estimates(0.05, np.array([[1.0, 0.2, 1.5]]))
    assert rec.close() == path and rec.close() == path
    streams = read_recording(path)
    # ticks 0, 2, 4, 6, 8 (1 in 2); the phase when it changes (ticks 0 and 4)
    assert streams["/robot/q"]["rows"] == 5
    texts = [row for b in streams["/robot/phase"]["batches"]
             for row in b.column("TextLog:text").to_pylist()]
    assert texts == [["look"], ["pre_grasp"]]
    for entity in ("/world/tools/right/actual", "/world/tools/right/target",
                   "/plots/tool_error_m/right", "/world/head_camera/rgb",
                   "/world/head_camera/depth", "/world/head_camera/rgb/detections",
                   "/world/cut_points/detected", "/world/cut_points/true",
                   "/world/cut_points/estimated"):
        assert entity in streams, entity
        assert TIMELINE in streams[entity]["timelines"]
    true_pts = streams["/world/cut_points/true"]["batches"][0].column("Points3D:positions")
    np.testing.assert_allclose(np.array(true_pts.to_pylist()[0]), [[1.0, 0.21, 1.5],
                                                                    [1.3, 0.2, 1.5]], atol=1e-6)


def test_rerun_option_without_the_extra_says_how_to_install(monkeypatch, capsys,
                                                            tmp_path: Path) -> None:
    real_import = builtins.__import__

    def no_rerun(name, *args, **kwargs):
        if name == "rerun" or name.startswith("rerun."):
            raise ImportError("No module named 'rerun'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_rerun)
    out = tmp_path / "run"
    assert main(["run", "--rerun", str(tmp_path / "x.rrd"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert 'pip install -e ".[rerun]"' in err
    assert not out.exists()
