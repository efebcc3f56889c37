"""Plan the jaw onto the head from the *estimated* in-hand pose; execute the same motion with the *true* one.

Planning (like the Pilz LIN planner the paper used, Sec. IV-D): the robot believes
the tool sits at ``E_T_O_est`` in its hand. It wants the head centred across the
believed jaw, at the depth that leaves as much room for an error along the slot
as either way allows (:func:`goal_depth`), with the wrench's plane at the head's
mid-height. That fixes the hand's goal pose ``W_T_E_goal``. Two straight
Cartesian segments with the hand's orientation held lead there:

1. ``descend``: from ``lift`` above the approach point straight down to it; at the
   approach point the head is ``standoff`` beyond the jaw tips, along the slot;
2. ``insert``: from the approach point along the believed slot into the goal.

Execution: the hand follows exactly these end-effector poses, but the tool sits at
its true ``E_T_O_true``. Each segment is a pure translation, so it is checked
exactly, not by sampling, with :func:`multiscope.collision.first_contact`
(conservative advancement on the real meshes: the tool's mesh, jaw slot open, and
the hand's fingers and palm against the head and the post). A pass within
0.1 mm of a surface counts as touching it (``5 * tolerance`` there), far below the
1.9 mm clearance.

Like the paper's check, this is the end effector's Cartesian path; whether the arm
reaches it (inverse kinematics, the arm's own collisions) is not part of the task.

Success: nothing touched anything on the way, and at the end the true jaws
surround the head: its centre lies between the jaws (``|x| < opening / 2`` in the
true O) and at least ``min_engagement`` (default half) of its depth along the
slot is inside it, so that turning the wrench bears on both flats.

Frames follow :mod:`multiscope.transforms`: ``W_T_E`` the hand in the world,
``E_T_O`` the tool in the hand, ``W_T_B`` the target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multiscope.collision import Blocked, Part, clearance, first_contact, hand_parts, mesh_part
from multiscope.task.targets import Jaw, TaskTarget
from multiscope.transforms import invert, pose2d_to_matrix, transform_points

#: B's axes of the tool frame O at the goal: the slot runs along B's +x (the wrench comes from -x),
#: the tool's thickness (E's closing direction y) along the bolt's axis, pointing down.
B_R_O = np.array([[0.0, 0.0, 1.0],
                  [-1.0, 0.0, 0.0],
                  [0.0, -1.0, 0.0]])

DEFAULT_STANDOFF = 0.020  # m beyond the jaw tips at the approach point
DEFAULT_LIFT = 0.040  # m above the approach point where the descent starts
DEFAULT_MIN_ENGAGEMENT = 0.5  # of the head's depth along the slot inside the jaw at the end
CONTACT_TOLERANCE = 2e-5  # m: first_contact's gap that counts as touching


@dataclass(frozen=True)
class Segment:
    """One straight-line Cartesian move of the hand at a fixed orientation: ``W_T_E_start`` to ``W_T_E_end``."""

    name: str
    W_T_E_start: np.ndarray
    W_T_E_end: np.ndarray

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.W_T_E_end[:3, 3] - self.W_T_E_start[:3, 3]))

    @property
    def direction_W(self) -> np.ndarray:
        d = self.W_T_E_end[:3, 3] - self.W_T_E_start[:3, 3]
        return d / max(np.linalg.norm(d), 1e-12)


@dataclass(frozen=True)
class TaskPlan:
    """The motion planned from a belief: the estimated pose it assumed, the goal depth, the segments."""

    target: TaskTarget
    jaw: Jaw
    estimated_pose: np.ndarray  # (3,) [x, z, theta] the plan assumed (m, m, rad)
    goal_depth: float  # O z of the head's centre at the goal, as believed (m)
    segments: tuple[Segment, ...]
    min_engagement: float = DEFAULT_MIN_ENGAGEMENT  # what success asks of the head's depth inside the jaw

    @property
    def W_T_E_goal(self) -> np.ndarray:
        return self.segments[-1].W_T_E_end


def goal_depth(jaw: Jaw, half_size: float, min_engagement: float = DEFAULT_MIN_ENGAGEMENT) -> float:
    """The O z of the head's centre that leaves equal room for an error along the slot either way.

    Deeper than ``floor_z + half_size`` the head hits the floor; shallower than
    ``mouth_z + half_size * (1 - 2 * min_engagement)`` less than ``min_engagement`` of it
    is inside. The goal is halfway between.
    """
    deepest = jaw.floor_z + half_size
    shallowest = jaw.mouth_z + half_size * (1.0 - 2.0 * min_engagement)
    return 0.5 * (deepest + shallowest)


def plan_approach(estimated_pose: np.ndarray, jaw: Jaw, target: TaskTarget, *, standoff: float = DEFAULT_STANDOFF,
                  lift: float = DEFAULT_LIFT, min_engagement: float = DEFAULT_MIN_ENGAGEMENT) -> TaskPlan:
    """The hand's path (descend, insert) that puts the *believed* jaw around the head.

    Args:
        estimated_pose: ``(3,)`` the tool's estimated in-hand pose ``[x, z, theta]`` (m, m, rad).
        jaw, target: the tool's jaw and the target in the world.
        standoff: how far (m) the head is beyond the believed jaw tips at the approach point.
        lift: how high (m) above the approach point the descent starts, along the bolt's axis.
    """
    estimated_pose = np.asarray(estimated_pose, dtype=float)
    depth = goal_depth(jaw, target.half_size, min_engagement)
    B_T_O = np.eye(4)
    B_T_O[:3, :3] = B_R_O
    B_T_O[:3, 3] = -B_R_O[:, 2] * depth  # the head's centre (B's origin) at O's (0, 0, depth)
    W_T_E_goal = target.W_T_B @ B_T_O @ invert(pose2d_to_matrix(estimated_pose))
    slot_W = target.W_T_B[:3, :3] @ B_R_O[:, 2]
    up_W = target.W_T_B[:3, 2]
    travel_in = (jaw.mouth_z + target.half_size + standoff) - depth
    W_T_E_approach = W_T_E_goal.copy()
    W_T_E_approach[:3, 3] -= travel_in * slot_W
    W_T_E_above = W_T_E_approach.copy()
    W_T_E_above[:3, 3] += lift * up_W
    segments = (Segment("descend", W_T_E_above, W_T_E_approach), Segment("insert", W_T_E_approach, W_T_E_goal))
    return TaskPlan(target, jaw, estimated_pose, depth, segments, min_engagement)


@dataclass(frozen=True)
class TaskOutcome:
    """What happened when the planned motion ran with the true in-hand pose.

    Attributes:
        success: no touch on the way, and the true jaws surround the head at the end.
        reason: one line saying why (or how well) it went.
        contact: where the motion first touched (segment, travel in mm, the two parts, point in W), or None.
        head_in_jaw_mm: ``(x, depth)`` of the head's centre in the true jaw at the end: x across the slot from
            its centre line, depth in from the jaw tips (mm); None when the motion stopped at a contact.
        engagement: the fraction of the head's depth along the slot inside the jaw at the end (None likewise).
        clearance_mm: the gap between the true tool (and hand) and the target at the end (None likewise).
        plan: the plan that was executed; true_pose: ``(3,)`` the true in-hand pose.
    """

    success: bool
    reason: str
    contact: dict | None
    head_in_jaw_mm: tuple[float, float] | None
    engagement: float | None
    clearance_mm: float | None
    plan: TaskPlan
    true_pose: np.ndarray

    def W_T_E_end(self) -> np.ndarray:
        """``(4, 4)`` where the hand ended: the goal, or where the motion first touched."""
        if self.contact is None:
            return self.plan.W_T_E_goal
        segment = next(s for s in self.plan.segments if s.name == self.contact["segment"])
        W_T_E = segment.W_T_E_start.copy()
        W_T_E[:3, 3] += 1e-3 * self.contact["travel_mm"] * segment.direction_W
        return W_T_E

    def to_dict(self) -> dict:
        """The JSON-ready record (poses in m and rad)."""
        return {
            "target": self.plan.target.name,
            "success": bool(self.success),
            "reason": self.reason,
            "contact": self.contact,
            "head_in_jaw_mm": list(self.head_in_jaw_mm) if self.head_in_jaw_mm is not None else None,
            "engagement": self.engagement,
            "clearance_mm": self.clearance_mm,
            "clearance_per_side_mm": 1000 * self.plan.target.clearance(self.plan.jaw),
            "estimated_pose": self.plan.estimated_pose.tolist(),
            "true_pose": np.asarray(self.true_pose, dtype=float).tolist(),
        }


def _moving_parts(model, W_T_E: np.ndarray, E_T_O: np.ndarray) -> list[Part]:
    return [mesh_part("tool", model.mesh, W_T_E @ E_T_O), *hand_parts("tool hand", W_T_E, model.grasp_width)]


def execute_plan(plan: TaskPlan, model, true_pose: np.ndarray) -> TaskOutcome:
    """Run ``plan``'s hand motion with the tool at ``true_pose`` in the hand; check it on the real meshes.

    Args:
        plan: from :func:`plan_approach`.
        model: the tool's :class:`~multiscope.models.object_model.ObjectModel` (its mesh, grasp width).
        true_pose: ``(3,)`` the true in-hand pose ``[x, z, theta]`` (m, m, rad).
    """
    true_pose = np.asarray(true_pose, dtype=float)
    E_T_O = pose2d_to_matrix(true_pose)
    static = plan.target.parts()
    for segment in plan.segments:
        moving = _moving_parts(model, segment.W_T_E_start, E_T_O)
        try:
            hit = first_contact(moving, static, segment.direction_W, segment.length, tolerance=CONTACT_TOLERANCE)
        except Blocked as blocked:
            c = blocked.clearance
            contact = {"segment": segment.name, "travel_mm": 0.0, "moving": c.moving, "static": c.static,
                       "point_W": (0.5 * (c.point_moving_W + c.point_static_W)).tolist()}
        else:
            if hit is None:
                continue
            contact = {"segment": segment.name, "travel_mm": float(1000 * hit.travel), "moving": hit.moving,
                       "static": hit.static, "point_W": hit.point_W.tolist()}
        reason = (f"the {contact['moving']} touched the {contact['static']} "
                  + (f"at the start of {segment.name}" if contact["travel_mm"] == 0.0
                     else f"{contact['travel_mm']:.1f} mm into {segment.name} (of {1000 * segment.length:.1f} mm)"))
        return TaskOutcome(False, reason, contact, None, None, None, plan, true_pose)
    # At the end: where the head sits in the true jaw.
    jaw, target = plan.jaw, plan.target
    W_T_O_end = plan.W_T_E_goal @ E_T_O
    O_T_B = invert(W_T_O_end) @ target.W_T_B
    centre_O = O_T_B[:3, 3]
    outline_O = transform_points(O_T_B, target.head_outline_B())
    lo, hi = outline_O[:, 2].min(), outline_O[:, 2].max()
    engagement = float(np.clip((min(hi, jaw.mouth_z) - max(lo, jaw.floor_z)) / (hi - lo), 0.0, 1.0))
    gap = clearance(_moving_parts(model, plan.W_T_E_goal, E_T_O), target.parts()).distance
    x_mm, depth_mm = 1000 * centre_O[0], 1000 * (jaw.mouth_z - centre_O[2])
    across = abs(centre_O[0]) < 0.5 * jaw.opening
    if across and engagement >= plan.min_engagement:
        success, reason = True, (f"the jaws surround the {target.name} head ({x_mm:+.2f} mm across, "
                                 f"{depth_mm:.1f} mm deep, {100 * engagement:.0f}% engaged, {1000 * gap:.2f} mm clear)")
    elif not across:
        success, reason = False, (f"the {target.name} head ends beside the jaw, not between it "
                                  f"({x_mm:+.1f} mm across the slot)")
    else:
        success, reason = False, (f"the jaw stops short: only {100 * engagement:.0f}% of the {target.name} head's "
                                  f"depth is inside it")
    return TaskOutcome(success, reason, None, (float(x_mm), float(depth_mm)), engagement, float(1000 * gap), plan,
                       true_pose)


def run_task(model, estimated_pose: np.ndarray, true_pose: np.ndarray, target: TaskTarget, jaw: Jaw,
             **plan_options) -> TaskOutcome:
    """Plan from ``estimated_pose`` and execute with ``true_pose`` (see the module docstring)."""
    return execute_plan(plan_approach(estimated_pose, jaw, target, **plan_options), model, true_pose)
