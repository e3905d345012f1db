"""``harvest-sim validate [NAME ...] [--out DIR] [--short]``: the seed's validation cases (§3.1).

Runs each case on the simulated robot, writes ``DIR/<NAME>/`` (report.json, timeseries.npz,
plots/*.png with the snapshot strip plots/snapshots.png), prints a table of every check and exits
0 when all pass, 1 when one fails, 2 for bad input (unknown case, bad scenario file).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harvest_sim.commands.arguments import check_out_dir
from harvest_sim.exceptions import ScenarioError

DEFAULT_OUT = Path("runs/validate")


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``validate`` sub-command."""
    from harvest_sim.validation import VALIDATION_CASES

    parser = subparsers.add_parser(
        "validate",
        help="reproduce the seed's validation cases and check their pass criteria",
        description=(
            "Reproduce the simulations of the seed's Section 3.1 on the simulated robot, write "
            "report.json, timeseries.npz, plots and a snapshot strip per case, and check every "
            "pass criterion. "
            f"Cases: {', '.join(VALIDATION_CASES)}."
        ),
    )
    parser.add_argument(
        "names", nargs="*", metavar="NAME",
        help="case names or scenario .yaml paths (default: all five cases)",
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"output folder (default: {DEFAULT_OUT})")
    parser.add_argument("--short", action="store_true",
                        help="shorter runs (each case's short_duration_s), same checks (CI)")
    return parser


def run(args: argparse.Namespace) -> int:
    """Run the chosen cases; 0 all passed, 1 a check failed or a case crashed, 2 bad input."""
    from harvest_sim.validation import VALIDATION_CASES, format_table, run_validation

    names = list(args.names) or list(VALIDATION_CASES)
    for name in names:
        if not name.endswith((".yaml", ".yml")) and name not in VALIDATION_CASES:
            raise ScenarioError(
                f"{name}: no such validation case; allowed: {', '.join(VALIDATION_CASES)} "
                "or a scenario .yaml path with a validation: section"
            )
    check_out_dir(args.out)
    results = run_validation(names, out_dir=args.out, short=args.short)
    sys.stdout.write(format_table(results) + "\n")
    return 0 if all(r.passed for r in results) else 1
