"""``harvest-sim dataset [SCENARIO] --seeds A:B --out DIR [--yolo] [--size WxH] [--appearance A]``.

A labelled dataset from the simulator, to train a detector and plug it back in through
``perception.detector``. Per seed the scenario's world is built and the head scan rendered
(``camera.scan``, as ``harvest-sim perceive`` does); per view it writes

- ``images/<name>.png``: RGB, 8 bit;
- ``depth/<name>.png``: the camera's depth (with the scenario's depth noise) as 16-bit PNG in
  millimetres, 0 = no measurement;
- ``masks/<name>.png``: instance masks, 16 bit: bunch id + 1 on the bunch's berry pixels, 0
  elsewhere (the peduncle is labelled by keypoints, not in the mask);

and one COCO file ``annotations.json``: per image its file names, seed, view, K and
``cam_to_world`` (optical frame to world, 4x4, metres); per bunch with at least one berry pixel
in the view an annotation with its box ``[x, y, w, h]``, its mask (uncompressed COCO RLE,
column-major, starting with a run of zeros), three keypoints (peduncle top, cut point, bunch top,
each ``u, v, visibility``: 0 outside the image or behind the camera, 1 inside but hidden, 2 seen)
and attributes (bunch id, variety, occluded fraction, the perceive visibility rule's verdict,
camera distance). ``--yolo`` adds ``labels/<name>.txt`` in the YOLO pose format (class, box and
the three keypoints, normalized) and ``data.yaml``.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from harvest_sim.report import to_jsonable, write_json
from harvest_sim.scenario import DEFAULT_SCENARIO, Scenario, load_scenario

log = logging.getLogger(__name__)

DATASET_SCHEMA = "harvest-sim/dataset/1"
KEYPOINTS = ("peduncle_top", "cut_point", "bunch_top")
#: A keypoint is seen (visibility 2) when the render shows its own bunch at its pixel, or
#: nothing nearer than this in front of it [m] (project's choice: a stem radius and a half).
KEYPOINT_OCCLUSION_M = 0.005
CATEGORY = {"id": 1, "name": "grape_bunch", "supercategory": "grape",
            "keypoints": list(KEYPOINTS), "skeleton": [[1, 2], [2, 3]]}


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the ``dataset`` sub-command."""
    parser = subparsers.add_parser(
        "dataset", help="write a labelled dataset (RGB, depth, instance masks, COCO, YOLO)",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                        help=f"scenario name or .yaml path (default: {DEFAULT_SCENARIO})")
    parser.add_argument("--seeds", required=True, help="A:B (seeds A..B-1), N, or a comma list")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--yolo", action="store_true", help="also write YOLO pose labels")
    parser.add_argument("--size", default=None, metavar="WxH",
                        help="image size (default: the scenario's camera width x height)")
    parser.add_argument("--appearance", choices=("clean", "field"), default=None,
                        help="world appearance preset (default: the scenario's)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def rle_encode(mask: np.ndarray) -> dict:
    """Uncompressed COCO RLE of a bool mask: column-major runs, the first one of zeros."""
    flat = np.asarray(mask, dtype=bool).ravel(order="F").astype(np.int8)
    change = np.flatnonzero(np.diff(flat)) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        counts = [0, *counts]
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": [int(c) for c in counts]}


def rle_decode(rle: dict) -> np.ndarray:
    """The bool mask of an uncompressed COCO RLE."""
    h, w = rle["size"]
    values = np.zeros(len(rle["counts"]), dtype=bool)
    values[1::2] = True
    flat = np.repeat(values, rle["counts"])
    return flat.reshape((w, h)).T


def _parse_size(text: str | None) -> tuple[int, int] | None:
    from harvest_sim.exceptions import ScenarioError

    if text is None:
        return None
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError as exc:
        raise ScenarioError(f"--size {text!r}: allowed: WxH such as 320x240") from exc
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise ScenarioError(f"--size {text!r}: allowed: 16..4096 on each side")
    return w, h


def _keypoint(point: np.ndarray, frame, body: int) -> tuple[float, float, int]:
    """(u, v, COCO visibility) of a world point in a rendered frame."""
    pose = frame.cam_to_world
    pc = pose[:3, :3].T @ (np.asarray(point) - pose[:3, 3])
    if pc[2] <= 1e-6:
        return 0.0, 0.0, 0
    k = frame.K
    u, v = k[0, 0] * pc[0] / pc[2] + k[0, 2], k[1, 1] * pc[1] / pc[2] + k[1, 2]
    h, w = frame.seg_body.shape
    col, row = int(np.floor(u)), int(np.floor(v))
    if not (0 <= col < w and 0 <= row < h):
        return 0.0, 0.0, 0
    d = frame.depth_clean[row, col]
    seen = frame.seg_body[row, col] == body or not np.isfinite(d) or \
        d >= pc[2] - KEYPOINT_OCCLUSION_M
    return float(u), float(v), 2 if seen else 1


def view_labels(frame, truths, views) -> tuple[np.ndarray, list[dict]]:
    """The instance mask (uint16) and the COCO annotations (without ids) of one view."""
    h, w = frame.seg_body.shape
    instances = np.zeros((h, w), dtype=np.uint16)
    anns = []
    berries = frame.seg_link == -1
    for truth, view in zip(truths, views):
        mask = (frame.seg_body == truth.body) & berries
        if not mask.any():
            continue
        instances[mask] = truth.index + 1
        rows, cols = np.nonzero(mask)
        x0, y0, x1, y1 = int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1
        kps = [_keypoint(pt, frame, truth.body)
               for pt in (truth.peduncle_top, truth.cut_point, truth.peduncle_bottom)]
        anns.append({
            "category_id": CATEGORY["id"], "iscrowd": 0, "area": int(mask.sum()),
            "bbox": [x0, y0, x1 - x0, y1 - y0], "segmentation": rle_encode(mask),
            "keypoints": [c for kp in kps for c in kp],
            "num_keypoints": sum(1 for kp in kps if kp[2] > 0),
            "attributes": {"bunch_id": truth.index, "variety": truth.variety,
                           "occluded_fraction": view.occluded_fraction,
                           "visible_by_perceive_rule": view.visible,
                           "camera_distance_m": view.camera_distance_m},
        })
    return instances, anns


def _yolo_lines(anns: list[dict], w: int, h: int) -> list[str]:
    lines = []
    for a in anns:
        x, y, bw, bh = a["bbox"]
        vals = [(x + 0.5 * bw) / w, (y + 0.5 * bh) / h, bw / w, bh / h]
        kp = a["keypoints"]
        for i in range(0, len(kp), 3):
            vals += [kp[i] / w, kp[i + 1] / h, int(kp[i + 2])]
        lines.append("0 " + " ".join(f"{v:.6f}" if isinstance(v, float) else str(v)
                                     for v in vals))
    return lines


def _write_png(path: Path, image: np.ndarray) -> int:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        from harvest_sim.exceptions import HarvestSimError

        raise HarvestSimError(f"could not write {path}")
    return path.stat().st_size


def write_dataset(scenario: Scenario, seeds: list[int], out: Path, *, yolo: bool = False,
                  progress: bool = True) -> dict:
    """Render every seed's scan and write the dataset; returns the summary (also in the COCO
    ``info``)."""
    import pybullet as p

    from harvest_sim.perception_eval import frame_truths
    from harvest_sim.world import VISIBILITY_RULE, World

    out = Path(out)
    images, annotations = [], []
    n_bytes = 0
    t0 = time.perf_counter()
    bar = None
    if progress and sys.stderr is not None:
        from tqdm import tqdm

        bar = tqdm(total=len(seeds), desc="dataset", unit="seed", file=sys.stderr,
                   dynamic_ncols=True)
    for seed in seeds:
        client = p.connect(p.DIRECT)
        try:
            world = World.build(client, scenario.world, scenario.camera, seed=seed,
                                robot=scenario.robot)
            frames = world.scan()
            truths = world.ground_truth()
            for k, frame in enumerate(frames):
                name = f"seed{seed:05d}_view{k}"
                views = frame_truths(truths, frame)
                instances, anns = view_labels(frame, truths, views)
                depth_mm = np.nan_to_num(np.round(frame.depth * 1000.0), nan=0.0)
                n_bytes += _write_png(out / "images" / f"{name}.png",
                                      cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
                n_bytes += _write_png(out / "depth" / f"{name}.png",
                                      np.clip(depth_mm, 0, 65535).astype(np.uint16))
                n_bytes += _write_png(out / "masks" / f"{name}.png", instances)
                image_id = len(images) + 1
                h, w = frame.seg_body.shape
                images.append({"id": image_id, "file_name": f"images/{name}.png",
                               "depth_file": f"depth/{name}.png", "mask_file": f"masks/{name}.png",
                               "width": w, "height": h, "seed": seed, "view": k,
                               "K": frame.K, "cam_to_world": frame.cam_to_world,
                               "depth_unit_m": 0.001})
                for a in anns:
                    annotations.append({"id": len(annotations) + 1, "image_id": image_id, **a})
                if yolo:
                    label = out / "labels" / f"{name}.txt"
                    label.parent.mkdir(parents=True, exist_ok=True)
                    label.write_text("".join(line + "\n" for line in _yolo_lines(anns, w, h)))
                    n_bytes += label.stat().st_size
        finally:
            p.disconnect(client)
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{len(images)} images, {len(annotations)} bunches")
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    info = {
        "schema": DATASET_SCHEMA, "description": "harvest-sim synthetic table-grape dataset",
        "scenario": scenario.name, "appearance": scenario.world.appearance,
        "seeds": seeds, "images": len(images), "annotations": len(annotations),
        "image_size": [scenario.camera.width, scenario.camera.height],
        "visibility_rule": VISIBILITY_RULE, "keypoint_visibility":
            "0 outside the image or behind the camera, 1 hidden, 2 seen",
        "wall_time_s": wall, "time_per_image_s": wall / max(len(images), 1),
    }
    coco = {"info": info, "images": images, "annotations": annotations,
            "categories": [CATEGORY], "licenses": []}
    write_json(out / "annotations.json", to_jsonable(coco))
    n_bytes += (out / "annotations.json").stat().st_size
    if yolo:
        (out / "data.yaml").write_text(
            f"# YOLO pose dataset written by harvest-sim ({scenario.name})\n"
            f"path: {out.resolve()}\ntrain: images\nval: images\n"
            "kpt_shape: [3, 3]  # peduncle_top, cut_point, bunch_top; x, y, visibility\n"
            "flip_idx: [0, 1, 2]\nnames:\n  0: grape_bunch\n")
    info["bytes"] = n_bytes
    return info


def run(args: argparse.Namespace) -> int:
    """Entry point of ``harvest-sim dataset``; returns the exit status."""
    from harvest_sim.commands.perceive import with_appearance
    from harvest_sim.sweep import parse_seeds

    seeds = parse_seeds(args.seeds)
    size = _parse_size(args.size)
    scenario = with_appearance(load_scenario(args.scenario), args.appearance)
    if size is not None:
        camera = scenario.camera.model_copy(update={"width": size[0], "height": size[1]})
        scenario = scenario.model_copy(update={"camera": camera})
    info = write_dataset(scenario, seeds, args.out, yolo=args.yolo,
                         progress=not args.no_progress)
    sys.stdout.write(
        f"dataset {scenario.name}: {info['images']} images, {info['annotations']} bunch "
        f"annotations, {info['bytes'] / 1e6:.1f} MB, {info['time_per_image_s']:.2f} s per image; "
        f"{Path(args.out) / 'annotations.json'}\n")
    return 0
