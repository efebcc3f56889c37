"""Rigid transforms, and the one naming convention the project uses.

Convention
----------
``A_T_B`` is the pose of frame B expressed in frame A, a ``(4, 4)`` homogeneous
matrix acting on column vectors: ``p_A = A_T_B @ p_B``. Arrays of points are
``(..., 3)`` and suffixed with their frame: ``clp_points_E`` holds points in the
end-effector frame E, ``contact_W`` a point in the world W, ``_O`` the object frame.

In-hand poses are SE(2) in the E frame's x-z plane (the jaws fix y):
``pose = [x, z, theta]`` (metres, radians), theta a right-handed rotation about
E's y axis. It lifts to ``E_T_O = [[R_y(theta), (x, 0, z)], [0, 0, 0, 1]]``.
"""

from __future__ import annotations

import numpy as np


def rot_y(theta: np.ndarray | float) -> np.ndarray:
    """Rotation matrices about y. ``theta`` of shape ``(...)`` gives ``(..., 3, 3)``."""
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    out = np.zeros(theta.shape + (3, 3))
    out[..., 0, 0] = c
    out[..., 0, 2] = s
    out[..., 1, 1] = 1.0
    out[..., 2, 0] = -s
    out[..., 2, 2] = c
    return out


def pose2d_to_matrix(pose: np.ndarray) -> np.ndarray:
    """``[x, z, theta]`` of shape ``(..., 3)`` to ``E_T_O`` of shape ``(..., 4, 4)``."""
    pose = np.asarray(pose, dtype=float)
    T = np.zeros(pose.shape[:-1] + (4, 4))
    T[..., :3, :3] = rot_y(pose[..., 2])
    T[..., 0, 3] = pose[..., 0]
    T[..., 2, 3] = pose[..., 1]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose2d(T: np.ndarray) -> np.ndarray:
    """``E_T_O`` ``(..., 4, 4)`` to ``[x, z, theta]`` ``(..., 3)``; drops any y part."""
    T = np.asarray(T, dtype=float)
    theta = np.arctan2(T[..., 0, 2], T[..., 0, 0])
    return np.stack([T[..., 0, 3], T[..., 2, 3], theta], axis=-1)


def transform_points(A_T_B: np.ndarray, points_B: np.ndarray) -> np.ndarray:
    """Apply ``A_T_B`` ``(..., 4, 4)`` to points ``(..., N, 3)`` (broadcasting) -> ``(..., N, 3)``."""
    A_T_B = np.asarray(A_T_B, dtype=float)
    points_B = np.asarray(points_B, dtype=float)
    R = A_T_B[..., :3, :3]
    t = A_T_B[..., None, :3, 3]
    # matmul broadcasts over the leading axes far faster than einsum does.
    return np.matmul(points_B, np.swapaxes(R, -1, -2)) + t


def rotate_vectors(A_T_B: np.ndarray, vectors_B: np.ndarray) -> np.ndarray:
    """Rotate direction vectors ``(..., N, 3)`` by the rotation part of ``A_T_B``."""
    R = np.asarray(A_T_B, dtype=float)[..., :3, :3]
    return np.matmul(np.asarray(vectors_B, dtype=float), np.swapaxes(R, -1, -2))


def invert(A_T_B: np.ndarray) -> np.ndarray:
    """``B_T_A`` from ``A_T_B``, batched ``(..., 4, 4)``."""
    A_T_B = np.asarray(A_T_B, dtype=float)
    R = A_T_B[..., :3, :3]
    t = A_T_B[..., :3, 3]
    out = np.zeros_like(A_T_B)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[v]x`` of shape ``(..., 3, 3)`` for ``v`` ``(..., 3)``."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def wrap_angle(theta: np.ndarray | float) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(theta, dtype=float) + np.pi) % (2 * np.pi) - np.pi
