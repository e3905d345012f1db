"""``harvest-sim run [SCENARIO] [--seed N] [--out DIR] [--video] [--gui] [--frames-every K]``.

Runs one harvesting episode and writes the run directory: ``report.json`` (schema
harvest-sim/report/1), ``timeseries.npz``, ``replay.npz`` (the scene at the video rate),
``plots/*.png`` and, with ``--video``, ``video.mp4``: the episode runs at full speed, then the
video is rendered from ``replay.npz`` on ``--video-workers`` processes (harvest_sim.render).
Ctrl-C, SIGTERM or an error inside the episode still leaves a valid ``report.json``
(``"outcome": "interrupted"`` or ``"error"`` with the message), the timeseries and plots of what
ran and a playable video up to that point.
Exit status: 0 when every truly reachable bunch ended in the crate (none dropped, no safety
violation), 1 otherwise, 2 for bad input, 130 when interrupted by Ctrl-C, 143 by SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from harvest_sim.api import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, run_episode
from harvest_sim.commands.arguments import check_out_dir, check_seed
from harvest_sim.scenario import DEFAULT_SCENARIO

log = logging.getLogger(__name__)

__all__ = ["EXIT_FAILED", "EXIT_INTERRUPTED", "EXIT_OK", "add_parser", "run", "run_episode"]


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
    parser.add_argument("--video", action="store_true",
                        help="write video.mp4 (offscreen; rendered from the recording after the "
                             "episode)")
    parser.add_argument("--video-workers", type=int, default=2, metavar="N",
                        help="processes that render the video (default 2; 0 = this process)")
    parser.add_argument("--gui", action="store_true", help="open the PyBullet GUI")
    parser.add_argument("--frames-every", type=int, default=0, metavar="K",
                        help="one video frame every K control ticks (default 0: 30 frames per "
                             "simulated second, real-time playback)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--detector", default=None, metavar="SPEC",
                        help="builtin, oracle, package.module:factory or path/to/file.py:factory "
                             "(default: the scenario's perception.detector)")
    parser.add_argument("--rerun", type=Path, default=None, metavar="FILE.rrd",
                        help='write a rerun recording (needs: pip install -e ".[rerun]")')
    return parser


def run(args: argparse.Namespace) -> int:
    """Entry point of ``harvest-sim run``."""
    check_seed(args.seed)
    check_out_dir(args.out if args.out is not None else Path("runs"))
    if args.video_workers < 0:
        from harvest_sim.exceptions import ScenarioError

        raise ScenarioError(f"--video-workers {args.video_workers}: allowed: an integer >= 0")
    status, report = run_episode(args.scenario, args.seed, args.out, video=args.video,
                                 gui=args.gui, frames_every=args.frames_every,
                                 progress=not args.no_progress, detector=args.detector,
                                 rerun=args.rerun, video_workers=args.video_workers)
    summary = report.get("summary") or {}
    out = args.out or Path("runs") / f"{report['scenario_name']}-seed{report['seed']}"
    line = (f"{report['outcome']}: {summary.get('in_box', 0)}/{summary.get('bunches', '?')} "
            f"bunches in the crate ({summary.get('reachable', '?')} truly reachable; "
            f"{summary.get('candidates', '?')} candidates, "
            f"{summary.get('false_positive_attempts', 0)} false-positive attempts); "
            f"report: {Path(out) / 'report.json'}")
    if report.get("error"):
        line += f"; {report['error']}"
    detector_verdict = (report.get("detector") or {}).get("verdict", "ok")
    if detector_verdict != "ok":
        line += f"; detector: {detector_verdict}"
    sys.stderr.write(line + "\n")
    return status
