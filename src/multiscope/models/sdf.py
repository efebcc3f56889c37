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
  ``(nx, ny, nz, 4)`` float32 table) in one serial, GIL-free numba kernel, which
  also does the outside-the-grid bound and the normalisation; large queries are
  split over a thread per core. Four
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

import os
from concurrent.futures import ThreadPoolExecutor
from functools import cached_property

import numpy as np
import trimesh

from multiscope.errors import MeshError
from multiscope.threads import threads_from_environment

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

    @numba.njit(nogil=True, cache=True, inline="always")
    def grid_cell(origin, inv_h, hx, hy, hz, nx, ny, nz, px, py, pz):  # pragma: no cover - compiled
        """The point clamped to the grid box (q), its cell's corner node (i, j, m) and its place in it (f)."""
        qx = min(max(px, origin[0]), hx)
        qy = min(max(py, origin[1]), hy)
        qz = min(max(pz, origin[2]), hz)
        gx = (qx - origin[0]) * inv_h
        gy = (qy - origin[1]) * inv_h
        gz = (qz - origin[2]) * inv_h
        i = min(int(gx), nx - 2)
        j = min(int(gy), ny - 2)
        m = min(int(gz), nz - 2)
        return qx, qy, qz, i, j, m, gx - i, gy - j, gz - m

    @numba.njit(nogil=True, cache=True)
    def grid_box(table, origin, resolution):  # pragma: no cover - compiled
        """``1 / resolution`` and the grid box's far corner (x, y, z), as :func:`grid_sample` takes them."""
        return (1.0 / resolution, origin[0] + resolution * (table.shape[0] - 1),
                origin[1] + resolution * (table.shape[1] - 1), origin[2] + resolution * (table.shape[2] - 1))

    @numba.njit(nogil=True, cache=True)
    def grid_sample(table, origin, inv_h, hx, hy, hz, px, py, pz, want_gradient):  # pragma: no cover - compiled
        """The trilinear distance at one point (with ``want_gradient``, also the unit gradient), with the
        outside-the-grid bound: :func:`query_grid`'s arithmetic, corner by corner in the same order (so the
        distance is the same to the bit as :func:`query_grid_distance`'s)."""
        nx, ny, nz = table.shape[0], table.shape[1], table.shape[2]
        qx, qy, qz, i, j, m, fx, fy, fz = grid_cell(origin, inv_h, hx, hy, hz, nx, ny, nz, px, py, pz)
        v0 = 0.0
        v1 = 0.0
        v2 = 0.0
        v3 = 0.0
        for di in range(2):
            wx = fx if di else 1 - fx
            for dj in range(2):
                wy = fy if dj else 1 - fy
                for dm in range(2):
                    w = wx * wy * (fz if dm else 1 - fz)
                    v0 += w * table[i + di, j + dj, m + dm, 0]
                    if want_gradient:
                        v1 += w * table[i + di, j + dj, m + dm, 1]
                        v2 += w * table[i + di, j + dj, m + dm, 2]
                        v3 += w * table[i + di, j + dj, m + dm, 3]
        ox, oy, oz = px - qx, py - qy, pz - qz
        off2 = ox * ox + oy * oy + oz * oz
        if off2 > 0.0:
            b = max(v0, 0.0)
            v0 = np.sqrt(off2 + b * b)
            v1 = ox + b * v1
            v2 = oy + b * v2
            v3 = oz + b * v3
        if want_gradient:
            norm = np.sqrt(v1 * v1 + v2 * v2 + v3 * v3)
            if norm < 1e-12:
                norm = 1.0
            v1, v2, v3 = v1 / norm, v2 / norm, v3 / norm
        return v0, v1, v2, v3

    @numba.njit(nogil=True, cache=True)
    def _query_kernel(table, origin, resolution, points, distance, gradient):  # pragma: no cover - compiled
        inv_h, hx, hy, hz = grid_box(table, origin, resolution)
        for k in range(points.shape[0]):
            v0, v1, v2, v3 = grid_sample(table, origin, inv_h, hx, hy, hz, points[k, 0], points[k, 1], points[k, 2],
                                         True)
            distance[k] = v0
            gradient[k, 0] = v1
            gradient[k, 1] = v2
            gradient[k, 2] = v3

    @numba.njit(nogil=True, cache=True)
    def _distance_kernel(table, origin, resolution, points, distance):  # pragma: no cover - compiled
        # _query_kernel's distance, operation for operation (the same value to the bit), without the gradient.
        inv_h, hx, hy, hz = grid_box(table, origin, resolution)
        for k in range(points.shape[0]):
            distance[k] = grid_sample(table, origin, inv_h, hx, hy, hz, points[k, 0], points[k, 1], points[k, 2],
                                      False)[0]

    @numba.njit(nogil=True, cache=True)
    def _placed_kernel(table, cells, inside_only, origin, resolution, R, t, points, lo, hi, least,
                       inside):  # pragma: no cover - compiled
        # For poses lo:hi, the points placed at R[k] p + t[k]: their least distance and how many lie inside
        # (distance < 0). _distance_kernel's arithmetic, point for point. With inside_only, a point outside the
        # grid box, or in a cell with no corner inside (cells[i, j, m] == 0: every weight and node >= 0), has
        # distance >= 0 and is not read, and least[k] is the least distance where a point is inside, else 0.
        inv_h, hx, hy, hz = grid_box(table, origin, resolution)
        nx, ny, nz = table.shape[0], table.shape[1], table.shape[2]
        for k in range(lo, hi):
            Rk, tk = R[k], t[k]
            low = 0.0 if inside_only else np.inf
            count = 0
            for j in range(points.shape[0]):
                a, b, c = points[j, 0], points[j, 1], points[j, 2]
                px = Rk[0, 0] * a + Rk[0, 1] * b + Rk[0, 2] * c + tk[0]
                py = Rk[1, 0] * a + Rk[1, 1] * b + Rk[1, 2] * c + tk[1]
                pz = Rk[2, 0] * a + Rk[2, 1] * b + Rk[2, 2] * c + tk[2]
                if inside_only:
                    qx, qy, qz, i, jj, m, fx, fy, fz = grid_cell(origin, inv_h, hx, hy, hz, nx, ny, nz, px, py, pz)
                    if qx != px or qy != py or qz != pz or cells[i, jj, m] == 0:
                        continue
                v0 = grid_sample(table, origin, inv_h, hx, hy, hz, px, py, pz, False)[0]
                if v0 < low:
                    low = v0
                if v0 < 0.0:
                    count += 1
            least[k] = low
            inside[k] = count

    @numba.njit(nogil=True, cache=True)
    def _deeper_kernel(table, cells, origin, resolution, R, t, points, level, lo, hi, count):  # pragma: no cover - compiled
        # For placements lo:hi, each with its own points (points[k] at R[k] p + t[k]): how many lie deeper than
        # -level (distance < level, level < 0). A point outside the grid box, or in a cell with no corner inside,
        # is at distance >= 0 and is not read.
        inv_h, hx, hy, hz = grid_box(table, origin, resolution)
        nx, ny, nz = table.shape[0], table.shape[1], table.shape[2]
        for k in range(lo, hi):
            Rk, tk = R[k], t[k]
            total = 0
            for j in range(points.shape[1]):
                a, b, c = points[k, j, 0], points[k, j, 1], points[k, j, 2]
                px = Rk[0, 0] * a + Rk[0, 1] * b + Rk[0, 2] * c + tk[0]
                py = Rk[1, 0] * a + Rk[1, 1] * b + Rk[1, 2] * c + tk[1]
                pz = Rk[2, 0] * a + Rk[2, 1] * b + Rk[2, 2] * c + tk[2]
                qx, qy, qz, i, jj, m, fx, fy, fz = grid_cell(origin, inv_h, hx, hy, hz, nx, ny, nz, px, py, pz)
                if qx != px or qy != py or qz != pz or cells[i, jj, m] == 0:
                    continue
                if grid_sample(table, origin, inv_h, hx, hy, hz, px, py, pz, False)[0] < level:
                    total += 1
            count[k] = total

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
        n = len(points)
        distance = np.empty(n)
        gradient = np.empty((n, 3))
        workers = WORKERS if n >= _CHUNK_MIN else 1
        if workers == 1:
            _query_kernel(table, origin, float(resolution), points, distance, gradient)
        else:
            bounds = np.linspace(0, n, workers + 1).astype(int)
            jobs = [
                thread_pool().submit(_query_kernel, table, origin, float(resolution), points[a:b], distance[a:b], gradient[a:b])
                for a, b in zip(bounds[:-1], bounds[1:])
            ]
            for job in jobs:
                job.result()
        return distance, gradient
    return _query_reference(table, origin, float(resolution), points)


def query_grid_distance(table: np.ndarray, origin: np.ndarray, resolution: float, points: np.ndarray) -> np.ndarray:
    """``(N,)`` :func:`query_grid`'s distance alone (m), the same to the bit, without computing the gradient.

    Args as :func:`query_grid`; without numba, its SciPy path's distance.
    """
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    origin = np.asarray(origin, dtype=np.float64)
    if not HAVE_NUMBA:  # pragma: no cover
        return _query_reference(table, origin, float(resolution), points)[0]
    n = len(points)
    distance = np.empty(n)
    workers = WORKERS if n >= _CHUNK_MIN else 1
    if workers == 1:
        _distance_kernel(table, origin, float(resolution), points, distance)
    else:
        bounds = np.linspace(0, n, workers + 1).astype(int)
        jobs = [thread_pool().submit(_distance_kernel, table, origin, float(resolution), points[a:b], distance[a:b])
                for a, b in zip(bounds[:-1], bounds[1:])]
        for job in jobs:
            job.result()
    return distance


def signed_distance(sdf, points_O: np.ndarray) -> np.ndarray:
    """``(N,)`` the signed distance (m) of ``sdf`` (any :class:`~multiscope.models.object_model.SignedDistance`)
    at ``points_O`` ``(N, 3)``: its ``distance`` method where it has one (:class:`GridSDF`: no gradient
    computed), else ``sdf(points_O)[0]``."""
    distance = getattr(sdf, "distance", None)
    return distance(points_O) if distance is not None else sdf(points_O)[0]


# Large queries are split over threads, each running the serial GIL-free kernel.
# (Not numba's parallel=True: its default workqueue threading layer aborts when
# two Python threads call a parallel kernel at once, and the estimator may.)
WORKERS = threads_from_environment()
_CHUNK_MIN = 100_000
_PLACED_CHUNK_MIN = 20_000  # points, summed over placements
_pool: tuple[int, ThreadPoolExecutor] | None = None


def thread_pool() -> ThreadPoolExecutor:
    """A thread pool for this process (a forked child makes its own: threads do not survive fork)."""
    global _pool
    if _pool is None or _pool[0] != os.getpid():
        _pool = (os.getpid(), ThreadPoolExecutor(max_workers=WORKERS, thread_name_prefix="multiscope-sdf"))
    return _pool[1]



def placed_distance_summary(sdf, R: np.ndarray, t: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``n`` placements, the points ``(P, 3)`` at ``R[k] p + t[k]`` (``R (n, 3, 3)``, ``t (n, 3)``,
    into ``sdf``'s frame): their least signed distance ``(n,)`` (m) and how many lie inside ``(n,)``.

    What a grasp check asks of many poses at once: compiled for a :class:`GridSDF` (no ``(n, P, 3)``
    array is made), else from :func:`signed_distance` on the placed points.
    """
    return _placed_summary(sdf, R, t, points, inside_only=False)


def placed_inside_summary(sdf, R: np.ndarray, t: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`placed_distance_summary` for what lies inside: ``min(least signed distance, 0)`` ``(n,)`` (m) and how
    many points lie inside ``(n,)``, the same values where a point is inside.

    The grasp rule's question (how deep a finger is in the object, how much of the pads it covers): for a
    :class:`GridSDF` only the points in grid cells with a corner inside are read, which the fingers of a
    valid grasp almost never are.
    """
    return _placed_summary(sdf, R, t, points, inside_only=True)


def _placed_summary(sdf, R, t, points, inside_only: bool) -> tuple[np.ndarray, np.ndarray]:
    R = np.ascontiguousarray(R, dtype=np.float64)
    t = np.ascontiguousarray(t, dtype=np.float64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    n = len(R)
    if not (HAVE_NUMBA and isinstance(sdf, GridSDF)):
        placed = np.matmul(points, np.swapaxes(R, 1, 2)) + t[:, None]
        distance = signed_distance(sdf, placed.reshape(-1, 3)).reshape(n, -1)
        least = distance.min(axis=1)
        return (np.minimum(least, 0.0) if inside_only else least), np.count_nonzero(distance < 0, axis=1)
    least, inside = np.empty(n), np.empty(n, dtype=np.int64)
    run_split(_placed_kernel, (sdf.table, sdf.inside_cells, inside_only, sdf.origin, sdf.resolution, R, t, points), n,
              (least, inside), WORKERS if n * len(points) >= _PLACED_CHUNK_MIN else 1)
    return least, inside


def count_deeper(sdf: "GridSDF", R: np.ndarray, t: np.ndarray, points: np.ndarray, depth: float) -> np.ndarray:
    """``(n,)`` for each of ``n`` placements of its own points ``points[k]`` ``(n, Q, 3)`` at ``R[k] p + t[k]``
    into the grid SDF's frame: how many lie deeper inside than ``depth`` (m, > 0; distance < -depth).
    Compiled; only points in grid cells with a corner inside are read."""
    R = np.ascontiguousarray(R, dtype=np.float64)
    t = np.ascontiguousarray(t, dtype=np.float64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    n = len(R)
    count = np.empty(n, dtype=np.int64)
    run_split(_deeper_kernel, (sdf.table, sdf.inside_cells, sdf.origin, sdf.resolution, R, t, points, -float(depth)), n,
              (count,), WORKERS if n * points.shape[1] >= _PLACED_CHUNK_MIN else 1)
    return count


def run_split(kernel, args: tuple, n: int, out: tuple, workers: int) -> None:
    """``kernel(*args, lo, hi, *out)`` over ``0:n``, split into ``workers`` slices run on the thread pool (a
    serial GIL-free kernel that writes its slice of ``out``)."""
    if workers <= 1:
        kernel(*args, 0, n, *out)
        return
    bounds = np.linspace(0, n, workers + 1).astype(int)
    # The calling thread runs the first slice itself: one thread fewer to hand work to and wake.
    jobs = [thread_pool().submit(kernel, *args, int(lo), int(hi), *out) for lo, hi in zip(bounds[1:-1], bounds[2:])]
    try:
        kernel(*args, int(bounds[0]), int(bounds[1]), *out)
    finally:
        for job in jobs:
            job.result()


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


#: The trilinear cell's eight corners as (i, j, k) offsets, and the sign of each weight's derivative.
_CORNER_BITS = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)], dtype=np.int64)
_CORNER_SIGNS = np.where(_CORNER_BITS == 1, 1.0, -1.0)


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

    def distance(self, points_O: np.ndarray) -> np.ndarray:
        """``(N,)`` :meth:`__call__`'s signed distance (m) at ``points_O`` ``(N, 3)``, the same to the bit, faster."""
        return query_grid_distance(self.table, self.origin, self.resolution, points_O)

    def distance_and_derivative(self, points_O: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The interpolated distance ``(N,)`` and its exact spatial derivative ``(N, 3)`` (not normalised).

        :meth:`__call__`'s gradient interpolates the nodes' exact gradients, which near a
        sharp feature is not the derivative of the interpolated distance; a Gauss-Newton
        solver needs the derivative of the function it minimises. Points outside the
        grid are clamped onto it (the derivative is then that at the boundary).
        NumPy, for a few points at a time.
        """
        points = np.asarray(points_O, dtype=np.float64).reshape(-1, 3)
        shape = np.array(self.table.shape[:3])
        u = (np.clip(points, self.box_min, self.box_max) - self.origin) / self.resolution
        i0 = np.minimum(np.floor(u).astype(np.int64), shape - 2)
        f = u - i0
        # The eight cell corners at once: per-axis weights w (N, 8, 3), the nodes' distances (N, 8).
        idx = i0[:, None, :] + _CORNER_BITS[None]
        node = self.table[idx[..., 0], idx[..., 1], idx[..., 2], 0].astype(np.float64)
        w = np.where(_CORNER_BITS[None], f[:, None, :], 1.0 - f[:, None, :])
        weight = w.prod(axis=2)
        value = np.zeros(len(points))
        for corner in range(8):  # corner by corner, in order: the same value to the bit as a per-corner loop
            value += node[:, corner] * weight[:, corner]
        # d/du_a of prod_b w_b = sign_a * prod_{b != a} w_b
        others = np.stack([w[..., 1] * w[..., 2], w[..., 0] * w[..., 2], w[..., 0] * w[..., 1]], axis=2)
        deriv = np.einsum("nc,nca->na", node, _CORNER_SIGNS[None] * others)
        return value, deriv / self.resolution

    @cached_property
    def inside_cells(self) -> np.ndarray:
        """``(nx - 1, ny - 1, nz - 1)`` uint8: 1 for a grid cell with a corner node inside (distance < 0), where
        the interpolated distance may be negative; 0 where it cannot be."""
        neg = self.table[..., 0] < 0
        out = np.zeros(tuple(d - 1 for d in neg.shape), dtype=bool)
        for di in (0, 1):
            for dj in (0, 1):
                for dm in (0, 1):
                    out |= neg[di:neg.shape[0] - 1 + di, dj:neg.shape[1] - 1 + dj, dm:neg.shape[2] - 1 + dm]
        return out.astype(np.uint8)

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
