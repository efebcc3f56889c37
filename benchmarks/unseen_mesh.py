"""Write a tool mesh that no poke set was tuned for: a spatula (grip tab, neck, flared and slanted blade).

    python benchmarks/unseen_mesh.py --out out/meshes/spatula.stl
    python benchmarks/accuracy.py --tool out/meshes/spatula.stl --actions 5 --out out/acc/spatula

Its pokes are chosen for the mesh by ``multiscope.planning.choose`` (no named set). The
outline is fixed here, in millimetres, in the tool frame convention (origin at the grasp
point, y the thin direction, the tool along +z); the grip tab is the built-ins' own, so
the grasp is valid over the whole prior.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import shapely.geometry as sg

from multiscope.models.tools import TAB_HALF_WIDTH, TAB_TOP, _extrude_xz, _finish, _grip_tab

BLADE_MM = [(-5, 25), (5, 25), (7, 70), (22, 118), (-12, 126), (-7, 70)]
THICKNESS_MM = 6.0


def spatula():
    outline = _grip_tab(TAB_HALF_WIDTH, TAB_TOP).union(sg.Polygon(BLADE_MM))
    return _finish(_extrude_xz(outline, THICKNESS_MM), "spatula")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/meshes/spatula.stl"))
    args = p.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    spatula().export(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
