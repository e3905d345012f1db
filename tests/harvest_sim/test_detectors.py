"""harvest_sim.detectors: a user's detector loaded from a file path or a module, guarded per
frame; load problems are bad input (exit 2)."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from harvest_sim.cli import main
from harvest_sim.detectors import DetectorLoadError, build_detector, with_detector
from harvest_sim.scenario import load_scenario
from perception.detector import GrapeDetector

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "perception"))
from grape_scenes import Renderer, cam_pose, default_camera, make_scene  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "biased_detector.py"


@pytest.fixture(scope="module")
def frame():
    rng = np.random.default_rng(5)
    scene = make_scene(rng, [(-0.15, -0.1, 0.9), (0.1, -0.12, 0.85)], variety="white")
    return Renderer(default_camera(320, 240), cam_pose()).render(scene, rng)


def _scenario(spec: str, **options):
    scenario = with_detector(load_scenario("harvest_single_arm"), spec)
    perception = scenario.perception.model_copy(update={"detector_options": options})
    return scenario.model_copy(update={"perception": perception})


def _write(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "user_detector.py"
    path.write_text(textwrap.dedent(body))
    return path


def test_example_detector_loaded_from_its_file_path_adds_its_bias(frame) -> None:
    bias = (0.01, -0.005, 0.02)
    guarded = build_detector(_scenario(f"{EXAMPLE}:make_detector", bias_cam_m=bias))
    assert guarded.kind == "file" and not guarded.oracle
    plain = GrapeDetector(load_scenario("harvest_single_arm").perception.to_detector_config())
    base = plain.detect(frame)
    biased = guarded.detect(frame)
    assert len(base) == 2 and len(biased) == len(base)
    for b, d in zip(base, biased):
        np.testing.assert_allclose(d.peduncle_cam - b.peduncle_cam, bias, atol=1e-12)
        t = frame.cam_to_world
        np.testing.assert_allclose(d.peduncle_world, t[:3, :3] @ d.peduncle_cam + t[:3, 3])
    stats = guarded.stats()
    assert stats["frames"] == 1 and stats["detections_accepted"] == 2
    assert stats["frames_with_error"] == 0 and stats["verdict"] == "ok"


def test_a_detector_that_raises_on_every_frame_gives_no_detections(tmp_path: Path,
                                                                   frame) -> None:
    path = _write(tmp_path, """
        class Broken:
            def detect(self, frame):
                raise RuntimeError("weights file missing")

        def make(config):
            return Broken()
        """)
    guarded = build_detector(_scenario(f"{path}:make"))
    assert [guarded.detect(frame) for _ in range(3)] == [[], [], []]
    stats = guarded.stats()
    assert stats["frames"] == 3 and stats["frames_with_error"] == 3
    assert stats["first_error"] == "detect() raised RuntimeError: weights file missing"
    assert "failed on every frame" in stats["verdict"] and "nothing could be picked" in \
        stats["verdict"]


def test_wrong_types_and_nan_points_are_dropped_with_reasons(tmp_path: Path, frame) -> None:
    path = _write(tmp_path, """
        import math
        from perception import CutPointDetection

        class Sloppy:
            def __init__(self, calls):
                self.calls = calls

            def detect(self, frame):
                self.calls += 1
                if self.calls == 2:
                    return None  # not a list: the whole view is dropped
                return [{"x": 1}, CutPointDetection([0.0, math.nan, 0.9]),
                        CutPointDetection([0.0, 0.0, 0.9], confidence=0.5), "junk"]

        def make(config, start=0):
            return Sloppy(start)
        """)
    guarded = build_detector(_scenario(f"{path}:make", start=0))
    first = guarded.detect(frame)
    assert len(first) == 1 and first[0].peduncle_world.shape == (3,)
    assert guarded.detect(frame) == []
    stats = guarded.stats()
    assert stats["rejected_by_reason"] == {"wrong_type": 2, "not_finite": 1}
    assert stats["frames_with_error"] == 1 and "returned NoneType" in stats["first_error"]
    assert any("detection 1" in m and "not finite" in m for m in stats["rejection_examples"])


def test_module_factory_and_load_errors(tmp_path: Path, monkeypatch) -> None:
    _write(tmp_path, """
        def make(config, scale=1.0):
            from perception.detector import GrapeDetector
            return GrapeDetector(config.to_detector_config())

        def not_a_detector(config):
            return 42
        """)
    monkeypatch.syspath_prepend(str(tmp_path))
    assert isinstance(build_detector(_scenario("user_detector:make")).inner, GrapeDetector)
    cases = {
        "no_such_module_xyz:make": "cannot import module 'no_such_module_xyz'",
        "user_detector:nothing": "has no callable 'nothing'; allowed: make, not_a_detector",
        "user_detector:not_a_detector": "without a detect(frame) method",
        f"{tmp_path / 'missing.py'}:make": "not found",
    }
    for spec, message in cases.items():
        with pytest.raises(DetectorLoadError, match="perception.detector") as info:
            build_detector(_scenario(spec))
        assert message in str(info.value)
    with pytest.raises(DetectorLoadError, match="raised TypeError"):
        build_detector(_scenario("user_detector:make", unknown_option=1))
    with pytest.raises(DetectorLoadError, match="allowed: builtin, oracle"):
        with_detector(load_scenario("harvest_single_arm"), "no-colon")


def test_cli_bad_detector_exits_2_before_anything_runs(tmp_path: Path, capsys) -> None:
    out = tmp_path / "p"
    assert main(["perceive", "--detector", "nope.py:make", "--out", str(out)]) == 2
    assert "detector file" in capsys.readouterr().err
    assert not out.exists()
    assert main(["run", "--detector", "oracle:", "--out", str(out)]) == 2
    assert main(["sweep", "harvest_single_arm", "--seeds", "0:1", "--detector", "nope.py:make",
                 "--out", str(out)]) == 2
    assert not out.exists()


def test_sweep_episode_with_a_detector_pickles_for_the_workers() -> None:
    import functools
    import pickle

    from harvest_sim.commands.sweep import detector_episode

    episode = functools.partial(detector_episode, detector=f"{EXAMPLE}:make_detector")
    again = pickle.loads(pickle.dumps(episode))
    assert again.func is detector_episode and again.keywords == episode.keywords


def test_a_hanging_detector_is_abandoned_after_the_timeout(tmp_path: Path, frame) -> None:
    """detect() that never returns: that view gives [] after perception.detector_timeout_s, the
    next views are skipped while it still hangs, and once it returns the detector is called
    again."""
    import threading
    import time

    path = _write(tmp_path, """
        import threading

        class Hangs:
            def __init__(self):
                self.release = threading.Event()
                self.calls = 0

            def detect(self, frame):
                self.calls += 1
                if self.calls == 1:
                    self.release.wait(30.0)   # hangs until the test lets it go
                return []

        def make(config):
            return Hangs()
        """)
    scenario = _scenario(f"{path}:make")
    scenario = scenario.model_copy(update={"perception": scenario.perception.model_copy(
        update={"detector_timeout_s": 0.2})})
    guarded = build_detector(scenario)
    t0 = time.perf_counter()
    assert guarded.detect(frame) == []
    assert guarded.detect(frame) == []          # skipped: the first call still hangs
    assert time.perf_counter() - t0 < 5.0
    assert guarded.inner.calls == 1
    stats = guarded.stats()
    assert stats["timeout_s"] == 0.2 and stats["frames_timed_out"] == 1
    assert stats["frames_skipped_hung"] == 1 and stats["frames_with_error"] == 2
    assert "did not return within 0.2 s" in stats["first_error"]
    guarded.inner.release.set()
    deadline = time.perf_counter() + 5.0
    while any(t.name == "harvest-sim-detect" for t in threading.enumerate()) and \
            time.perf_counter() < deadline:
        time.sleep(0.01)
    assert guarded.detect(frame) == [] and guarded.inner.calls == 2   # called again
    assert guarded.stats()["frames_with_error"] == 2
    # the builtin and oracle run inline, unbounded
    assert build_detector(load_scenario("harvest_single_arm")).timeout_s is None
