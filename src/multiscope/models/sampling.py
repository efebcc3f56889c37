"""Evenly spread surface samples with outward normals.

The samples are a Poisson-disk set: no two with similar normals (within 30 deg)
closer than ``spacing`` (Euclidean), and maximal (no candidate left that is farther than ``spacing`` from every
sample), so there are no holes. Candidates are drawn uniformly by area
(``trimesh.sample.sample_surface``, seeded) and thinned by Luby's parallel
maximal-independent-set rounds with random priorities. trimesh's own
``sample_surface_even`` drops one point of *every* close pair at once, which
over-culls and leaves holes; this does not. Letting only like-facing samples
compete gives every face its full density up to its edges (a 3 mm wide facet
next to a broad face would otherwise be starved), at the price of samples
closer than ``spacing`` across an edge. Normals are the sampled triangles'
outward face normals, so a flat face gives one exact normal (Alg. 1 relies on it).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

DEFAULT_SPACING = 1.5e-3  # m


def poisson_disk_mask(
    points: np.ndarray, radius: float, rng: np.random.Generator, normals: np.ndarray | None = None,
    max_angle_deg: float = 30.0,
) -> np.ndarray:
    """A maximal subset of ``points`` ``(N, 3)`` with pairwise distances ``>= radius``.

    With ``normals`` ``(N, 3)``, only points whose normals are within
    ``max_angle_deg`` compete: each face is thinned on its own, so a narrow face
    next to a broad one is not starved of samples by its neighbour's.
    Returns a ``(N,)`` bool mask. Deterministic for a given ``rng`` state.
    """
    n = len(points)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    if normals is not None and len(pairs):
        similar = np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]]) > np.cos(np.deg2rad(max_angle_deg))
        pairs = pairs[similar]
    if len(pairs) == 0:
        return np.ones(n, dtype=bool)
    priority = rng.permutation(n)
    undecided = np.ones(n, dtype=bool)
    keep = np.zeros(n, dtype=bool)
    i, j = pairs[:, 0], pairs[:, 1]
    while undecided.any():
        live = undecided[i] & undecided[j]
        li, lj = i[live], j[live]
        # a point is chosen when its priority beats every undecided neighbour's
        best_neighbour = np.full(n, n, dtype=np.int64)
        np.minimum.at(best_neighbour, li, priority[lj])
        np.minimum.at(best_neighbour, lj, priority[li])
        chosen = undecided & (priority < best_neighbour)
        keep |= chosen
        undecided &= ~chosen
        # neighbours of chosen points are out
        out = np.zeros(n, dtype=bool)
        out[lj[chosen[li]]] = True
        out[li[chosen[lj]]] = True
        undecided &= ~out
    return keep


def sample_surface(
    mesh: trimesh.Trimesh, spacing: float = DEFAULT_SPACING, seed: int = 0, oversample: float = 6.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poisson-disk surface samples of a closed mesh.

    Args:
        mesh: watertight mesh (m) with outward face normals.
        spacing: minimum distance (m) between samples; mean nearest-neighbour
            distance comes out about 1.2x this.
        seed: seeds the candidates and the thinning order.
        oversample: candidates per final sample (more gives a tighter packing).

    Returns:
        ``points (M, 3)``, ``normals (M, 3)`` (unit, outward) and the sampled
        triangle of each, ``face_index (M,)``; all in the mesh's frame.
    """
    rng = np.random.default_rng(seed)
    # a saturated Poisson-disk set holds about 0.7 / spacing^2 points per unit area
    expected = 0.7 * mesh.area / spacing**2
    count = int(max(64, np.ceil(oversample * expected)))
    candidates, face_index = trimesh.sample.sample_surface(mesh, count, seed=rng.integers(2**31))
    mask = poisson_disk_mask(candidates, spacing, rng, normals=mesh.face_normals[face_index])
    points = np.ascontiguousarray(candidates[mask], dtype=float)
    face_index = np.asarray(face_index[mask], dtype=np.int64)
    normals = np.ascontiguousarray(mesh.face_normals[face_index], dtype=float)
    return points, normals, face_index


def sharp_edge_samples(mesh: trimesh.Trimesh, spacing: float = DEFAULT_SPACING, min_angle_deg: float = 20.0
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points along the mesh's sharp convex edges, where a face sample never lies.

    A contact often sits exactly on an edge: a probe's tip on a tool's corner, a
    tool's corner on a probe's side. There the surface normal is any direction
    between the two faces' normals, so a sample there carries the bisector as its
    normal and half the angle between the faces as the widening of its friction
    cone.

    Args:
        mesh: watertight mesh (m).
        spacing: m between samples along an edge (each edge gets at least its midpoint).
        min_angle_deg: edges whose faces turn by less than this are not sharp.
    Returns:
        ``points (K, 3)``, ``normals (K, 3)`` (unit, outward bisectors), ``half_angles (K,)`` (rad).
    """
    angles = np.asarray(mesh.face_adjacency_angles, dtype=float)
    sharp = (angles >= np.deg2rad(min_angle_deg)) & np.asarray(mesh.face_adjacency_convex, dtype=bool)
    if not sharp.any():
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    edges = np.asarray(mesh.face_adjacency_edges)[sharp]
    faces = np.asarray(mesh.face_adjacency)[sharp]
    normals = np.asarray(mesh.face_normals)
    bisector = normals[faces[:, 0]] + normals[faces[:, 1]]
    bisector /= np.linalg.norm(bisector, axis=1, keepdims=True)
    a, b = np.asarray(mesh.vertices)[edges[:, 0]], np.asarray(mesh.vertices)[edges[:, 1]]
    length = np.linalg.norm(b - a, axis=1)
    counts = np.maximum(1, np.floor(length / spacing).astype(int))
    which = np.repeat(np.arange(len(edges)), counts)
    # Evenly along each edge, away from its ends (the corner itself belongs to several edges).
    k = np.arange(len(which)) - np.repeat(np.cumsum(counts) - counts, counts)
    t = (k + 0.5) / counts[which]
    points = a[which] + t[:, None] * (b - a)[which]
    return points, bisector[which], 0.5 * angles[sharp][which]
