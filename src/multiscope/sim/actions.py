"""Pokes (paper Sec. IV-A): a point and outward normal on the tool, and the probe pose that pushes on it.

An action is defined on the tool, in its object frame O, so it follows the tool's
true in-hand pose: ``ActionSpec(name, point_O, normal_O)``. To execute it, the
probe is placed with its tip on the point and its axis (its O frame's +z) along
``-normal``, so it pushes straight into the surface; the roll about that axis is
free and left to IK, which settles on the roll nearest its starting configuration
(tried from the arm's home and each of its ``ik_seeds``, nearest first). The
reached pose is checked, against our FK and against PyBullet's link states, to
1 mm / 1 deg; an action is also rejected when the two objects interpenetrate by
more than ``MAX_PENETRATION`` away from the contact (the estimator's penetration
loss would otherwise punish the true poses), or when the probe arm hits the tool
arm or the table. Rejections raise :class:`multiscope.errors.UnreachableError`
saying why.

Named action sets: 5 per built-in tool (wrench, hex_key, pawl, gear), chosen for
reachability in the default set-up and for differing directions, like the
paper's Figs. 8 and 13. Each is written as a ray in O (millimetres) cast onto the
tool's mesh; the first hit and that triangle's outward normal make the action,
so the set follows the mesh if its dimensions change. Random actions sample the
model's surface points (seeded) and keep the reachable ones.

Note on the wrench's jaw faces: poked along their normals, the probe would have to
pass through the opposite jaw (the slot is 12.7 mm wide, the probe's cone 17 mm
long), so the named set pokes the jaw's end face (the tip), the slot's bottom
between the jaws (the probe's 8 mm shaft fits) and the jaw's outer flank.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from multiscope.sim._pybullet import p
import trimesh

from multiscope.errors import ConfigError, UnreachableError
from multiscope.models.object_model import ObjectModel
from multiscope.robot.ik import solve_ik_pointing
from multiscope.transforms import invert, pose2d_to_matrix, transform_points

POS_TOL = 1e-3  # m
ROT_TOL = np.deg2rad(1.0)  # rad
#: Largest depth (m) one object may reach into the other, away from the contact.
MAX_PENETRATION = 1e-3
#: Smallest clearance (m) between the probe arm (links, hand, probe) and the tool arm or the table.
MIN_CLEARANCE = 0.0


@dataclass(frozen=True)
class ActionSpec:
    """A poke on the tool: a surface point and its outward unit normal, both in the tool's O frame (m)."""

    name: str
    point_O: np.ndarray
    normal_O: np.ndarray

    def to_dict(self) -> dict:
        return {"name": self.name, "point_O": self.point_O.tolist(), "normal_O": self.normal_O.tolist()}


@dataclass(frozen=True)
class NamedRay:
    """A named action as a ray in O: ``origin_mm`` (outside the tool) along ``direction``."""

    name: str
    origin_mm: tuple[float, float, float]
    direction: tuple[float, float, float]


# Rays, in the tool's O frame (mm). O: y the thin direction (its +y face looks at the
# probe arm in the default set-up), the tool reaching along +z. They are written from
# the built-ins' own dimensions (multiscope.models.tools) so they follow them.


def _wrench_rays() -> tuple[NamedRay, ...]:
    from multiscope.models.tools import WRENCH as w

    z1 = w["handle_top"] + w["head_length"]  # the jaws' end
    hx, jaw, ct = 0.5 * w["head_width"], 0.5 * w["jaw_opening"], w["tip_chamfer"]
    side_z = 0.5 * (w["handle_top"] + w["head_chamfer"] + z1 - ct)
    cx, cz = hx - 0.5 * ct, z1 - 0.5 * ct  # middle of the +x tip chamfer
    return (
        NamedRay("jaw_tip", (0.5 * (jaw + hx - ct), 0.0, z1 + 50.0), (0.0, 0.0, -1.0)),  # end face of the +x jaw, +z
        NamedRay("slot_bottom", (0.0, 0.0, z1 + 50.0), (0.0, 0.0, -1.0)),  # between the jaws, +z
        NamedRay("jaw_outer_flank", (-hx - 50.0, 0.0, side_z), (1.0, 0.0, 0.0)),  # -x side of the head, -x
        NamedRay("tip_chamfer", (cx + 30.0, 0.0, cz + 30.0), (-1.0, 0.0, -1.0)),  # +x jaw's corner, (1,0,1)/sqrt2
        NamedRay("handle_side", (60.0, 0.0, 0.5 * (w["tab_top"] + w["handle_top"])), (-1.0, 0.0, 0.0)),  # +x
    )


def _hex_key_rays() -> tuple[NamedRay, ...]:
    from multiscope.models.tools import HEX_KEY as h

    L, S = h["long_arm"], h["short_arm"]
    z_mid = 0.5 * (h["tab_top"] + L)
    return (
        NamedRay("short_arm_end", (S + 50.0, 1.5, L), (-1.0, 0.0, 0.0)),  # end of the short arm, +x
        NamedRay("short_arm_top", (0.55 * S, 1.5, L + 50.0), (0.0, 0.0, -1.0)),  # upper flat of the short arm
        NamedRay("long_arm_flat", (0.0, 40.0, z_mid), (0.0, -1.0, 0.0)),  # +y flat of the long arm
        NamedRay("long_arm_outer", (-60.0, 1.5, z_mid + 10.0), (1.0, 0.0, 0.0)),  # -x flank of the long arm
        NamedRay("long_arm_inner", (60.0, 1.5, z_mid), (-1.0, 0.0, 0.0)),  # +x flank of the long arm
    )


def _pawl_rays() -> tuple[NamedRay, ...]:
    # The pawl's outline is fixed in tools.pawl_outline: tooth tip (-5, 102), engaging
    # face from (6, 92), hook underside down to (-9, 88), back edge x ~ 12..14.
    n_face = np.array([10.0, 11.0]) / np.hypot(10.0, 11.0)  # engaging face's outward normal (x, z)
    mid = np.array([0.5, 97.0])
    o = mid + 30.0 * n_face
    return (
        NamedRay("tooth_face", (o[0], 0.0, o[1]), (-n_face[0], 0.0, -n_face[1])),  # ~(0.67, 0, 0.74)
        NamedRay("hook_front", (-37.0, 0.0, 103.0), (0.96, 0.0, -0.27)),  # ~(-0.96, 0, 0.27)
        NamedRay("back", (60.0, 0.0, 50.0), (-1.0, 0.0, 0.0)),  # ~+x
        NamedRay("left_side", (-60.0, 0.0, 55.0), (1.0, 0.0, 0.0)),  # -x
        NamedRay("flat_face", (0.0, 40.0, 60.0), (0.0, -1.0, 0.0)),  # the plate's +y face
    )


def _gear_rays() -> tuple[NamedRay, ...]:
    from multiscope.models.tools import GEAR as g

    m, n = g["module"], g["teeth"]
    r_pitch = 0.5 * m * n
    r_tip, r_root = r_pitch + m, r_pitch - 1.25 * m
    half_root_tooth = 0.5 * (2 * np.pi / n) - 0.5 * g["root_land"] / r_root
    centre_z = g["tab_top"] + g["neck_length"] + r_root * np.cos(half_root_tooth)
    pitch = 360.0 / n
    # Teeth sit at pi + k * pitch from +z (tooth 0 points at the hand); pick the top one
    # and the two nearest +-72 deg.
    angles = (180.0 + pitch * np.arange(n)) % 360.0
    angles = np.where(angles > 180.0, angles - 360.0, angles)

    def radial(name, target_deg):
        a = np.deg2rad(angles[np.argmin(np.abs(angles - target_deg))])
        d = np.array([np.sin(a), 0.0, np.cos(a)])
        origin = np.array([0.0, 0.0, centre_z]) + (r_tip + 50.0) * d
        return NamedRay(name, tuple(origin), tuple(-d))

    flank_z = centre_z + r_tip - 0.25 * (r_tip - r_root)
    return (
        radial("top_tooth_land", 0.0),
        radial("right_tooth_land", 72.0),
        radial("left_tooth_land", -72.0),
        NamedRay("tooth_flank", (-r_tip - 50.0, 0.0, flank_z), (1.0, 0.0, 0.0)),  # -x flank of the top tooth
        NamedRay("flat_face", (0.0, 40.0, centre_z), (0.0, -1.0, 0.0)),  # the gear's +y face
    )


_RAY_BUILDERS = {"wrench": _wrench_rays, "hex_key": _hex_key_rays, "pawl": _pawl_rays, "gear": _gear_rays}
NAMED_TOOLS = tuple(_RAY_BUILDERS)


def named_rays(tool_name: str) -> tuple[NamedRay, ...]:
    """The rays (in O, mm) that define a built-in tool's named actions."""
    return _RAY_BUILDERS[tool_name]()


def cast_action(mesh: trimesh.Trimesh, ray: NamedRay) -> ActionSpec:
    """The first surface hit of a ray (in O, mm) and that face's outward normal.

    Raises:
        ConfigError: the ray misses the mesh.
    """
    origin = np.asarray(ray.origin_mm, dtype=float) * 1e-3
    direction = np.asarray(ray.direction, dtype=float)
    direction /= np.linalg.norm(direction)
    locations, _, faces = mesh.ray.intersects_location(origin[None], direction[None], multiple_hits=True)
    if len(locations) == 0:
        raise ConfigError(f"named action {ray.name!r}: its ray misses the mesh")
    first = int(np.argmin(np.linalg.norm(locations - origin, axis=1)))
    normal = np.asarray(mesh.face_normals[faces[first]], dtype=float)
    return ActionSpec(ray.name, np.asarray(locations[first], dtype=float), normal / np.linalg.norm(normal))


def named_actions(model: ObjectModel) -> list[ActionSpec]:
    """The named action set of a built-in tool (see :func:`named_rays`), points and normals in O.

    Raises:
        ConfigError: the model has no named set (user meshes: use random actions).
    """
    if model.name not in _RAY_BUILDERS or model.info.get("source") != "built-in":  # a user's "wrench.stl" too
        raise ConfigError(
            f"tool {model.name!r} has no named actions (named sets: {', '.join(NAMED_TOOLS)}); "
            "ask for a number of random actions instead"
        )
    return [cast_action(model.mesh, ray) for ray in named_rays(model.name)]


def random_action_candidates(model: ObjectModel, rng: np.random.Generator, n: int) -> list[ActionSpec]:
    """``n`` surface samples of the model (seeded) as candidate actions, named ``random_<index>``."""
    idx = rng.integers(0, len(model.surface_points), size=n)
    return [
        ActionSpec(f"random_{int(i)}", np.asarray(model.surface_points[i], float), np.asarray(model.surface_normals[i], float))
        for i in idx
    ]


@dataclass
class ReachedAction:
    """An executed poke.

    Attributes:
        spec: the action (in the tool's O).
        q_tool, q_probe: ``(7,)`` rad.
        contact_W: ``(3,)`` the contact point, world. normal_W: ``(3,)`` outward tool normal, world.
        ik_error: ``(position m, angle rad)`` of the probe tip/axis vs the target, from PyBullet's link states.
        penetration: deepest interpenetration (m) of the two objects away from the contact.
    """

    spec: ActionSpec
    q_tool: np.ndarray
    q_probe: np.ndarray
    contact_W: np.ndarray
    normal_W: np.ndarray
    ik_error: tuple[float, float]
    penetration: float
    info: dict = field(default_factory=dict)


def _probe_tip_and_axis_E(probe: ObjectModel, probe_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if probe.tip is None:
        raise ConfigError(f"probe model {probe.name!r} has no tip point")
    E_T_Op = pose2d_to_matrix(probe_pose)
    tip_E = (E_T_Op @ np.append(np.asarray(probe.tip, float), 1.0))[:3]
    axis_E = E_T_Op[:3, 2]
    return tip_E, axis_E


def penetration_depth(world, contact_W: np.ndarray, exclude_radius: float = 2e-3) -> float:
    """Deepest point (m) of either object inside the other, ignoring points within ``exclude_radius`` of the contact."""
    tool, probe = world.held["tool"], world.held["probe"]
    W_T_Ot, W_T_Op = world.object_pose("tool"), world.object_pose("probe")
    deepest = 0.0
    for a, b, W_T_a, W_T_b in ((tool, probe, W_T_Ot, W_T_Op), (probe, tool, W_T_Op, W_T_Ot)):
        pts_W = transform_points(W_T_a, a.model.surface_points)
        far = np.linalg.norm(pts_W - contact_W, axis=1) > exclude_radius
        if not far.any():
            continue
        pts_b = transform_points(invert(W_T_b), pts_W[far])
        # Only points inside b's bounding box can be inside b: a cheap prefilter.
        lo, hi = b.model.mesh.bounds
        inside_box = np.all((pts_b > lo - 1e-6) & (pts_b < hi + 1e-6), axis=1)
        if not inside_box.any():
            continue
        distance, _ = b.model.sdf(pts_b[inside_box])
        deepest = max(deepest, float(-np.min(distance)))
    return deepest


def _arm_clearance(world) -> tuple[float, str]:
    """Smallest signed distance (m) between the probe side (arm, hand, probe) and the tool arm, the tool or the table.

    Negative is penetration. The probe arm's two lowest links, which stand on the
    table, are not checked against it.
    """
    client = world.client
    probe_arm, tool_arm = world.bodies["probe"], world.bodies["tool"]
    pairs = [
        (probe_arm, tool_arm, "the tool arm", 0),
        (world.held["probe"].body, tool_arm, "the tool arm (with the probe)", 0),
        (probe_arm, world.held["tool"].body, "the tool (with the probe arm)", 0),
    ]
    if world.table is not None:
        pairs.append((probe_arm, world.table, "the table", 2))
    closest, what = np.inf, ""
    for a, b, label, first_link in pairs:
        for c in p.getClosestPoints(a, b, 0.02, physicsClientId=client):
            if c[3] < first_link:
                continue
            if c[8] < closest:
                closest, what = float(c[8]), label
    return closest, what


def reach_action(
    world,
    spec: ActionSpec,
    *,
    check_penetration: bool = True,
    check_clearance: bool = True,
    max_starts: int | None = None,
) -> ReachedAction:
    """Move the probe arm so the probe pushes on ``spec``, with the tool arm where it is.

    Args:
        world: a :class:`multiscope.sim.world.SimWorld` holding tool and probe.
        spec: the action, in the tool's O.
        max_starts: try only this many IK starts (nearest first); all of them if None.
    Raises:
        UnreachableError: no IK solution within 1 mm / 1 deg, or the reached pose makes the
        objects interpenetrate or the arms collide (the message says which and by how much).
    """
    robot = world.robot
    probe_arm = robot.arm("probe")
    W_T_Ot = world.W_T_E("tool") @ world.held["tool"].E_T_O
    contact_W = (W_T_Ot @ np.append(spec.point_O, 1.0))[:3]
    normal_W = W_T_Ot[:3, :3] @ spec.normal_O
    tip_E, axis_E = _probe_tip_and_axis_E(world.held["probe"].model, _pose_of(world.held["probe"].E_T_O))
    push_W = -normal_W

    seeds = [probe_arm.home] + list(probe_arm.ik_seeds)
    # Nearest first: the seed whose probe axis already points closest to the push direction.
    def axis_gap(q):
        return -float(np.dot(probe_arm.fk(q)[:3, :3] @ axis_E, push_W))

    seeds.sort(key=axis_gap)
    if max_starts is not None:
        seeds = seeds[:max_starts]
    # Rejections by kind: kind -> list of (size, text); the message reports the mildest of each.
    reasons: dict[str, list[tuple[float, str]]] = {}

    def reject(kind: str, size: float, text: str) -> None:
        reasons.setdefault(kind, []).append((size, text))

    for q0 in seeds:
        try:
            q = solve_ik_pointing(probe_arm, contact_W, push_W, tip_E, axis_E, q0, pos_tol=0.5 * POS_TOL, rot_tol=0.5 * ROT_TOL)
        except UnreachableError as exc:
            miss = getattr(exc, "miss", (np.inf, np.inf))
            reject("ik", miss[0] + 0.01 * miss[1], f"IK missed by {miss[0] * 1000:.1f} mm / {np.rad2deg(miss[1]):.1f} deg at best")
            continue
        world.set_arm("probe", q)
        # Check the reached pose in the simulator itself (PyBullet's link states).
        W_T_Ep = world.W_T_E("probe")
        tip_W = W_T_Ep[:3, :3] @ tip_E + W_T_Ep[:3, 3]
        axis_W = W_T_Ep[:3, :3] @ axis_E
        dp = float(np.linalg.norm(tip_W - contact_W))
        dr = float(np.arccos(np.clip(np.dot(axis_W, push_W), -1.0, 1.0)))
        if dp > POS_TOL or dr > ROT_TOL:
            reject("pybullet", dp, f"PyBullet's pose missed by {dp * 1000:.2f} mm / {np.rad2deg(dr):.2f} deg")
            continue
        penetration = penetration_depth(world, contact_W) if check_penetration else 0.0
        if penetration > MAX_PENETRATION:
            reject("penetration", penetration,
                   f"the objects would interpenetrate by {penetration * 1000:.1f} mm away from the contact "
                   "(the probe passes into the tool away from the contact, or the tool into the probe)")
            continue
        if check_clearance:
            clearance, what = _arm_clearance(world)
            if clearance < MIN_CLEARANCE:
                reject("collision", -clearance, f"the probe side would hit {what} ({-clearance * 1000:.1f} mm deep)")
                continue
        return ReachedAction(
            spec=spec,
            q_tool=world.q["tool"].copy(),
            q_probe=q,
            contact_W=contact_W,
            normal_W=normal_W,
            ik_error=(dp, dr),
            penetration=penetration,
        )
    world.set_arm("probe", probe_arm.home)
    parts = []
    for kind, items in reasons.items():
        size, text = min(items)
        parts.append(f"{len(items)} start(s): {text}")
    reach = float(np.linalg.norm(contact_W - probe_arm.W_T_base[:3, 3]))
    raise UnreachableError(
        f"action {spec.name!r} (point {np.round(spec.point_O, 4).tolist()} m, normal "
        f"{np.round(spec.normal_O, 2).tolist()} in the tool's O; contact {reach:.2f} m from the probe arm's base) "
        f"is unreachable within {POS_TOL * 1000:.0f} mm / {np.rad2deg(ROT_TOL):.0f} deg from {len(seeds)} IK starts: "
        + "; ".join(parts)
    )


def _pose_of(E_T_O: np.ndarray) -> np.ndarray:
    from multiscope.transforms import matrix_to_pose2d

    return matrix_to_pose2d(E_T_O)
