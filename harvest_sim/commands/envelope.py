"""``harvest-sim envelope SCENARIO --seeds A:B --error-mm 0,5,10 --axis approach,lateral,vertical``.

The tolerance envelope (:mod:`harvest_sim.envelope`): the oracle detector with an injected
cut-point error of each magnitude along each axis (approach: horizontal, head camera → cut point;
lateral: horizontal, up × approach; vertical: world up), one episode per level, axis and seed, on
local worker processes or a Dask cluster (``--scheduler tcp://HOST:PORT``), and, unless
``--no-builtin``, the built-in detector on the same seeds. Writes ``DIR/envelope.json`` (success
over truly reachable bunches per level and axis with 95 % Wilson intervals, failure causes,
the tolerance; recall and success against occlusion and light), ``DIR/envelope.png`` and every
episode's run directory under ``DIR/cells/<cell>/episodes/seed-N/``. Running the same command
again resumes. Exit status: 0 when every episode finished without an error, 1 when some raised
or are missing, 2 for bad input, 130 when interrupted by Ctrl-C, 143 by SIGTERM (envelope.json
then says what is missing).
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from pathlib import Path

from harvest_sim.commands.arguments import add_executor_options, check_out_dir
from harvest_sim.envelope import (
    AXES,
    format_table,
    parse_axes,
    parse_error_levels,
    run_envelope,
)
from harvest_sim.sweep import check_scheduler_address, default_episode, parse_seeds


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the ``envelope`` sub-command."""
    parser = subparsers.add_parser(
        "envelope", help="harvest success against an injected localization error (oracle), "
                         "per axis: the gripper's tolerance",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument("scenario", help="harvesting scenario name or .yaml path")
    parser.add_argument("--seeds", required=True,
                        help="A:B (seeds A..B-1), N, or a comma list such as 0:10,15,20")
    parser.add_argument("--error-mm", default="0,5,10,15,20,30",
                        help="error magnitudes [mm], comma list, each >= 0 (default: "
                             "0,5,10,15,20,30); 0 is run once and shared by the axes")
    parser.add_argument("--axis", default=",".join(AXES),
                        help=f"axes, comma list of {', '.join(AXES)} (default: all)")
    add_executor_options(parser)
    parser.add_argument("--out", type=Path, default=None,
                        help="envelope directory (default: runs/envelope-<scenario>)")
    parser.add_argument("--no-builtin", action="store_true",
                        help="skip the built-in detector's runs (recall and success against "
                             "occlusion and light)")
    parser.add_argument("--retry-errors", action="store_true",
                        help="when resuming, also re-run the episodes that ended with an error")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-plot", action="store_true", help="do not write envelope.png")
    return parser


def run(args: argparse.Namespace) -> int:
    """Entry point of ``harvest-sim envelope``; returns the exit status."""
    from harvest_sim.exceptions import ScenarioError

    seeds = parse_seeds(args.seeds)
    levels = parse_error_levels(args.error_mm)
    axes = parse_axes(args.axis)
    if args.workers is not None and args.workers < 1:
        raise ScenarioError(f"--workers {args.workers}: allowed: 1 or more")
    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    out = args.out or Path("runs") / f"envelope-{Path(str(args.scenario)).stem}"
    check_out_dir(out)
    result = run_envelope(args.scenario, seeds, levels, axes, out,
                          workers=args.workers or os.cpu_count() or 1,
                          scheduler=args.scheduler, builtin=not args.no_builtin,
                          retry_errors=args.retry_errors, progress=not args.no_progress,
                          plot=not args.no_plot,
                          episode=functools.partial(default_episode, plots=True)
                          if args.episode_plots else None)
    env = result.envelope
    sys.stdout.write(format_table(env) + f"\nenvelope: {out / 'envelope.json'}\n")
    errors = sum(len(p["episodes"]["with_error"]) for c in env["curves"].values() for p in c)
    return 0 if env["complete"] and errors == 0 else 1
