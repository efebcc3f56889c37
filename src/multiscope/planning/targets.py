"""Poke targets: what a poke aims at on the tool, and with which part of the probe.

A :class:`PokeTarget` lives in the tool's object frame O (m): a surface point,
the direction to push along (into the tool, in its x-z plane), and which part of
the probe should touch: its tip, or its side (a *flank* poke) at a height along
its axis. The planner (:mod:`multiscope.planning.plan`) places it with the
robot's belief about the tool's pose, so where a poke lands on the true tool is
up to the truth.

Why flank pokes: a probe with a sharp tip touches every face at the same point of
itself, so tip pokes alone say where the tip is, never how the probe is turned
about it. A poke that presses the probe's side against a corner of the tool
(the corner that leads in the push direction, so nothing else of the tool is
met first) says where the probe's side is too, and with the tip that fixes the
probe's rotation.

Named sets (5 per built-in tool) are ordered *wide faces first*: the first pokes
press long, flat sides that the probe meets wherever the tool sits in its prior
(+-2 cm, +-15 deg), from both sides (which separates the tool's offset across
the face from the probe's offset along its own axis) and at two heights on one
side (its rotation); finer features (a jaw's end, a corner for the flank poke)
come last, when the estimate can aim them. Each tip target is written as a ray
in O (mm) cast onto the mesh, so the set follows the mesh if its dimensions
change; a flank target is the tool's leading corner for a push direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from multiscope.errors import ConfigError


@dataclass(frozen=True)
class PokeTarget:
    """A poke on the tool, in the tool's object frame O.

    Attributes:
        name: for records and messages.
        point_O: ``(3,)`` the tool surface point aimed at (m).
        push_O: ``(3,)`` unit direction of the push (into the tool).
        flank_height: None for a tip poke; else the height (m, along the probe's axis
            from its grasp point) at which the probe's side should meet ``point_O``.
        tilt: rad, the probe's axis turned from the push direction about the tool's
            y axis (0: the probe points along the push; flank pokes: +-pi/2).
    """

    name: str
    point_O: np.ndarray
    push_O: np.ndarray
    flank_height: float | None = None
    tilt: float = 0.0

    @property
    def kind(self) -> str:
        return "tip" if self.flank_height is None else "flank"

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "point_O": np.asarray(self.point_O).tolist(),
                "push_O": np.asarray(self.push_O).tolist(), "flank_height": self.flank_height,
                "tilt": float(self.tilt)}


@dataclass(frozen=True)
class TargetSpec:
    """A named target before it meets a mesh: a ray (tip pokes) or a leading corner (flank pokes), in O.

    Attributes:
        name: the target's name.
        push: push direction in O (normalised when cast).
        origin_mm: tip pokes: the ray's origin (mm), outside the tool; the ray runs along ``push``.
        flank_height_mm: flank pokes: the probe's side meets the tool's corner that leads
            against ``push`` at this height (mm) along the probe's axis.
        tilt_deg: the probe's axis from the push direction (deg, about the tool's y).
    """

    name: str
    push: tuple[float, float, float]
    origin_mm: tuple[float, float, float] | None = None
    flank_height_mm: float | None = None
    tilt_deg: float = 0.0


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _dir_deg(angle_from_z_deg: float) -> tuple[float, float, float]:
    """A unit direction in the x-z plane, ``angle`` degrees from +z towards +x."""
    a = np.deg2rad(angle_from_z_deg)
    return (float(np.sin(a)), 0.0, float(np.cos(a)))


def _wrench_specs() -> tuple[TargetSpec, ...]:
    from multiscope.models.tools import WRENCH as w

    z1 = w["handle_top"] + w["head_length"]  # the jaws' end
    jaw_mid = 0.5 * (0.5 * w["jaw_opening"] + 0.5 * w["head_width"] - w["tip_chamfer"])
    corner = _dir_deg(22.5)  # between the jaw end's normal (+z) and the tip chamfer's (45 deg)
    return (
        TargetSpec("handle_upper", (-1.0, 0.0, 0.0), origin_mm=(60.0, 0.0, 105.0)),
        TargetSpec("handle_back", (1.0, 0.0, 0.0), origin_mm=(-60.0, 0.0, 75.0)),
        TargetSpec("handle_lower", (-1.0, 0.0, 0.0), origin_mm=(60.0, 0.0, 50.0)),
        TargetSpec("jaw_end", (0.0, 0.0, -1.0), origin_mm=(jaw_mid, 0.0, z1 + 50.0)),
        TargetSpec("jaw_corner_flank", tuple(-np.asarray(corner)), flank_height_mm=40.0, tilt_deg=90.0),
    )


def _hex_key_specs() -> tuple[TargetSpec, ...]:
    from multiscope.models.tools import HEX_KEY as h

    L, S = h["long_arm"], h["short_arm"]
    return (
        TargetSpec("long_arm_back", (1.0, 0.0, 0.0), origin_mm=(-60.0, 0.0, 0.5 * (h["tab_top"] + L))),
        TargetSpec("short_arm_top", (0.0, 0.0, -1.0), origin_mm=(0.55 * S, 0.0, L + 50.0)),
        TargetSpec("long_arm_front", (-1.0, 0.0, 0.0), origin_mm=(60.0, 0.0, 0.45 * (h["tab_top"] + L))),
        TargetSpec("short_arm_end", (-1.0, 0.0, 0.0), origin_mm=(S + 50.0, 0.0, L)),
        TargetSpec("short_arm_corner_flank", tuple(-np.asarray(_dir_deg(45.0))), flank_height_mm=55.0, tilt_deg=90.0),
    )


def _pawl_specs() -> tuple[TargetSpec, ...]:
    # The outline is fixed in tools.pawl_outline: back edge (12, 10)-(14, 62), upper back
    # (14, 62)-(6, 92), engaging face (6, 92)-(-5, 102) up to the tooth tip, hook underside
    # (-5, 102)-(-9, 88), left side x = -12 from z = 10 to 70 (the grip tab covers z < 32).
    n_face = _unit((10.0, 0.0, 11.0))  # engaging face's outward normal
    n_hook = _unit((-14.0, 0.0, 4.0))  # hook's outer face
    tip_bisector = _unit(n_face + n_hook)
    return (
        TargetSpec("back_low", (-1.0, 0.0, 0.0), origin_mm=(60.0, 0.0, 42.0)),
        TargetSpec("left_side", (1.0, 0.0, 0.0), origin_mm=(-60.0, 0.0, 52.0)),
        TargetSpec("back_high", (-1.0, 0.0, 0.0), origin_mm=(60.0, 0.0, 58.0)),
        TargetSpec("top", (0.0, 0.0, -1.0), origin_mm=(0.0, 0.0, 150.0)),
        TargetSpec("tooth_tip_flank", tuple(-tip_bisector), flank_height_mm=40.0, tilt_deg=90.0),
    )


def _gear_specs() -> tuple[TargetSpec, ...]:
    from multiscope.models.tools import GEAR as g

    m, n = g["module"], g["teeth"]
    r_pitch = 0.5 * m * n
    r_tip, r_root = r_pitch + m, r_pitch - 1.25 * m
    half_root_tooth = 0.5 * (2 * np.pi / n) - 0.5 * g["root_land"] / r_root
    centre = np.array([0.0, 0.0, g["tab_top"] + g["neck_length"] + r_root * np.cos(half_root_tooth)])
    pitch = 360.0 / n
    # Teeth sit at 180 + k * pitch deg from +z (tooth 0 points at the hand and is the neck).
    angles = (180.0 + pitch * np.arange(n)) % 360.0
    angles = np.where(angles > 180.0, angles - 360.0, angles)

    def radial(name: str, target_deg: float) -> TargetSpec:
        a = float(angles[np.argmin(np.abs(angles - target_deg))])
        d = np.asarray(_dir_deg(a))
        return TargetSpec(name, tuple(-d), origin_mm=tuple(centre + (r_tip + 50.0) * d))

    flank_z = centre[2] + r_tip - 0.25 * (r_tip - r_root)
    half_tip_deg = np.rad2deg(0.5 * g["tip_land"] / r_tip)
    return (
        radial("right_tooth", 72.0),
        radial("left_tooth", -72.0),
        radial("top_tooth", 0.0),
        TargetSpec("top_tooth_side", (1.0, 0.0, 0.0), origin_mm=(-r_tip - 50.0, 0.0, flank_z)),
        # The top tooth's +x land corner leads for a push between the land's normal and its flank's.
        TargetSpec("top_tooth_corner_flank", tuple(-np.asarray(_dir_deg(half_tip_deg + 25.0))),
                   flank_height_mm=55.0, tilt_deg=-90.0),
    )


_SPEC_BUILDERS = {"wrench": _wrench_specs, "hex_key": _hex_key_specs, "pawl": _pawl_specs, "gear": _gear_specs}
NAMED_TOOLS = tuple(_SPEC_BUILDERS)


def named_specs(tool_name: str) -> tuple[TargetSpec, ...]:
    """The specs of a built-in tool's named set (mm, in O)."""
    return _SPEC_BUILDERS[tool_name]()


def leading_point(mesh: trimesh.Trimesh, direction_O: np.ndarray) -> np.ndarray:
    """The mesh's point farthest along ``direction_O`` in its mid-plane ``y = 0`` (a corner, for a generic direction).

    The mesh's section at ``y = 0`` is the outline a flank poke meets; its vertex with
    the largest projection on the direction leads. Ties (a face square to the
    direction) resolve to their midpoint.
    """
    d = _unit(direction_O)
    section = mesh.section(plane_origin=[0.0, 0.0, 0.0], plane_normal=[0.0, 1.0, 0.0])
    if section is None:
        raise ConfigError("the mesh does not cross its mid-plane y = 0: no outline for a flank poke")
    points = np.asarray(section.vertices, dtype=float)
    proj = points @ d
    lead = points[proj >= proj.max() - 1e-6]
    return lead.mean(axis=0)


def cast_target(mesh: trimesh.Trimesh, spec: TargetSpec) -> PokeTarget:
    """Turn a :class:`TargetSpec` into a :class:`PokeTarget` on ``mesh`` (in O, metres).

    Raises:
        ConfigError: a tip target's ray misses the mesh.
    """
    push = _unit(spec.push)
    tilt = float(np.deg2rad(spec.tilt_deg))
    if spec.flank_height_mm is not None:
        return PokeTarget(spec.name, leading_point(mesh, -push), push, spec.flank_height_mm * 1e-3, tilt)
    origin = np.asarray(spec.origin_mm, dtype=float) * 1e-3
    locations, _, _ = mesh.ray.intersects_location(origin[None], push[None], multiple_hits=True)
    if len(locations) == 0:
        raise ConfigError(f"named target {spec.name!r}: its ray misses the mesh")
    first = locations[int(np.argmin(np.linalg.norm(locations - origin, axis=1)))]
    return PokeTarget(spec.name, np.asarray(first, dtype=float), push, None, tilt)


def has_named_targets(model) -> bool:
    """Whether ``model`` is a built-in tool with a named set (a user's ``wrench.stl`` is not)."""
    return model.name in _SPEC_BUILDERS and (model.info or {}).get("source") == "built-in"


def named_targets(model) -> list[PokeTarget]:
    """The named set of a built-in tool, cast onto its mesh.

    Raises:
        ConfigError: the model has no named set (a user's mesh: use chosen pokes instead).
    """
    if not has_named_targets(model):
        raise ConfigError(
            f"tool {model.name!r} has no named pokes (named sets: {', '.join(NAMED_TOOLS)}); "
            "ask for a number of pokes instead, which are chosen for the mesh"
        )
    return [cast_target(model.mesh, spec) for spec in named_specs(model.name)]
