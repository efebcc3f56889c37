"""Pokes: every named action reachable, probe tip on the tool surface, clear errors when unreachable."""

import numpy as np
import pytest

pytest.importorskip("pybullet")

from multiscope.errors import ConfigError, UnreachableError  # noqa: E402
from multiscope.models import load_model  # noqa: E402
from multiscope.sim.actions import (  # noqa: E402
    NAMED_TOOLS, POS_TOL, ROT_TOL, ActionSpec, named_actions, reach_action,
)
from multiscope.sim.simulate import draw_offset, simulate_episode  # noqa: E402
from multiscope.sim.world import SimWorld  # noqa: E402
from multiscope.transforms import invert, transform_points  # noqa: E402

# What each named poke is meant to hit: its outward normal in O, roughly.
EXPECTED_NORMALS = {
    "wrench": {"jaw_tip": (0, 0, 1), "slot_bottom": (0, 0, 1), "jaw_outer_flank": (-1, 0, 0),
               "tip_chamfer": (0.71, 0, 0.71), "handle_side": (1, 0, 0)},
    "hex_key": {"short_arm_end": (1, 0, 0), "short_arm_top": (0, 0.5, 0.87), "long_arm_flat": (0, 1, 0),
                "long_arm_outer": (-0.87, 0.5, 0), "long_arm_inner": (0.87, 0.5, 0)},
    "pawl": {"tooth_face": (0.67, 0, 0.74), "hook_front": (-0.96, 0, 0.27), "back": (1, 0, 0),
             "left_side": (-1, 0, 0), "flat_face": (0, 1, 0)},
    "gear": {"top_tooth_land": (0, 0, 1), "right_tooth_land": (0.95, 0, 0.31),
             "left_tooth_land": (-0.95, 0, 0.31), "tooth_flank": (-1, 0, 0), "flat_face": (0, 1, 0)},
}


@pytest.fixture(scope="module")
def models():
    return {name: load_model(name) for name in (*NAMED_TOOLS, "probe")}


@pytest.fixture(scope="module")
def world():
    with SimWorld() as w:
        yield w


@pytest.mark.parametrize("tool_name", NAMED_TOOLS)
def test_named_actions_are_what_they_say(models, tool_name):
    specs = named_actions(models[tool_name])
    assert [s.name for s in specs] == list(EXPECTED_NORMALS[tool_name])
    for spec in specs:
        expected = np.asarray(EXPECTED_NORMALS[tool_name][spec.name], dtype=float)
        assert np.dot(spec.normal_O, expected / np.linalg.norm(expected)) > 0.98, spec.name
        # On the surface.
        distance, _ = models[tool_name].sdf(spec.point_O[None])
        assert abs(distance[0]) < 5e-4, spec.name
    # Differing directions: at least 4 distinct normals among the 5.
    normals = np.array([s.normal_O for s in specs])
    distinct = [n for i, n in enumerate(normals) if all(np.dot(n, m) < 0.95 for m in normals[:i])]
    assert len(distinct) >= 4


@pytest.mark.parametrize("tool_name", NAMED_TOOLS)
@pytest.mark.parametrize("offset_seed", [None, 11])
def test_every_named_action_is_reachable(models, world, tool_name, offset_seed):
    tool, probe = models[tool_name], models["probe"]
    if offset_seed is None:
        tool_pose, probe_pose = np.zeros(3), np.zeros(3)
    else:
        rng = np.random.default_rng(offset_seed)
        tool_pose, probe_pose = draw_offset(tool, "tool", rng), draw_offset(probe, "probe", rng)
    world.hold("tool", tool, tool_pose)
    world.hold("probe", probe, probe_pose)
    for spec in named_actions(tool):
        reached = reach_action(world, spec)
        assert reached.ik_error[0] < POS_TOL and reached.ik_error[1] < ROT_TOL
        # The probe tip, from PyBullet's body state, is at the contact, its axis along -normal.
        W_T_Op = world.object_pose("probe")
        tip_W = W_T_Op[:3, :3] @ probe.tip + W_T_Op[:3, 3]
        assert np.linalg.norm(tip_W - reached.contact_W) < POS_TOL
        assert np.dot(W_T_Op[:3, 2], -reached.normal_W) > np.cos(ROT_TOL)
        # The contact is on the tool's surface where the tool really is.
        contact_O = transform_points(invert(world.object_pose("tool")), reached.contact_W[None])
        assert abs(models[tool_name].sdf(contact_O)[0][0]) < 1e-3
        assert reached.penetration <= 1e-3
    assert not world.objects_collide()  # collisions between the objects are off


def test_unreachable_action_fails_with_a_clear_message(models, world):
    world.hold("tool", models["wrench"], np.zeros(3))
    world.hold("probe", models["probe"], np.zeros(3))
    far = ActionSpec("far_away", np.array([0.0, 0.0, 1.5]), np.array([0.0, 0.0, 1.0]))
    with pytest.raises(UnreachableError, match=r"action .far_away. .* is unreachable within 1 mm / 1 deg from \d+ IK starts: \d+ start\(s\): IK missed by"):
        reach_action(world, far)
    # Pushing on the face that looks at the tool arm: the probe would have to come from behind.
    behind = ActionSpec("behind", np.array([0.0, -0.004, 0.08]), np.array([0.0, -1.0, 0.0]))
    with pytest.raises(UnreachableError, match=r"action 'behind'"):
        reach_action(world, behind)
    # Through the opposite jaw: refused for interpenetration.
    jaw = ActionSpec("inner_jaw", np.array([-0.00635, 0.0, 0.143]), np.array([1.0, 0.0, 0.0]))
    with pytest.raises(UnreachableError, match=r"interpenetrate by .* mm away from the contact"):
        reach_action(world, jaw)
    # And through simulate_episode / the command line.
    with pytest.raises(UnreachableError, match="far_away"):
        simulate_episode(models["wrench"], models["probe"], actions=[far.__dict__ | {"name": "far_away"}], seed=0)


def test_user_mesh_has_no_named_actions_but_random_ones_work(models):
    import dataclasses

    custom = dataclasses.replace(models["wrench"], name="my_part")
    with pytest.raises(ConfigError, match="no named actions"):
        named_actions(custom)
    episode, truth = simulate_episode(custom, models["probe"], actions=3, seed=4)
    assert episode.n_actions == 3
    assert all(a["name"].startswith("random_") for a in truth.actions)


def test_random_actions_are_seeded(models):
    _, truth_a = simulate_episode(models["gear"], models["probe"], actions=4, seed=1)
    _, truth_b = simulate_episode(models["gear"], models["probe"], actions=4, seed=1)
    _, truth_c = simulate_episode(models["gear"], models["probe"], actions=4, seed=2)
    assert [a["name"] for a in truth_a.actions] == [a["name"] for a in truth_b.actions]
    np.testing.assert_array_equal(truth_a.contact_points_W, truth_b.contact_points_W)
    assert [a["name"] for a in truth_a.actions] != [a["name"] for a in truth_c.actions]
