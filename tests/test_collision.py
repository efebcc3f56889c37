"""Guarded moves and clearances (multiscope.collision) against analytic box geometry and the wrench's jaw slot."""

import numpy as np
import pytest
import trimesh

from multiscope.collision import Blocked, box_part, clearance, first_contact, hand_parts, mesh_part
from multiscope.models import load_model
from multiscope.models.tools import MM, WRENCH
from multiscope.robot.hand import Box, hand_boxes_E

TOL = 2e-5  # first_contact's default tolerance (m)


def _at(t, R=None):
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


@pytest.fixture(scope="module")
def wrench():
    return load_model("wrench")


@pytest.fixture(scope="module")
def probe():
    return load_model("probe")


def test_box_onto_slab_travels_gap_over_cosine_and_reports_the_slab_normal():
    """A 2 cm cube above a 10 x 10 x 2 cm slab, moved along random downward directions: travel = gap / cos."""
    cube = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    slab = trimesh.creation.box(extents=(0.10, 0.10, 0.02))  # top face z = +0.01
    rng = np.random.default_rng(0)
    for _ in range(12):
        start = np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), rng.uniform(0.03, 0.08)])
        u = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), -1.0])
        u /= np.linalg.norm(u)
        gap = start[2] - 0.01 - 0.01  # cube bottom to slab top
        cos = -u[2]
        contact = first_contact([mesh_part("cube", cube, _at(start))], [mesh_part("slab", slab, np.eye(4))],
                                u * rng.uniform(0.5, 2.0), max_travel=0.2)  # the direction is normalised
        assert contact is not None
        expected = gap / cos
        # Stops within the tolerance short of touching (measured along the normal), never past it.
        assert expected - TOL / cos - 1e-9 <= contact.travel <= expected + 1e-9, (contact.travel, expected)
        np.testing.assert_allclose(contact.normal_W, [0.0, 0.0, 1.0], atol=1e-6)
        assert (contact.moving, contact.static) == ("cube", "slab")
        # The contact point lies on the slab's top face, under the moved cube's footprint.
        moved = start + contact.travel * u
        assert contact.point_W[2] == pytest.approx(0.01, abs=TOL)
        assert np.all(np.abs(contact.point_W[:2] - moved[:2]) <= 0.01 + 1e-6)


def test_tilted_slab_normal_and_travel_for_a_rotated_static_body():
    """A slab turned by 30 deg about y: a small cube dropped straight down meets its face at the analytic height."""
    a = np.deg2rad(30.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    slab = trimesh.creation.box(extents=(0.20, 0.20, 0.02))
    n = R @ np.array([0.0, 0.0, 1.0])  # the slab's top face normal
    cube_half = 0.002
    cube = trimesh.creation.box(extents=(2 * cube_half,) * 3)
    start = np.array([0.01, 0.0, 0.1])
    # The cube's lowest corner along n is at start - cube_half * (|n_x| + |n_y| + |n_z|) * n-direction;
    # the plane of the face: n . p = 0.01. Moving along -z, the support distance shrinks at rate n_z.
    support = cube_half * np.abs(n).sum()
    expected = (n @ start - support - 0.01) / n[2]
    contact = first_contact([mesh_part("cube", cube, _at(start))], [mesh_part("slab", slab, _at(np.zeros(3), R))],
                            np.array([0.0, 0.0, -1.0]), max_travel=0.3)
    assert contact.travel == pytest.approx(expected, abs=TOL / n[2] + 1e-9)
    np.testing.assert_allclose(contact.normal_W, n, atol=1e-4)


def test_the_first_of_several_parts_to_touch_is_reported():
    """Two moving boxes over two static ones: the pair with the smallest gap along the move touches first."""
    small = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    moving = [mesh_part("left", small, _at([-0.05, 0, 0.04])), mesh_part("right", small, _at([0.05, 0, 0.03]))]
    static = [box_part("low", Box("low", (-0.07, -0.01, -0.01), (-0.03, 0.01, 0.0)), np.eye(4)),
              box_part("high", Box("high", (0.03, -0.01, -0.01), (0.07, 0.01, 0.012)), np.eye(4))]
    contact = first_contact(moving, static, np.array([0.0, 0.0, -1.0]), max_travel=0.2)
    # gaps: left -> low 0.035 - 0.0 = 0.035; right -> high 0.025 - 0.012 = 0.013.
    assert (contact.moving, contact.static) == ("right", "high")
    assert contact.travel == pytest.approx(0.013, abs=TOL)
    d = clearance(moving, static)
    assert d.distance == pytest.approx(0.013, abs=1e-9)
    assert (d.moving, d.static) == ("right", "high")
    assert d.point_moving_W[2] == pytest.approx(0.025, abs=1e-9) and d.point_static_W[2] == pytest.approx(0.012, abs=1e-9)


def test_nothing_within_max_travel_gives_none_and_overlap_raises_blocked():
    cube = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    slab = mesh_part("slab", trimesh.creation.box(extents=(0.1, 0.1, 0.02)), np.eye(4))
    above = mesh_part("cube", cube, _at([0, 0, 0.05]))  # gap 0.03
    assert first_contact([above], [slab], [0, 0, -1], max_travel=0.029) is None
    assert first_contact([above], [slab], [0, 0, -1], max_travel=0.031) is not None
    assert first_contact([above], [slab], [0, 0, 1], max_travel=1.0) is None  # moving away
    assert first_contact([above], [slab], [1, 0, 0], max_travel=1.0) is None  # sliding past, above it
    inside = mesh_part("cube", cube, _at([0, 0, 0.015]))  # 5 mm into the slab
    with pytest.raises(Blocked) as info:
        first_contact([inside], [slab], [0, 0, 1], max_travel=0.1)
    assert info.value.clearance.distance <= 0.0
    assert (info.value.clearance.moving, info.value.clearance.static) == ("cube", "slab")
    assert "cube" in str(info.value) and "slab" in str(info.value)


def test_hand_boxes_are_where_hand_boxes_E_puts_them():
    """A hand placed at W_T_E: a point probe's distance to its +y finger equals the analytic one."""
    width = 0.02
    rng = np.random.default_rng(1)
    W_T_E = _at(rng.uniform(-0.1, 0.1, 3), trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3])
    parts = hand_parts("hand", W_T_E, width)
    finger = hand_boxes_E(width)[0]
    assert finger.name == "finger+y"
    # A 1 mm cube 5 mm beyond the finger's outer face (y = half + thickness), in E.
    p_E = np.array([0.0, finger.hi[1] + 0.005 + 0.0005, 0.0])
    dot = mesh_part("dot", trimesh.creation.box(extents=(0.001,) * 3), W_T_E @ _at(p_E))
    d = clearance([dot], parts)
    assert d.static == "hand"
    assert d.distance == pytest.approx(0.005, abs=1e-7)


def test_probe_tip_enters_the_wrenchs_jaw_slot_and_lands_on_its_bottom(wrench, probe):
    """The slot is open (a convex hull would stop the tip at the jaws' end, z = 150 mm)."""
    z_end = (WRENCH["handle_top"] + WRENCH["head_length"]) * MM  # 0.150
    z_bottom = z_end - WRENCH["jaw_depth"] * MM  # 0.137
    flip = np.diag([1.0, -1.0, -1.0])  # the probe pointing down -z
    start_tip = np.array([0.0, 0.0, 0.20])
    W_T_probe = _at(start_tip - flip @ np.asarray(probe.tip), flip)
    down = np.array([0.0, 0.0, -1.0])
    contact = first_contact([mesh_part("probe", probe.mesh, W_T_probe)], [mesh_part("tool", wrench.mesh, np.eye(4))],
                            down, max_travel=0.2)
    assert (contact.moving, contact.static) == ("probe", "tool")
    assert contact.travel == pytest.approx(start_tip[2] - z_bottom, abs=TOL + 1e-7)
    assert contact.point_W[2] == pytest.approx(z_bottom, abs=TOL)
    np.testing.assert_allclose(contact.normal_W, [0.0, 0.0, 1.0], atol=1e-6)
    hull = trimesh.convex.convex_hull(wrench.mesh)
    filled = first_contact([mesh_part("probe", probe.mesh, W_T_probe)], [mesh_part("tool", hull, np.eye(4))],
                           down, max_travel=0.2)
    assert filled.travel == pytest.approx(start_tip[2] - z_end, abs=TOL + 1e-7)
    # Next to the slot, on the jaw (x = 9 mm), the same move stops on the jaw's end.
    W_T_side = W_T_probe.copy()
    W_T_side[0, 3] += 0.009
    side = first_contact([mesh_part("probe", probe.mesh, W_T_side)], [mesh_part("tool", wrench.mesh, np.eye(4))],
                         down, max_travel=0.2)
    assert side.travel == pytest.approx(start_tip[2] - z_end, abs=TOL + 1e-7)
