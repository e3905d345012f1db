"""``harvest-sim bench`` section ``render``: the video made two ways, side by side in one run.

Entries (see harvest_sim/bench.py for the entry format):

* ``overview_frame`` (one 960×540 TinyRenderer overview frame of the default scenario, seed 0,
  as the inline video renders it) vs ``overview_frame_fast`` (the render workers' frame:
  harvest_sim.fast_render's ground fill), timed round-robin, and
  ``overview_frame_fast_pixels_differ`` (fraction of the pixels that differ: 0 expected);
* the README's first command (``harvest-sim run --video``, default scenario, seed 0):
  ``video_inline`` (frames rendered while simulating, the old way) vs ``video_render_1_worker``
  and ``video_render_2_workers`` (simulate at full speed recording the scene, then
  ``harvest-sim render``: the episode's wall time plus the render's), one measurement each;
  ``render_head_camera`` (the same run rendered again from the head camera on 2 workers) and
  ``video_frames_mean_abs_diff`` (the decoded frames of the inline and the rendered video
  compared: mean |Δ| in levels of 255; 0 when the frames are the same, as the H.264 encoder
  is deterministic).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

NAMES = (("overview_frame", None), ("overview_frame_fast", "overview_frame"),
         ("overview_frame_fast_pixels_differ", None), ("video_inline", None),
         ("video_render_1_worker", "video_inline"), ("video_render_2_workers", "video_inline"),
         ("render_head_camera", None), ("video_frames_mean_abs_diff", None))


def bench_frames(frames: int, seed: int = 0) -> list[dict]:
    """The overview frame rendered as the inline video does and as the render workers do."""
    import pybullet as p

    from harvest_sim.bench import round_robin, time_entry, value_entry
    from harvest_sim.fast_render import OverviewAccelerator
    from harvest_sim.scenario import DEFAULT_SCENARIO, load_scenario
    from harvest_sim.video import OverviewCamera
    from harvest_sim.world import World

    scenario = load_scenario(DEFAULT_SCENARIO)
    client = p.connect(p.DIRECT)
    try:
        world = World.build(client, scenario.world, scenario.camera, seed=seed,
                            robot=scenario.robot, finger_force_n=scenario.harvest.gripper.force_n)
        plain, fast = (OverviewCamera(client, scenario.harvest.video) for _ in range(2))
        accelerator = fast.accelerator = OverviewAccelerator(world)
        focus = world.robot.link_pose("arm_right_tcp_link")[:3, 3]
        yaw = float(world.robot.read_q(["base_yaw"])[0])
        images = {}

        def original(i: int) -> None:
            accelerator.original_mode()
            images["original"] = plain.render_at(focus, yaw)

        def filled(i: int) -> None:
            images["fast"] = fast.render_at(focus, yaw)

        original(0), filled(0)  # warm-up
        times = round_robin({"original": original, "fast": filled}, frames)
        differ = float(np.mean(np.any(images["original"] != images["fast"], axis=2)))
        accelerator.close()
    finally:
        p.disconnect(client)
    h, w = images["original"].shape[:2]
    note = f"{DEFAULT_SCENARIO} seed {seed}, {w}x{h}, TinyRenderer, the robot at home"
    return [time_entry("overview_frame", times["original"], note=note),
            time_entry("overview_frame_fast", times["fast"], "overview_frame",
                       times["original"], note=note + "; ground filled in from the depth buffer"),
            value_entry("overview_frame_fast_pixels_differ", differ, "fraction of pixels",
                        note=note)]


def bench_video(workdir: Path, seed: int = 0) -> list[dict]:
    """The README's first command with the inline video, and recorded then rendered."""
    from harvest_sim.api import run_episode
    from harvest_sim.bench import time_entry, value_entry
    from harvest_sim.render import render_video
    from harvest_sim.scenario import DEFAULT_SCENARIO

    inline_dir, rec_dir = workdir / "video-inline", workdir / "video-recorded"
    _, inline = run_episode(DEFAULT_SCENARIO, seed, inline_dir, video=True, inline_video=True)
    _, recorded = run_episode(DEFAULT_SCENARIO, seed, rec_dir, video=False)
    for report in (inline, recorded):
        if report.get("outcome") in ("error", "interrupted"):
            raise RuntimeError(f"episode ended with {report['outcome']}: {report.get('error')}")
    episode_s = recorded["wall_time_s"]
    walls = {"inline": inline["wall_time_s"]}
    for workers in (1, 2):
        result = render_video(rec_dir, rec_dir / f"video-{workers}.mp4", workers=workers)
        walls[workers] = episode_s + result.wall_time_s
    head = render_video(rec_dir, rec_dir / "video-head.mp4", camera="head", workers=2)
    diff = _video_difference(inline_dir / "video.mp4", rec_dir / "video-2.mp4")
    note = (f"{DEFAULT_SCENARIO} seed {seed}: {result.frames} frames; the episode alone "
            f"{episode_s:.1f} s; one measurement each: median = p99")
    return [time_entry("video_inline", [walls["inline"]], note=note),
            time_entry("video_render_1_worker", [walls[1]], "video_inline", [walls["inline"]],
                       note=note),
            time_entry("video_render_2_workers", [walls[2]], "video_inline", [walls["inline"]],
                       note=note),
            time_entry("render_head_camera", [head.wall_time_s],
                       note=f"{head.frames} frames of the recorded run, 2 workers"),
            value_entry("video_frames_mean_abs_diff", diff, "levels of 255",
                        note="decoded inline video vs rendered video, every frame")]


def _video_difference(a: Path, b: Path) -> float | None:
    """Mean |Δ| over every frame of two videos (None when their frame counts differ)."""
    import imageio.v2 as iio

    total, count = 0.0, 0
    ra, rb = iio.get_reader(str(a)), iio.get_reader(str(b))
    try:
        fa, fb = ra.count_frames(), rb.count_frames()
        if fa != fb:
            log.warning("videos differ in length: %d vs %d frames", fa, fb)
            return None
        for x, y in zip(ra, rb):
            total += float(np.mean(np.abs(x.astype(np.int16) - y.astype(np.int16))))
            count += 1
    finally:
        ra.close()
        rb.close()
    return total / max(count, 1)
