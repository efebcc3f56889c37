"""Objects on the command line: ``--tool``/``--probe`` as built-in names or mesh files, with ``--units``/``--scale``."""

from __future__ import annotations

import argparse

from multiscope.cli.args import positive_float
from multiscope.errors import ConfigError


def add_mesh_options(p: argparse.ArgumentParser) -> None:
    """``--units`` and ``--scale`` for the mesh files given to ``--tool``/``--probe``."""
    p.add_argument("--units", choices=("m", "cm", "mm", "in"),
                   help="length unit of the mesh file(s) given to --tool/--probe (default m; built-ins are in metres)")
    p.add_argument("--scale", type=positive_float,
                   help="multiply the coordinates of the mesh file(s) given to --tool/--probe by S (after --units)")


def load_objects(specs: dict[str, str], args) -> dict:
    """arm -> ObjectModel for built-in names or mesh files; ``--units``/``--scale`` apply to the mesh files.

    Raises:
        ConfigError: ``--units``/``--scale`` given but every object is a built-in.
        MeshError: an unknown name or an unusable mesh file (one line naming it).
    """
    from multiscope.models import BUILTIN_TOOLS, load_model

    mesh_units = {"units": getattr(args, "units", None), "scale": getattr(args, "scale", None)}
    if any(v is not None for v in mesh_units.values()) and all(s in BUILTIN_TOOLS for s in specs.values()):
        given = ", ".join(f"--{arm} {spec}" for arm, spec in specs.items())
        verb = "is a built-in" if len(specs) == 1 else "are built-ins"
        raise ConfigError(f"--units/--scale are for mesh files, but {given} {verb} (already in metres)")
    return {arm: load_model(spec) if spec in BUILTIN_TOOLS else load_model(spec, **mesh_units)
            for arm, spec in specs.items()}
