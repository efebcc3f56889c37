"""Object models: meshes, surface samples, SDF, segmentation faces, finger geometry.

``load_model("wrench")`` (or a mesh path) builds an
:class:`~multiscope.models.object_model.ObjectModel` once and caches it on disk
(:mod:`multiscope.models.cache`); later calls load it in milliseconds. Modules:

- :mod:`~multiscope.models.object_model` the ObjectModel container and SDF protocol
- :mod:`~multiscope.models.tools`        the built-ins (wrench, hex key, pawl, gear, probe)
- :mod:`~multiscope.models.mesh_io`      user meshes (STL/OBJ/PLY) with checks and units
- :mod:`~multiscope.models.sampling`     Poisson-disk surface samples with normals
- :mod:`~multiscope.models.sdf`          GridSDF (fast) and ExactSDF (reference)
- :mod:`~multiscope.models.segmentation` Alg. 1 and CLP seeding
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh

from multiscope.errors import ConfigError, MeshError
from multiscope.models import cache as _cache
from multiscope.models.mesh_io import FORMATS, ModelWarning, load_mesh_file
from multiscope.models.object_model import ObjectModel, SignedDistance
from multiscope.models.sampling import DEFAULT_SPACING, sample_surface
from multiscope.models.sdf import DEFAULT_PADDING, DEFAULT_RESOLUTION, ExactSDF, GridSDF
from multiscope.models.segmentation import auto_parameters, sample_face_seeds, sample_random_seeds, segment
from multiscope.models.tools import BUILTIN_SPECS
from multiscope.robot.hand import PANDA_MAX_OPENING

__all__ = [
    "BUILTIN_TOOLS",
    "ExactSDF",
    "GridSDF",
    "ModelWarning",
    "ObjectModel",
    "SignedDistance",
    "list_tools",
    "load_model",
    "sample_face_seeds",
    "sample_random_seeds",
    "segment",
]

BUILTIN_TOOLS: tuple[str, ...] = tuple(BUILTIN_SPECS)

# Bump when anything about how a model is built changes (sampling, grid, tools).
MODEL_VERSION = 2

_memo: dict[str, ObjectModel] = {}


def list_tools() -> list[dict]:
    """The built-ins: name, role, description, grasp width (m), and key dimensions (m)."""
    return [
        {"name": s.name, "role": s.role, "description": s.description, "grasp_width": s.grasp_width, **s.dimensions}
        for s in BUILTIN_SPECS.values()
    ]


def _mesh_digest(mesh: trimesh.Trimesh) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def _grasp_width(points: np.ndarray, source: str) -> float:
    """Opening (m) that holds the object at O: twice its largest |y| within the pads' footprint."""
    from multiscope.robot.hand import PAD_HEIGHT, PAD_WIDTH

    near = (np.abs(points[:, 0]) <= 0.5 * PAD_WIDTH) & (np.abs(points[:, 2]) <= 0.5 * PAD_HEIGHT)
    if not near.any():
        raise MeshError(
            f"{source}: no surface within the finger pads' footprint around the origin; the origin must be the grasp point"
            " (pass --grasp-point X Y Z)"
        )
    width = 2.0 * float(np.max(np.abs(points[near, 1])))
    if width >= PANDA_MAX_OPENING:
        raise MeshError(
            f"{source}: {width * 1e3:.1f} mm thick along y at the grasp, wider than the Panda's {PANDA_MAX_OPENING * 1e3:.0f} mm"
            " opening; y must be the finger closing direction"
        )
    return width


def _freeze(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def _pack_faces(faces: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.cumsum([0] + [len(f) for f in faces]).astype(np.int64)
    flat = np.concatenate(faces).astype(np.int64) if faces else np.zeros(0, np.int64)
    return flat, offsets


def _unpack_faces(flat: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(_freeze(flat[offsets[i] : offsets[i + 1]]) for i in range(len(offsets) - 1))


def _resolve(spec: str | Path, scale, units, grasp_point) -> tuple[str, trimesh.Trimesh, str, dict, dict | None, str | None, float | None]:
    """-> name, mesh, digest, info, default segmentation, role, fixed grasp width."""
    key = str(spec)
    if key in BUILTIN_SPECS:
        if scale is not None or units is not None or grasp_point is not None:
            raise ConfigError(f"built-in {key!r} is already in metres in its grasp frame; --scale, --units and --grasp-point are for mesh files")
        tool = BUILTIN_SPECS[key]
        mesh = tool.build()
        info = {"source": "built-in", "description": tool.description, **tool.dimensions}
        return key, mesh, "builtin:" + _mesh_digest(mesh), info, dict(tool.segmentation), tool.role, tool.grasp_width
    path = Path(spec)
    if not path.suffix and not path.exists():
        raise MeshError(f"unknown tool {key!r}: built-ins are {', '.join(BUILTIN_SPECS)}; or give a mesh file ({', '.join(FORMATS)})")
    mesh, info = load_mesh_file(path, scale=scale, units=units, grasp_point=grasp_point)
    file_digest = hashlib.sha256(path.read_bytes()).hexdigest()
    digest = f"file:{file_digest}:{info['scale']!r}:{info['grasp_point']!r}"
    return path.stem, mesh, digest, info, None, None, None


def load_model(
    spec: str | Path,
    *,
    scale: float | None = None,
    units: str | None = None,
    grasp_point=None,
    spacing: float = DEFAULT_SPACING,
    sdf_resolution: float = DEFAULT_RESOLUTION,
    sdf_padding: float = DEFAULT_PADDING,
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
    seed: int = 0,
    segmentation: dict | None = None,
) -> ObjectModel:
    """Build (or load from the cache) the object model of a built-in or a mesh file.

    Args:
        spec: a built-in name (:data:`BUILTIN_TOOLS`) or a path to an STL/OBJ/PLY file
            whose frame is the object frame O (origin at the grasp point, y the
            finger closing direction, the object along +z).
        scale, units: for mesh files: metres per unit (see :func:`mesh_io.unit_scale`).
        grasp_point: for mesh files: ``(3,)`` grasp point (m, after scaling) to move the origin to.
        spacing: surface-sample spacing (m).
        sdf_resolution: SDF grid spacing (m); ``sdf_padding`` (m) the margin around the mesh.
        cache_dir: cache directory (default ``$MULTISCOPE_CACHE`` or ``~/.cache/multiscope``).
        use_cache: False builds from scratch and writes nothing.
        seed: seeds the surface sampling and K-Means.
        segmentation: Alg. 1 parameters overriding the defaults, any of
            ``n_clusters``, ``eps`` (m), ``min_samples``. Defaults: the built-in's
            own, or :func:`segmentation.auto_parameters` for a mesh file.

    Returns:
        The :class:`ObjectModel`; its arrays are read-only. ``info`` holds the
        dimensions, the build parameters, the cache file and the build time.

    Raises:
        MeshError: unknown name, or a mesh file that cannot be used (one line).
        ConfigError: bad parameters.
    """
    if not (spacing > 0 and sdf_resolution > 0):
        raise ConfigError(f"spacing {spacing} m and sdf_resolution {sdf_resolution} m must be positive")
    name, mesh, digest, info, seg_defaults, role, fixed_width = _resolve(spec, scale, units, grasp_point)
    seg_override = dict(segmentation or {})
    unknown = set(seg_override) - {"n_clusters", "eps", "min_samples"}
    if unknown:
        raise ConfigError(f"segmentation parameters {sorted(unknown)}: expected n_clusters, eps, min_samples")
    params = {
        "model_version": MODEL_VERSION,
        "spacing": float(spacing),
        "sdf_resolution": float(sdf_resolution),
        "sdf_padding": float(sdf_padding),
        "seed": int(seed),
        "segmentation": seg_override,
        # a built-in's own defaults and facts, so that changing them invalidates its cache files
        "defaults": {"segmentation": seg_defaults, "role": role, "grasp_width": fixed_width,
                     "tip": list(BUILTIN_SPECS[name].tip or ()) if name in BUILTIN_SPECS else None},
    }
    key = _cache.build_key(digest, params)
    if use_cache and key in _memo:
        return _with_source(_memo[key], spec)
    directory = Path(cache_dir) if cache_dir is not None else _cache.default_cache_dir()
    path = _cache.cache_path(directory, name, key)

    model = None
    if use_cache:
        try:
            arrays, meta = _cache.load(path, key)
            model = _from_arrays(name, arrays, meta)
            model.info["cache"] = {"path": str(path), "hit": True}
        except FileNotFoundError:
            pass
        except (_cache.CacheInvalid, KeyError, ValueError) as exc:
            warnings.warn(f"model cache {path}: {exc}; rebuilding it", ModelWarning, stacklevel=2)
    if model is None:
        model, arrays, meta = _build(name, mesh, info, params, seg_defaults, seg_override, role, fixed_width)
        if use_cache:
            try:
                _cache.save(path, key, arrays, meta)
                model.info["cache"] = {"path": str(path), "hit": False}
            except OSError as exc:
                warnings.warn(f"model cache {path}: cannot write ({exc}); continuing without it", ModelWarning, stacklevel=2)
    if use_cache:
        _memo[key] = model
    return _with_source(model, spec)


def _with_source(model: ObjectModel, spec: str | Path) -> ObjectModel:
    """``model`` named and sourced as the file it was loaded from now: ``name`` its stem,
    ``info["source"]`` the path as given and ``info["path"]`` that path made absolute.

    A cached model (in memory or on disk) is keyed by the mesh's bytes, so it may
    have been built from the same file at another path or from another folder;
    what it records as its source must be where it was found this time.
    """
    if model.info.get("source") == "built-in":
        return model
    source, path, name = str(spec), os.path.abspath(spec), Path(spec).stem
    if model.info.get("source") == source and model.info.get("path") == path and model.name == name:
        return model
    return dataclasses.replace(model, name=name, info={**model.info, "source": source, "path": path})


def _build(name, mesh, info, params, seg_defaults, seg_override, role, fixed_width):
    t0 = time.perf_counter()
    points, normals, _ = sample_surface(mesh, params["spacing"], seed=params["seed"])
    grasp_width = fixed_width if fixed_width is not None else _grasp_width(points, info.get("source", name))
    t1 = time.perf_counter()
    grid = GridSDF.from_mesh(mesh, params["sdf_resolution"], params["sdf_padding"])
    t2 = time.perf_counter()
    seg = dict(seg_defaults) if seg_defaults else auto_parameters(points, normals, seed=params["seed"])
    seg.update(seg_override)
    faces = segment(points, normals, seg["n_clusters"], seg["eps"], seg["min_samples"], seed=params["seed"])
    t3 = time.perf_counter()
    tip = np.asarray(BUILTIN_SPECS[name].tip, dtype=float) if name in BUILTIN_SPECS and BUILTIN_SPECS[name].tip else None
    meta = {
        "name": name,
        "role": role,
        "grasp_width": grasp_width,
        "info": {
            **info,
            "bounds": mesh.bounds.tolist(),
            "extents": [float(v) for v in mesh.extents],
            "volume": float(mesh.volume),
            "area": float(mesh.area),
            "n_samples": int(len(points)),
            "n_faces": int(len(faces)),
            "segmentation": {k: (float(v) if k == "eps" else int(v)) for k, v in seg.items()},
            "build_params": params,
            "sdf_shape": list(grid.shape),
            "build_seconds": {"sampling": t1 - t0, "sdf": t2 - t1, "segmentation": t3 - t2},
        },
    }
    flat, offsets = _pack_faces(faces)
    arrays = {
        "mesh_vertices": np.asarray(mesh.vertices, dtype=np.float64),
        "mesh_faces": np.asarray(mesh.faces, dtype=np.int64),
        "surface_points": points,
        "surface_normals": normals,
        "faces_flat": flat,
        "faces_offsets": offsets,
        "tip": tip if tip is not None else np.zeros(0),
        **grid.to_arrays(),
    }
    return _from_arrays(name, arrays, meta), arrays, meta


def _from_arrays(name: str, arrays: dict, meta: dict) -> ObjectModel:
    mesh = trimesh.Trimesh(arrays["mesh_vertices"], arrays["mesh_faces"], process=False)
    tip = arrays["tip"]
    info = dict(meta["info"])
    info["role"] = meta.get("role")
    return ObjectModel(
        name=name,
        mesh=mesh,
        surface_points=_freeze(arrays["surface_points"].astype(np.float64)),
        surface_normals=_freeze(arrays["surface_normals"].astype(np.float64)),
        faces=_unpack_faces(arrays["faces_flat"], arrays["faces_offsets"]),
        sdf=GridSDF.from_arrays(arrays),
        grasp_width=float(meta["grasp_width"]),
        tip=_freeze(np.array(tip, dtype=np.float64)) if tip.size == 3 else None,
        info=info,
    )
