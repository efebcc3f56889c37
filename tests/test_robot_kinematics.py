"""Forward kinematics and Jacobians of multiscope.robot against PyBullet and finite differences."""

import numpy as np
import pytest

from multiscope.arms import ARMS
from multiscope.errors import ConfigError
from multiscope.robot.config import load_robot_config


def _random_q(arm, rng, n):
    return rng.uniform(arm.chain.lower, arm.chain.upper, size=(n, arm.n_dof))


@pytest.mark.parametrize("arm_name", ARMS)
def test_fk_matches_pybullet_link_states(arm_name):
    p = pytest.importorskip("pybullet")
    import pybullet_data
    from scipy.spatial.transform import Rotation

    arm = load_robot_config().arm(arm_name)
    client = p.connect(p.DIRECT)
    try:
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
        quat = Rotation.from_matrix(arm.W_T_base[:3, :3]).as_quat()
        body = p.loadURDF(
            "franka_panda/panda.urdf", arm.W_T_base[:3, 3].tolist(), quat.tolist(),
            useFixedBase=True, physicsClientId=client,
        )
        hand_index = 8
        assert p.getJointInfo(body, hand_index, physicsClientId=client)[12] == b"panda_hand"
        rng = np.random.default_rng(0)
        qs = _random_q(arm, rng, 40)
        ours = arm.fk_ee(qs)
        errors = []
        for q, T in zip(qs, ours):
            for j in range(7):
                p.resetJointState(body, j, q[j], physicsClientId=client)
            state = p.getLinkState(body, hand_index, computeForwardKinematics=True, physicsClientId=client)
            R = Rotation.from_quat(state[5]).as_matrix()
            errors.append(max(np.abs(np.asarray(state[4]) - T[:3, 3]).max(), np.abs(R - T[:3, :3]).max()))
        # PyBullet reports link states in single-ish precision (~3e-7 m here).
        assert max(errors) < 1e-6
    finally:
        p.disconnect(client)


def test_fk_batched_equals_single():
    arm = load_robot_config().arm("tool")
    qs = _random_q(arm, np.random.default_rng(1), 6).reshape(2, 3, 7)
    batched = arm.fk(qs)
    assert batched.shape == (2, 3, 4, 4)
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(batched[i, j], arm.fk(qs[i, j]), atol=1e-14)


@pytest.mark.parametrize("arm_name", ARMS)
def test_jacobian_matches_finite_differences(arm_name):
    from scipy.spatial.transform import Rotation

    arm = load_robot_config().arm(arm_name)
    rng = np.random.default_rng(2)
    for q in _random_q(arm, rng, 5):
        J = arm.jacobian(q)
        eps = 1e-6
        T0 = arm.fk(q)
        for k in range(7):
            dq = np.zeros(7)
            dq[k] = eps
            Tp, Tm = arm.fk(q + dq), arm.fk(q - dq)
            v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * eps)
            w = Rotation.from_matrix(Tp[:3, :3] @ Tm[:3, :3].T).as_rotvec() / (2 * eps)
            np.testing.assert_allclose(J[:3, k], v, atol=1e-7)
            np.testing.assert_allclose(J[3:, k], w, atol=1e-7)
        # Body Jacobian at E is the world one rotated into E.
        JE = arm.jacobian_E(q)
        np.testing.assert_allclose(JE[:3], T0[:3, :3].T @ J[:3], atol=1e-12)


def test_e_frame_is_the_pad_centre():
    arm = load_robot_config().arm("tool")
    q = arm.home
    W_T_hand = arm.fk_ee(q)
    W_T_E = arm.fk(q)
    # E sits 0.1034 m along the hand's z, same axes (y = finger axis).
    np.testing.assert_allclose(W_T_E[:3, :3], W_T_hand[:3, :3], atol=1e-12)
    np.testing.assert_allclose(W_T_hand[:3, :3].T @ (W_T_E[:3, 3] - W_T_hand[:3, 3]), [0, 0, 0.1034], atol=1e-12)


def test_bad_robot_config_names_file_and_field(tmp_path):
    import json

    from multiscope.robot.config import DEFAULT_CONFIG_PATH

    data = json.loads(DEFAULT_CONFIG_PATH.read_text())
    data["arms"]["probe"]["home"] = [0.0] * 6
    path = tmp_path / "robot.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"robot\.json: arms\.probe\.home: expected 7 numbers"):
        load_robot_config(path)
    data["arms"]["probe"]["home"] = [0.0] * 7
    data["arms"]["probe"]["joint_names"][0] = "joint_one"
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"arms\.probe\.joint_names"):
        load_robot_config(path)
    path.write_text("{not json")
    with pytest.raises(ConfigError, match=r"robot\.json: not valid JSON"):
        load_robot_config(path)
