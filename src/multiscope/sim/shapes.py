"""Object meshes as PyBullet shapes: within PyBullet's size limits.

PyBullet refuses a mesh shape with more than :data:`MAX_VERTICES` vertices or
:data:`MAX_INDICES` triangle indices (``createVisualShape failed``), about 175 000
triangles. The simulator only draws an object and filters contacts with its convex
hull (the world is never stepped; contacts and forces come from the object model),
so a larger mesh is simplified for PyBullet alone, by vertex clustering, and the
estimator keeps the full mesh.
"""

from __future__ import annotations

import warnings

import numpy as np
import trimesh

from multiscope.models.mesh_io import ModelWarning

#: PyBullet 3.2's B3_MAX_NUM_VERTICES and B3_MAX_NUM_INDICES (measured: one more fails).
MAX_VERTICES = 131072
MAX_INDICES = 524288


def fits_pybullet(n_vertices: int, n_faces: int) -> bool:
    """Whether PyBullet takes a mesh of this many vertices and triangles."""
    return n_vertices <= MAX_VERTICES and 3 * n_faces <= MAX_INDICES


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering simplification: one vertex per occupied cube of side ``cell``.

    Args:
        vertices: ``(V, 3)`` positions (m); faces: ``(F, 3)`` vertex indices.
        cell: the cube side (m); every vertex moves by less than ``cell * sqrt(3)``.
    Returns:
        ``(vertices (V', 3), faces (F', 3))``: each cluster's mean position, and the
        triangles whose corners fall in three different cubes, each once, in their
        original winding.
    """
    keys = np.floor(vertices / cell).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, inverse, vertices)
    merged /= counts[:, None]
    remapped = inverse[faces]
    distinct = (remapped[:, 0] != remapped[:, 1]) & (remapped[:, 1] != remapped[:, 2]) & (remapped[:, 0] != remapped[:, 2])
    remapped = remapped[distinct]
    _, first = np.unique(np.sort(remapped, axis=1), axis=0, return_index=True)
    return merged, remapped[np.sort(first)]


def pybullet_mesh(mesh: trimesh.Trimesh, name: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V, 3) float, faces (F, 3) int)`` that PyBullet takes: the mesh itself if it fits,
    else a vertex-clustered copy (with a :class:`ModelWarning` naming ``name``)."""
    vertices = np.asarray(mesh.vertices, dtype=float)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if fits_pybullet(len(vertices), len(faces)):
        return vertices, faces
    target = 0.8 * min(MAX_INDICES // 3, 2 * MAX_VERTICES)
    cell = float(np.sqrt(2.0 * mesh.area / target))  # a closed surface has ~2 triangles per occupied cell
    for _ in range(60):
        small_v, small_f = cluster_vertices(vertices, faces, cell)
        if fits_pybullet(len(small_v), len(small_f)):
            break
        cell *= 1.25
    warnings.warn(f"{name}: {len(faces)} triangles are more than PyBullet takes ({MAX_INDICES // 3}); the simulator "
                  f"draws a {len(small_f)}-triangle copy ({cell * 1e3:.2g} mm clusters), the estimator the full mesh",
                  ModelWarning, stacklevel=2)
    return small_v, small_f
