"""A validated, versioned on-disk cache of built object models (no pickle).

One ``.npz`` file per model and build, written with ``allow_pickle=False`` and
read the same way. Besides the arrays it holds ``header``: UTF-8 JSON (as a
``uint8`` array) with

* ``format``: :data:`FORMAT_VERSION`, bumped whenever the layout or the way models
  are built changes, so old files are rebuilt rather than misread;
* ``key``: SHA-256 of the mesh (its file's bytes, or a built-in's generated
  vertices and faces) and every build parameter, also the file's name;
* ``arrays``: for each array its dtype, shape and SHA-256.

A file whose header, key, array list, dtypes, shapes or checksums disagree, or
that cannot be read at all, is never used: :func:`load` raises
:class:`CacheInvalid` and the caller rebuilds it (with a warning) and overwrites
it. Writes go to a temporary file renamed into place, so a reader never sees a
half-written file, also when two processes build the same model at once.

The directory is ``$MULTISCOPE_CACHE`` if set, else ``~/.cache/multiscope``.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from multiscope import files
from multiscope.errors import OutputError

FORMAT_VERSION = 1


class CacheInvalid(Exception):
    """A cache file that exists but must not be trusted (the message says why)."""


def default_cache_dir() -> Path:
    """``$MULTISCOPE_CACHE`` or ``~/.cache/multiscope``."""
    env = os.environ.get("MULTISCOPE_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "multiscope"


def build_key(mesh_digest: str, params: dict) -> str:
    """SHA-256 hex key of a mesh digest and the build parameters (JSON-serialisable)."""
    blob = json.dumps({"format": FORMAT_VERSION, "mesh": mesh_digest, "params": params}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def cache_path(cache_dir: str | os.PathLike, name: str, key: str) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in name)[:60]
    return Path(cache_dir) / f"{safe}-{key[:20]}.npz"


def _digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def save(path: str | os.PathLike, key: str, arrays: dict[str, np.ndarray], meta: dict | None = None) -> None:
    """Write ``arrays`` (no object dtypes) and a header to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    arrays = {k: (v if v.flags.c_contiguous else v.copy(order="C")) for k, v in arrays.items()}
    for k, v in arrays.items():
        if v.dtype == object:
            raise TypeError(f"cache array {k!r} has dtype object; only plain arrays are cached")
    header = {
        "format": FORMAT_VERSION,
        "key": key,
        "arrays": {k: {"dtype": v.dtype.str, "shape": list(v.shape), "sha256": _digest(v)} for k, v in arrays.items()},
        "meta": meta or {},
    }
    header_bytes = np.frombuffer(json.dumps(header, sort_keys=True).encode(), dtype=np.uint8)
    try:
        with files.atomic_output(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, header=header_bytes, **arrays)
    except OutputError as exc:
        raise OSError(str(exc)) from None  # the caller warns and goes on without the cache


def load(path: str | os.PathLike, key: str) -> tuple[dict[str, np.ndarray], dict]:
    """Read and validate a cache file.

    Returns:
        ``(arrays, meta)``.

    Raises:
        FileNotFoundError: no file.
        CacheInvalid: the file exists but is unreadable or does not match ``key``,
            its format version, or its own recorded dtypes, shapes and checksums.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise CacheInvalid(f"unreadable ({type(exc).__name__}: {exc})") from None
    if "header" not in data:
        raise CacheInvalid("no header")
    try:
        header = json.loads(data.pop("header").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CacheInvalid(f"bad header ({exc})") from None
    if header.get("format") != FORMAT_VERSION:
        raise CacheInvalid(f"format version {header.get('format')!r}, expected {FORMAT_VERSION}")
    if header.get("key") != key:
        raise CacheInvalid("key mismatch (mesh or build parameters changed)")
    expected = header.get("arrays", {})
    if set(expected) != set(data):
        raise CacheInvalid(f"arrays {sorted(data)} differ from the header's {sorted(expected)}")
    for name, spec in expected.items():
        arr = data[name]
        if arr.dtype.str != spec["dtype"] or list(arr.shape) != spec["shape"]:
            raise CacheInvalid(f"array {name!r} is {arr.dtype.str}{list(arr.shape)}, header says {spec['dtype']}{spec['shape']}")
        if _digest(arr) != spec["sha256"]:
            raise CacheInvalid(f"array {name!r} fails its checksum")
    return data, header.get("meta", {})
