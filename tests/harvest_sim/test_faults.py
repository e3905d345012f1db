"""The faults and bad values of issue 18, each reproduced: SIGTERM, killed sweeps, two sweeps in
one directory, resume with missing outputs, bad ``--out`` and seeds, NaN/inf and unbounded
scenario values, scenario errors found while building an episode, file modes."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from harvest_sim import sweep
from harvest_sim.cli import main
from harvest_sim.commands.signals import EXIT_TERMINATED, Terminated
from harvest_sim.config.world import WorldConfig, world_budget
from harvest_sim.exceptions import ScenarioError
from harvest_sim.report import atomic_write_bytes, base_report, write_json, write_npz
from harvest_sim.scenario import Scenario, load_scenario

HEADER = "schema: harvest-sim/scenario/1\nname: case\nrobot: farming_robot\n"
# One bunch, small images and video, one scan view (as tests/harvest_sim/test_episode.py).
SMALL_RUN = HEADER + """
world:
  row: {canopy_height_m: [1.50, 1.62]}
  box: {size_m: [0.30, 0.40, 0.16], offset_m: [0.62, -0.17]}
  bunches: {count: [1, 1], span_m: 0.2, centre_offset_m: 0.15, lateral_offset_m: [-0.2, -0.16]}
  leaves: {canopy_density_per_m2: 5.0, near_bunch: [0, 0]}
  placement: {distance_from_row_m: 0.95, along_row_m: 0.0}
camera: {width: 320, height: 240, renderer: tiny, scan: {views: 1, span_m: 0.0,
         target_height_m: 1.40}}
harvest:
  prerelease_height_m: 0.12
  video: {width: 320, height: 180, inset_width: 96}
"""


def _write(tmp_path: Path, text: str, name: str = "case.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err, err
    return err


# --- scenario values -----------------------------------------------------------------------
@pytest.mark.parametrize(("body", "field"), [
    ("world: {lighting: {ambient: [.nan, .nan]}}", r"world\.lighting\.ambient\.0"),
    ("world: {lighting: {elevation_deg: [.nan, 80]}}", r"world\.lighting\.elevation_deg\.0"),
    ("world: {box: {offset_m: [.nan, 0.0]}}", r"world\.box\.offset_m\.0"),
    ("world: {bunches: {lateral_offset_m: [.nan, .nan]}}", r"world\.bunches\.lateral_offset_m\.0"),
    ("harvest: {timeouts: {episode_s: .inf}}", r"harvest\.timeouts\.episode_s"),
    ("harvest: {ready_pose: {torso_lift_joint: .nan}}", r"harvest\.ready_pose\.torso_lift_joint"),
    ("control: {gains: {task: .nan}}", r"control\.gains\.task"),
    ("camera: {scan: {span_m: .inf}}", r"camera\.scan\.span_m"),
])
def test_nan_and_inf_are_refused_naming_the_field(tmp_path, body, field) -> None:
    with pytest.raises(ScenarioError, match=rf"case\.yaml: {field}: Input should be a finite"):
        load_scenario(_write(tmp_path, HEADER + body + "\n"))


def test_nan_lighting_range_exits_2_naming_the_field_and_writes_nothing(tmp_path, capsys):
    """It exited 1 with an OverflowError naming no field, after creating the run directory."""
    path = _write(tmp_path, HEADER + "world: {lighting: {azimuth_deg: [.nan, .nan]}}\n"
                  "harvest: {}\n")
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--no-progress"]) == 2
    err = _one_line_error(capsys)
    assert "case.yaml: world.lighting.azimuth_deg.0" in err and "finite" in err
    assert not out.exists()


@pytest.mark.parametrize(("body", "match"), [
    ("world: {lighting: {elevation_deg: [80, 35]}}", r"elevation_deg: .*low <= high"),
    ("world: {box: {size_m: [100.0, 0.3, 0.16]}}", r"box\.size_m\.0: .*less than or equal to 1\.5"),
    ("world: {box: {offset_m: [50.0, 0.0]}}", r"box\.offset_m\.0: .*less than or equal to 1\.5"),
    ("harvest: {timeouts: {episode_s: 1.0e9}}", r"episode_s: .*less than or equal to 86400"),
    ("world: {bunches: {berries: [70, 5000]}}", r"bunches\.berries\.1: .*less than or equal to 2184"),
    ("control: {motor_force_scale: 1.0e6}", r"motor_force_scale: .*less than or equal to 100"),
])
def test_unbounded_sizes_and_reversed_ranges_are_refused(tmp_path, body, match) -> None:
    with pytest.raises(ScenarioError, match=match):
        load_scenario(_write(tmp_path, HEADER + body + "\n"))


def test_ten_thousand_bunches_fail_validation_naming_the_palette_limit(tmp_path) -> None:
    body = "world: {bunches: {count: [10000, 10000], span_m: 12.0, min_spacing_m: 0.001}}\n"
    with pytest.raises(ScenarioError, match=r"case\.yaml: world: .*bunches\.count up to 10000"
                                            r".*allowed: at most 16384 colours per world"):
        load_scenario(_write(tmp_path, HEADER + body))


def test_the_colour_budget_mirrors_the_world_builder_and_bounds_what_it_uses() -> None:
    """The limits in harvest_sim.config.world are the builder's own, and the budget is an upper
    bound of the colours a dense world really takes."""
    import pybullet as p
    import trimesh

    from harvest_sim.config import world as cfg
    from harvest_sim.world import World, grapes, meshes

    assert cfg.WORLD_COLOURS_MAX == meshes.PALETTE_SIDE ** 2
    assert (cfg.MESH_VERTICES_MAX, cfg.MESH_INDICES_MAX) == (meshes.MAX_MESH_VERTICES,
                                                             meshes.MAX_MESH_INDICES)
    berry = trimesh.creation.icosphere(subdivisions=grapes.BERRY_SUBDIVISIONS)
    assert (len(berry.vertices), berry.faces.size) == (cfg.BERRY_VERTICES, cfg.BERRY_INDICES)
    verts, faces = meshes.leaf_polygon(0.1)
    assert (len(verts), faces.size) == (cfg.LEAF_VERTICES, cfg.LEAF_INDICES)

    dense = WorldConfig.model_validate({
        "bunches": {"count": [12, 12], "berries": [150, 150], "span_m": 2.5},
        "leaves": {"canopy_density_per_m2": 60.0, "near_bunch": [2, 2]},
        "row": {"canes_per_vine": 6}})
    used = []
    original = meshes.Palette.uv

    def counting_uv(self, rgb):
        used.append(1)
        return original(self, rgb)

    client = p.connect(p.DIRECT)
    try:
        meshes.Palette.uv = counting_uv
        World.build(client, dense, seed=3)
    finally:
        meshes.Palette.uv = original
        p.disconnect(client)
    colours, _ = world_budget(dense)
    assert len(used) <= colours < 2.0 * len(used)  # an upper bound, and not a loose one


def test_report_copy_of_the_scenario_reads_back_as_the_same_scenario(tmp_path) -> None:
    """JSON has no NaN or infinity: with every float finite, report.json's copy of the scenario
    holds every value as read (no null) and validates back to the same scenario."""
    scenario = load_scenario(_write(tmp_path, SMALL_RUN))
    copy = json.loads(json.dumps(base_report("run", scenario, 0)["scenario"], allow_nan=False))
    assert Scenario.model_validate(copy).model_dump() == scenario.model_dump()


# --- scenario fields checked against the robot -------------------------------------------
@pytest.mark.parametrize(("body", "match"), [
    ("camera: {frame: xtion_link_typo}\nharvest: {}\n",
     "case.yaml: camera.frame: 'xtion_link_typo' is not a link of robot 'farming_robot'; "
     "allowed: "),
    ("harvest: {ready_pose: {arm_right_9_joint: 0.3}}\n",
     "case.yaml: harvest.ready_pose.arm_right_9_joint: not a movable joint of robot "
     "'farming_robot'; allowed: "),
])
def test_robot_parts_the_scenario_names_are_checked_at_load(tmp_path, capsys, body, match):
    """Found while building the episode before: exit 1, a half-written run directory."""
    out = tmp_path / "run"
    path = _write(tmp_path, HEADER + body)
    assert main(["run", str(path), "--out", str(out), "--no-progress"]) == 2
    err = _one_line_error(capsys)
    assert match in err
    assert ("torso_lift_joint" if "ready_pose" in body else "xtion_optical_frame") in err
    assert not out.exists()


# --- files ---------------------------------------------------------------------------------
@pytest.mark.parametrize("umask", [0o022, 0o027], ids=["umask022", "umask027"])
def test_atomic_outputs_get_the_process_umask(tmp_path, umask) -> None:
    old = os.umask(umask)
    try:
        atomic_write_bytes(tmp_path / "a.bin", b"x")
        write_json(tmp_path / "r.json", {"a": 1})
        write_npz(tmp_path / "t.npz", {"t": np.arange(3.0)})
    finally:
        os.umask(old)
    for name in ("a.bin", "r.json", "t.npz"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o666 & ~umask, name
    np.testing.assert_array_equal(np.load(tmp_path / "t.npz")["t"], np.arange(3.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin", "r.json", "t.npz"]


# --- command-line values -------------------------------------------------------------------
DIR_COMMANDS = [["run", "harvest_single_arm"], ["sweep", "harvest_single_arm", "--seeds", "0:2"],
                ["validate", "swivel_angle"], ["perceive", "harvest_single_arm"]]
FILE_COMMANDS = [["bench", "--quick"], ["show", "farming_robot"]]


@pytest.mark.parametrize("command", DIR_COMMANDS, ids=lambda c: c[0])
def test_out_naming_a_file_or_an_unwritable_place_exits_2(tmp_path, capsys, command) -> None:
    a_file = tmp_path / "taken"
    a_file.write_text("not a directory\n")
    assert main([*command, "--out", str(a_file)]) == 2
    assert "exists and is not a directory" in _one_line_error(capsys)
    assert main([*command, "--out", str(a_file / "sub")]) == 2
    assert "is a file, not a directory" in _one_line_error(capsys)
    assert a_file.read_text() == "not a directory\n"


@pytest.mark.parametrize("command", DIR_COMMANDS + FILE_COMMANDS, ids=lambda c: c[0])
def test_out_in_a_read_only_place_exits_2(tmp_path, capsys, command) -> None:
    target = Path("/sys/harvest-sim-test") / ("out.json" if command in FILE_COMMANDS else "")
    probe = Path("/sys")
    if not probe.is_dir() or os.access(probe, os.W_OK) and _writable(probe):
        pytest.skip("no read-only directory on this machine")
    assert main([*command, "--out", str(target)]) == 2
    err = _one_line_error(capsys)
    assert "--out" in err and "cannot write in /sys" in err


def _writable(folder: Path) -> bool:
    try:
        (folder / ".harvest-sim-w").mkdir()
    except OSError:
        return False
    (folder / ".harvest-sim-w").rmdir()
    return True


@pytest.mark.parametrize("command", FILE_COMMANDS, ids=lambda c: c[0])
def test_out_file_naming_a_directory_exits_2(tmp_path, capsys, command) -> None:
    assert main([*command, "--out", str(tmp_path)]) == 2
    assert "is a directory; allowed: a file path" in _one_line_error(capsys)


@pytest.mark.parametrize("command", [["run", "harvest_single_arm", "--seed", "-1"],
                                     ["perceive", "harvest_single_arm", "--seed", "-1"],
                                     ["sweep", "harvest_single_arm", "--seeds", "-1"],
                                     ["sweep", "harvest_single_arm", "--seeds=-3:2"]],
                         ids=["run", "perceive", "sweep", "sweep-range"])
def test_negative_seeds_exit_2_with_one_line(tmp_path, capsys, command) -> None:
    assert main([*command, "--out", str(tmp_path / "out")]) == 2
    assert ">= 0" in _one_line_error(capsys)
    assert not (tmp_path / "out").exists()


# --- SIGTERM -------------------------------------------------------------------------------
def test_sigterm_ends_a_run_like_ctrl_c(tmp_path) -> None:
    """A run sent SIGTERM after its first progress output: exit 143, report "interrupted",
    timeseries and plots of what ran, the video finished and no partial file left."""
    path = _write(tmp_path, SMALL_RUN)
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "harvest_sim", "run", str(path), "--out", str(out), "--video",
         "--frames-every", "10"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    try:
        seen = b""
        while b"candidate" not in seen:  # the progress bar appears once the scan is done
            chunk = proc.stderr.read1(256)
            assert chunk, f"run ended before its progress bar: {seen.decode(errors='replace')}"
            seen += chunk
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == EXIT_TERMINATED, err.decode(errors="replace")[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["outcome"] == "interrupted"
    assert report["error"] == "terminated by SIGTERM"
    assert report["bunches"] and report["summary"]["bunches"] == 1
    assert (out / "timeseries.npz").is_file() and "timeseries.npz" in report["outputs"]
    assert any(name.startswith("plots/") for name in report["outputs"])
    assert all((out / name).is_file() for name in report["outputs"])
    assert report["video"] == "video.mp4" and report["video_frames"] > 0
    assert (out / "video.mp4").stat().st_size > 0
    assert not list(out.glob(".*partial*")) and not list(out.glob(".*.tmp"))
    assert "terminated by SIGTERM" in err.decode()


def _signal_self_then_wait(*args, **kwargs):
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(5.0)  # the handler raises at the next bytecode, long before this ends
    raise AssertionError("SIGTERM was not turned into an exception")


def test_sigterm_ends_perceive_with_an_interrupted_report(tmp_path, monkeypatch, capsys) -> None:
    from harvest_sim.world import World

    monkeypatch.setattr(World, "scan", _signal_self_then_wait)
    out = tmp_path / "p"
    before = signal.getsignal(signal.SIGTERM)
    assert main(["perceive", "harvest_single_arm", "--out", str(out)]) == EXIT_TERMINATED
    report = json.loads((out / "report.json").read_text())
    assert report["outcome"] == "interrupted" and report["error"] == "terminated by SIGTERM"
    assert "terminated by SIGTERM" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) == before  # restored after the command


def test_sigterm_ends_validate_with_exit_143(tmp_path, monkeypatch) -> None:
    import harvest_sim.validation.run_cases as run_cases

    monkeypatch.setattr(run_cases, "run_case", _signal_self_then_wait)
    assert main(["validate", "swivel_angle", "--short", "--out", str(tmp_path)]) == \
        EXIT_TERMINATED


def test_terminated_is_handled_wherever_ctrl_c_is() -> None:
    assert issubclass(Terminated, KeyboardInterrupt)
    assert str(Terminated()) == "terminated by SIGTERM" and Terminated().exit_status == 143


# --- sweeps --------------------------------------------------------------------------------
HELPER = '''
"""Stand-in episodes for the sweep tests (module level: pickled by reference)."""
import os
import sys
import time
from pathlib import Path

from harvest_sim.report import REPORT_SCHEMA, write_json, write_npz


def episode(scenario, seed, out_dir):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "ran.txt", "a", encoding="utf-8") as handle:
        handle.write(f"{os.getpid()}\\n")
    report = {"schema": REPORT_SCHEMA, "kind": "run", "scenario_name": "harvest_single_arm",
              "seed": seed, "outcome": "running", "error": None}
    write_json(out_dir / "report.json", report)
    if os.environ.get("FAULTS_EPISODE") == "slow" and seed > 0:
        time.sleep(120.0)  # still running when the test kills the sweep
    write_npz(out_dir / "timeseries.npz", {"t": [0.0, 0.01]})
    report.update(outcome="success", outputs=["timeseries.npz"], bunches=[],
                  summary={"real_time_factor": 10.0}, safety={})
    write_json(out_dir / "report.json", report)
    return report


def main():
    """``harvest-sim sweep ARGS`` with the stand-in episode, handled as harvest_sim.cli does
    (only the sweep command is imported: the whole CLI imports PyBullet, OpenCV, matplotlib)."""
    import argparse

    import harvest_sim.sweep
    from harvest_sim.commands import sweep as command
    from harvest_sim.commands.signals import exit_status, terminate_as_interrupt

    harvest_sim.sweep.default_episode = episode
    args = command.add_parser(argparse.ArgumentParser().add_subparsers()).parse_args(
        sys.argv[2:])
    try:
        with terminate_as_interrupt():
            status = command.run(args)
    except KeyboardInterrupt as exc:
        status = exit_status(exc)
    sys.exit(status)


if __name__ == "__main__":
    main()
'''


def _helper(tmp_path: Path) -> Path:
    folder = tmp_path / "helper"
    folder.mkdir(exist_ok=True)
    (folder / "faults_helper.py").write_text(textwrap.dedent(HELPER))
    return folder


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper counts as ended)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def _wait_for(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.05)


def _pids(out: Path, seed: int) -> list[int]:
    path = sweep.episode_dir(out, seed) / "ran.txt"
    return [int(x) for x in path.read_text().split()] if path.is_file() else []


def _sweep_args(out: Path, seeds: str = "0:2") -> list[str]:
    return ["sweep", "harvest_single_arm", "--seeds", seeds, "--workers", "2", "--out", str(out),
            "--no-progress", "--no-plots"]


def _tagged(token: str) -> list[int]:
    """Running processes whose environment holds ``FAULTS_TOKEN=token``: the sweep started by a
    test and every process it started, however late and wherever they were re-parented."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            environ = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"FAULTS_TOKEN={token}".encode() in environ and _alive(int(entry.name)):
            found.append(int(entry.name))
    return found


@contextlib.contextmanager
def _helper_on_path(tmp_path: Path):
    folder = str(_helper(tmp_path))
    sys.path.insert(0, folder)
    try:
        import faults_helper

        yield faults_helper
    finally:
        sys.path.remove(folder)
        sys.modules.pop("faults_helper", None)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_killed_sweep_takes_its_workers_with_it_and_resumes(tmp_path, capsys, monkeypatch,
                                                            sig) -> None:
    """Killing the parent left its workers running as orphans and the summary at "running"."""
    out = tmp_path / "sweep"
    token = f"{os.getpid()}-{tmp_path.name}"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(_helper(tmp_path)), os.environ.get(
        "PYTHONPATH", "")]), "FAULTS_EPISODE": "slow", "FAULTS_TOKEN": token}
    proc = subprocess.Popen([sys.executable, "-m", "faults_helper", *_sweep_args(out)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        # seed 0 finishes at once, seed 1 runs for minutes in its worker
        def started() -> bool:
            report = sweep.episode_dir(out, 0) / "report.json"
            return (proc.poll() is None and len(_pids(out, 1)) == 1 and report.is_file()
                    and json.loads(report.read_text())["outcome"] == "success")

        _wait_for(started, 60.0, "seed 0 to finish and seed 1 to start")
        assert _pids(out, 1)[0] in _tagged(token)
        # a second sweep into the same directory is refused while this one runs
        with _helper_on_path(tmp_path) as helper:
            monkeypatch.setattr(sweep, "default_episode", helper.episode)
            assert main(_sweep_args(out)) == 2
        assert f"another sweep (pid {proc.pid}) is writing into it" in _one_line_error(capsys)
        proc.send_signal(sig)
        proc.wait(timeout=60)
        _wait_for(lambda: not _tagged(token), 30.0, "the sweep's processes to end with it")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in _tagged(token):  # orphans of a failed check: end them, they are this test's
            os.kill(pid, signal.SIGKILL)
        proc.stderr.close()
    summary = json.loads((out / "summary.json").read_text())
    if sig == signal.SIGTERM:
        assert proc.returncode == EXIT_TERMINATED
        assert summary["status"] == "interrupted" and summary["episodes"]["finished"] == 1
    else:
        assert proc.returncode == -signal.SIGKILL and summary["status"] == "running"
    # resume: the lock went with the killed sweep, seed 0 is kept, seed 1 runs again
    with _helper_on_path(tmp_path) as helper:
        again = sweep.run_sweep("harvest_single_arm", [0, 1], out, workers=1,
                                episode=helper.episode, progress=False, plots=False,
                                fresh_process=False)
    assert again.summary["status"] == "complete" and again.skipped == [0]
    assert again.summary["episodes"]["outcomes"] == {"success": 2}
    assert [len(_pids(out, s)) for s in (0, 1)] == [1, 2]


def test_second_sweep_into_a_locked_directory_exits_2(tmp_path, capsys) -> None:
    out = tmp_path / "sweep"
    with sweep.lock_out_dir(out):
        assert main(_sweep_args(out)) == 2
        assert f"another sweep (pid {os.getpid()})" in _one_line_error(capsys)
    with sweep.lock_out_dir(out):  # released on exit: the next sweep may take it
        pass


def test_resume_runs_again_a_seed_whose_timeseries_is_missing(tmp_path, caplog) -> None:
    out = tmp_path / "sweep"
    with _helper_on_path(tmp_path) as helper:
        first = sweep.run_sweep("harvest_single_arm", [0, 1], out, workers=1,
                                episode=helper.episode, progress=False, plots=False,
                                fresh_process=False)
        assert first.summary["episodes"]["outcomes"] == {"success": 2}
        (sweep.episode_dir(out, 1) / "timeseries.npz").unlink()
        second = sweep.run_sweep("harvest_single_arm", [0, 1], out, workers=1,
                                 episode=helper.episode, progress=False, plots=False,
                                 fresh_process=False)
    assert second.skipped == [0]
    assert [len(_pids(out, s)) for s in (0, 1)] == [1, 2]
    assert (sweep.episode_dir(out, 1) / "timeseries.npz").is_file()
    assert "seed 1 is run again: its timeseries.npz is missing" in caplog.text
