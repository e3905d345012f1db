"""``harvest-sim run [SCENARIO] [--seed N] [--out DIR] [--video] [--gui] [--frames-every K]``.

Runs one harvesting episode and writes the run directory: ``report.json`` (schema
harvest-sim/report/1), ``timeseries.npz``, ``plots/*.png`` and, with ``--video``, ``video.mp4``.
Ctrl-C, SIGTERM or an error inside the episode still leaves a valid ``report.json``
(``"outcome": "interrupted"`` or ``"error"`` with the message), the timeseries and plots of what
ran and a playable video up to that point.
Exit status: 0 when every reachable (and detected) bunch ended in the box, 1 otherwise, 2 for bad
input, 130 when interrupted by Ctrl-C, 143 by SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
import traceback
from pathlib import Path
from typing import Any

from harvest_sim.commands import signals
from harvest_sim.commands.arguments import check_out_dir, check_seed
from harvest_sim.report import base_report, write_json
from harvest_sim.scenario import DEFAULT_SCENARIO, load_scenario

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``run`` sub-command."""
    parser = subparsers.add_parser(
        "run", help="run one harvesting episode",
        description="Run one harvesting episode (look, plan, pick, place) and write a run "
                    "directory with report.json, timeseries.npz, plots/ and optionally video.mp4.",
    )
    parser.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                        help=f"scenario name or .yaml path (default: {DEFAULT_SCENARIO})")
    parser.add_argument("--seed", type=int, default=None,
                        help="episode seed (default: the scenario's seed)")
    parser.add_argument("--out", type=Path, default=None,
                        help="run directory (default: runs/<scenario>-seed<N>)")
    parser.add_argument("--video", action="store_true", help="write video.mp4 (offscreen)")
    parser.add_argument("--gui", action="store_true", help="open the PyBullet GUI")
    parser.add_argument("--frames-every", type=int, default=0, metavar="K",
                        help="one video frame every K control ticks (default 0: 30 frames per "
                             "simulated second, real-time playback)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


class _Progress:
    """A tqdm bar on stderr over the bunches, with the phase and simulated time."""

    def __init__(self, enabled: bool) -> None:
        self.bar = None
        self.enabled = enabled and sys.stderr is not None

    def __call__(self, event: str, info: dict) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        if event == "scanned":
            self.bar = tqdm(total=info["bunches"], desc="harvest", unit="bunch", file=sys.stderr,
                            leave=True, dynamic_ncols=True)
            self.bar.set_postfix_str(f"{info['detections']} detected")
        elif self.bar is not None and event == "bunch":
            self.bar.set_postfix_str(f"bunch #{info['id']}")
        elif self.bar is not None and event == "bunch_done":
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_episode(scenario_name: str | Path | None, seed: int | None = None,
                out: Path | None = None, *, video: bool = False, gui: bool = False,
                frames_every: int = 0, progress: bool = False) -> tuple[int, dict[str, Any]]:
    """Run one episode and write its run directory; returns (exit status, report).

    Raises :class:`~harvest_sim.exceptions.ScenarioError` for a bad scenario (before anything
    is written). Everything else that goes wrong inside the episode ends up in the report.
    """
    import pybullet as p

    from harvest_sim.episode import HarvestEpisode
    from harvest_sim.exceptions import ScenarioError

    scenario = load_scenario(scenario_name)
    if scenario.harvest is None:
        raise ScenarioError(f"{scenario.source_path}: harvest: required for `run`; allowed: a "
                            "harvesting scenario such as harvest_single_arm or harvest_dual_arm")
    if frames_every < 0:
        raise ScenarioError(f"--frames-every {frames_every}: allowed: 0 or K ≥ 1")
    seed = scenario.seed if seed is None else int(seed)
    run_dir = Path(out) if out is not None else Path("runs") / f"{scenario.name}-seed{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    report = base_report("run", scenario, seed)
    report_path = run_dir / "report.json"
    write_json(report_path, report)
    client = p.connect(p.GUI if gui else p.DIRECT)
    bar = _Progress(progress)
    episode = None
    status = EXIT_FAILED
    wall0 = time.perf_counter()

    def make_video(client_id: int, dt: float):
        from harvest_sim.video import EpisodeVideo

        return EpisodeVideo(run_dir / "video.mp4", client_id, scenario.harvest.video, dt,
                            frames_every)

    try:
        episode = HarvestEpisode(scenario, seed, client, make_video if video else None, bar)
        results = episode.run()
        report.update(results)
        reach = [r for r in results["bunches"] if r["detected"] and r["reachable"]]
        # nothing detected in a section with bunches is a failed goal, not a vacuous success
        found = bool(reach) or not results["bunches"]
        ok = found and all(r["in_box"] for r in reach) and \
            results["safety"]["violations_count"] == 0
        report["outcome"] = "success" if ok else "failed"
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
        if episode is not None:
            if report["outcome"] in ("interrupted", "error"):
                try:  # partial results of what ran
                    partial = episode.results()
                    for key in ("bunches", "summary", "safety", "controller"):
                        report.setdefault(key, partial[key])
                except Exception as exc:  # keep the report writable
                    report["partial_results_error"] = str(exc)
            try:
                report["outputs"] = [str(pth.relative_to(run_dir))
                                     for pth in episode.write_outputs(run_dir)]
            except Exception as exc:
                report["outputs_error"] = f"{type(exc).__name__}: {exc}"
            if episode.video is not None:
                path = episode.video.close()
                report["video"] = None if path is None else str(path.relative_to(run_dir))
                report["video_frames"] = episode.video.frames_written
        write_json(report_path, report)
        p.disconnect(client)
    return status, report


def run(args: argparse.Namespace) -> int:
    """Entry point of ``harvest-sim run``."""
    check_seed(args.seed)
    check_out_dir(args.out if args.out is not None else Path("runs"))
    status, report = run_episode(args.scenario, args.seed, args.out, video=args.video,
                                 gui=args.gui, frames_every=args.frames_every,
                                 progress=not args.no_progress)
    summary = report.get("summary") or {}
    out = args.out or Path("runs") / f"{report['scenario_name']}-seed{report['seed']}"
    line = (f"{report['outcome']}: {summary.get('in_box', 0)}/{summary.get('bunches', '?')} "
            f"bunches in the box ({summary.get('reachable_and_detected', '?')} reachable and "
            f"detected); report: {Path(out) / 'report.json'}")
    if report.get("error"):
        line += f"; {report['error']}"
    sys.stderr.write(line + "\n")
    return status
