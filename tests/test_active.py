"""Choosing the next poke by expected information gain (multiscope.planning.active)."""

import numpy as np
import pytest

from multiscope.arms import ARMS
from multiscope.estimator.api import object_setup
from multiscope.estimator.config import EstimatorConfig
from multiscope.models import load_model
from multiscope.planning import PlanningScene, PoseBelief
from multiscope.planning.active import EXPECTED_FORCE, InformationChooser, expected_observation
from multiscope.planning.targets import PokeTarget
from multiscope.prior import DEFAULT_PRIOR
from multiscope.robot.config import load_robot_config
from multiscope.transforms import invert, pose2d_to_matrix


@pytest.fixture(scope="module")
def setup():
    robot = load_robot_config()
    models = {"tool": load_model("wrench"), "probe": load_model("probe")}
    scene = PlanningScene(robot, models["tool"], models["probe"], robot.arm("tool").home.copy(),
                          {arm: models[arm].grasp_width for arm in ARMS})
    config = EstimatorConfig()
    objects = {arm: object_setup(models[arm], models[arm].grasp_width, config, DEFAULT_PRIOR[arm]) for arm in ARMS}
    return scene, objects, config


def _target(name, z, push):
    """A tip poke on the wrench's handle face at height z (m), pushed along push (O)."""
    x = -0.008 if push[0] > 0 else 0.008
    return PokeTarget(name, np.array([x, 0.0, z]), np.asarray(push, dtype=float))


def test_the_expected_wrench_is_the_force_at_the_contact_in_each_arms_frame(setup):
    scene, _, _ = setup
    W_T_Et = scene.robot.arm("tool").fk(scene.q_tool)
    tool, probe = np.array([0.004, -0.003, np.deg2rad(5.0)]), np.array([0.002, 0.001, np.deg2rad(-3.0)])
    ob, c, f = expected_observation(scene, _target("side", 0.08, [1.0, 0.0, 0.0]), tool, probe, 0.05, W_T_Et)
    assert np.linalg.norm(f) == pytest.approx(EXPECTED_FORCE)
    for arm, force in (("tool", f), ("probe", -f)):
        R, p = ob.W_T_E[arm][:3, :3], ob.W_T_E[arm][:3, 3]
        np.testing.assert_allclose(ob.wrench[arm][:3], R.T @ force, atol=1e-12)
        np.testing.assert_allclose(ob.wrench[arm][3:], R.T @ np.cross(c - p, force), atol=1e-12)
    # The contact lies on the tool's surface as the sample places it (a handle side: within a grid cell).
    E_T_O = pose2d_to_matrix(tool)
    c_O = invert(E_T_O) @ invert(W_T_Et) @ np.append(c, 1.0)
    assert abs(float(scene.tool.sdf(c_O[None, :3])[0][0])) < 0.001


def test_a_poke_across_the_uncertain_direction_gains_more_than_one_along_the_known_one(setup):
    scene, objects, config = setup
    rng = np.random.default_rng(0)
    chooser = InformationChooser(scene, objects, config, rng, noise=0.05)
    # The tool's x (across the handle) is known to 0.2 mm, its z (along it) only to 1 cm.
    cov_tool = np.diag([0.0002**2, 0.01**2, np.deg2rad(2.0) ** 2])
    beliefs = {"tool": PoseBelief(np.zeros(3), np.zeros((6, 3)), cov_tool),
               "probe": PoseBelief(np.zeros(3), np.zeros((6, 3)), np.diag([0.002**2, 0.002**2, np.deg2rad(2.0) ** 2]))}
    L = chooser._information(beliefs)
    picks = np.arange(6)
    across_handle = chooser.gain(_target("side", 0.08, [1.0, 0.0, 0.0]), beliefs, L, picks)  # tells x
    end_on = chooser.gain(PokeTarget("slot", np.array([0.0, 0.0, 0.137]), np.array([0.0, 0.0, -1.0])), beliefs, L,
                          picks)  # the jaw slot's bottom, pushed along the handle: tells z
    assert end_on > across_handle + 1.0, (end_on, across_handle)  # nats
