"""CLI subcommands: each module has `add_parser(subparsers)` (which sets `run`) and a `run(args)`."""
