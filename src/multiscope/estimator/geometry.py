"""Estimator-side view of an object model: arrays the filters index into.

Kept apart from :mod:`multiscope.models` so the filters see plain arrays
(surface samples, normals, neighbour lists for the CLP motion model, faces,
the SDF) and nothing about how the model was built.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from multiscope.estimator import fast_paths
from multiscope.estimator.sample_grid import MAX_K, SampleGrid
from multiscope.models.object_model import ObjectModel, SignedDistance
from multiscope.models.sampling import sharp_edge_samples
from multiscope.models.sdf import HAVE_NUMBA

#: Samples within this distance (m) of a contact count for its friction cone (see ``cone_violation``).
NORMAL_RADIUS = 0.0012
#: The nearest samples within that radius whose cones a contact may take (``cone_violation``'s ``k``).
CONE_NEIGHBOURS = 12
#: The smooth cone's kernel width (m, about the samples' spacing) and softness (rad): see
#: ``ObjectGeometry.smooth_cone_violation``.
SMOOTH_CONE_RADIUS = 0.001
SMOOTH_CONE_SOFTNESS = float(np.deg2rad(1.0))



def object_reach(points_O: np.ndarray, half_widths: np.ndarray) -> float:
    """How far (m) any of ``points_O`` (``(M, 3)``, object frame) can be from E's origin over a prior box.

    ``half_widths`` ``(3,)`` are the box's ``[x, z, theta]`` half-widths (m, m, rad): the farthest
    point from O, plus the farthest O moves from E (the box's corner in x-z).
    """
    return float(np.linalg.norm(points_O, axis=1).max() + np.hypot(*half_widths[:2]))

@dataclass(frozen=True, eq=False)
class ObjectGeometry:
    """Surface samples and their neighbourhoods, in the object frame O.

    Attributes:
        name: the model's name.
        points_O: ``(M, 3)`` surface samples (m).
        normals_O: ``(M, 3)`` outward unit normals.
        faces: segmentation faces, index arrays into ``points_O``.
        neighbors: ``(M, K)`` indices of samples within the motion radius
            (padded with the sample itself), for the CLP motion model.
        sdf: the object-frame signed distance (negative inside).
        grasp_width: gripper opening at the grasp (m).
        face_of: ``(M,)`` face index of each sample (-1 for samples in no face).
        face_flat, face_offsets, face_sizes: the faces laid end to end, for drawing samples of many faces at once.
        center_O, radius: a sphere in O that bounds the object (with a 5 mm margin).
        cone_extra: ``(M,)`` rad by which a sample's friction cone is widened: 0 on a face; half
            the angle between the two faces for a sample on a sharp edge
            (:func:`multiscope.models.sampling.sharp_edge_samples`), whose normal is their bisector.
    """

    name: str
    points_O: np.ndarray
    normals_O: np.ndarray
    faces: tuple[np.ndarray, ...]
    neighbors: np.ndarray
    sdf: SignedDistance
    grasp_width: float
    tree: cKDTree
    face_of: np.ndarray
    center_O: np.ndarray
    radius: float
    face_flat: np.ndarray  # all faces' sample indices, face after face
    face_offsets: np.ndarray  # (F,) where each face starts in face_flat
    face_sizes: np.ndarray  # (F,) samples per face
    cone_extra: np.ndarray  # (M,) rad

    @classmethod
    def from_model(cls, model: ObjectModel, motion_radius: float, max_neighbors: int = 24) -> "ObjectGeometry":
        points = np.ascontiguousarray(model.surface_points, dtype=float)
        normals = np.ascontiguousarray(model.surface_normals, dtype=float)
        faces = [np.asarray(f, dtype=np.int64) for f in model.faces if len(f) > 0]
        # Samples on the sharp edges, each joining the face of its nearest face sample (so the
        # CLP motion model's jumps within a face can land on the face's edges).
        edge_points, edge_normals, edge_half = sharp_edge_samples(model.mesh)
        cone_extra = np.zeros(len(points))
        if len(edge_points):
            face_of_sample = np.full(len(points), -1, dtype=np.int64)
            for f, members in enumerate(faces):
                face_of_sample[members] = f
            _, nearest = cKDTree(points).query(edge_points)
            first = len(points)
            points = np.vstack([points, edge_points])
            normals = np.vstack([normals, edge_normals])
            cone_extra = np.concatenate([cone_extra, edge_half])
            owner = face_of_sample[nearest]
            new_idx = first + np.arange(len(edge_points))
            faces = [np.concatenate([members, new_idx[owner == f]]) for f, members in enumerate(faces)]
        if model.tip is not None:
            # A probe touches with its tip, whose flat end may be smaller than the
            # sample spacing: make sure it is a CLP candidate (and a face of its own).
            tip = np.asarray(model.tip, dtype=float)
            tip_idx = np.flatnonzero((np.linalg.norm(points - tip, axis=1) < 1e-3) & (normals[:, 2] > 0.9))
            if len(tip_idx) == 0:
                points = np.vstack([points, tip])
                normals = np.vstack([normals, [0.0, 0.0, 1.0]])
                cone_extra = np.append(cone_extra, 0.0)
                tip_idx = np.array([len(points) - 1])
            in_faces = np.concatenate(faces) if faces else np.zeros(0, dtype=np.int64)
            if not np.isin(tip_idx, in_faces).all():
                faces = [f[~np.isin(f, tip_idx)] for f in faces]
                faces = [f for f in faces if len(f)] + [tip_idx]
        tree = cKDTree(points)
        k = min(max_neighbors, len(points))
        dist, idx = tree.query(points, k=k)
        idx = np.asarray(idx).reshape(len(points), k)
        dist = np.asarray(dist).reshape(len(points), k)
        # Neighbours outside the radius, or across a sharp edge (normals > 60 deg
        # apart), are replaced by the point itself: CLPs slide along a face and
        # only cross an edge where the surface turns gently.
        same_side = np.einsum("mj,mkj->mk", normals, normals[idx]) > 0.5
        keep = (dist <= motion_radius) & same_side
        self_idx = np.broadcast_to(np.arange(len(points))[:, None], idx.shape)
        neighbors = np.where(keep, idx, self_idx)
        faces = tuple(faces)
        if not faces:
            faces = (np.arange(len(points)),)
        face_of = np.full(len(points), -1, dtype=np.int64)
        for f, members in enumerate(faces):
            face_of[members] = f
        lo, hi = points.min(axis=0), points.max(axis=0)
        center = (lo + hi) / 2
        radius = float(np.linalg.norm(hi - lo) / 2 + 0.005)
        sizes = np.array([len(f) for f in faces])
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        return cls(model.name, points, normals, faces, neighbors, model.sdf, float(model.grasp_width), tree, face_of,
                   center, radius, np.concatenate(faces), offsets, sizes, cone_extra)

    def random_in_faces(self, face: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A uniformly random sample index of each face in ``face`` (any shape)."""
        pick = (rng.random(face.shape) * self.face_sizes[face]).astype(np.int64)
        return self.face_flat[self.face_offsets[face] + pick]

    def normal_at(self, points_O: np.ndarray) -> np.ndarray:
        """The outward normal ``(n, 3)`` of the surface sample nearest each point ``(n, 3)`` (exact mesh normals)."""
        _, idx = self.tree.query(points_O)
        return self.normals_O[idx]

    def cone_violation(self, points_O: np.ndarray, inward_O: np.ndarray, half_angle: float,
                       radius: float = NORMAL_RADIUS, k: int = CONE_NEIGHBOURS) -> tuple[np.ndarray, np.ndarray]:
        """How far a force leaves the friction cone at each point, trying every sample within ``radius``.

        Near an edge the nearest sample may lie on either face, or on the edge; a contact
        there is possible if the force fits the cone of any surface within reach.

        Args:
            points_O: ``(n, 3)`` contact points (O).
            inward_O: ``(n, 3)`` unit force directions on the object (pointing into it).
            half_angle: rad, the friction cone's half-angle (``atan(mu)``).
        Returns:
            ``(beyond (n,), normal (n, 3))``: the smallest angle (rad, >= 0) by which the force
            leaves a nearby sample's (widened) cone, and that sample's outward normal.
        """
        grid = self.sample_grid(radius) if k <= MAX_K and fast_paths.ENABLED else None
        if grid is not None:  # the compiled test (multiscope.estimator.sample_grid); the tree for the lonely
            points_O = np.atleast_2d(points_O)
            beyond, best = grid.cone_violation(points_O, inward_O, half_angle, k)
            lonely = best < 0
            if lonely.any():
                _, best[lonely] = self.tree.query(points_O[lonely], k=1)
                normals = self.normals_O[best[lonely]]
                cos = np.clip(-np.einsum("nj,nj->n", normals, np.atleast_2d(inward_O)[lonely]), -1.0, 1.0)
                beyond[lonely] = np.maximum(np.arccos(cos) - half_angle - self.cone_extra[best[lonely]], 0.0)
            return beyond, self.normals_O[best]
        return self.cone_violation_by_tree(points_O, inward_O, half_angle, radius, k)

    def sample_grid(self, radius: float) -> SampleGrid | None:
        """The samples binned for ``radius`` (built on first use, one per radius; None without numba)."""
        if not HAVE_NUMBA:
            return None
        grids = self.__dict__.setdefault("_grids", {})
        if radius not in grids:
            grids[radius] = SampleGrid(self.points_O, self.normals_O, self.cone_extra, radius)
        return grids[radius]

    def cone_violation_by_tree(self, points_O: np.ndarray, inward_O: np.ndarray, half_angle: float,
                               radius: float = NORMAL_RADIUS, k: int = CONE_NEIGHBOURS) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`cone_violation` with scipy's kd-tree and numpy: the reference of the compiled path, and the
        path without numba."""
        # Only samples within radius count (and the nearest): the tree is asked for those alone, then for
        # the nearest of the points with none within radius. The same samples, in the same order, as one
        # query for the k nearest, and several times faster (most of the k nearest lie beyond radius).
        n_samples = len(self.points_O)
        dist, idx = self.tree.query(points_O, k=min(k, n_samples), distance_upper_bound=np.nextafter(radius, np.inf))
        dist, idx = np.atleast_2d(dist), np.atleast_2d(idx)
        lonely = ~np.isfinite(dist[:, 0])
        if lonely.any():
            dist[lonely, 0], idx[lonely, 0] = self.tree.query(np.atleast_2d(points_O)[lonely], k=1)
        idx = np.where(idx < n_samples, idx, 0)  # the tree marks a missing neighbour by n_samples (dist inf)
        normals = self.normals_O[idx]  # (n, k, 3)
        cos = np.clip(-np.einsum("nkj,nj->nk", normals, inward_O), -1.0, 1.0)
        beyond = np.maximum(np.arccos(cos) - half_angle - self.cone_extra[idx], 0.0)
        within = dist <= radius
        within[:, 0] = True  # the nearest sample always counts
        beyond = np.where(within, beyond, np.inf)
        best = np.argmin(beyond, axis=1)
        rows = np.arange(len(idx))
        return beyond[rows, best], normals[rows, best]

    def smooth_cone_violation(self, points_O: np.ndarray, inward_O: np.ndarray, half_angle: float,
                              radius: float = SMOOTH_CONE_RADIUS, softness: float = SMOOTH_CONE_SOFTNESS,
                              k: int = 24, derivatives: bool = True) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """:meth:`cone_violation` made smooth in the point, for a solver that slides contacts.

        Over the ``k`` nearest samples, each weighted ``a_j = exp(-|p - s_j|^2 / 2 radius^2)``:
        ``B = -softness * log(sum a_j exp(-b_j / softness) / sum a_j)``, where ``b_j`` is how far
        the force leaves sample ``j``'s (widened) cone. ``B`` is 0 where every nearby sample takes
        the force, about the smallest ``b_j`` of the nearest samples otherwise, and where only a
        sample a distance ``d`` further away takes it, about ``softness * d^2 / 2 radius^2``:
        its slope leads a contact to where the surface faces the force, across facets and
        edges, which the nearest sample's step-wise normal cannot.

        Args:
            points_O: ``(n, 3)`` contact points (O).
            inward_O: ``(n, 3)`` unit force directions on the object (pointing into it).
            half_angle: rad, the friction cone's half-angle.
        Returns:
            ``B (n,)`` (rad, >= 0), ``dB/dp (n, 3)`` and ``dB/d inward (n, 3)`` (None without ``derivatives``).
        """
        points_O = np.atleast_2d(points_O)
        dist, idx = self.tree.query(points_O, k=min(k, len(self.points_O)))
        dist, idx = np.atleast_2d(dist), np.atleast_2d(idx)
        normals = self.normals_O[idx]  # (n, k, 3)
        cos = np.clip(-np.einsum("nkj,nj->nk", normals, inward_O), -1.0, 1.0)
        angle = np.arccos(cos)
        b = np.maximum(angle - half_angle - self.cone_extra[idx], 0.0)
        log_a = -0.5 * (dist / radius) ** 2
        log_a = log_a - log_a.max(axis=1, keepdims=True)
        a = np.exp(log_a)
        e = a * np.exp(-(b - b.min(axis=1, keepdims=True)) / softness)
        q, p = a / a.sum(axis=1, keepdims=True), e / e.sum(axis=1, keepdims=True)
        B = b.min(axis=1) - softness * (np.log(e.sum(axis=1)) - np.log(a.sum(axis=1)))
        if not derivatives:
            return np.maximum(B, 0.0), None, None
        rel = points_O[:, None, :] - self.points_O[idx]  # (n, k, 3)
        d_point = np.einsum("nk,nkj->nj", p - q, rel) * softness / radius**2
        sin = np.sqrt(np.maximum(1.0 - cos**2, 1e-12))
        d_inward = np.einsum("nk,nkj->nj", p * (b > 0) / sin, normals)
        return np.maximum(B, 0.0), d_point, d_inward

    def cone_excess(self, points_O: np.ndarray, inward_O: np.ndarray, half_angle: float, smooth: bool) -> np.ndarray:
        """``(n,)`` rad: :meth:`smooth_cone_violation` (``smooth``) or :meth:`cone_violation`, the value only."""
        if smooth:
            return self.smooth_cone_violation(points_O, inward_O, half_angle, derivatives=False)[0]
        return self.cone_violation(points_O, inward_O, half_angle)[0]

    def random_on_same_face(self, idx: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """For each sample index in ``idx`` (any shape), a uniformly random sample of the same face."""
        face = self.face_of[idx]
        in_face = face >= 0
        pick = self.random_in_faces(np.where(in_face, face, 0), rng)
        anywhere = rng.integers(0, len(self.points_O), size=idx.shape)
        return np.where(in_face, pick, anywhere)
