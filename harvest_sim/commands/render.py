"""``harvest-sim render RUN_DIR [--camera NAME] [--fps N] [--size WxH] [--workers N |
--scheduler ADDRESS] [--out FILE]``.

Renders a run's video again from its scene recording (``RUN_DIR/replay.npz``, written by every
``harvest-sim run``), without simulating: the world is rebuilt from the recorded scenario and
seed in each worker process, set to each recorded instant and rendered (harvest_sim.render).
Cameras: ``overview`` (the run's video), ``head``, ``orbit`` and the scenario's named views
(``harvest.video.views``). Exit status: 0 written, 2 bad input, 130/143 interrupted (no partial
file is left).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from harvest_sim.commands.arguments import check_out_file
from harvest_sim.exceptions import HarvestSimError

log = logging.getLogger(__name__)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``render`` sub-command."""
    parser = subparsers.add_parser(
        "render", help="render a run's video again from its recording (any camera, in parallel)",
        description="Render RUN_DIR's video from its scene recording (replay.npz) without "
                    "simulating again: overview (the run's video.mp4), head, orbit or a named "
                    "view of the scenario.",
    )
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR",
                        help="a run directory written by `harvest-sim run`")
    parser.add_argument("--camera", default="overview", metavar="NAME",
                        help="overview (default), head, orbit or a harvest.video.views name")
    parser.add_argument("--fps", type=float, default=None,
                        help="frames per second of the file (default: the recording's; the "
                             "video keeps the recording's speed)")
    parser.add_argument("--size", default=None, metavar="WxH",
                        help="frame size in pixels (default: the camera's)")
    parser.add_argument("--workers", type=int, default=2,
                        help="worker processes (default 2; 0 = this process)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="render on a Dask cluster (tcp://HOST:PORT) instead")
    parser.add_argument("--out", type=Path, default=None, metavar="FILE.mp4",
                        help="output file (default: RUN_DIR/video.mp4 for overview, "
                             "RUN_DIR/video_<camera>.mp4 otherwise)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def run(args: argparse.Namespace) -> int:
    """Entry point of ``harvest-sim render``."""
    from harvest_sim.render import parse_size, render_video

    size = parse_size(args.size)
    check_out_file(args.out)
    try:
        result = render_video(args.run_dir, args.out, camera=args.camera, fps=args.fps,
                              size=size, workers=args.workers, scheduler=args.scheduler,
                              progress=not args.no_progress)
    except (HarvestSimError, KeyboardInterrupt):
        raise
    except Exception as exc:  # a worker that raised or died: one line, the traceback with -v
        log.debug("render failed", exc_info=True)
        sys.stderr.write(f"harvest-sim: render failed: {type(exc).__name__}: "
                         f"{' '.join(str(exc).split())} (no video written; -v shows the "
                         "traceback, --workers 0 renders in this process)\n")
        return 1
    sys.stderr.write(f"rendered {result.frames} frames ({args.camera}, {result.fps:g} fps) in "
                     f"{result.wall_time_s:.1f} s with "
                     f"{args.scheduler or f'{result.workers} worker(s)'}: {result.path}\n")
    return 0
