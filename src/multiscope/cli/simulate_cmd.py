"""Subcommands (to be filled in)."""


def register(subparsers) -> None:
    pass
