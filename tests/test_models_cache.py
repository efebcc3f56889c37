"""The on-disk model cache: identical round trips; corrupt or mismatched files are rebuilt."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import multiscope.models as models
from multiscope.models import ModelWarning, load_model
from multiscope.models import cache


def _fresh(name, cache_dir, **kw):
    models._memo.clear()  # the in-process memo would hide the disk
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = load_model(name, cache_dir=cache_dir, **kw)
    return model, [w for w in caught if issubclass(w.category, ModelWarning)]


def _same(a, b):
    assert np.array_equal(a.surface_points, b.surface_points)
    assert np.array_equal(a.surface_normals, b.surface_normals)
    assert len(a.faces) == len(b.faces) and all(np.array_equal(x, y) for x, y in zip(a.faces, b.faces))
    assert np.array_equal(a.sdf.table, b.sdf.table) and np.array_equal(a.sdf.origin, b.sdf.origin)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.faces, b.mesh.faces)
    assert a.grasp_width == b.grasp_width
    assert (a.tip is None) == (b.tip is None) and (a.tip is None or np.array_equal(a.tip, b.tip))


def test_round_trip_is_identical(tmp_path):
    built, w1 = _fresh("probe", tmp_path)
    assert built.info["cache"]["hit"] is False and not w1
    loaded, w2 = _fresh("probe", tmp_path)
    assert loaded.info["cache"]["hit"] is True and not w2
    _same(built, loaded)
    uncached = load_model("probe", use_cache=False)
    _same(built, uncached)
    q = np.random.default_rng(0).uniform(-0.05, 0.1, (1000, 3))
    assert np.array_equal(built.sdf(q)[0], loaded.sdf(q)[0])
    # arrays handed out are read-only, so a shared model cannot be changed by accident
    with pytest.raises(ValueError):
        loaded.surface_points[0, 0] = 1.0


def test_build_parameters_select_different_files(tmp_path):
    a, _ = _fresh("pawl", tmp_path)
    b, _ = _fresh("pawl", tmp_path, spacing=2e-3)
    assert a.info["cache"]["path"] != b.info["cache"]["path"]
    assert len(b.surface_points) < len(a.surface_points)
    assert b.info["cache"]["hit"] is False


@pytest.mark.parametrize("damage", ["truncate", "flip_bytes", "garbage", "empty"])
def test_corrupted_file_is_rebuilt_not_trusted(tmp_path, damage):
    built, _ = _fresh("pawl", tmp_path)
    path = tmp_path / built.info["cache"]["path"].split("/")[-1]
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip_bytes":
        mid = len(data) // 2
        data[mid : mid + 64] = bytes(255 - b for b in data[mid : mid + 64])
    elif damage == "garbage":
        data = bytearray(b"not a zip file at all" * 10)
    else:
        data = bytearray()
    path.write_bytes(bytes(data))
    rebuilt, caught = _fresh("pawl", tmp_path)
    assert len(caught) == 1 and "rebuilding" in str(caught[0].message)
    assert rebuilt.info["cache"]["hit"] is False
    _same(built, rebuilt)
    again, caught = _fresh("pawl", tmp_path)  # the rewritten file is good again
    assert again.info["cache"]["hit"] is True and not caught


def test_valid_npz_with_tampered_array_fails_its_checksum(tmp_path):
    built, _ = _fresh("pawl", tmp_path)
    path = built.info["cache"]["path"]
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["surface_points"] = arrays["surface_points"] + 1e-3
    np.savez(path, **arrays)
    with pytest.raises(cache.CacheInvalid, match="checksum"):
        cache.load(path, _key_of(path))
    rebuilt, caught = _fresh("pawl", tmp_path)
    assert caught and rebuilt.info["cache"]["hit"] is False
    _same(built, rebuilt)


def _key_of(path):
    import json

    with np.load(path, allow_pickle=False) as npz:
        return json.loads(npz["header"].tobytes().decode())["key"]


def test_header_mismatches_are_rejected(tmp_path):
    path = tmp_path / "x.npz"
    arrays = {"a": np.arange(5.0), "b": np.zeros((2, 3), np.int64), "s": np.array(0.5)}
    cache.save(path, "key-1", arrays, {"hello": 1})
    loaded, meta = cache.load(path, "key-1")
    assert meta == {"hello": 1} and loaded["s"].shape == ()
    assert all(np.array_equal(loaded[k], v) and loaded[k].dtype == v.dtype for k, v in arrays.items())
    with pytest.raises(cache.CacheInvalid, match="key mismatch"):
        cache.load(path, "key-2")
    with pytest.raises(FileNotFoundError):
        cache.load(tmp_path / "missing.npz", "key-1")
    # an older format version is not read
    old = cache.FORMAT_VERSION
    try:
        cache.FORMAT_VERSION = old + 1
        with pytest.raises(cache.CacheInvalid, match="format version"):
            cache.load(path, "key-1")
    finally:
        cache.FORMAT_VERSION = old
    with pytest.raises(TypeError):
        cache.save(path, "k", {"o": np.array([None, 1], dtype=object)})


def test_default_directory_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("MULTISCOPE_CACHE", str(tmp_path / "here"))
    assert cache.default_cache_dir() == tmp_path / "here"
    monkeypatch.delenv("MULTISCOPE_CACHE")
    assert cache.default_cache_dir().parts[-2:] == (".cache", "multiscope")


def test_changed_builtin_defaults_select_a_new_file(tmp_path, monkeypatch):
    from multiscope.models.tools import BUILTIN_SPECS

    a, _ = _fresh("pawl", tmp_path)
    spec = BUILTIN_SPECS["pawl"]
    monkeypatch.setitem(spec.segmentation, "eps", 0.05)  # a new default must not be served a stale file
    b, _ = _fresh("pawl", tmp_path)
    assert b.info["cache"]["hit"] is False and b.info["cache"]["path"] != a.info["cache"]["path"]
    assert len(b.faces) < len(a.faces)
