"""Moving wrenches between frames, and ``/tf_static`` look-ups.

A wrench ``[F; T]`` measured in a frame S (force in S's axes, torque about S's
origin) is, in E: ``F_E = R_ES F_S`` and ``T_E = R_ES T_S + p_ES x F_E``, with
``E_T_S = [[R_ES, p_ES], [0, 1]]`` the pose of S in E. Wrench streams are ``(N, 6)``.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from multiscope.transforms import invert


def wrench_to_frame(E_T_S: np.ndarray, wrench_S: np.ndarray) -> np.ndarray:
    """Wrenches ``(N, 6)`` (or ``(6,)``) in S -> the same wrenches in E, for a fixed ``E_T_S`` ``(4, 4)``."""
    wrench_S = np.asarray(wrench_S, dtype=float)
    R, p = E_T_S[:3, :3], E_T_S[:3, 3]
    force = wrench_S[..., :3] @ R.T
    torque = wrench_S[..., 3:] @ R.T + np.cross(p, force)
    return np.concatenate([force, torque], axis=-1)


def wrench_adjoint(E_T_S: np.ndarray) -> np.ndarray:
    """``(6, 6)`` matrix ``A`` with ``wrench_E = A @ wrench_S`` (so a covariance maps as ``A C A^T``)."""
    return wrench_to_frame(E_T_S, np.eye(6)).T


def rotate_wrenches(R_EB: np.ndarray, wrench_B: np.ndarray) -> np.ndarray:
    """Wrenches ``(N, 6)`` whose axes are B's -> axes of E, by per-sample rotations ``R_EB`` ``(N, 3, 3)``.

    The reference point (where the torque is taken) stays where it was.
    """
    force = np.einsum("nij,nj->ni", R_EB, wrench_B[:, :3])
    torque = np.einsum("nij,nj->ni", R_EB, wrench_B[:, 3:])
    return np.concatenate([force, torque], axis=1)


class StaticTransforms:
    """The frame tree of ``/tf_static``: ``parent -> child`` poses, looked up along any chain.

    Args:
        edges: ``(parent, child, parent_T_child (4, 4))`` triples.
    """

    def __init__(self, edges: list[tuple[str, str, np.ndarray]]):
        self.graph: dict[str, list[tuple[str, np.ndarray]]] = {}
        for parent, child, T in edges:
            parent, child = parent.lstrip("/"), child.lstrip("/")
            self.graph.setdefault(parent, []).append((child, T))
            self.graph.setdefault(child, []).append((parent, invert(T)))

    def __bool__(self) -> bool:
        return bool(self.graph)

    def lookup(self, frame: str, target: str) -> np.ndarray | None:
        """``frame_T_target`` ``(4, 4)`` along the tree, or None when they are not connected."""
        frame, target = frame.lstrip("/"), target.lstrip("/")
        if frame == target:
            return np.eye(4)
        seen = {frame: np.eye(4)}
        queue = deque([frame])
        while queue:
            node = queue.popleft()
            for child, T in self.graph.get(node, []):
                if child not in seen:
                    seen[child] = seen[node] @ T
                    if child == target:
                        return seen[child]
                    queue.append(child)
        return None
