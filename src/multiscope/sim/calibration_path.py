"""A simulated calibration recording: the two hands joined, guided through the workspace (kinematics only).

``multiscope simulate-calibration`` writes what ``multiscope calibrate`` reads: the
joint states of both arms while their hands are rigidly joined
(:data:`multiscope.sim.recording.CALIBRATION_COUPLING`) and moved by hand through
the workspace. The world's arms stand where ``true_robot`` puts them (a base off
by a known error, say); the robot file written beside keeps the nominal bases.

The path: ``n_waypoints`` tool-arm E poses drawn around its home pose (within
``reach`` m and ``turn`` rad), each reached by IK; between waypoints the tool arm's
joints move smoothly over ``leg_s`` seconds, and at each sample (``rate_hz``) the
probe arm's joints follow by IK (warm-started from the last sample) so that its E
stays joined to the tool arm's, in the *true* world. No PyBullet is needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from multiscope.errors import UnreachableError
from multiscope.robot.config import RobotConfig
from multiscope.robot.ik import solve_ik

IK_TOL = 1e-6  # m, so that a noiseless path is exact to well below the calibration's tolerance
IK_ROT_TOL = 1e-6  # rad


@dataclass(frozen=True)
class PathOptions:
    """The guided path (SI units): waypoints, their spread about home, time per leg, sampling rate."""

    n_waypoints: int = 8
    reach: tuple[float, float, float] = (0.12, 0.12, 0.10)
    turn: float = np.deg2rad(20.0)
    leg_s: float = 1.0
    rate_hz: float = 100.0
    seed: int = 0


def _ik(arm, target: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """IK to :data:`IK_TOL`, through a coarse solution first when a direct solve stalls."""
    try:
        return solve_ik(arm, target, q0, pos_tol=IK_TOL, rot_tol=IK_ROT_TOL, max_iters=300)
    except UnreachableError:
        coarse = solve_ik(arm, target, q0, pos_tol=1e-4, rot_tol=1e-3, max_iters=500)
        return solve_ik(arm, target, coarse, pos_tol=IK_TOL, rot_tol=IK_ROT_TOL, max_iters=300)


def _probe_start(arm, target: np.ndarray) -> np.ndarray:
    rotation = target[:3, :3]
    seeds = sorted([arm.home] + list(arm.ik_seeds), key=lambda q: -float(np.trace(arm.fk(q)[:3, :3].T @ rotation)))
    for q0 in seeds:
        try:
            return _ik(arm, target, q0)
        except UnreachableError:
            continue
    raise UnreachableError("the probe arm cannot reach the joined pose at the tool arm's home")


def joined_path(true_robot: RobotConfig, coupling: np.ndarray, options: PathOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t (N,) s, q_tool (N, 7), q_probe (N, 7))`` of the joined hands (see the module docstring).

    Raises:
        UnreachableError: no reachable path of waypoints could be drawn.
    """
    rng = np.random.default_rng(np.random.SeedSequence([options.seed, 21]))
    tool, probe = true_robot.arm("tool"), true_robot.arm("probe")
    home_T = tool.fk(tool.home)
    q_t = [tool.home.copy()]
    q_p = [_probe_start(probe, home_T @ coupling)]
    n_leg = max(2, int(round(options.leg_s * options.rate_hz)))
    s = np.linspace(0.0, 1.0, n_leg + 1)[1:]
    s = 3 * s**2 - 2 * s**3
    tries = 0
    legs = 0
    while legs < options.n_waypoints:
        tries += 1
        if tries > 20 * options.n_waypoints:
            raise UnreachableError(f"only {legs} of {options.n_waypoints} calibration waypoints were reachable")
        target = home_T.copy()
        target[:3, 3] += rng.uniform(-1, 1, 3) * np.asarray(options.reach)
        axis = rng.normal(size=3)
        target[:3, :3] = Rotation.from_rotvec(axis / np.linalg.norm(axis) * rng.uniform(0, options.turn)).as_matrix() @ home_T[:3, :3]
        try:
            q_goal = _ik(tool, target, q_t[-1])
            leg_t, leg_p = [], []
            q_prev_p = q_p[-1]
            for si in s:
                qt = q_t[-1] + si * (q_goal - q_t[-1])
                q_prev_p = _ik(probe, tool.fk(qt) @ coupling, q_prev_p)
                leg_t.append(qt)
                leg_p.append(q_prev_p)
        except UnreachableError:
            continue
        q_t.extend(leg_t)
        q_p.extend(leg_p)
        legs += 1
    q_tool, q_probe = np.array(q_t), np.array(q_p)
    t = np.arange(len(q_tool)) / options.rate_hz
    return t, q_tool, q_probe


def write_calibration_recording(folder, fmt: str, base_error: np.ndarray, options: PathOptions, *,
                                joint_noise: float = 0.0, fixed_probe: bool = False) -> tuple[list, dict]:
    """Write a joined-hands recording into ``folder``: the bag, ``robot.yaml`` (nominal bases) and
    ``calibration_truth.json`` (the true bases).

    The probe arm's true base is the nominal one moved by ``base_error``
    (:func:`multiscope.sim.setups.with_base_error`). Joint topics as in
    :mod:`multiscope.sim.recording` (the tool arm's FrankaState also carries its
    wrench: bias and noise only, nothing touches).

    Returns:
        ``(paths written, the truth record)``.
    """
    from pathlib import Path

    from multiscope import files
    from multiscope.episode import ObjectRef
    from multiscope.recordings.robot_file import pose_to_dict, write_robot_file
    from multiscope.recordings.writer import TopicData, bag_path, write_bag
    from multiscope.robot.config import load_robot_config
    from multiscope.sim.recording import CALIBRATION_COUPLING, T0_NS, TOPICS, RecordingOptions, simulated_robot_file
    from multiscope.sim.setups import with_base_error, with_fixed_probe

    folder = Path(folder)
    nominal = load_robot_config()
    if fixed_probe:
        nominal = with_fixed_probe(nominal)
    true = with_base_error(nominal, "probe", base_error)
    t, q_tool, q_probe = joined_path(true, CALIBRATION_COUPLING, options)
    rng = np.random.default_rng(np.random.SeedSequence([options.seed, 22]))
    if joint_noise:
        q_tool = q_tool + rng.normal(size=q_tool.shape) * joint_noise
        q_probe = q_probe + rng.normal(size=q_probe.shape) * joint_noise
    sensor = RecordingOptions().tool_sensor
    wrench = sensor.draw_bias(rng) + rng.normal(size=(len(t), 6)) * sensor.sigma()
    t_ns = T0_NS + np.round(t * 1e9).astype(np.int64)
    topics = [TopicData(TOPICS["tool"]["joints"], "franka_state", t_ns, {"q": q_tool, "K_F_ext_hat_K": wrench}),
              TopicData(TOPICS["probe"]["joints"], "joint_state", t_ns,
                        {"names": list(nominal.arm("probe").joint_names), "position": q_probe})]
    path = write_bag(bag_path(folder, fmt), fmt, topics)
    robot_path = folder / "robot.yaml"
    data = simulated_robot_file(nominal, {"tool": ObjectRef("wrench"), "probe": ObjectRef("probe")}, folder)
    write_robot_file(robot_path, data, header="The robot file of a simulated calibration recording "
                                              "(multiscope simulate-calibration): the nominal bases.")
    truth = {"format": "multiscope.calibration_truth", "version": 1, "arm": "probe",
             "base_error": [float(v) for v in base_error],
             "W_T_base_true": {arm: pose_to_dict(true.arm(arm).W_T_base) for arm in ("tool", "probe")},
             "W_T_base_nominal": {arm: pose_to_dict(nominal.arm(arm).W_T_base) for arm in ("tool", "probe")},
             "n_samples": int(len(t)), "duration_s": float(t[-1]), "joint_noise_rad": float(joint_noise),
             "seed": int(options.seed)}
    truth_path = folder / "calibration_truth.json"
    files.write_json(truth_path, truth)
    return [path, robot_path, truth_path], truth
