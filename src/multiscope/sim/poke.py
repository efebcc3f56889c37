"""Executing a planned poke against the truth: a guarded move, a real contact, a quasi-static force.

The simulator does not plan (:mod:`multiscope.planning` does, from the robot's
belief); it executes what was planned, the way the robot would:

1. **Stand-off.** The probe arm goes to the planned start configuration. Its
   approach along the push line is guarded as well: if the true objects already
   touch at the stand-off (the belief put the tool too far), the contact is found
   coming from up to ``APPROACH`` (5 cm) further back, before the stand-off. An
   arm link hitting the other arm or the table there, or a probe still in contact
   5 cm back, is ``"other"`` and gives no measurement.
2. **Guarded move.** The probe moves along the commanded direction until the
   *true* meshes first meet (:func:`multiscope.collision.first_contact`: the
   probe's tip or its side, on the planned face or any other, or a hand). Nothing
   within the planned travel is a miss (``"none"``).
3. **Contact configuration.** IK puts the probe arm's E at the start pose moved
   by the travel; the arm links are checked against the tool arm and the table.
4. **Force** (:func:`contact_force`): the probe pushes along the command with a
   normal force ``normal_force`` (3 N). Inside the true friction cone
   (the simulator's ``mu``, set apart from the estimator's) the contact sticks and
   the force follows the command; outside it, it slips and the force lies on the
   cone's edge in the plane of the command and the normal.

The wrist wrenches then follow from that force at the true contact, through the
joint torques (:mod:`multiscope.sim.wrench`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from multiscope.collision import Blocked, first_contact, hand_parts, mesh_part
from multiscope.errors import UnreachableError
from multiscope.planning.plan import IK_POS_TOL, IK_ROT_TOL, PlannedPoke
from multiscope.robot.ik import solve_ik

NORMAL_FORCE = 3.0  # N, the poke's normal force (the paper's real pokes are 2-5 N)
APPROACH = 0.05  # m: the approach to the stand-off is guarded along the push line this far back
SIM_MU = 0.5  # the simulator's (true) friction coefficient between tool and probe


def contact_force(push_W: np.ndarray, normal_W: np.ndarray, normal_force: float = NORMAL_FORCE,
                  mu: float = SIM_MU) -> tuple[np.ndarray, bool]:
    """The quasi-static force on the touched (static) body, and whether the contact slips.

    Args:
        push_W: ``(3,)`` the commanded direction of the push (the moving body moves along it).
        normal_W: ``(3,)`` unit normal of the touched surface, pointing out of it (against the push).
        normal_force: N, the force's component along ``-normal_W``.
        mu: Coulomb friction coefficient.
    Returns:
        ``(force (3,), slipped)``: the force the moving body applies to the touched one
        (the moving body feels its negative). Sticking, it is along ``push_W``; slipping,
        ``normal_force * (-n + mu * t)`` with ``t`` the command's unit tangential part. A
        command that grazes the surface or leaves it (no component into it) slips.
    """
    u = np.asarray(push_W, dtype=float) / np.linalg.norm(push_W)
    inward = -np.asarray(normal_W, dtype=float) / np.linalg.norm(normal_W)
    cos = float(u @ inward)
    tangential = u - cos * inward
    t_norm = float(np.linalg.norm(tangential))
    if cos > 0 and t_norm <= mu * cos:
        return normal_force / cos * u, False
    t = tangential / t_norm if t_norm > 1e-12 else np.zeros(3)
    return normal_force * (inward + mu * t), True


@dataclass
class ExecutedPoke:
    """What happened when a planned poke was executed.

    Attributes:
        plan: the planned poke.
        contact: ``"tool"`` (the probe touched the tool), ``"other"`` (a hand, an arm, or
            blocked at the stand-off) or ``"none"`` (nothing within the travel).
        q_probe: ``(7,)`` probe-arm joints where the move stopped (at the contact, or at the
            end of the travel).
        travel: m moved along the push.
        contact_W, normal_W: ``(3,)`` the true contact point and the touched surface's outward
            normal (zeros without a contact).
        force_W: ``(3,)`` force on the touched (tool-side) body; the probe side feels ``-force_W``.
        slipped: whether the force is on the friction cone's edge.
        touched: ``(moving part, static part)`` labels, e.g. ``("probe", "tool")``.
        measured: whether the wrists feel a contact wrench (False for a miss or a blocked start).
        detail: a sentence for the terminal when the contact is not the tool.
    """

    plan: PlannedPoke
    contact: str
    q_probe: np.ndarray
    travel: float  # negative when the probe met the tool before its stand-off
    contact_W: np.ndarray = field(default_factory=lambda: np.zeros(3))
    normal_W: np.ndarray = field(default_factory=lambda: np.zeros(3))
    force_W: np.ndarray = field(default_factory=lambda: np.zeros(3))
    slipped: bool = False
    touched: tuple[str, str] = ("", "")
    measured: bool = False
    detail: str = ""

    def truth_dict(self) -> dict:
        return {
            "contact": self.contact,
            "touched": list(self.touched),
            "contact_normal_W": self.normal_W.tolist(),
            "slipped": bool(self.slipped),
            "travel_m": float(self.travel),
            "detail": self.detail,
        }


def _parts(world, W_T_Ep: np.ndarray):
    tool, probe = world.held["tool"], world.held["probe"]
    W_T_Et = world.robot.arm("tool").fk(world.q["tool"])
    moving = [mesh_part("probe", probe.model.mesh, W_T_Ep @ probe.E_T_O)]
    moving += hand_parts("probe hand", W_T_Ep, world.widths["probe"])
    static = [mesh_part("tool", tool.model.mesh, W_T_Et @ tool.E_T_O)]
    static += hand_parts("tool hand", W_T_Et, world.widths["tool"])
    return moving, static


def execute_poke(world, plan: PlannedPoke, *, normal_force: float = NORMAL_FORCE, mu: float = SIM_MU) -> ExecutedPoke:
    """Execute ``plan`` in ``world`` (a :class:`multiscope.sim.world.SimWorld`) against the true poses.

    Leaves the probe arm where the move stopped. See the module docstring.
    """
    arm = world.robot.arm("probe")
    world.set_arm("probe", plan.q_start)
    W_T_start = arm.fk(plan.q_start)
    clearance, what = world.arm_clearance()
    if clearance < 0:
        return ExecutedPoke(plan, "other", plan.q_start.copy(), 0.0,
                            detail=f"blocked at the stand-off: the probe arm would hit {what}")
    # The approach to the stand-off is guarded too, along the same line: when the truth puts the
    # tool nearer than the belief did, the probe meets it before the stand-off, coming from
    # up to APPROACH m further back.
    back = 0.0
    moving, static = _parts(world, W_T_start)
    for back in (0.0, *np.arange(0.01, APPROACH + 1e-9, 0.01)):
        W_T_from = W_T_start.copy()
        W_T_from[:3, 3] -= back * plan.push_W
        moving, static = _parts(world, W_T_from)
        try:
            contact = first_contact(moving, static, plan.push_W, plan.max_travel + back)
            break
        except Blocked as exc:
            blocked = exc
    else:
        return ExecutedPoke(plan, "other", plan.q_start.copy(), 0.0,
                            touched=(blocked.clearance.moving, blocked.clearance.static),
                            detail=f"blocked: the {blocked.clearance.moving} touches the {blocked.clearance.static} "
                                   f"even {APPROACH * 100:.0f} cm before the stand-off")
    travel = plan.max_travel if contact is None else contact.travel - back
    W_T_stop = W_T_start.copy()
    W_T_stop[:3, 3] += travel * plan.push_W
    try:
        q_stop = solve_ik(arm, W_T_stop, plan.q_start, pos_tol=IK_POS_TOL, rot_tol=IK_ROT_TOL)
    except UnreachableError as exc:
        return ExecutedPoke(plan, "other", plan.q_start.copy(), travel, detail=f"the guarded move left the arm's reach ({exc})")
    world.set_arm("probe", q_stop)
    if contact is None:
        return ExecutedPoke(plan, "none", q_stop, travel,
                            detail=f"touched nothing within {plan.max_travel * 100:.1f} cm of travel")
    clearance, what = world.arm_clearance(exclude_objects=True)
    if clearance < 0:
        return ExecutedPoke(plan, "other", q_stop, travel, touched=(contact.moving, contact.static),
                            detail=f"the probe arm hits {what} at the contact")
    # The reached configuration differs from the commanded pose by the IK residual (< 0.1 mm):
    # carry the contact point with the probe.
    shift = arm.fk(q_stop)[:3, 3] - W_T_stop[:3, 3]
    point = contact.point_W + 0.5 * shift
    force, slipped = contact_force(plan.push_W, contact.normal_W, normal_force, mu)
    kind = "tool" if (contact.moving, contact.static) == ("probe", "tool") else "other"
    detail = "" if kind == "tool" else f"the {contact.moving} touched the {contact.static}"
    return ExecutedPoke(plan, kind, q_stop, travel, point, contact.normal_W.copy(), force, slipped,
                        (contact.moving, contact.static), True, detail)
