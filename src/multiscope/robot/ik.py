"""Inverse kinematics for one arm: damped least squares over our own FK (no simulator).

The simulator uses it to reach the probe's target pose; a real-robot user can use it
to plan pokes. Convergence is checked on the result: ``solve_ik`` either returns a
configuration within the position/orientation tolerances or raises
:class:`multiscope.errors.UnreachableError` saying by how much it missed.
"""

from __future__ import annotations

import numpy as np

from multiscope.errors import UnreachableError


def pose_error(W_T_actual: np.ndarray, W_T_target: np.ndarray) -> tuple[float, float]:
    """Position error (m) and rotation angle error (rad) between two ``(4, 4)`` poses."""
    dp = float(np.linalg.norm(W_T_actual[:3, 3] - W_T_target[:3, 3]))
    R = W_T_actual[:3, :3].T @ W_T_target[:3, :3]
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return dp, float(np.arccos(cos))


def _twist_error(W_T_actual: np.ndarray, W_T_target: np.ndarray) -> np.ndarray:
    """``[dp; dw]`` (6,) in W that moves ``actual`` toward ``target`` (rotation as axis*angle)."""
    dp = W_T_target[:3, 3] - W_T_actual[:3, 3]
    dR = W_T_target[:3, :3] @ W_T_actual[:3, :3].T
    axis = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
    sin2 = np.linalg.norm(axis)  # 2 sin(angle)
    cos = np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arctan2(0.5 * sin2, cos)
    if sin2 < 1e-9:
        if cos > 0:
            return np.concatenate([dp, 0.5 * axis])
        # 180 degrees: any axis from the symmetric part; the step is capped anyway
        d = np.diag(dR)
        i = int(np.argmax(d))
        v = dR[:, i] + np.eye(3)[i]
        return np.concatenate([dp, np.pi * v / np.linalg.norm(v)])
    return np.concatenate([dp, angle * axis / sin2])


def solve_ik(
    arm,
    W_T_E_target: np.ndarray,
    q_start: np.ndarray,
    *,
    pos_tol: float = 1e-3,
    rot_tol: float = np.deg2rad(1.0),
    max_iters: int = 200,
    damping: float = 1e-2,
    limit_margin: float = 0.02,
    null_gain: float = 0.1,
) -> np.ndarray:
    """Joint positions ``(n_dof,)`` that put the arm's E frame at ``W_T_E_target``.

    Damped least squares on the E-frame Jacobian, joints clamped ``limit_margin``
    (rad) inside their URDF limits, a null-space pull (gain ``null_gain``) toward
    ``q_start`` while far from the target (it is switched off within 10x the tolerance,
    where damping would let it leave an error floor). It gives up early when 15
    iterations in a row bring no progress (a joint limit, or out of reach).

    Args:
        arm: a :class:`multiscope.robot.config.ArmConfig`.
        W_T_E_target: ``(4, 4)`` target pose of E in the world.
        q_start: ``(n_dof,)`` initial guess (also the null-space rest posture).
        pos_tol: metres; rot_tol: radians -- the result is checked against both.
    Raises:
        UnreachableError: no configuration within tolerance was found (the message
        gives the best position/rotation error reached and the joints at their limits).
    """
    lower = arm.chain.lower + limit_margin
    upper = arm.chain.upper - limit_margin
    q = np.clip(np.asarray(q_start, dtype=float).copy(), lower, upper)
    q_rest = q.copy()
    best = (np.inf, np.inf, q.copy())
    eye6 = np.eye(6)
    since_best = 0
    for _ in range(max_iters):
        W_T_E, J = arm.fk_jacobian(q)
        dp, dr = pose_error(W_T_E, W_T_E_target)
        if dp + 0.05 * dr < 0.999 * (best[0] + 0.05 * best[1]):
            best = (dp, dr, q.copy())
            since_best = 0
        else:
            since_best += 1
        if dp < 0.2 * pos_tol and dr < 0.2 * rot_tol:
            break
        if since_best >= 15:  # stalled: at a joint limit or out of reach
            break
        err = _twist_error(W_T_E, W_T_E_target)
        # Limit each step so the linearisation holds.
        scale = min(1.0, 0.1 / max(np.linalg.norm(err[:3]), 1e-12), 0.5 / max(np.linalg.norm(err[3:]), 1e-12))
        err = err * scale
        JJt = J @ J.T + damping**2 * eye6
        J_pinv = J.T @ np.linalg.solve(JJt, eye6)
        dq = J_pinv @ err
        null = np.eye(len(q)) - J_pinv @ J
        if dp > 10 * pos_tol or dr > 10 * rot_tol:
            dq += null @ (null_gain * (q_rest - q))
        q = np.clip(q + dq, lower, upper)
    dp, dr, q_best = best
    if dp <= pos_tol and dr <= rot_tol:
        return q_best
    at_limit = [
        arm.joint_names[i]
        for i in range(len(q_best))
        if q_best[i] <= lower[i] + 1e-6 or q_best[i] >= upper[i] - 1e-6
    ]
    raise UnreachableError(
        f"arm {arm.name!r}: IK missed the target by {dp * 1000:.1f} mm / {np.rad2deg(dr):.1f} deg "
        f"(tolerance {pos_tol * 1000:.1f} mm / {np.rad2deg(rot_tol):.1f} deg) at target position "
        f"{np.round(W_T_E_target[:3, 3], 3).tolist()} m"
        + (f"; joints at their limits: {', '.join(at_limit)}" if at_limit else "; out of reach or at a singularity")
    )
