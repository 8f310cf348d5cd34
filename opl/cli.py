"""The `opl` command line. Each subcommand lives in `opl.commands.<name>` with `add_parser` and `run`.

An `OplError` becomes one line on stderr and exit code 2; any other exception is a bug and keeps its
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .errors import OplError

COMMANDS = ("spacing", "plan", "run", "play", "view", "corner")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own usage errors: one line, exit 2
        sys.stderr.write(f"opl: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="opl", description="Offline programming for spray-painting robots.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"opl.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"opl.commands.{name}":
                continue  # command not built yet
            raise
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except OplError as exc:
        sys.stderr.write(f"opl: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("opl: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
