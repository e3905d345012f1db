"""``harvest-sim bench [--out FILE] [--quick]``: every timing figure side by side, as ratios.

Runs the HQP step against its per-level path and DAQP's hierarchical mode, the kinematics against
PyBullet, detection against rendering, the episode's real-time factor with and without video, and
a sweep on 2 workers against 1 worker, all in one run on this machine (see
:mod:`harvest_sim.bench`). Writes JSON (schema ``harvest-sim/bench/1``) and prints a table. An
entry that cannot run is reported as skipped with the reason. ``--quick`` uses few repetitions
and no real episodes (for CI).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harvest_sim.bench import SECTIONS, format_table, run_bench
from harvest_sim.commands.arguments import check_out_file

DEFAULT_OUT = Path("runs") / "bench.json"


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the ``bench`` sub-command."""
    parser = subparsers.add_parser(
        "bench", help="timing ratios of every part, measured side by side in one run",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"JSON output file (default: {DEFAULT_OUT})")
    parser.add_argument("--quick", action="store_true",
                        help="few repetitions and no real episodes (seconds instead of minutes)")
    parser.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS),
                        metavar="SECTION", help=f"run only these sections ({', '.join(SECTIONS)})")
    return parser


def run(args: argparse.Namespace) -> int:
    """Entry point of ``harvest-sim bench``; returns the exit status (0: written)."""
    check_out_file(args.out)
    payload = run_bench(quick=args.quick, out=args.out, sections=args.only)
    sys.stdout.write(format_table(payload) + f"\nwritten: {args.out}\n")
    return 0
