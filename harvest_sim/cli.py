"""The ``harvest-sim`` command line: one sub-command per module in :mod:`harvest_sim.commands`.

Exit status: 0 success, 1 the run finished but failed its goal, 2 bad input (one-line message on
stderr, no traceback), 130 interrupted by Ctrl-C, 143 stopped by SIGTERM (handled like Ctrl-C:
:mod:`harvest_sim.commands.signals`).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from harvest_sim.commands.signals import exit_status, terminate_as_interrupt
from harvest_sim.exceptions import HarvestSimError

COMMANDS = ("run", "render", "validate", "perceive", "sweep", "envelope", "bench", "show",
            "dataset")

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse exits 2 too; keep its usage line short
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"harvest-sim: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available sub-command."""
    parser = _Parser(
        prog="harvest-sim",
        description="Simulate a dual-arm grape-harvesting robot with perception in the loop.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"harvest_sim.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"harvest_sim.commands.{name}":
                raise
            continue
        sub_parser = module.add_parser(sub)
        sub_parser.set_defaults(handler=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
    )
    # the one-off native compile of the controller takes seconds: say so at the default level
    logging.getLogger("control.native").setLevel(min(logging.INFO, logging.getLogger().level))
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        with terminate_as_interrupt():
            return int(handler(args))
    except HarvestSimError as exc:
        print(f"harvest-sim: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as exc:
        print(f"harvest-sim: {exc or 'interrupted'}", file=sys.stderr)
        return exit_status(exc, EXIT_INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())
