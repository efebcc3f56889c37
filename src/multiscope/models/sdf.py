"""Signed distance fields in the object frame O: a precomputed grid and an exact reference.

Both follow :class:`multiscope.models.object_model.SignedDistance`: ``sdf(points_O)``
with ``points_O`` ``(N, 3)`` in metres returns ``(distance (N,), gradient (N, 3))``,
distance negative inside, gradient the outward unit direction.

:class:`GridSDF` is what the estimator uses (millions of queries per estimate).

* **Building.** Distances at the grid nodes are exact, from libigl's AABB-tree
  point-triangle distance with pseudonormal signs (C++; about 1 M nodes/s on
  these meshes, so a built-in builds in well under a second). trimesh's exact
  signed distance (~0.4 s per 10 k points) would need minutes; a narrow band
  with a cheaper bound further out would be approximate where we want
  guarantees. The node gradient is the exact one too, ``(p - closest) / d``
  (the pseudonormal on the surface), so no finite-difference smoothing.
* **Querying.** Trilinear interpolation of distance and gradient (packed as one
  ``(nx, ny, nz, 4)`` float32 table) in one numba kernel over both cores, which
  also does the outside-the-grid bound and the normalisation. Four
  ``scipy.ndimage.map_coordinates(order=1)`` calls plus the NumPy around them
  take ~0.4 s per 10^6 points here (map_coordinates holds the GIL, so threads do
  not help); that path stays as the fallback and the kernel's test reference.
* **Outside the grid** (which pads the mesh's box by >= 1 cm), a point ``p`` is
  clamped to the box at ``q`` and gets ``sqrt(|p - q|^2 + d(q)^2)``: the object
  lies inside the box, so every surface point ``s`` has ``|p - s|^2 >= |p - q|^2 +
  |q - s|^2``, which makes this a true lower bound on the distance, never
  negative and never wrapped around (SCOPE's nearest-voxel lookup wrapped).

:class:`ExactSDF` wraps ``trimesh.proximity.signed_distance`` (sign flipped to
ours): slow, independent of the grid code, the reference the tests compare to.
"""

from __future__ import annotations

import numpy as np
import trimesh

from multiscope.errors import MeshError

DEFAULT_RESOLUTION = 1.0e-3  # m
DEFAULT_PADDING = 1.0e-2  # m

def _query_reference(table, origin, resolution, points):
    """NumPy/SciPy version of :func:`query_grid` (the fallback, and the kernel's test reference)."""
    from scipy.ndimage import map_coordinates

    shape = np.array(table.shape[:3])
    box_max = origin + resolution * (shape - 1)
    clamped = np.clip(points, origin, box_max)
    coords = ((clamped - origin) / resolution).T
    values = np.stack(
        [map_coordinates(np.ascontiguousarray(table[..., c]), coords, order=1, mode="nearest") for c in range(4)],
        axis=-1,
    ).astype(np.float64)
    distance, gradient = values[:, 0], values[:, 1:]
    offset = points - clamped
    a = np.linalg.norm(offset, axis=1)
    outside = a > 0
    b = np.maximum(distance[outside], 0.0)
    total = np.sqrt(a[outside] ** 2 + b**2)
    gradient[outside] = (offset[outside] + b[:, None] * gradient[outside]) / total[:, None]
    distance[outside] = total
    norm = np.linalg.norm(gradient, axis=1, keepdims=True)
    gradient /= np.where(norm > 1e-12, norm, 1.0)
    return distance, gradient


try:  # numba is a dependency; the fallback keeps the package importable without it
    import numba

    @numba.njit(parallel=True, cache=True)
    def _query_kernel(table, origin, resolution, points, distance, gradient):  # pragma: no cover - compiled
        nx, ny, nz = table.shape[0], table.shape[1], table.shape[2]
        inv_h = 1.0 / resolution
        hi = np.empty(3)
        hi[0] = origin[0] + resolution * (nx - 1)
        hi[1] = origin[1] + resolution * (ny - 1)
        hi[2] = origin[2] + resolution * (nz - 1)
        for k in numba.prange(points.shape[0]):
            q = np.empty(3)
            off2 = 0.0
            for a in range(3):
                v = min(max(points[k, a], origin[a]), hi[a])
                off2 += (points[k, a] - v) ** 2
                q[a] = v
            gx = (q[0] - origin[0]) * inv_h
            gy = (q[1] - origin[1]) * inv_h
            gz = (q[2] - origin[2]) * inv_h
            i = min(int(gx), nx - 2)
            j = min(int(gy), ny - 2)
            m = min(int(gz), nz - 2)
            fx = gx - i
            fy = gy - j
            fz = gz - m
            val = np.empty(4)
            for c in range(4):
                c00 = table[i, j, m, c] * (1 - fz) + table[i, j, m + 1, c] * fz
                c01 = table[i, j + 1, m, c] * (1 - fz) + table[i, j + 1, m + 1, c] * fz
                c10 = table[i + 1, j, m, c] * (1 - fz) + table[i + 1, j, m + 1, c] * fz
                c11 = table[i + 1, j + 1, m, c] * (1 - fz) + table[i + 1, j + 1, m + 1, c] * fz
                c0 = c00 * (1 - fy) + c01 * fy
                c1 = c10 * (1 - fy) + c11 * fy
                val[c] = c0 * (1 - fx) + c1 * fx
            d = val[0]
            if off2 > 0.0:
                b = max(d, 0.0)
                total = np.sqrt(off2 + b * b)
                for a in range(3):
                    val[1 + a] = (points[k, a] - q[a]) + b * val[1 + a]
                d = total
            norm = np.sqrt(val[1] ** 2 + val[2] ** 2 + val[3] ** 2)
            if norm < 1e-12:
                norm = 1.0
            distance[k] = d
            for a in range(3):
                gradient[k, a] = val[1 + a] / norm

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False


def query_grid(
    table: np.ndarray, origin: np.ndarray, resolution: float, points: np.ndarray, use_numba: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Trilinear signed-distance query of a node table, with the outside-the-grid bound.

    Args:
        table: ``(nx, ny, nz, 4)`` float32 distance and outward gradient at nodes
            ``origin + resolution * (i, j, k)``.
        origin: ``(3,)`` position (m) of node ``(0, 0, 0)``.
        resolution: node spacing (m).
        points: ``(N, 3)`` query points (m).
        use_numba: False forces the SciPy path.

    Returns:
        ``distance (N,)`` float64 (m) and unit ``gradient (N, 3)``. A point outside
        the grid box is clamped to it at ``q`` and gets ``sqrt(|p - q|^2 + max(d(q), 0)^2)``.
    """
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    origin = np.asarray(origin, dtype=np.float64)
    if use_numba and HAVE_NUMBA:
        distance = np.empty(len(points))
        gradient = np.empty((len(points), 3))
        _query_kernel(table, origin, float(resolution), points, distance, gradient)
        return distance, gradient
    return _query_reference(table, origin, float(resolution), points)


def exact_signed_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact signed distance (negative inside) and outward gradient with libigl.

    Args:
        mesh: watertight mesh (m).
        points: ``(N, 3)`` points (m), same frame.

    Returns:
        ``distance (N,)`` and unit ``gradient (N, 3)``: ``(p - closest) / distance``,
        or the closest feature's pseudonormal for points on the surface.
    """
    import igl

    points = np.ascontiguousarray(points, dtype=np.float64)
    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    triangles = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    distance, _, closest, pseudonormal = igl.signed_distance(
        points, vertices, triangles, sign_type=igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
    )
    distance = np.asarray(distance, dtype=np.float64).reshape(-1)
    offset = points - np.asarray(closest)
    with np.errstate(invalid="ignore", divide="ignore"):
        gradient = offset / distance[:, None]
    on_surface = np.abs(distance) < 1e-9
    pseudonormal = np.asarray(pseudonormal, dtype=np.float64).reshape(-1, 3)
    gradient[on_surface] = pseudonormal[on_surface]
    norm = np.linalg.norm(gradient, axis=1, keepdims=True)
    gradient /= np.where(norm > 0, norm, 1.0)
    return distance, gradient


class GridSDF:
    """Grid signed distance with trilinear interpolation (see the module docstring).

    Attributes:
        origin: ``(3,)`` position (m, O) of node ``(0, 0, 0)``.
        resolution: node spacing (m).
        table: ``(nx, ny, nz, 4)`` float32: distance (m) and outward gradient at the nodes.
    """

    def __init__(self, origin: np.ndarray, resolution: float, table: np.ndarray):
        table = np.ascontiguousarray(table, dtype=np.float32)
        if table.ndim != 4 or table.shape[-1] != 4 or min(table.shape[:3]) < 2:
            raise MeshError(f"GridSDF table has shape {table.shape}, expected (nx, ny, nz, 4) with each n >= 2")
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        self.resolution = float(resolution)
        self.table = table
        self.table.flags.writeable = False
        self.box_min = self.origin
        self.box_max = self.origin + self.resolution * (np.array(table.shape[:3]) - 1)

    @classmethod
    def from_mesh(
        cls, mesh: trimesh.Trimesh, resolution: float = DEFAULT_RESOLUTION, padding: float = DEFAULT_PADDING
    ) -> "GridSDF":
        """Build the grid over the mesh's box padded by ``padding`` (m) at ``resolution`` (m)."""
        if resolution <= 0 or padding < resolution:
            raise MeshError(f"SDF grid: resolution {resolution} m and padding {padding} m: need 0 < resolution <= padding")
        lo = mesh.bounds[0] - padding
        counts = np.ceil((mesh.bounds[1] + padding - lo) / resolution).astype(int) + 1
        axes = [lo[a] + resolution * np.arange(counts[a]) for a in range(3)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        distance, gradient = exact_signed_distance(mesh, nodes)
        table = np.concatenate([distance[:, None], gradient], axis=1).reshape(*counts, 4)
        return cls(lo, resolution, table)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.table.shape[:3])

    def __call__(self, points_O: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance ``(N,)`` (m) and outward unit gradient ``(N, 3)`` at ``points_O`` ``(N, 3)``."""
        return query_grid(self.table, self.origin, self.resolution, points_O)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays for the cache (see :func:`from_arrays`)."""
        return {"sdf_origin": self.origin, "sdf_resolution": np.array(self.resolution), "sdf_table": self.table}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> "GridSDF":
        return cls(arrays["sdf_origin"], float(arrays["sdf_resolution"]), arrays["sdf_table"])


class ExactSDF:
    """Exact signed distance by ``trimesh.proximity.signed_distance``, sign flipped to ours.

    Slow (~0.4 s per 10 k points); a reference for tests and one-off checks.
    """

    def __init__(self, mesh: trimesh.Trimesh):
        self.mesh = mesh

    def __call__(self, points_O: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        points = np.asarray(points_O, dtype=np.float64).reshape(-1, 3)
        distance = -np.asarray(trimesh.proximity.signed_distance(self.mesh, points), dtype=np.float64)
        closest, _, triangle = trimesh.proximity.closest_point(self.mesh, points)
        offset = points - closest
        with np.errstate(invalid="ignore", divide="ignore"):
            gradient = offset / distance[:, None]
        on_surface = np.abs(distance) < 1e-9
        gradient[on_surface] = self.mesh.face_normals[triangle[on_surface]]
        norm = np.linalg.norm(gradient, axis=1, keepdims=True)
        gradient /= np.where(norm > 0, norm, 1.0)
        return distance, gradient
