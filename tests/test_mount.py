"""The rigid mount (Fig. 7): its rule in place of the grasp rule, the robot description's fields, the simulator."""

import copy

import numpy as np
import pytest

from multiscope.errors import ConfigError
from multiscope.models import load_model
from multiscope.robot.config import DATA_DIR, RobotConfig, load_robot_config
from multiscope.robot.hand import grasp_rule
from multiscope.robot.mount import Mount, MountRule


def test_a_mount_without_a_face_allows_what_fingers_would_not():
    probe = load_model("probe")
    poses = np.array([[0.0, 0.0, 0.0], [0.0, -0.03, 0.0], [0.03, 0.0, 0.5]])
    # 3 cm towards the palm, or 3 cm sideways and turned: no grasp, but a fixed probe could be anywhere.
    assert grasp_rule(probe).valid(poses).tolist() == [True, False, False]
    assert MountRule(probe.sdf, Mount()).valid(poses).all()


def test_a_mount_face_stops_the_object_passing_through_it():
    probe = load_model("probe")  # its grip block reaches 24 mm behind O
    rule = MountRule(probe.sdf, Mount(face_z=-0.03, radius=0.02))
    verdict = rule.verdict(np.array([[0.0, 0.0, 0.0], [0.0, -0.01, 0.0]]))
    assert verdict.valid.tolist() == [True, False]
    assert verdict.finger_depth[1] == pytest.approx(0.004, abs=0.0006)  # 34 mm back, 30 mm face: 4 mm in
    assert "mount's face would be 4" in rule.problem(np.array([0.0, -0.01, 0.0]))


def _robot(**probe_fields) -> dict:
    data = copy.deepcopy(load_robot_config().to_dict())
    data["arms"]["probe"].update(probe_fields)
    return data


def test_the_description_states_a_mount_and_a_prior():
    robot = RobotConfig.from_dict(_robot(fixed=True, mount={"face_z": -0.045, "radius": 0.0377},
                                         prior={"x": 0.005, "z": 0.008, "theta_deg": 20}), base_dir=DATA_DIR)
    probe = robot.arm("probe")
    assert probe.fixed and probe.mount == Mount(-0.045, 0.0377)
    assert probe.prior.half_widths == pytest.approx([0.005, 0.008, np.deg2rad(20)])
    assert not robot.arm("tool").fixed and robot.arm("tool").prior is None


@pytest.mark.parametrize("fields, message", [
    ({"fixed": "yes"}, "arms.probe.fixed: expected true or false"),
    ({"mount": {"face_z": -0.04, "radius": 0.03}}, "arms.probe.mount: given, but the arm is not fixed"),
    ({"fixed": True, "mount": {"face_z": -0.04}}, "arms.probe.mount.radius: missing"),
    ({"fixed": True, "mount": {"face_z": -0.04, "radius": 0.0}}, "arms.probe.mount.radius: 0 is outside (0, 0.3]"),
    ({"prior": {"x": 0.01, "z": 0.01, "theta_deg": 400}}, "arms.probe.prior.theta_deg: 400 is outside"),
    ({"prior": {"x": 0.01, "y": 0.01, "theta": 0.1}}, "arms.probe.prior.y: unknown field"),
])
def test_bad_mount_and_prior_fields(fields, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[").replace("]", r"\]")):
        RobotConfig.from_dict(_robot(**fields), source="robot.json", base_dir=DATA_DIR)


def test_the_estimator_uses_the_stated_prior():
    from multiscope.estimator.api import episode_prior
    from multiscope.episode import Episode, ObjectRef
    from multiscope.prior import DEFAULT_PRIOR

    data = _robot(fixed=True, prior={"x": 0.004, "z": 0.004, "theta": 0.05})
    zeros = {arm: np.zeros((1, 7)) for arm in ("tool", "probe")}
    episode = Episode(robot=data, objects={arm: ObjectRef("probe") for arm in ("tool", "probe")},
                      joint_positions=zeros, gripper_widths={arm: np.zeros(1) for arm in ("tool", "probe")},
                      wrenches={arm: np.zeros((1, 6)) for arm in ("tool", "probe")})
    prior = episode_prior(episode)
    assert prior["probe"].half_widths == pytest.approx([0.004, 0.004, 0.05])
    assert prior["tool"] == DEFAULT_PRIOR["tool"]


def test_the_simulator_holds_a_fixed_probe_where_no_grasp_could(tmp_path):
    pytest.importorskip("pybullet")
    from multiscope.sim.setups import with_fixed_probe
    from multiscope.sim.world import SimWorld

    robot = with_fixed_probe(load_robot_config())
    probe = load_model("probe")
    pose = np.array([0.03, 0.0, 0.5])  # 3 cm out of the pads, turned: no grasp
    assert grasp_rule(probe).problem(pose) is not None
    with SimWorld(robot) as world:
        world.hold("probe", probe, pose)
        assert world.widths["probe"] == robot.arm("probe").max_gripper_width  # fingers out of the way
        with pytest.raises(ConfigError, match="mount's face"):
            world.hold("probe", probe, np.array([0.0, -0.03, 0.0]))  # through the mount's face
