"""Argument types shared by the subcommands (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse

import numpy as np


def pose_triple(text: str) -> tuple[float, float, float]:
    """``"x,z,theta"`` (m, m, rad) -> a tuple of three finite floats."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,z,theta (m, m, rad), got {text!r}") from None
    if len(values) != 3 or not all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"expected three finite numbers x,z,theta (m, m, rad), got {text!r}")
    return values


AIM_HELP = (
    "how each poke is aimed: 'estimate' (default: from the estimate after the pokes so far, the first from "
    "the nominal grasp; what a robot does), 'nominal' (every poke from the nominal grasp, the paper's open loop) "
    "or 'truth' (an oracle that aims with the true poses: only to reproduce the paper, whose true offsets are zero)"
)


def add_aim_option(parser: argparse.ArgumentParser, default: str = "estimate") -> None:
    """``--aim estimate|nominal|truth``."""
    parser.add_argument("--aim", choices=("estimate", "nominal", "truth"), default=default, help=AIM_HELP)


def action_count(text: str) -> str | int:
    """``"named"`` or a positive number of random actions."""
    if text == "named":
        return "named"
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'named' or a number of random actions, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1 action, got {n}")
    return n
