"""Built-in tools, generated from parameters: wrench, hex key, pawl, gear and probe.

Every built-in is a watertight mesh in its object frame O (see
:mod:`multiscope.models.object_model`): origin at the grasp point, y the finger
closing direction (the thin direction of a flat tool), the tool reaching out
along +z. Dimensions are written here in millimetres and converted to metres.

Two constraints shape every built-in, because true in-hand poses are drawn from
the whole prior (tool: +-2 cm in x and z, +-15 deg; probe: +-1 cm, +-10 deg):

* **Palm clearance.** The Panda palm lies about 45-50 mm behind E's origin. No
  point of any object reaches below ``z = -24 mm`` in O, and the bottom corners
  are chamfered so that ``cos(t) z - sin(t) |x| >= -24 mm`` for every tilt
  ``|t| <= 15 deg``: shifted down 2 cm and tilted 15 deg, nothing goes below
  ``z = -44 mm`` in E, 1 mm clear of the palm.
* **Pad coverage.** Each object carries a flat grip tab between the pads, like
  the 3D-printed tools of the paper (its real wrench has a pattern that
  interfaces with the Panda fingers), wide enough that the 18 x 20 mm finger
  pads stay mostly on it over the whole prior. The tab's thickness is the
  gripper opening, ``grasp_width`` (< 80 mm, the Panda's largest opening).
  Over a 7x7x7 grid of the prior the pads' mid-plane is at least 32% inside a
  tool (88% on average; the palm rule limits the worst corner) and 93% inside
  the probe (tests/test_models_tools.py); the estimator asks for 25%.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely.geometry as sg
import trimesh
from shapely import affinity

from multiscope.errors import MeshError

MM = 1e-3  # metres per millimetre

# Lowest z (m, object frame) any part of an object may reach, and the largest
# in-hand tilt (rad) the bottom chamfers are designed for (the tool prior's).
# -24 mm, not the -25 mm limit: shifted 2 cm down and tilted 15 deg, the object
# then still clears the palm face (45 mm behind E) by 1 mm.
PALM_CLEARANCE_Z = -0.024
MAX_TILT = np.deg2rad(15.0)

# The tools' grip tab (mm): 56 mm wide and reaching 32 mm above the grasp point,
# so an 18 mm pad shifted 2 cm sideways still has 17 mm on it, and shifted 2 cm
# down (object up) it still has the tab's upper part. Below, the palm rule caps it.
TAB_HALF_WIDTH = 28.0
TAB_TOP = 32.0


@dataclass(frozen=True)
class ToolSpec:
    """A built-in object: how to build its mesh and the facts that go with it.

    Attributes:
        name: the built-in's name (``load_model`` spec).
        role: ``"tool"`` or ``"probe"``.
        description: one line for people, with the key dimensions.
        build: returns the watertight mesh in O, metres.
        grasp_width: gripper opening (m) at the grasp (the grip tab's thickness).
        tip: ``(3,)`` contact tip in O (m) for a probe, else None.
        segmentation: default Alg. 1 parameters (``n_clusters``, ``eps`` in m,
            ``min_samples``), chosen so every flat face is its own face.
        dimensions: headline dimensions (m) for ``multiscope tools``.
    """

    name: str
    role: str
    description: str
    build: Callable[[], trimesh.Trimesh]
    grasp_width: float
    tip: tuple[float, float, float] | None = None
    segmentation: dict = field(default_factory=dict)
    dimensions: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- helpers


def _grip_tab(half_width_mm: float, top_mm: float) -> sg.Polygon:
    """The grip tab's outline in the x-z plane (mm), its bottom shaped for palm clearance.

    The set of points with ``cos(t) z - sin(t) x >= z_min`` for every ``|t| <= MAX_TILT``
    is bounded below by an arc of radius ``|z_min|`` about the origin (for directions
    within ``MAX_TILT`` of -z) continued by its two tangent lines. The outline uses
    the arc's inscribed chords (a shallow V with its point at ``z_min``), so it
    lies inside that set: tilted by up to ``MAX_TILT``, nothing goes below ``z_min``.
    """
    z_min = PALM_CLEARANCE_Z / MM
    s, c = np.sin(MAX_TILT), np.cos(MAX_TILT)
    r = -z_min
    z_corner = (z_min + s * half_width_mm) / c  # on the tangent line at x = +-half_width
    return sg.Polygon(
        [
            (-half_width_mm, z_corner),
            (-r * s, -r * c),
            (0.0, z_min),
            (r * s, -r * c),
            (half_width_mm, z_corner),
            (half_width_mm, top_mm),
            (-half_width_mm, top_mm),
        ]
    )


def _extrude_xz(outline_mm: sg.Polygon, thickness_mm: float) -> trimesh.Trimesh:
    """Extrude an x-z outline (mm) symmetrically along y by ``thickness_mm``; mesh in metres.

    trimesh extrudes a polygon in (u, v) along w; we map x = u, z = v, y = t/2 - w,
    a proper rotation, so the outward normals stay outward.
    """
    mesh = trimesh.creation.extrude_polygon(affinity.scale(outline_mm, MM, MM, origin=(0, 0)), thickness_mm * MM)
    u_to_O = np.array(
        [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.5 * thickness_mm * MM],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    mesh.apply_transform(u_to_O)
    return mesh


def _finish(mesh: trimesh.Trimesh, name: str) -> trimesh.Trimesh:
    """Merge duplicate vertices, orient normals outward, check it is a closed volume."""
    mesh.merge_vertices()
    mesh.remove_unreferenced_vertices()
    mesh.fix_normals()
    if not (mesh.is_watertight and mesh.is_volume):
        raise MeshError(f"built-in tool {name!r}: generated mesh is not a closed volume (a bug in tools.py)")
    return mesh


def _union(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    return trimesh.boolean.union(meshes, engine="manifold")


# --------------------------------------------------------------------------- wrench

# Open-end wrench, 1/2" (12.7 mm) jaw opening. A real 1/2" combination wrench is
# about 160 mm long, 5-8 mm thick, with a ~16 mm wide handle and a ~32 mm head;
# this one is flat (8 mm, like a 3D print), its handle ends in the grip tab.
WRENCH = dict(
    jaw_opening=12.7,  # mm, 1/2"
    jaw_depth=13.0,  # mm, slot depth from the head's end
    thickness=8.0,  # mm (grasp width)
    handle_width=16.0,  # mm
    handle_top=122.0,  # mm, where the head starts
    head_width=32.0,  # mm
    head_length=28.0,  # mm
    head_chamfer=8.0,  # mm, 45 deg chamfers at the head's base (they meet the handle)
    tip_chamfer=4.0,  # mm, 45 deg chamfers at the jaw tips' outer corners
    tab_half_width=TAB_HALF_WIDTH,  # mm
    tab_top=TAB_TOP,  # mm
)


def wrench_outline(p: dict = WRENCH) -> sg.Polygon:
    """The wrench's x-z outline (mm)."""
    tab = _grip_tab(p["tab_half_width"], p["tab_top"])
    hw = 0.5 * p["handle_width"]
    handle = sg.box(-hw, p["tab_top"] - 5.0, hw, p["handle_top"] + 1.0)
    z0, z1 = p["handle_top"], p["handle_top"] + p["head_length"]
    hx, c, ct = 0.5 * p["head_width"], p["head_chamfer"], p["tip_chamfer"]
    head = sg.Polygon(
        [(-hx + c, z0), (hx - c, z0), (hx, z0 + c), (hx, z1 - ct), (hx - ct, z1), (-hx + ct, z1), (-hx, z1 - ct), (-hx, z0 + c)]
    )
    jaw = 0.5 * p["jaw_opening"]
    slot = sg.box(-jaw, z1 - p["jaw_depth"], jaw, z1 + 1.0)
    return tab.union(handle).union(head).difference(slot)


def build_wrench() -> trimesh.Trimesh:
    return _finish(_extrude_xz(wrench_outline(), WRENCH["thickness"]), "wrench")


# --------------------------------------------------------------------------- hex key

# L-shaped hex key, 8 mm across flats. ISO 2936 gives an 8 mm key a 36 mm short
# arm; the long arm (144 mm there) is cut to 110 mm to match the other tools'
# reach. The flats face +-y, so the key is 8 mm thick like its grip tab.
HEX_KEY = dict(
    across_flats=8.0,  # mm (grasp width)
    long_arm=110.0,  # mm, bend centre height above the grasp point
    short_arm=36.0,  # mm, from the long arm's axis to the short arm's end
    tab_half_width=TAB_HALF_WIDTH,  # mm
    tab_top=TAB_TOP,  # mm
)


def _mitred_hex_l(across_flats: float, z_bottom: float, bend_z: float, short_end_x: float) -> trimesh.Trimesh:
    """A hexagonal bar bent 90 deg with a 45 deg mitre, built directly as one solid (mm).

    The long arm runs up the z axis from ``z_bottom``, the short arm along +x at
    height ``bend_z`` to ``x = short_end_x``; flats face +-y. A hexagon corner at
    in-plane offset ``u`` (from the long arm's axis, along x) meets the mitre plane
    ``x + z = bend_z`` at ``(u, bend_z - u)`` and continues along +x at that height,
    so three rings of six vertices describe the whole key (no boolean, so no
    internal wall where two arms would touch).
    """
    r = across_flats / np.sqrt(3.0)  # circumradius
    angles = np.deg2rad(np.arange(0, 360, 60))
    u, y = r * np.cos(angles), r * np.sin(angles)
    ring_bottom = np.stack([u, y, np.full(6, z_bottom)], axis=1)
    ring_mitre = np.stack([u, y, bend_z - u], axis=1)
    ring_end = np.stack([np.full(6, short_end_x), y, bend_z - u], axis=1)
    vertices = np.concatenate([ring_bottom, ring_mitre, ring_end, [[0.0, 0.0, z_bottom], [short_end_x, 0.0, bend_z]]])
    triangles = []
    for i in range(6):
        j = (i + 1) % 6
        for a, b in ((0, 6), (6, 12)):  # bottom->mitre, mitre->end
            triangles += [[a + i, a + j, b + j], [a + i, b + j, b + i]]
        triangles += [[18, j, i], [19, 12 + i, 12 + j]]  # end caps (fans)
    key = trimesh.Trimesh(vertices, np.array(triangles), process=True)
    key.fix_normals()
    return key


def build_hex_key() -> trimesh.Trimesh:
    p = HEX_KEY
    bar = _mitred_hex_l(p["across_flats"], p["tab_top"] - 8.0, p["long_arm"], p["short_arm"])
    bar.apply_scale(MM)
    tab = _extrude_xz(_grip_tab(p["tab_half_width"], p["tab_top"]), p["across_flats"])
    return _finish(_union([tab, bar]), "hex_key")


# --------------------------------------------------------------------------- pawl

# Ratchet pawl of a hand winch / large ratchet: ~90 mm long, 6 mm plate, a
# hooked tooth at the far end that engages the ratchet wheel. The pivot hole is
# left out (a probe cannot reach inside it; its wall would only add slivers).
PAWL = dict(
    thickness=6.0,  # mm (grasp width)
    tab_half_width=TAB_HALF_WIDTH,  # mm
    tab_top=TAB_TOP,  # mm
)


def pawl_outline(p: dict = PAWL) -> sg.Polygon:
    tab = _grip_tab(p["tab_half_width"], p["tab_top"])
    body = sg.Polygon(
        [
            (-12.0, 10.0),
            (12.0, 10.0),
            (14.0, 62.0),  # back of the pawl
            (6.0, 92.0),  # engaging face from here ...
            (-5.0, 102.0),  # ... to the tooth tip
            (-9.0, 88.0),  # hook underside
            (-12.0, 70.0),
        ]
    )
    return tab.union(body)


def build_pawl() -> trimesh.Trimesh:
    return _finish(_extrude_xz(pawl_outline(), PAWL["thickness"]), "pawl")


# --------------------------------------------------------------------------- gear

# Spur gear, module 4 mm, 10 teeth (pitch diameter 40 mm, tip 48 mm, root
# 30 mm), 10 mm face width, a blank (no bore) as printed for the experiments.
# Teeth are trapezoids (straight flanks standing in for involutes: flat flanks
# segment into clean faces) with a 3 mm top land and a 3.5 mm root land, so each
# face holds >= ~10 samples at 1.5 mm spacing. The tooth pointing at the hand is
# replaced by a neck of the same root width down to the grip tab, so the neck's
# sides meet the neighbouring root lands without slivers.
GEAR = dict(
    module=4.0,  # mm
    teeth=10,
    thickness=10.0,  # mm (grasp width)
    tip_land=3.0,  # mm
    root_land=3.5,  # mm
    neck_length=8.0,  # mm, tab top to the root circle
    tab_half_width=TAB_HALF_WIDTH,  # mm
    tab_top=TAB_TOP,  # mm
)


def gear_outline(p: dict = GEAR) -> sg.Polygon:
    m, n = p["module"], p["teeth"]
    r_pitch = 0.5 * m * n
    r_tip, r_root = r_pitch + m, r_pitch - 1.25 * m
    pitch_angle = 2 * np.pi / n
    half_tip = 0.5 * p["tip_land"] / r_tip
    half_root_tooth = 0.5 * pitch_angle - 0.5 * p["root_land"] / r_root
    x_neck = r_root * np.sin(half_root_tooth)
    centre_z = p["tab_top"] + p["neck_length"] + r_root * np.cos(half_root_tooth)
    pts = []
    for k in range(n):
        a = np.pi + k * pitch_angle  # tooth 0 points at -z, towards the hand
        for radius, da in ((r_root, -half_root_tooth), (r_tip, -half_tip), (r_tip, half_tip), (r_root, half_root_tooth)):
            pts.append((radius * np.sin(a + da), centre_z + radius * np.cos(a + da)))
    gear = sg.Polygon(pts)
    neck = sg.box(-x_neck, p["tab_top"] - 5.0, x_neck, centre_z)
    # snap to a 1 nm grid so the neck's corners coincide with the root corners
    outline = _grip_tab(p["tab_half_width"], p["tab_top"]).union(neck).union(gear)
    return outline.simplify(1e-6)


def build_gear() -> trimesh.Trimesh:
    return _finish(_extrude_xz(gear_outline(), GEAR["thickness"]), "gear")


# --------------------------------------------------------------------------- probe

# A graspable probe like the paper's Fig. 7: a 40 x 20 mm grip block, an 8 mm
# shaft and a cone ending in a 1 mm flat tip 85 mm above the grasp point.
PROBE = dict(
    block_half_width=20.0,  # mm, x
    block_thickness=20.0,  # mm, y (grasp width)
    block_top=22.0,  # mm
    shaft_radius=4.0,  # mm
    cone_start=68.0,  # mm
    tip_z=85.0,  # mm
    tip_radius=0.5,  # mm (a flat 1 mm tip)
    sections=8,  # an octagonal printed shaft: each facet is a face with >= ~10 samples
)


def build_probe() -> trimesh.Trimesh:
    p = PROBE
    block = _extrude_xz(_grip_tab(p["block_half_width"], p["block_top"]), p["block_thickness"])
    profile_mm = np.array(
        [
            [0.0, p["block_top"] - 2.0],
            [p["shaft_radius"], p["block_top"] - 2.0],
            [p["shaft_radius"], p["cone_start"]],
            [p["tip_radius"], p["tip_z"]],
            [0.0, p["tip_z"]],
        ]
    )
    shaft = trimesh.creation.revolve(profile_mm * MM, sections=p["sections"])
    return _finish(_union([block, shaft]), "probe")


# --------------------------------------------------------------------------- registry

BUILTIN_SPECS: dict[str, ToolSpec] = {
    "wrench": ToolSpec(
        name="wrench",
        role="tool",
        description="open-end wrench, 1/2\" (12.7 mm) jaws, 8 mm flat, 174 mm long",
        build=build_wrench,
        grasp_width=WRENCH["thickness"] * MM,
        segmentation=dict(n_clusters=13, eps=4.0 * MM, min_samples=4),
        dimensions=dict(jaw_opening=WRENCH["jaw_opening"] * MM, jaw_depth=WRENCH["jaw_depth"] * MM),
    ),
    "hex_key": ToolSpec(
        name="hex_key",
        role="tool",
        description="L-shaped hex key, 8 mm across flats, 110 mm x 36 mm arms",
        build=build_hex_key,
        grasp_width=HEX_KEY["across_flats"] * MM,
        segmentation=dict(n_clusters=17, eps=4.0 * MM, min_samples=4),
        dimensions=dict(across_flats=HEX_KEY["across_flats"] * MM, long_arm=HEX_KEY["long_arm"] * MM,
                        short_arm=HEX_KEY["short_arm"] * MM),
    ),
    "pawl": ToolSpec(
        name="pawl",
        role="tool",
        description="ratchet pawl with a hooked tooth, 6 mm plate, 126 mm long",
        build=build_pawl,
        grasp_width=PAWL["thickness"] * MM,
        segmentation=dict(n_clusters=14, eps=4.0 * MM, min_samples=4),
    ),
    "gear": ToolSpec(
        name="gear",
        role="tool",
        description="spur gear, module 4, 10 teeth (48 mm tip diameter), 10 mm wide, held by a tab",
        build=build_gear,
        grasp_width=GEAR["thickness"] * MM,
        segmentation=dict(n_clusters=43, eps=4.0 * MM, min_samples=3),
        dimensions=dict(module=GEAR["module"] * MM, teeth=GEAR["teeth"],
                        tip_diameter=(GEAR["module"] * (GEAR["teeth"] + 2)) * MM),
    ),
    "probe": ToolSpec(
        name="probe",
        role="probe",
        description="graspable probe: 40 x 20 mm grip block, 8 mm shaft, cone tip 85 mm out",
        build=build_probe,
        grasp_width=PROBE["block_thickness"] * MM,
        tip=(0.0, 0.0, PROBE["tip_z"] * MM),
        segmentation=dict(n_clusters=25, eps=5.0 * MM, min_samples=4),
        dimensions=dict(tip_z=PROBE["tip_z"] * MM, shaft_diameter=2 * PROBE["shaft_radius"] * MM),
    ),
}
