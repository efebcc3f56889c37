"""The built-in tools: closed, palm-safe, graspable over the whole prior, real dimensions; the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from multiscope.cli import main
from multiscope.models import BUILTIN_TOOLS, list_tools, load_model
from multiscope.models.tools import BUILTIN_SPECS, MAX_TILT, PALM_CLEARANCE_Z, WRENCH
from multiscope.robot import hand
from multiscope.robot.hand import PANDA_MAX_OPENING, GraspRule
from multiscope.prior import PROBE_PRIOR, TOOL_PRIOR


@pytest.fixture(autouse=True)
def _cache_dir(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("MULTISCOPE_CACHE", str(tmp_path_factory.getbasetemp() / "model-cache"))


def _prior_grid(name, n=7):
    box = PROBE_PRIOR if BUILTIN_SPECS[name].role == "probe" else TOOL_PRIOR
    axes = [np.linspace(-h, h, n) for h in box.half_widths]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


@pytest.mark.parametrize("name", BUILTIN_TOOLS)
def test_closed_and_clear_of_the_palm(name):
    model = load_model(name)
    mesh = model.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    v = mesh.vertices
    assert v[:, 2].min() >= PALM_CLEARANCE_Z - 1e-9  # manifold3d rounds to float32
    # tilted by up to the prior's 15 deg the object still stays above z = -25 mm ...
    for theta in np.linspace(-MAX_TILT, MAX_TILT, 61):
        assert (np.cos(theta) * v[:, 2] - np.sin(theta) * v[:, 0]).min() >= PALM_CLEARANCE_Z - 1e-9
    # ... so over the whole prior no finger or palm point is ever inside it
    verdict = GraspRule(model.sdf, model.grasp_width).verdict(_prior_grid(name, 5))
    assert verdict.finger_depth.max() < 1e-9 and verdict.valid.all()


@pytest.mark.parametrize("name", BUILTIN_TOOLS)
def test_grasp_width_and_pad_coverage_over_the_prior(name):
    model = load_model(name)
    assert 0 < model.grasp_width < PANDA_MAX_OPENING
    # the part between the pads is exactly grasp_width thick
    pads = np.abs(model.surface_points[:, 0]) < 0.009
    pads &= np.abs(model.surface_points[:, 2]) < 0.01
    assert np.isclose(np.ptp(model.surface_points[pads, 1]), model.grasp_width, atol=1e-9)
    coverage = GraspRule(model.sdf, model.grasp_width).verdict(_prior_grid(name)).pad_coverage
    assert coverage[len(coverage) // 2] == 1.0  # the nominal grasp (the grid's centre)
    assert coverage.min() >= 0.3, f"worst pad coverage {coverage.min():.2f}"  # the estimator needs 0.25
    assert coverage.mean() >= 0.85


def test_wrench_jaw_opening_is_half_an_inch():
    model = load_model("wrench")
    z = (WRENCH["handle_top"] + WRENCH["head_length"] - 0.5 * WRENCH["jaw_depth"]) * 1e-3
    xs = np.linspace(-0.02, 0.02, 40001)
    d, _ = model.sdf(np.stack([xs, np.zeros_like(xs), np.full_like(xs, z)], axis=1))
    inside = d < 0
    edges = xs[np.flatnonzero(np.diff(inside.astype(int)))]
    assert len(edges) == 4  # outer side, jaw face, jaw face, outer side
    assert abs((edges[2] - edges[1]) - 0.0127) < 2e-4
    assert abs((edges[3] - edges[0]) - WRENCH["head_width"] * 1e-3) < 2e-4


def test_probe_tip():
    model = load_model("probe")
    assert model.tip is not None and model.tip.shape == (3,)
    assert np.isclose(model.tip[2], model.mesh.bounds[1, 2])
    assert abs(model.sdf(model.tip[None])[0][0]) < 1e-3
    assert all(load_model(n).tip is None for n in BUILTIN_TOOLS if n != "probe")


def test_finger_and_pad_points():
    width = 0.008
    pts = hand.contact_points_E(width)
    pads = hand.pad_points_E()
    assert np.all(np.abs(pads[:, 1]) == 0) and np.abs(pads[:, 0]).max() == pytest.approx(0.009)
    fingers_only = pts[pts[:, 2] > hand.PALM_Z + 1e-9]
    assert np.abs(fingers_only[:, 1]).min() == pytest.approx(width / 2 + 0.001)
    assert pts[:, 2].min() == pytest.approx(hand.PALM_Z) and pts[:, 2].max() == pytest.approx(hand.FINGER_TIP_Z)
    # a box wider than the opening is caught by the fingers; a slab of exactly the opening is not
    from multiscope.models.sdf import GridSDF
    import trimesh

    thick = GridSDF.from_mesh(trimesh.creation.box((0.04, 0.02, 0.04)), 1e-3, 1e-2)
    slab = GridSDF.from_mesh(trimesh.creation.box((0.04, width, 0.04)), 1e-3, 1e-2)
    assert GraspRule(thick, width).verdict(np.zeros(3)).finger_depth[0] > 0.004
    assert GraspRule(slab, width).verdict(np.zeros(3)).finger_depth[0] == 0.0
    coverage = GraspRule(slab, width).verdict(np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0]])).pad_coverage
    assert coverage.tolist() == [1.0, 0.0]
    assert GraspRule(thick, width).problem(np.zeros(3)).startswith("a finger or the palm would be")


def test_cli_tools_lists_all_builtins(capsys, tmp_path):
    assert main(["tools", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == list(BUILTIN_TOOLS)
    assert {r["name"]: r["faces"] for r in rows} == {"wrench": 23, "hex_key": 19, "pawl": 16, "gear": 49, "probe": 25}
    assert [r["name"] for r in list_tools()] == list(BUILTIN_TOOLS)
    assert main(["tools"]) == 0
    text = capsys.readouterr().out
    assert "wrench" in text and "12.7 mm" in text
    picture = tmp_path / "tools.png"
    assert main(["tools", "--picture", str(picture)]) == 0
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and picture.stat().st_size > 20_000


def test_cli_segment(capsys, tmp_path):
    assert main(["segment", "wrench", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["faces"] == 23 and sum(report["face_sizes"]) + report["noise_samples"] == report["samples"]
    assert main(["segment", "wrench", "--clusters", "6", "--eps", "0.004", "--min-samples", "4", "--json"]) == 0
    merged = json.loads(capsys.readouterr().out)
    assert merged["params"]["n_clusters"] == 6 and merged["faces"] < 23
    picture = tmp_path / "seg.png"
    assert main(["segment", "gear", "--picture", str(picture)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("gear: 49 faces") and picture.stat().st_size > 20_000
    assert main(["segment", "wrench", "--eps", "4"]) == 2  # metres, not millimetres
    assert "metres" in capsys.readouterr().err
