"""``harvest-sim perceive [SCENARIO] [--seed N] [--out DIR] [--detector SPEC] [--appearance A]``.

Builds the scenario's world with its robot, points the head at each scan target, renders the
head RGB-D camera, runs the scenario's detector (``perception.detector``, default the built-in
:class:`perception.GrapeDetector`; :mod:`harvest_sim.detectors`) on every view, fuses the views with
:func:`perception.fusion.fuse_detections`, and scores the fused peduncle points against the
ground-truth cut points (:mod:`harvest_sim.perception_eval`). Writes ``DIR/report.json`` and one
overlay PNG per view (``DIR/overlays/view<k>.png``). Exit 0 when recall and precision reach the
goals below, 1 when they do not, 2 for bad input.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from harvest_sim.commands.arguments import check_out_dir, check_seed
from harvest_sim.perception_eval import (
    FIELD_ERROR_NOTE,
    MATCH_RADIUS_M,
    draw_overlay,
    frame_truths,
    score,
)
from harvest_sim.report import atomic_write_bytes, base_report, write_json
from harvest_sim.scenario import DEFAULT_SCENARIO, Scenario, load_scenario
from harvest_sim.world import VISIBILITY_RULE, World

logger = logging.getLogger(__name__)

#: Goals of one perceive run (task brief targets over seeds 0-19; project's choice to apply
#: them per run for the exit status).
RECALL_GOAL = 0.95
PRECISION_GOAL = 0.98


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the ``perceive`` sub-command."""
    parser = subparsers.add_parser(
        "perceive",
        help="render a head-camera scan, detect bunches and score against ground truth",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument("scenario", nargs="?", default=None,
                        help=f"scenario name or .yaml path (default: {DEFAULT_SCENARIO})")
    parser.add_argument("--seed", type=int, default=None, help="episode seed (default: scenario's)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output directory (default: runs/perceive-<scenario>-seed<N>)")
    parser.add_argument("--detector", default=None, metavar="SPEC",
                        help="builtin, oracle, package.module:factory or path/to/file.py:factory "
                             "(default: the scenario's perception.detector)")
    parser.add_argument("--appearance", choices=("clean", "field"), default=None,
                        help="world appearance preset (default: the scenario's world.appearance); "
                             "field also brings its lighting (low sun, backlight, shadows)")
    return parser


def with_appearance(scenario: Scenario, appearance: str | None) -> Scenario:
    """``scenario`` with ``world.appearance`` replaced (None: unchanged), revalidated.

    Asking for ``field`` on the command line asks for its look, so its lighting
    (appearance.FIELD_LIGHTING) replaces the scenario's; ``clean`` keeps the scenario's lighting.
    """
    if appearance is None:
        return scenario
    from harvest_sim.config.world import WorldConfig

    data = scenario.world.model_dump()
    data["appearance"] = appearance
    if appearance == "field":
        del data["lighting"]  # the preset's lighting defaults apply
    return scenario.model_copy(update={"world": WorldConfig.model_validate(data)})


def perceive(scenario: Scenario, seed: int, out_dir: Path | None = None,
             overlays: bool = True) -> dict:
    """Run one perceive episode and return the report dict (written to ``out_dir`` if given)."""
    from harvest_sim.detectors import build_detector
    from perception.fusion import fuse_detections

    # a detector that cannot load is bad input, found before anything is written or built; the
    # oracle needs the world
    detector = None if scenario.perception.detector == "oracle" else \
        build_detector(scenario, None, seed)
    report = base_report("perceive", scenario, seed)
    if out_dir is not None:
        out_dir = Path(out_dir)
        write_json(out_dir / "report.json", report)
    client = p.connect(p.DIRECT)
    try:
        world = World.build(client, scenario.world, scenario.camera, seed=seed,
                            robot=scenario.robot)
        detector = detector or build_detector(scenario, world, seed)
        frames = world.scan()
        truths = world.ground_truth()
        views_truth, per_view, view_rows = [], [], []
        for k, frame in enumerate(frames):
            t0 = time.perf_counter()
            dets = detector.detect(frame.to_rgbd(stamp=float(k)))
            detect_time = time.perf_counter() - t0
            vt = frame_truths(truths, frame)
            views_truth.append(vt)
            per_view.append(dets)
            view_rows.append({
                "index": k, "target": frame.meta.get("target"),
                "pointing_residual_rad": frame.meta.get("pointing_residual_rad"),
                "head_pan_tilt_rad": frame.head, "cam_to_world": frame.cam_to_world,
                "render_time_s": frame.render_time_s, "detect_time_s": detect_time,
                "detections": len(dets),
                "visible_gt_ids": [v.index for v in vt if v.visible],
                "gt": [v.as_dict() for v in vt],
            })
        fused = fuse_detections(per_view, merge_radius_m=scenario.perception.fusion_radius_m)
        points = np.array([f.peduncle_world for f in fused]).reshape(-1, 3)
        result = score(points, truths, views_truth, MATCH_RADIUS_M)
        matched = {row["gt_id"]: (points[row["detection"]], row["error_m"])
                   for row in result["bunches"] if row["matched"]}
        overlay_paths = []
        if out_dir is not None and overlays:
            for k, frame in enumerate(frames):
                img = draw_overlay(frame, per_view[k], truths, views_truth[k], matches=matched)
                ok, png = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
                if ok:
                    path = out_dir / "overlays" / f"view{k}.png"
                    atomic_write_bytes(path, png.tobytes())
                    overlay_paths.append(str(path.relative_to(out_dir)))
        renders = np.array([f.render_time_s for f in frames])
        detects = np.array([row["detect_time_s"] for row in view_rows])
        result.update({
            "renderer": frames[0].renderer if frames else scenario.camera.renderer,
            "renderer_requested": scenario.camera.renderer,
            "image_size": [scenario.camera.width, scenario.camera.height],
            "depth_noise": scenario.world.depth_noise.enabled,
            "views": view_rows,
            "render_time_s": {"mean": float(renders.mean()), "max": float(renders.max())},
            "detect_time_s": {"mean": float(detects.mean()), "max": float(detects.max())},
            "fused": [{"peduncle_world": f.peduncle_world, "confidence": f.confidence,
                       "variety": f.variety, "n_views": f.n_views, "spread_m": f.spread_m}
                      for f in fused],
            "visibility_rule": VISIBILITY_RULE,
            "note": _note(result),
            "goals": {"recall": RECALL_GOAL, "precision": PRECISION_GOAL},
            "overlays": overlay_paths,
            "detector": detector.stats(),
            "appearance": scenario.world.appearance,
        })
        report["perception"] = result
        report["world"] = {"build_time_s": world.build_time_s,
                           "canopy_height_m": world.layout.canopy_height,
                           "bunches": [t.as_dict() for t in truths]}
        goal = ((result["recall"] is None or result["recall"] >= RECALL_GOAL)
                and (result["precision"] is None or result["precision"] >= PRECISION_GOAL))
        report["outcome"] = "ok" if goal else "failed"
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt):  # Ctrl-C, or SIGTERM (signals.Terminated)
            report["outcome"] = "interrupted"
            report["error"] = str(exc) or "interrupted by the user (Ctrl-C)"
        else:
            report["outcome"] = "error"
            report["error"] = f"{type(exc).__name__}: {exc}"
        if out_dir is not None:
            write_json(out_dir / "report.json", report)
        raise
    finally:
        p.disconnect(client)
    if out_dir is not None:
        write_json(out_dir / "report.json", report)
    return report


def _note(result: dict) -> str:
    err = result["localization_error_m"]
    if err["median"] is None:
        return "no matched detection; " + FIELD_ERROR_NOTE
    return (f"peduncle error median {err['median'] * 1000:.1f} mm, p95 {err['p95'] * 1000:.1f} mm "
            f"in simulation; " + FIELD_ERROR_NOTE)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``harvest-sim perceive``; returns the exit status."""
    check_seed(args.seed)
    check_out_dir(args.out if args.out is not None else Path("runs"))
    from harvest_sim.detectors import with_detector

    scenario = load_scenario(args.scenario)
    scenario = with_appearance(with_detector(scenario, args.detector), args.appearance)
    seed = scenario.seed if args.seed is None else int(args.seed)
    out = args.out or Path("runs") / f"perceive-{scenario.name}-seed{seed}"
    report = perceive(scenario, seed, out)
    res = report["perception"]
    err = res["localization_error_m"]
    med = "n/a" if err["median"] is None else f"{err['median'] * 1000:.1f} mm"
    sys.stdout.write(
        f"perceive {scenario.name} seed {seed}: {res['true_positives_visible']}/"
        f"{res['bunches_visible']} visible bunches found, {res['false_positives']} false "
        f"positives, median peduncle error {med}; report: {out / 'report.json'}\n")
    return 0 if report["outcome"] == "ok" else 1
