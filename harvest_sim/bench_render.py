"""``harvest-sim bench`` section ``render``: the video made two ways, side by side in one run.

Entries (see harvest_sim/bench.py for the entry format):

* ``overview_frame`` (one 960×540 TinyRenderer overview frame of the default scenario, seed 0,
  as the inline video renders it), ``overview_frame_ground_fill`` (the ground filled in from
  the depth buffer: the render workers' frame before the trellis split) and
  ``overview_frame_fast`` (the render workers' frame: harvest_sim.fast_render's ground fill and
  split trellis) vs each of the two, timed round-robin with the camera moving a little each
  round;
  ``overview_frame_fast_pixels_differ`` (the largest fraction of a frame's pixels that differ
  from overview_frame: the split trellis's round-off, ~0.1 %);
* ``encode_frame_x264_medium`` vs ``encode_frame``: the ffmpeg child's CPU time per frame
  encoding a second of those frames with x264's default preset and with the video's
  (harvest_sim.video.ENCODER_PRESET);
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

#: Entries of :func:`bench_frames` (name, vs) and of :func:`bench_video`.
FRAME_NAMES = (("overview_frame", None), ("overview_frame_ground_fill", None),
               ("overview_frame_fast", "overview_frame"),
               ("overview_frame_fast", "overview_frame_ground_fill"),
               ("overview_frame_fast_pixels_differ", None),
               ("encode_frame_x264_medium", None), ("encode_frame", "encode_frame_x264_medium"))
VIDEO_NAMES = (("video_inline", None), ("video_render_1_worker", "video_inline"),
               ("video_render_2_workers", "video_inline"), ("render_head_camera", None),
               ("video_frames_mean_abs_diff", None))
NAMES = FRAME_NAMES + VIDEO_NAMES
#: Overview frames of the encoder figures (project's choice: a second of video).
ENCODE_FRAMES = 30


def bench_frames(frames: int, seed: int = 0) -> list[dict]:
    """The overview frame rendered as the inline video does, as the render workers did before
    the trellis was split (the ground filled in alone) and as they do now; the encoder's CPU
    time per frame with x264's default preset and with the video's
    (harvest_sim.video.ENCODER_PRESET)."""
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
        plain, ground, fast = (OverviewCamera(client, scenario.harvest.video) for _ in range(3))
        accelerator = fast.accelerator = OverviewAccelerator(world)
        accelerator.original_mode()   # the ground's colour is read with the ground shown
        ground_only = ground.accelerator = OverviewAccelerator(world, max_edge_m=None)
        home = world.robot.link_pose("arm_right_tcp_link")[:3, 3]
        yaw = float(world.robot.read_q(["base_yaw"])[0])
        images: dict[str, np.ndarray] = {}
        differ: list[float] = []

        def focus(i: int) -> np.ndarray:   # the camera moves along the row a little each frame
            return home + np.array([0.01 * (i % 30), 0.0, 0.0])

        def original(i: int) -> None:
            accelerator.original_mode()
            ground_only.original_mode()
            images["original"] = plain.render_at(focus(i), yaw)

        def ground_filled(i: int) -> None:
            accelerator.original_mode()
            ground_only.overview = False
            images["ground"] = ground.render_at(focus(i), yaw)   # hides the ground itself

        def filled(i: int) -> None:
            ground_only.original_mode()
            accelerator.overview = False
            images["fast"] = fast.render_at(focus(i), yaw)

        original(0), ground_filled(0), filled(0)  # warm-up
        times = round_robin({"original": original, "ground": ground_filled, "fast": filled},
                            frames)
        clip = []
        for i in range(max(frames, ENCODE_FRAMES)):
            filled(i)
            clip.append(images["fast"])
            if i < frames:
                original(i)
                differ.append(float(np.mean(np.any(images["original"] != images["fast"],
                                                   axis=2))))
        clip = clip[:ENCODE_FRAMES]
        accelerator.close()
    finally:
        p.disconnect(client)
    h, w = images["original"].shape[:2]
    note = f"{DEFAULT_SCENARIO} seed {seed}, {w}x{h}, TinyRenderer, the robot at home"
    encode = _encode_cpu(clip, rounds=max(1, min(frames, 3)))
    enc_note = (f"ffmpeg CPU per frame over {len(clip)} overview frames (a moving camera), "
                f"quality {scenario.harvest.video.quality}")
    return [time_entry("overview_frame", times["original"], note=note),
            time_entry("overview_frame_ground_fill", times["ground"], note=note + "; the "
                       "ground filled in from the depth buffer (the render workers' frame "
                       "before the trellis split)"),
            time_entry("overview_frame_fast", times["fast"], "overview_frame",
                       times["original"], note=note + "; the ground filled in, the trellis "
                       "split (the render workers' frame)"),
            time_entry("overview_frame_fast", times["fast"], "overview_frame_ground_fill",
                       times["ground"], note=note),
            value_entry("overview_frame_fast_pixels_differ", float(np.max(differ)),
                        "fraction of pixels", note=note + "; the largest over the frames "
                        "timed, against overview_frame"),
            time_entry("encode_frame_x264_medium", encode["medium"], note=enc_note),
            time_entry("encode_frame", encode["video"], "encode_frame_x264_medium",
                       encode["medium"], note=enc_note + ", harvest_sim.video.ENCODER_PRESET")]


def _encode_cpu(clip: list[np.ndarray], rounds: int) -> dict[str, list[float]]:
    """CPU time of the ffmpeg child per frame [s] encoding ``clip`` with x264's default preset
    ("medium") and with the video's, alternately, ``rounds`` times each."""
    import resource
    import tempfile

    from harvest_sim.video import ENCODER_PRESET, VideoWriter

    h, w = clip[0].shape[:2]
    out: dict[str, list[float]] = {"medium": [], "video": []}
    with tempfile.TemporaryDirectory() as tmp:
        order = [("medium", "medium"), ("video", ENCODER_PRESET)]
        for k in range(rounds):
            for key, preset in order if k % 2 == 0 else order[::-1]:
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                with VideoWriter(Path(tmp) / f"{key}.mp4", w, h, 30.0, preset=preset) as writer:
                    for frame in clip:
                        writer.write(frame)
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
                out[key].append(cpu / len(clip))
    return out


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
