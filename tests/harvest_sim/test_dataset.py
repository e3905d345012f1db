"""`harvest-sim dataset`: a small dataset written and read back; its labels agree with the
rendered segmentation and the ground truth of the same seed rendered again."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import pytest

from harvest_sim.cli import main
from harvest_sim.commands.dataset import rle_decode, rle_encode
from harvest_sim.scenario import load_scenario
from harvest_sim.world import World


def test_rle_round_trip() -> None:
    rng = np.random.default_rng(0)
    for mask in (rng.random((7, 5)) < 0.4, np.ones((3, 4), bool), np.zeros((2, 2), bool)):
        rle = rle_encode(mask)
        assert sum(rle["counts"]) == mask.size
        np.testing.assert_array_equal(rle_decode(rle), mask)
    # COCO's convention: column-major, first run counts zeros
    assert rle_encode(np.array([[1, 0], [1, 1]], bool))["counts"] == [0, 2, 1, 1]


def test_dataset_written_and_read_back_matches_render_and_truth(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    assert main(["dataset", "harvest_single_arm", "--seeds", "3:5", "--out", str(out),
                 "--size", "160x120", "--yolo", "--no-progress"]) == 0
    assert check_dataset(out, (3, 4), 160, 120) > 10


def check_dataset(out: Path, seeds: tuple[int, ...], width: int, height: int) -> int:
    """Read a dataset of ``harvest_single_arm`` back and check it against the same seeds
    rendered again; returns the number of keypoints checked (also usable on a big dataset)."""
    coco = json.loads((out / "annotations.json").read_text())
    assert coco["categories"][0]["keypoints"] == ["peduncle_top", "cut_point", "bunch_top"]
    scenario = load_scenario("harvest_single_arm")
    camera = scenario.camera.model_copy(update={"width": width, "height": height})
    views = scenario.camera.scan.views
    assert len(coco["images"]) == len(seeds) * views
    assert coco["info"]["images"] == len(coco["images"]) and coco["annotations"]
    by_image: dict[int, list[dict]] = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    checked_kp = 0
    for seed in seeds:
        client = p.connect(p.DIRECT)
        try:
            world = World.build(client, scenario.world, camera, seed=seed, robot=scenario.robot)
            frames = world.scan()
            truths = {t.index: t for t in world.ground_truth()}
        finally:
            p.disconnect(client)
        for k, frame in enumerate(frames):
            img = next(i for i in coco["images"] if i["seed"] == seed and i["view"] == k)
            rgb = cv2.imread(str(out / img["file_name"]))[..., ::-1]
            np.testing.assert_array_equal(rgb, frame.rgb)
            depth = cv2.imread(str(out / img["depth_file"]), cv2.IMREAD_UNCHANGED)
            assert depth.dtype == np.uint16
            valid = np.isfinite(frame.depth)
            np.testing.assert_array_equal(depth[~valid], 0)
            assert np.max(np.abs(depth[valid] / 1000.0 - frame.depth[valid])) <= 0.0005 + 1e-6
            masks = cv2.imread(str(out / img["mask_file"]), cv2.IMREAD_UNCHANGED)
            np.testing.assert_allclose(np.array(img["K"]), frame.K)
            np.testing.assert_allclose(np.array(img["cam_to_world"]), frame.cam_to_world)
            anns = by_image.get(img["id"], [])
            seen_ids = set()
            for a in anns:
                bunch = a["attributes"]["bunch_id"]
                seen_ids.add(bunch)
                truth = truths[bunch]
                rendered = (frame.seg_body == truth.body) & (frame.seg_link == -1)
                mask = rle_decode(a["segmentation"])
                np.testing.assert_array_equal(mask, rendered)
                np.testing.assert_array_equal(masks == bunch + 1, rendered)
                rows, cols = np.nonzero(mask)
                assert a["bbox"] == [cols.min(), rows.min(), cols.max() - cols.min() + 1,
                                     rows.max() - rows.min() + 1]
                assert a["area"] == int(mask.sum())
                kp = np.array(a["keypoints"], float).reshape(3, 3)
                k_mat, pose = np.array(img["K"]), np.array(img["cam_to_world"])
                for (u, v, vis), point in zip(kp, (truth.peduncle_top, truth.cut_point,
                                                   truth.peduncle_bottom)):
                    if vis == 0:
                        continue
                    pc = pose[:3, :3].T @ (point - pose[:3, 3])
                    assert (u, v) == pytest.approx((k_mat[0, 0] * pc[0] / pc[2] + k_mat[0, 2],
                                                    k_mat[1, 1] * pc[1] / pc[2] + k_mat[1, 2]),
                                                   abs=1e-6)
                    checked_kp += 1
            # every bunch with berry pixels in the render is annotated, and no other
            rendered_ids = {i for i, t in truths.items()
                            if np.any((frame.seg_body == t.body) & (frame.seg_link == -1))}
            assert seen_ids == rendered_ids
            labels = (out / "labels" / Path(img["file_name"]).with_suffix(".txt").name)
            lines = labels.read_text().splitlines()
            assert len(lines) == len(anns)
            for line in lines:
                vals = [float(x) for x in line.split()]
                assert vals[0] == 0 and len(vals) == 14 and all(0 <= x <= 1 for x in vals[1:5])
    assert "kpt_shape: [3, 3]" in (out / "data.yaml").read_text()
    return checked_kp
