"""Tool segmentation (paper Alg. 1) and CLP seeding.

Alg. 1: the unique surface normals are clustered by K-Means; every sample joins
the group of its nearest centroid; DBSCAN on positions splits each group into
spatially separate faces (two parallel faces far apart, like the wrench's
outer sides, share a normal but are different faces). DBSCAN noise is dropped.

Because the samples carry their triangle's normal, a flat face has exactly one
normal, and a tool made of flat faces has as many unique normals as it has face
orientations. The built-ins' ``n_clusters`` is that number (see
:data:`multiscope.models.tools.BUILTIN_SPECS`), so every flat face is its own face.

For a user's mesh, :func:`auto_parameters` chooses: ``n_clusters`` = the number
of face-normal directions more than ~20 deg apart (complete-linkage clustering
of the unique normals, at most 64; at 10 deg a finely faceted cylinder splits
into strips too narrow for DBSCAN to hold together), ``eps`` = 2.5x the samples' median
nearest-neighbour distance (DBSCAN then joins a face's samples but not two
faces a few millimetres apart), ``min_samples`` = 4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from multiscope.errors import ConfigError

AUTO_ANGLE_DEG = 20.0
AUTO_MAX_CLUSTERS = 64


@dataclass(frozen=True, eq=False)
class Segmentation:
    """All of Alg. 1's intermediate results, for pictures and diagnostics.

    Attributes:
        faces: index arrays into the samples, one per face (noise dropped).
        unique_normals: ``(U, 3)`` the distinct sample normals.
        normal_labels: ``(U,)`` K-Means cluster of each unique normal.
        centroids: ``(K, 3)`` K-Means centroids (not renormalised).
        sample_groups: ``(M,)`` normal group of each sample (nearest centroid).
        face_labels: ``(M,)`` face of each sample, -1 for DBSCAN noise.
        params: the parameters used.
    """

    faces: tuple[np.ndarray, ...]
    unique_normals: np.ndarray
    normal_labels: np.ndarray
    centroids: np.ndarray
    sample_groups: np.ndarray
    face_labels: np.ndarray
    params: dict


def unique_normals(normals: np.ndarray, decimals: int = 6) -> np.ndarray:
    """Distinct rows of ``normals`` ``(M, 3)`` after rounding -> ``(U, 3)`` (sorted)."""
    return np.unique(np.round(np.asarray(normals, dtype=float), decimals) + 0.0, axis=0)


def segment_details(
    points: np.ndarray, normals: np.ndarray, n_clusters: int, eps: float, min_samples: int, seed: int = 0
) -> Segmentation:
    """Alg. 1 with its intermediate results; see :func:`segment`."""
    from sklearn.cluster import DBSCAN, KMeans

    points = np.asarray(points, dtype=float)
    normals = np.asarray(normals, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape:
        raise ConfigError(f"segment: points {points.shape} and normals {normals.shape} must both be (M, 3)")
    if n_clusters < 1 or eps <= 0 or min_samples < 1:
        raise ConfigError(
            f"segment: n_clusters={n_clusters}, eps={eps}, min_samples={min_samples}: need n_clusters >= 1, eps > 0, min_samples >= 1"
        )
    uniq = unique_normals(normals)
    k = int(min(n_clusters, len(uniq)))
    # many restarts for a few distinct normals (exact clusters), fewer for curved meshes
    kmeans = KMeans(n_clusters=k, n_init=10 if len(uniq) <= 500 else 3, random_state=seed).fit(uniq)
    groups = kmeans.predict(normals)
    face_labels = np.full(len(points), -1, dtype=np.int64)
    faces: list[np.ndarray] = []
    for g in range(k):
        members = np.flatnonzero(groups == g)
        if len(members) == 0:
            continue
        labels = DBSCAN(eps=eps, min_samples=min_samples).fit_predict(points[members])
        for lab in np.unique(labels[labels >= 0]):
            idx = members[labels == lab]
            face_labels[idx] = len(faces)
            faces.append(idx.astype(np.int64))
    return Segmentation(
        faces=tuple(faces),
        unique_normals=uniq,
        normal_labels=kmeans.labels_.astype(np.int64),
        centroids=kmeans.cluster_centers_,
        sample_groups=groups.astype(np.int64),
        face_labels=face_labels,
        params=dict(n_clusters=k, eps=float(eps), min_samples=int(min_samples), seed=int(seed)),
    )


def segment(
    points: np.ndarray, normals: np.ndarray, n_clusters: int, eps: float, min_samples: int, seed: int = 0
) -> tuple[np.ndarray, ...]:
    """Segment surface samples into faces (Alg. 1).

    Args:
        points: ``(M, 3)`` surface samples (m, any frame).
        normals: ``(M, 3)`` their unit normals.
        n_clusters: K-Means clusters of the unique normals (capped at their count).
        eps: DBSCAN neighbourhood radius (m) on positions.
        min_samples: DBSCAN core-point count; smaller clusters are noise and dropped.
        seed: K-Means seed (deterministic for a given seed).

    Returns:
        One ``int64`` index array into ``points`` per face. Grouped by normal
        cluster, then by DBSCAN label.
    """
    return segment_details(points, normals, n_clusters, eps, min_samples, seed).faces


def auto_parameters(points: np.ndarray, normals: np.ndarray, seed: int = 0) -> dict:
    """Alg. 1 parameters for a mesh without defaults (heuristic in the module docstring)."""
    from sklearn.cluster import AgglomerativeClustering

    uniq = unique_normals(normals)
    if len(uniq) > 2000:
        uniq = uniq[np.random.default_rng(seed).choice(len(uniq), 2000, replace=False)]
    if len(uniq) == 1:
        n_clusters = 1
    else:
        chord = 2.0 * np.sin(np.deg2rad(AUTO_ANGLE_DEG) / 2.0)
        labels = AgglomerativeClustering(n_clusters=None, distance_threshold=chord, linkage="complete").fit_predict(uniq)
        n_clusters = int(min(labels.max() + 1, AUTO_MAX_CLUSTERS))
    nn, _ = cKDTree(points).query(points, k=2)
    eps = 2.5 * float(np.median(nn[:, 1]))
    return dict(n_clusters=n_clusters, eps=eps, min_samples=4)


def sample_face_seeds(model, n_per_face: int, rng: np.random.Generator) -> np.ndarray:
    """``N_face`` CLP seeds on every face (the paper's initialisation).

    Args:
        model: an :class:`~multiscope.models.object_model.ObjectModel` (its ``faces``).
        n_per_face: seeds per face; a face with fewer samples gives all of them
            once and then repeats (drawn with replacement).
        rng: random generator.

    Returns:
        ``(n_faces * n_per_face,)`` int64 indices into ``model.surface_points``,
        face by face. With no faces, ``n_per_face`` uniform seeds.
    """
    faces = [f for f in model.faces if len(f) > 0]
    if not faces:
        return sample_random_seeds(model, int(n_per_face), rng)
    picks = []
    for face in faces:
        if len(face) >= n_per_face:
            picks.append(rng.choice(face, n_per_face, replace=False))
        else:
            extra = rng.choice(face, n_per_face - len(face), replace=True)
            picks.append(np.concatenate([rng.permutation(face), extra]))
    return np.concatenate(picks).astype(np.int64)


def sample_random_seeds(model, fraction_or_n: float | int, rng: np.random.Generator) -> np.ndarray:
    """Uniform CLP seeds over all surface samples (the Fig. 11 ablation).

    Args:
        model: an ObjectModel (its ``surface_points``).
        fraction_or_n: a float in (0, 1] is a fraction of the samples; an int is a count
            (drawn without replacement up to the number of samples, then with).
        rng: random generator.

    Returns:
        ``(n,)`` int64 indices into ``model.surface_points``.
    """
    m = len(model.surface_points)
    if isinstance(fraction_or_n, (float, np.floating)):
        if not 0.0 < fraction_or_n <= 1.0:
            raise ConfigError(f"random seeds: fraction {fraction_or_n} must be in (0, 1]")
        n = max(1, int(round(fraction_or_n * m)))
    else:
        n = int(fraction_or_n)
        if n < 1:
            raise ConfigError(f"random seeds: count {fraction_or_n} must be >= 1")
    return rng.choice(m, n, replace=n > m).astype(np.int64)
