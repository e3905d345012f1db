"""The public entry points a script uses to do what the CLI does.

``run_episode(scenario, seed, out)`` runs one harvesting episode and writes its run directory;
the ``run``, ``sweep`` and ``bench`` commands call it.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from harvest_sim.commands import signals
from harvest_sim.report import base_report, write_json
from harvest_sim.scenario import load_scenario

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130


def outcome_of(results: dict[str, Any]) -> tuple[bool, list[str]]:
    """Whether an episode met its goal, and why not: every truly reachable bunch in the crate,
    none dropped, no safety violation, something harvested where there was something to harvest."""
    summary, rows = results["summary"], results["bunches"]
    why = []
    missing = [r["id"] for r in rows if r["reachable"] and not r["in_box"]]
    if missing:
        why.append(f"{len(missing)} truly reachable bunch(es) not in the crate: {missing}")
    if rows and summary["reachable"] == 0:
        why.append("no bunch is reachable")
    if summary.get("dropped"):
        why.append(f"{summary['dropped']} bunch(es) dropped")
    if results["safety"]["violations_count"]:
        why.append(f"{results['safety']['violations_count']} safety-violation ticks")
    return not why, why


def run_episode(scenario_name: str | Path | None, seed: int | None = None,
                out: Path | None = None, *, video: bool = False, gui: bool = False,
                frames_every: int = 0, progress: bool = False,
                on_progress: Callable[[str, dict], None] | None = None,
                detector: Any = None, rerun: Path | None = None, video_workers: int = 2,
                inline_video: bool = False, plots: bool = True) -> tuple[int, dict[str, Any]]:
    """Run one episode and write its run directory; returns (exit status, report).

    The run directory always gets ``replay.npz``, the scene recorded at the video rate
    (harvest_sim.replay). ``video``: after the episode, render ``video.mp4`` from it with
    ``video_workers`` processes (harvest_sim.render; 0 = this process); ``inline_video``: render
    the frames while simulating instead (the old way, one core; for comparisons).

    ``detector``: a ``perception.detector`` spec (``builtin``, ``oracle``, ``module:factory``,
    ``file.py:factory``) that overrides the scenario's, or an object with
    ``detect(perception.RgbdFrame) -> detections`` (guarded like any detector). ``rerun``: write
    a rerun recording there (needs the ``rerun`` extra). ``plots``: draw ``plots/`` (seed Figs.
    29–31; sweeps leave them out: about 3 s an episode, and timeseries.npz has the data). Raises
    :class:`~harvest_sim.exceptions.ScenarioError` for bad input (before anything is written).
    Everything else that goes wrong inside the episode ends up in the report (``outcome``
    ``error`` or ``interrupted``), which is always written.
    """
    import pybullet as p

    from harvest_sim.detectors import build_detector, guard_detector, with_detector
    from harvest_sim.exceptions import ScenarioError
    from harvest_sim.harvest.episode import HarvestEpisode
    from harvest_sim.progress import EpisodeProgress

    spec = detector if isinstance(detector, str) or detector is None else None
    scenario = with_detector(load_scenario(scenario_name), spec)
    if scenario.harvest is None:
        raise ScenarioError(f"{scenario.source_path}: harvest: required for `run`; allowed: a "
                            "harvesting scenario such as harvest_single_arm or harvest_dual_arm")
    if frames_every < 0:
        raise ScenarioError(f"--frames-every {frames_every}: allowed: 0 or K ≥ 1")
    seed = scenario.seed if seed is None else int(seed)
    if rerun is not None:
        from harvest_sim.rerun_log import import_rerun

        import_rerun()  # bad input (exit 2) before anything runs
    # a detector that cannot load is bad input too; the oracle needs the world (the episode)
    if spec is None and detector is not None:
        detector = guard_detector(detector, scenario)
    elif scenario.perception.detector != "oracle":
        detector = build_detector(scenario, None, seed)
    else:
        detector = None
    run_dir = Path(out) if out is not None else Path("runs") / f"{scenario.name}-seed{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    report = base_report("run", scenario, seed)
    report_path = run_dir / "report.json"
    write_json(report_path, report)
    client = p.connect(p.GUI if gui else p.DIRECT)
    bar = EpisodeProgress(progress, on_progress)
    episode = None
    recording = None
    status = EXIT_FAILED
    wall0 = time.perf_counter()

    def make_video(client_id: int, dt: float):
        from harvest_sim.video import EpisodeVideo

        return EpisodeVideo(run_dir / "video.mp4", client_id, scenario.harvest.video, dt,
                            frames_every)

    try:
        if scenario.harvest.row is not None:  # a whole row (issue 17)
            from harvest_sim.harvest.row_episode import RowEpisode as HarvestEpisode
        episode = HarvestEpisode(scenario, seed, client,
                                 make_video if video and inline_video else None, bar,
                                 detector=detector, frames_every=frames_every)
        if rerun is not None:
            from harvest_sim.rerun_log import RerunRecorder, attach_to_episode

            recording = RerunRecorder(Path(rerun), f"{scenario.name} seed {seed}")
            attach_to_episode(recording, episode)
        results = episode.run()
        report.update(results)
        ok, why = outcome_of(results)
        report["outcome"] = "success" if ok else "failed"
        report["outcome_reasons"] = why
        status = EXIT_OK if ok else EXIT_FAILED
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM (signals.Terminated)
        report["outcome"] = "interrupted"
        report["error"] = str(exc) or "interrupted by the user (Ctrl-C)"
        status = signals.exit_status(exc, EXIT_INTERRUPTED)
    except Exception as exc:  # the report must say what happened, whatever it was
        log.debug("episode failed", exc_info=True)
        report["outcome"] = "error"
        report["error"] = f"{type(exc).__name__}: {exc}"
        report["traceback"] = traceback.format_exc(limit=8)
    finally:
        signals.shield()  # the report and outputs below must be written whole
        bar.close()
        report["wall_time_s"] = time.perf_counter() - wall0
        if recording is not None:
            report["rerun"] = str(recording.close())
        if episode is not None:
            report.setdefault("detector", episode.detector.stats())
            if report["outcome"] in ("interrupted", "error"):
                try:  # partial results of what ran
                    partial = episode.results()
                    for key in ("bunches", "candidates", "summary", "safety", "controller",
                                "row"):
                        if key in partial:
                            report.setdefault(key, partial[key])
                except Exception as exc:  # keep the report writable
                    report["partial_results_error"] = str(exc)
            try:
                report["outputs"] = [str(pth.relative_to(run_dir))
                                     for pth in episode.write_outputs(run_dir, plots=plots)]
            except Exception as exc:
                report["outputs_error"] = f"{type(exc).__name__}: {exc}"
            if episode.video is not None:
                path = episode.video.close()
                report["video"] = None if path is None else str(path.relative_to(run_dir))
                report["video_frames"] = episode.video.frames_written
        write_json(report_path, report)
        p.disconnect(client)
    if video and not inline_video and episode is not None and episode.scene is not None:
        status = _render_after(run_dir, report, status, video_workers, progress)
        write_json(report_path, report)
    return status, report


def _render_after(run_dir: Path, report: dict[str, Any], status: int, workers: int,
                  progress: bool) -> int:
    """Render ``video.mp4`` of a finished (or interrupted) episode from its recording; a
    Ctrl-C or SIGTERM now stops the render (no partial file) and the report says how to
    render it later. Returns the exit status."""
    from harvest_sim.render import render_video

    report["video"], report["video_frames"] = None, 0
    signals.rearm()
    try:
        result = render_video(run_dir, workers=workers, progress=progress)
    except KeyboardInterrupt as exc:
        report["video_error"] = (f"render interrupted ({exc or 'Ctrl-C'}); render it with: "
                                 f"harvest-sim render {run_dir}")
        return signals.exit_status(exc, EXIT_INTERRUPTED)
    except Exception as exc:  # the episode's results stand; say why there is no video
        log.debug("render failed", exc_info=True)
        report["video_error"] = f"{type(exc).__name__}: {exc}"
        return status
    finally:
        signals.shield()
    if result.path is not None:
        report["video"] = str(result.path.relative_to(run_dir))
        report["video_frames"] = result.frames
    report["video_render"] = {"workers": result.workers, "wall_time_s": result.wall_time_s,
                              "frame_time_s": result.frame_time_s}
    return status
