"""Record once, render many: the scene recording redraws the inline video pixel for pixel;
``harvest-sim render`` re-renders a run from other cameras, in worker processes, and leaves no
partial file when interrupted; bad input exits 2 with one line."""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v2 as iio
import numpy as np
import pybullet as p
import pytest
from one_bunch import one_bunch_scenario

from harvest_sim.cli import main
from harvest_sim.harvest.episode import HarvestEpisode
from harvest_sim.render import (
    FrameRenderer,
    RenderSpec,
    render_video,
    strip_frames,
    write_snapshot_strip,
)
from harvest_sim.replay import REPLAY_FILE, Replay
from harvest_sim.scenario import load_scenario
from harvest_sim.video import EpisodeVideo

# one bunch, small images, one scan view, a short episode (stopped after the scan)
_SMALL = one_bunch_scenario("small_render", """\
  prerelease_height_m: 0.12
  video:
    width: 320
    height: 180
    inset_width: 96
    views: {side: {distance_m: 3.0, yaw_deg: 60.0, pitch_deg: -15.0}}
""")
FRAMES_EVERY = 25


class _Frames(EpisodeVideo):
    """The inline video, keeping every composed frame."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.frames: list[np.ndarray] = []
        write = self.writer.write

        def keep(frame: np.ndarray) -> None:
            self.frames.append(frame.copy())
            write(frame)

        self.writer.write = keep


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, list[np.ndarray]]:
    """A whole one-bunch episode (scan, grasp, cut, transport, release: the bunch hanging, held
    and free) with the inline video and the recording side by side: (run directory, inline
    frames)."""
    tmp = tmp_path_factory.mktemp("render")
    path = tmp / "small.yaml"
    path.write_text(_SMALL)
    scenario = load_scenario(path)
    client = p.connect(p.DIRECT)
    try:
        video = {}

        def make(client_id: int, dt: float) -> _Frames:
            video["v"] = _Frames(tmp / "inline.mp4", client_id, scenario.harvest.video, dt,
                                 FRAMES_EVERY)
            return video["v"]

        episode = HarvestEpisode(scenario, 0, client, make, frames_every=FRAMES_EVERY)
        episode.run()
        episode.scene.write(tmp)
        video["v"].close()
    finally:
        p.disconnect(client)
    (tmp / "report.json").write_text(json.dumps({"schema": "harvest-sim/report/1"}))
    return tmp, video["v"].frames


def _inline_vs_recorded(recorded, fast: bool) -> list[np.ndarray]:
    """|inline frame - the frame rendered again from the recording| of every frame."""
    run_dir, inline = recorded
    replay = Replay(run_dir / REPLAY_FILE)
    assert len(replay) == len(inline) > 5
    assert (replay.data["view"] >= 0).any(), "the scan view must be in the recording"
    states = set(np.unique(replay.data["bunch_state"]).tolist())
    assert states == {0, 1, 2}, f"hanging, free and held all recorded: {states}"
    renderer = FrameRenderer(RenderSpec(str(run_dir / REPLAY_FILE), fast=fast))
    try:
        diffs = []
        for i, frame in enumerate(inline):
            again = renderer.render(i)
            assert again.shape == frame.shape
            diffs.append(np.abs(again.astype(int) - frame.astype(int)).max(axis=2))
    finally:
        renderer.close()
    return diffs


def test_recorded_frames_equal_the_inline_frames_pixel_for_pixel(recorded) -> None:
    """Every frame of the inline video drawn again from the recording with the world's own
    bodies (``fast=False``)."""
    diffs = _inline_vs_recorded(recorded, fast=False)
    # Equal pixel for pixel but for round-off: a state set from its recorded values (float64)
    # is the live state to ~1e-16 (PyBullet keeps a bunch's base at its centre of mass and
    # returns it through the inertial offset; the robot's links come from resetJointState's
    # forward kinematics instead of the step's), which can flip an edge pixel: its shading by a
    # level, or its coverage to the surface beside it (then by many levels). Measured: 2 of 111
    # frames, 1-2 pixels each, by 1 level of 255; after the motion changes of the finger-stop
    # grasp verdict and the 0.03 rad joint margins, 4 of 111 frames, 1-2 pixels each, two of
    # them by 21 and 72 levels (isolated pixels, far apart); since, 1 of 111 frames, 2 pixels.
    # Bound: at most 10 pixels of a frame, each frame's mean |difference| under 0.05 levels,
    # on at most 5 % of the frames.
    bad = [(i, int(d.max()), int(np.count_nonzero(d)), float(d.mean()))
           for i, d in enumerate(diffs) if d.any()]
    assert all(pixels <= 10 and mean < 0.05 for _, _, pixels, mean in bad), bad
    assert len(bad) <= 0.05 * len(diffs), bad


def test_fast_frames_match_the_inline_frames_within_a_level(recorded) -> None:
    """The render workers' frames (``fast=True``: the ground filled in, the trellis split into
    short triangles, harvest_sim.fast_render) against the inline video's, every frame."""
    diffs = _inline_vs_recorded(recorded, fast=True)
    h, w = diffs[0].shape
    # The split trellis keeps the surface, its texture and its normals' directions at the
    # vertices, but TinyRenderer normalizes each vertex normal before interpolating, so inside
    # a split triangle the shading moves by round-off: pixels of the vine by 1 level of 255.
    # Its new edges can also flip a pixel's coverage (a sub-triangle too thin for
    # TinyRenderer's degenerate test), by many levels. Measured at this 320x180: up to 155
    # pixels (0.27 %) of a frame by 1 level; 32 of 111 frames with 1-3 pixels by more (at most
    # 72 levels, the round-off of the test above included); each frame's mean |difference| at
    # most 0.005 levels. Bound: at most 0.5 % of a frame's pixels differ, at most 6 of them by
    # more than a level, each frame's mean |difference| under 0.02 levels.
    for i, d in enumerate(diffs):
        assert np.count_nonzero(d) <= 0.005 * h * w, (i, np.count_nonzero(d))
        assert np.count_nonzero(d > 1) <= 6, (i, np.count_nonzero(d > 1))
        assert d.mean() < 0.02, (i, float(d.mean()))


def test_render_from_other_cameras_with_workers(recorded, tmp_path) -> None:
    run_dir, inline = recorded
    for camera, workers in (("head", 2), ("orbit", 0), ("side", 1)):
        out = tmp_path / f"{camera}.mp4"
        result = render_video(run_dir, out, camera=camera, workers=workers, fps=10)
        assert result.path == out and out.stat().st_size > 0
        reader = iio.get_reader(str(out))
        n = sum(1 for _ in reader)
        reader.close()
        assert n == result.frames == len(Replay(run_dir / REPLAY_FILE).frame_indices(10))
    assert not list(tmp_path.glob(".*partial*"))


def _fail_after(monkeypatch, frames: int, exc: BaseException) -> None:
    """FrameRenderer.render raises ``exc`` after ``frames`` good frames (in this process)."""
    calls = {"n": 0}
    real = FrameRenderer.render

    def render(self, i, k=None):
        calls["n"] += 1
        if calls["n"] > frames:
            raise exc
        return real(self, i, k)

    monkeypatch.setattr(FrameRenderer, "render", render)


def test_interrupted_render_leaves_no_partial_file(recorded, tmp_path, monkeypatch) -> None:
    run_dir, _ = recorded
    _fail_after(monkeypatch, 3, KeyboardInterrupt())
    out = tmp_path / "cut.mp4"
    with pytest.raises(KeyboardInterrupt):
        render_video(run_dir, out, workers=0)
    assert not out.exists() and not list(tmp_path.glob(".*"))


@pytest.mark.parametrize("argv, field", [
    (["--camera", "nowhere"], "--camera"), (["--fps", "0"], "--fps"),
    (["--size", "12by3"], "--size"), (["--size", "10x10"], "--size"),
    (["--workers", "-1"], "--workers"),
])
def test_bad_render_input_exits_2_with_one_line(recorded, capsys, argv, field) -> None:
    run_dir, _ = recorded
    assert main(["render", str(run_dir), *argv, "--out", str(run_dir / "x.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and field in err, err


def test_render_of_a_directory_without_a_recording_exits_2(tmp_path, capsys) -> None:
    assert main(["render", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and REPLAY_FILE in err


def test_split_long_edges_keeps_the_surface_and_leaves_no_long_edge() -> None:
    import trimesh

    from harvest_sim.fast_render import split_long_edges

    mesh = trimesh.creation.cylinder(radius=0.01, segment=[[0, 0, 0], [3.0, 0, 0]], sections=6)
    uvs = np.tile([0.25, 0.75], (len(mesh.vertices), 1))
    v, f, uv, _ = split_long_edges(mesh.vertices, mesh.faces, uvs, 0.4)
    edges = np.linalg.norm(v[f] - v[np.roll(f, -1, axis=1)], axis=2)
    assert edges.max() <= 0.4 and len(f) > len(mesh.faces)
    split = trimesh.Trimesh(v, f, process=False)
    assert split.area == pytest.approx(mesh.area, rel=1e-9)
    assert np.allclose(uv, [0.25, 0.75])
    # conforming: every edge is shared by exactly two faces (closed, no T-junction)
    assert trimesh.Trimesh(v, f).is_watertight


def test_render_on_a_dask_cluster(recorded, tmp_path) -> None:
    distributed = pytest.importorskip("distributed")
    run_dir, _ = recorded
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        result = render_video(run_dir, tmp_path / "dask.mp4", fps=5,
                              scheduler=cluster.scheduler_address)
    assert result.frames == len(Replay(run_dir / REPLAY_FILE).frame_indices(5)) > 0
    assert result.path.stat().st_size > 0


def test_render_that_fails_gives_one_line_and_exit_1(recorded, tmp_path, capsys,
                                                     monkeypatch) -> None:
    """A renderer that raises mid-video (in a worker or here): one line naming the error, exit
    1, no video file (the traceback only with -v)."""
    run_dir, _ = recorded
    _fail_after(monkeypatch, 2, RuntimeError("the renderer lost its context\nsecond line"))
    out = tmp_path / "broken.mp4"
    assert main(["render", str(run_dir), "--workers", "0", "--out", str(out),
                 "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "RuntimeError: the renderer lost its context second line" in err
    assert "Traceback" not in err and not out.exists()


def test_strip_frames_pick_the_first_harvest() -> None:
    phases = (["look"] * 4 + ["pre_grasp"] * 3 + ["look_again"] * 2 + ["pre_grasp"] * 2
              + ["grasp"] * 3 + ["cut"] * 2 + ["post_grasp", "transport", "transport",
                                                "transport", "pre_release", "release", "release",
                                                "pre_grasp", "grasp", "cut"])
    picks = dict((caption.split(":")[0], k) for k, caption in strip_frames(phases))
    assert picks == {"scan": 2, "pre-grasp": 10, "grasp": 13, "cut": 15, "transport": 18,
                     "pre-release": 20, "release": 22}
    assert strip_frames(["look", "pre_grasp", "ready"]) == []  # no grasp: no strip


def test_snapshot_strip_of_a_run(recorded, tmp_path) -> None:
    """The first harvest at its key instants (seed Figs. 24-25, 28), from the recording: one
    frame per instant, each different from the one before (the robot moved)."""
    run_dir, _ = recorded
    out = write_snapshot_strip(run_dir, tmp_path / "strip.png", frame_px=(160, 120))
    strip = iio.imread(out)
    n = len(strip_frames([str(x) for x in Replay(run_dir / REPLAY_FILE).data["phase"]]))
    assert n == 7
    gap = 6  # harvest_sim.snapshots.GAP_PX
    assert strip.shape[1] == n * 160 + (n + 1) * gap
    top = 34  # the title bar
    panels = [strip[top:top + 120, gap + i * (160 + gap):gap + i * (160 + gap) + 160]
              for i in range(n)]
    for a, b in zip(panels, panels[1:]):
        assert np.mean(np.abs(a.astype(int) - b.astype(int))) > 0.5
