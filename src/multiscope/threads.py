"""How many threads the compiled kernels split a large computation over."""

from __future__ import annotations

import os
import warnings


def threads_from_environment(default_cap: int = 4) -> int:
    """How many threads a large computation is split over: ``MULTISCOPE_THREADS`` where it is set (a robot
    computer running other work caps it; a test runner with a process per core sets 1), else the CPUs, at most
    ``default_cap``. An unusable value is warned about and the default taken."""
    cpus = max(1, min(default_cap, os.cpu_count() or 1))
    raw = os.environ.get("MULTISCOPE_THREADS")
    if raw is None or raw.strip() == "":
        return cpus
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value < 1:
        warnings.warn(f"MULTISCOPE_THREADS={raw!r} is not a whole number >= 1; using {cpus} threads", stacklevel=2)
        return cpus
    return value
