"""ObjectModel: everything the estimator and simulator know about one rigid object.

Frames: the object frame O *is* the nominal grasp frame. Its origin is the grasp
point (the centre between the finger pads when the object is held nominally),
y is the finger closing direction (the thin direction of a flat tool) and the
object reaches out along +z, away from the hand. So the nominal in-hand pose is
``E_T_O = I`` and a true pose ``[x, z, theta]`` is an offset from it.
Units are SI (metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import trimesh


class SignedDistance(Protocol):
    """An object-frame signed distance field: negative inside, positive outside.

    ``sdf(points_O)`` takes ``(N, 3)`` points in metres and returns
    ``(distance (N,), gradient (N, 3))``; the gradient points away from the surface
    (outward). (trimesh's own convention is the opposite sign: positive inside.)
    """

    def __call__(self, points_O: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A rigid object: mesh, surface samples, SDF and tool-segmentation faces.

    Attributes:
        name: built-in tool name or the mesh file's stem.
        mesh: watertight triangle mesh in O, metres.
        surface_points: ``(M, 3)`` surface samples in O.
        surface_normals: ``(M, 3)`` outward unit normals at ``surface_points``.
        faces: segmentation (Alg. 1): index arrays into ``surface_points``, one per face.
        sdf: signed distance in O (see :class:`SignedDistance`).
        grasp_width: gripper opening (m) that holds the object at its grasp point.
        tip: ``(3,)`` point in O that touches the other object, for a probe; else None.
        info: plain facts for people (dimensions in m, source file, parameters).
    """

    name: str
    mesh: trimesh.Trimesh
    surface_points: np.ndarray
    surface_normals: np.ndarray
    faces: tuple[np.ndarray, ...]
    sdf: SignedDistance
    grasp_width: float
    tip: np.ndarray | None = None
    info: dict = field(default_factory=dict)
