"""The ``multiscope`` command.

Each subcommand lives in its own module here and exposes ``register(subparsers)``,
which adds its parser and sets ``func`` (taking the parsed ``argparse.Namespace``
and returning an exit code). Errors the user can cause are
:class:`multiscope.errors.MultiscopeError`; they become one line on stderr and
exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from multiscope import __version__
from multiscope.errors import MultiscopeError

# Modules that add subcommands, in the order `--help` lists them.
_COMMAND_MODULES = ("models_cmd", "simulate_cmd", "estimate_cmd")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="multiscope",
        description="Estimate two in-hand object poses from proprioception and wrist wrenches (MultiSCOPE).",
    )
    parser.add_argument("--version", action="version", version=f"multiscope {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in _COMMAND_MODULES:
        module = importlib.import_module(f"multiscope.cli.{name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MultiscopeError as exc:
        print(f"multiscope {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"multiscope {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
