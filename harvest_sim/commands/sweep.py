"""``harvest-sim sweep SCENARIO --seeds A:B [--workers N] [--scheduler ADDRESS] [--out DIR]``.

Runs one episode per seed, each in its own worker process (or on an existing Dask cluster with
``--scheduler tcp://HOST:PORT``), and writes ``DIR/summary.json``, ``DIR/episodes.csv``,
``DIR/plots/`` and every episode's run directory under ``DIR/episodes/seed-N/``. Running the
same command again resumes: seeds that already finished are not run again. Exit status: 0 when
every episode finished without an error, 1 when some episode raised or its worker died, 2 for
bad input (also a second sweep into a --out that one is writing), 130 when interrupted by
Ctrl-C, 143 by SIGTERM (the finished episodes are kept; the workers end with the sweep).
"""

from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

from harvest_sim.commands.arguments import add_executor_options, check_out_dir
from harvest_sim.scenario import load_scenario
from harvest_sim.sweep import (
    check_scheduler_address,
    default_episode,
    format_table,
    parse_seeds,
    run_sweep,
)


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the ``sweep`` sub-command."""
    parser = subparsers.add_parser(
        "sweep", help="run many seeds of a scenario in parallel processes or on a Dask cluster",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument("scenario", help="scenario name or .yaml path")
    parser.add_argument("--seeds", required=True,
                        help="A:B (seeds A..B-1), N, or a comma list such as 0:10,15,20")
    add_executor_options(parser)
    parser.add_argument("--out", type=Path, default=None,
                        help="sweep directory (default: runs/sweep-<scenario>)")
    parser.add_argument("--retry-errors", action="store_true",
                        help="when resuming, also re-run the seeds that ended with an error")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-plots", action="store_true", help="do not write plots/")
    parser.add_argument("--detector", default=None, metavar="SPEC",
                        help="builtin, oracle, package.module:factory or path/to/file.py:factory "
                             "for every episode (default: the scenario's perception.detector)")
    return parser


def detector_episode(scenario: str, seed: int, out_dir: Path, *, detector: str,
                     plots: bool = False) -> dict:
    """The real harvesting episode with ``--detector`` (a module-level function: workers
    unpickle it by name)."""
    from harvest_sim.api import run_episode

    _, report = run_episode(scenario, seed, Path(out_dir), video=False, progress=False,
                            detector=detector, plots=plots)
    return report


def run(args: argparse.Namespace) -> int:
    """Entry point of ``harvest-sim sweep``; returns the exit status."""
    from harvest_sim.exceptions import ScenarioError

    seeds = parse_seeds(args.seeds)
    if args.workers is not None and args.workers < 1:
        raise ScenarioError(f"--workers {args.workers}: allowed: 1 or more")
    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    check_out_dir(args.out if args.out is not None else Path("runs"))
    from harvest_sim.detectors import build_detector, with_detector

    scenario = load_scenario(args.scenario)  # bad scenario → exit 2 before any worker starts
    scenario = with_detector(scenario, args.detector)  # relative paths made absolute here
    if scenario.perception.detector != "oracle":
        build_detector(scenario, None, scenario.seed)  # a detector that cannot load → exit 2
    if scenario.harvest is None:
        raise ScenarioError(f"{scenario.source_path}: harvest: required for `sweep`; allowed: a "
                            "harvesting scenario such as harvest_single_arm")
    out = args.out or Path("runs") / f"sweep-{scenario.name}"
    if args.detector is not None:
        episode = functools.partial(detector_episode, detector=scenario.perception.detector,
                                    plots=args.episode_plots)
    else:
        episode = functools.partial(default_episode, plots=True) if args.episode_plots else None
    result = run_sweep(str(args.scenario), seeds, out, workers=args.workers, episode=episode,
                       scheduler=args.scheduler, scenario_name=scenario.name,
                       retry_errors=args.retry_errors, progress=not args.no_progress,
                       plots=not args.no_plots, detector=scenario.perception.detector,
                       detector_from="scenario" if args.detector is None else "--detector")
    sys.stdout.write(format_table(result.summary) + f"\nsummary: {out / 'summary.json'}\n")
    errors = result.summary["episodes"]["outcomes"].get("error", 0)
    return 0 if errors == 0 and not result.summary["episodes"]["missing"] else 1
