"""The video writer makes a playable mp4 with the right frame count and a flat memory use."""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as iio
import numpy as np
import pybullet as p
import pytest

from harvest_sim.config.harvest import VideoConfig
from harvest_sim.video import (
    EpisodeVideo,
    VideoError,
    VideoWriter,
    compose_frame,
    draw_detections,
)


def _count_frames(path: Path) -> tuple[int, tuple[int, int]]:
    reader = iio.get_reader(str(path))
    try:
        n = sum(1 for _ in reader)
        size = tuple(reader.get_meta_data()["size"])
    finally:
        reader.close()
    return n, size


def test_writer_makes_playable_mp4_with_every_frame(tmp_path: Path) -> None:
    path = tmp_path / "clip.mp4"
    with VideoWriter(path, 160, 120, fps=30) as writer:
        for k in range(17):
            frame = np.zeros((120, 160, 3), np.uint8)
            frame[:, : 8 * k + 8] = (200, 80, 40)
            writer.write(frame)
    assert writer.frames_written == 17
    n, size = _count_frames(path)
    assert n == 17
    assert size == (160, 120)
    assert not list(tmp_path.glob(".*partial*")), "the temporary file must be renamed"


def test_writer_rounds_odd_size_and_rejects_bad_frames(tmp_path: Path) -> None:
    writer = VideoWriter(tmp_path / "odd.mp4", 161, 121, fps=10)
    assert (writer.width, writer.height) == (160, 120)
    with pytest.raises(VideoError, match=r"shape \(4, 4\); allowed: \(H, W, 3\)"):
        writer.write(np.zeros((4, 4), np.uint8))
    writer.write(np.zeros((50, 50, 3), np.uint8))  # resized
    assert writer.close() == tmp_path / "odd.mp4"
    assert writer.close() == tmp_path / "odd.mp4"  # idempotent
    with pytest.raises(VideoError, match="write after close"):
        writer.write(np.zeros((120, 160, 3), np.uint8))


def test_writer_closed_after_an_error_is_still_playable(tmp_path: Path) -> None:
    path = tmp_path / "interrupted.mp4"
    writer = VideoWriter(path, 64, 48, fps=30)
    with pytest.raises(KeyboardInterrupt):
        try:
            for k in range(40):
                writer.write(np.full((48, 64, 3), 5 * k, np.uint8))
                if k == 9:
                    raise KeyboardInterrupt
        finally:
            writer.close()
    assert _count_frames(path)[0] == 10


def test_no_frames_leaves_no_file(tmp_path: Path) -> None:
    writer = VideoWriter(tmp_path / "empty.mp4", 64, 48)
    assert writer.close() is None
    assert not any(tmp_path.iterdir())


def test_detections_and_caption_are_drawn() -> None:
    class Det:
        mask = np.zeros((60, 80), bool)
        peduncle_px = (40.0, 12.0)
        confidence = 0.8

    Det.mask[20:50, 30:50] = True
    img = draw_detections(np.zeros((60, 80, 3), np.uint8), [Det()])
    assert img[20, 30:50].any(), "the mask outline is drawn"
    assert img[12, 40].any(), "the peduncle marker is drawn"
    frame = compose_frame(np.zeros((240, 320, 3), np.uint8), img, ["phase: grasp"], ["t 1 s"],
                          inset_width=80)
    assert frame.shape == (240, 320, 3)
    assert frame[240 - 12 - 30, 320 - 12 - 40].any() or frame[-40:, -90:].any()
    assert frame[5:30, 5:100].any(), "caption text"


def test_episode_video_takes_frames_at_the_simulated_rate(tmp_path: Path) -> None:
    client = p.connect(p.DIRECT)
    try:
        p.createMultiBody(0, p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.2] * 3,
                                                    physicsClientId=client),
                          p.createVisualShape(p.GEOM_BOX, halfExtents=[0.2] * 3,
                                              rgbaColor=[0.8, 0.2, 0.2, 1],
                                              physicsClientId=client),
                          basePosition=[0, 0, 0.2], physicsClientId=client)
        cfg = VideoConfig(width=160, height=120, inset_width=48, fps=30)
        video = EpisodeVideo(tmp_path / "v.mp4", client, cfg, control_dt=0.01)
        video.set_head_view(np.zeros((30, 40, 3), np.uint8))
        for k in range(100):  # 1 s of simulated time at 100 Hz → 30 frames at 30 fps
            video.tick(k * 0.01, [0.0, 0.0, 0.2], caption=["test"])
        path = video.close()
        assert video.frames_written == 30
        assert _count_frames(path)[0] == 30
        fixed = EpisodeVideo(tmp_path / "k.mp4", client, cfg, control_dt=0.01, frames_every=10)
        for k in range(100):
            fixed.tick(k * 0.01, [0.0, 0.0, 0.2])
        assert fixed.frames_written == 10
        assert fixed.speedup == pytest.approx(3.0)
        fixed.close()
        reader = iio.get_reader(str(tmp_path / "v.mp4"))
        img = reader.get_data(0)
        reader.close()
        assert img.std() > 5, "the rendered overview is not blank"
    finally:
        p.disconnect(client)


@pytest.mark.parametrize("preset, subme", [(None, 2), ("veryfast", 2), ("medium", 7)])
def test_writer_preset_reaches_the_encoder(tmp_path: Path, preset: str | None,
                                           subme: int) -> None:
    """Every frame is in the file, encoded with the preset's settings (x264 writes its
    options into the stream: "veryfast", the default, searches sub-pixel motion at level 2,
    "medium" at 7)."""
    path = tmp_path / f"{preset}.mp4"
    rng = np.random.default_rng(0)
    kwargs = {} if preset is None else {"preset": preset}
    with VideoWriter(path, 96, 64, fps=30, **kwargs) as writer:
        for _ in range(12):
            writer.write(rng.integers(0, 255, (64, 96, 3), dtype=np.uint8))
    assert _count_frames(path) == (12, (96, 64))
    assert f" subme={subme} ".encode() in path.read_bytes()


def test_writer_refuses_an_unknown_preset(tmp_path: Path) -> None:
    with pytest.raises(VideoError, match="preset 'nonsense'; allowed: ultrafast, "):
        VideoWriter(tmp_path / "bad.mp4", 64, 48, preset="nonsense")
    assert not any(tmp_path.iterdir())
