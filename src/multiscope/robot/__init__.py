"""Robot description and kinematics, without any simulator.

- :mod:`multiscope.robot.config`      the bimanual set-up (:func:`load_robot_config`, ``RobotConfig.arm(name).fk``)
- :mod:`multiscope.robot.kinematics`  URDF serial chains: batched FK and geometric Jacobians
- :mod:`multiscope.robot.ik`          damped-least-squares IK over that FK
- :mod:`multiscope.robot.hand`        the Panda hand in E and the one grasp rule (simulator and estimator)
"""

from multiscope.robot.config import ArmConfig, RobotConfig, load_robot_config

__all__ = ["ArmConfig", "RobotConfig", "load_robot_config"]
