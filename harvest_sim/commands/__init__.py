"""Sub-commands of ``harvest-sim``: each module has ``add_parser(subparsers)`` and ``run(args)``."""
