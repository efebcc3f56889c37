"""User meshes: units, grasp point, repairs, and one clear error (exit code 2) per bad file."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from multiscope.cli import main
from multiscope.errors import ConfigError, MeshError
from multiscope.models import ModelWarning, load_model
from multiscope.models.mesh_io import load_mesh_file


@pytest.fixture(autouse=True)
def _cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("MULTISCOPE_CACHE", str(tmp_path / "cache"))


def _plate(size=(0.05, 0.008, 0.1)) -> trimesh.Trimesh:
    """A flat plate centred on the origin: a valid, graspable user tool (m)."""
    return trimesh.creation.box(size)


def _write(mesh: trimesh.Trimesh, path, scale=1.0):
    m = mesh.copy()
    m.apply_scale(scale)
    m.export(path)
    return path


def _fails(path_or_spec, capsys, match, **kwargs):
    with pytest.raises(MeshError, match=match) as info:
        load_model(path_or_spec, use_cache=False, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    argv = ["segment", str(path_or_spec)]
    for k, v in kwargs.items():
        argv += [f"--{k}", str(v)]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error:" in err
    return message


def test_good_mesh_in_millimetres_with_units(tmp_path):
    path = _write(_plate(), tmp_path / "plate_mm.stl", scale=1000.0)
    model = load_model(path, units="mm")
    assert np.allclose(model.mesh.extents, [0.05, 0.008, 0.1], atol=1e-9)
    assert np.isclose(model.grasp_width, 0.008, atol=1e-4)
    assert len(model.faces) == 6
    assert model.name == "plate_mm"
    # --scale does the same
    model2 = load_model(path, scale=0.001)
    assert np.allclose(model2.mesh.bounds, model.mesh.bounds)


@pytest.mark.parametrize("fmt", ["stl", "obj", "ply"])
def test_formats_load(tmp_path, fmt):
    path = _write(_plate(), tmp_path / f"plate.{fmt}")
    mesh, info = load_mesh_file(path)
    assert mesh.is_watertight and np.isclose(mesh.volume, 0.05 * 0.008 * 0.1)
    assert info["repaired"] is None


def test_grasp_point_moves_the_origin(tmp_path):
    shifted = _plate()
    shifted.apply_translation((0.0, 0.0, 0.03))
    path = _write(shifted, tmp_path / "shifted.obj")
    model = load_model(path, grasp_point=(0.0, 0.0, 0.03))
    assert np.allclose(model.mesh.bounds, [[-0.025, -0.004, -0.05], [0.025, 0.004, 0.05]])


def test_missing_file(tmp_path, capsys):
    msg = _fails(tmp_path / "nope.stl", capsys, "no such file")
    assert "nope.stl" in msg


def test_unknown_builtin_lists_the_builtins(capsys):
    msg = _fails("spanner", capsys, "unknown tool")
    assert "wrench" in msg and "probe" in msg


def test_empty_file(tmp_path, capsys):
    path = tmp_path / "empty.stl"
    path.write_bytes(b"")
    _fails(path, capsys, "empty file")


def test_mesh_without_triangles(tmp_path, capsys):
    path = tmp_path / "nothing.stl"
    path.write_text("solid nothing\nendsolid nothing\n")
    _fails(path, capsys, "no triangles")


def test_truncated_binary_stl(tmp_path, capsys):
    full = _write(_plate(), tmp_path / "full.stl")
    data = full.read_bytes()
    path = tmp_path / "truncated.stl"
    path.write_bytes(data[: len(data) // 2])
    msg = _fails(path, capsys, "truncated")
    assert "12 triangles" in msg


def test_truncated_obj(tmp_path, capsys):
    full = _write(_plate(), tmp_path / "full.obj")
    text = full.read_text()
    path = tmp_path / "cut.obj"
    path.write_text(text[: int(len(text) * 0.7)])  # loses faces: an open mesh
    _fails(path, capsys, "not watertight|unreadable|no triangles")


def test_unsupported_format(tmp_path, capsys):
    path = tmp_path / "tool.step"
    path.write_text("ISO-10303-21;")
    _fails(path, capsys, "unsupported mesh format")


def test_not_watertight_and_not_repairable(tmp_path, capsys):
    tube = trimesh.creation.annulus(r_min=0.01, r_max=0.015, height=0.05)
    keep = np.abs(tube.face_normals[:, 2]) < 0.9  # drop both end rings: two big open loops
    open_tube = trimesh.Trimesh(tube.vertices, tube.faces[keep])
    path = _write(open_tube, tmp_path / "open.stl")
    msg = _fails(path, capsys, "not watertight")
    assert "open edges" in msg


def test_small_hole_is_repaired_with_a_warning(tmp_path):
    plate = _plate()
    holed = trimesh.Trimesh(plate.vertices, plate.faces[1:])  # one triangle missing
    path = _write(holed, tmp_path / "holed.ply")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = load_model(path, use_cache=False)
    assert model.mesh.is_watertight
    assert "filled holes" in model.info["repaired"]
    assert any(issubclass(w.category, ModelWarning) and "repaired" in str(w.message) for w in caught)


def test_millimetres_read_as_metres(tmp_path, capsys):
    path = _write(_plate(), tmp_path / "wrench_in_mm.stl", scale=1000.0)  # 100 mm read as 100 m
    msg = _fails(path, capsys, "looks like millimetres")
    assert "--units mm" in msg and "--scale 0.001" in msg


def test_too_small(tmp_path, capsys):
    path = _write(_plate(), tmp_path / "tiny.stl", scale=0.01)  # 1 mm long
    _fails(path, capsys, "too small")


def test_degenerate_zero_volume(tmp_path, capsys):
    flat = trimesh.Trimesh(
        vertices=[[0, 0, 0], [0.05, 0, 0], [0, 0, 0.05], [0.02, 0, 0.02]],
        faces=[[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]],
        process=False,
    )
    path = tmp_path / "flat.stl"
    flat.export(path)
    _fails(path, capsys, "degenerate")


def test_too_wide_for_the_gripper(tmp_path, capsys):
    path = _write(_plate((0.05, 0.09, 0.1)), tmp_path / "thick.stl")
    _fails(path, capsys, "wider than the Panda")


def test_no_material_at_the_grasp_point(tmp_path, capsys):
    away = _plate()
    away.apply_translation((0.0, 0.0, 0.3))
    path = _write(away, tmp_path / "away.stl")
    _fails(path, capsys, "pads' footprint")


def test_bad_units_and_scale():
    with pytest.raises(ConfigError):
        load_model("wrench", scale=2.0)
    from multiscope.models.mesh_io import unit_scale

    assert unit_scale(None, "in") == 0.0254
    assert unit_scale(0.5, "cm") == 0.005
    with pytest.raises(ConfigError):
        unit_scale(-1.0, None)
    with pytest.raises(ConfigError):
        unit_scale(None, "ft")


def test_flipped_triangle_is_repaired(tmp_path):
    plate = _plate()
    faces = plate.faces.copy()
    faces[0] = faces[0][::-1]
    path = tmp_path / "flipped.ply"
    trimesh.Trimesh(plate.vertices, faces, process=False).export(path)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        mesh, info = load_mesh_file(path)
    assert mesh.is_winding_consistent and mesh.volume > 0
    assert "fixed winding" in info["repaired"]


def test_inside_out_mesh_is_inverted(tmp_path):
    plate = _plate()
    path = tmp_path / "inverted.stl"
    trimesh.Trimesh(plate.vertices, plate.faces[:, ::-1], process=False).export(path)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        mesh, info = load_mesh_file(path)
    assert mesh.volume > 0 and "inverted inside-out normals" in info["repaired"]
