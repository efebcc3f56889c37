"""The recording a robot would have logged during a simulated episode: 1 kHz joints and F/T, as a ROS bag.

``multiscope simulate --bag ros1|ros2|ros2-mcap`` writes, beside ``episode.json``
and ``truth.json``, ``robot.yaml`` (:func:`simulated_robot_file`) and the bag
(:func:`write_simulated_recording`). The signal is *synthesised* from the
simulated episode, not integrated by a physics engine: the simulator's poke is
quasi-static, so what it knows is each guarded move's path (the stand-off
configuration it commanded, the configuration where the probe met the tool) and
the settled contact wrench there. Between them the recording has, at 1 kHz:

- the probe arm's joints: from home to each stand-off (``transit_s``, smooth), still
  there (``hold_s``), along the guarded move to the contact (joint positions
  interpolated linearly at ``approach_speed`` m/s of E), still through the contact,
  back to the stand-off (``retreat_s``); the tool arm's joints still throughout;
- each arm's wrench: zero but for the contacts, where it ramps (``ramp_s``, smooth)
  to the episode's settled wrench, holds it ``contact_s`` and ramps off; plus a
  constant bias (drawn once per sensor) and white Gaussian noise, both in the
  sensor's own frame;
- the grippers' openings at 50 Hz (none for an arm on a rigid mount).

Topics (the paper's set-up: Franka's own estimate on the tool arm, a wrist F/T
sensor on the probe arm): ``/tool/franka_state_controller/franka_states``
(FrankaState: ``q`` and ``K_F_ext_hat_K``, K = E), ``/tool/franka_gripper/joint_states``,
``/probe/joint_states``, ``/probe/ft_sensor/wrench`` (WrenchStamped in
``probe_ft_sensor``, mounted :data:`PROBE_EE_T_SENSOR` in the hand, published on
``/tf_static``), ``/probe/franka_gripper/joint_states``. Joint-encoder noise
(``joint_noise``) is white, on every recorded joint position.

Randomness (biases, noise) comes from ``seed`` alone, so the same episode and
options give the same bag, in every format.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from multiscope.episode import ARMS, Episode, ObjectRef
from multiscope.errors import ConfigError
from multiscope.recordings.frames import wrench_to_frame
from multiscope.recordings.robot_file import FORMAT, VERSION, pose_to_dict, write_robot_file
from multiscope.recordings.writer import TopicData, bag_path, write_bag
from multiscope.robot.config import RobotConfig
from multiscope.robot.kinematics import xyz_rpy_to_matrix
from multiscope.transforms import invert

#: The probe arm's F/T sensor frame in its ee link (panda_hand): 2 cm behind it, turned 45 degrees.
PROBE_EE_T_SENSOR = xyz_rpy_to_matrix([0.0, 0.0, -0.02], [0.0, 0.0, np.pi / 4])
#: Stamps start here (ns): a plausible ROS time.
T0_NS = 1_700_000_000 * 1_000_000_000
TOPICS = {
    "tool": {"joints": "/tool/franka_state_controller/franka_states",
             "wrench": "/tool/franka_state_controller/franka_states",
             "gripper": "/tool/franka_gripper/joint_states"},
    "probe": {"joints": "/probe/joint_states", "wrench": "/probe/ft_sensor/wrench",
              "gripper": "/probe/franka_gripper/joint_states"},
}
#: How the hands are joined in a calibration recording: the probe arm's E 6 cm along the tool
#: arm's E y, its z against that y (the hands clasp a block between their finger pads).
CALIBRATION_COUPLING = xyz_rpy_to_matrix([0.0, 0.06, 0.0], [np.pi / 2, 0.0, 0.0])


@dataclass(frozen=True)
class SensorModel:
    """One wrench source: bias scale and white-noise sigma, ``(force N, torque N*m)`` each."""

    bias: tuple[float, float]
    noise: tuple[float, float]

    def draw_bias(self, rng: np.random.Generator) -> np.ndarray:
        return rng.normal(size=6) * np.repeat(self.bias, 3)

    def sigma(self) -> np.ndarray:
        return np.repeat(np.asarray(self.noise, dtype=float), 3)


@dataclass(frozen=True)
class RecordingOptions:
    """What the synthesised recording looks like (see the module docstring; SI units)."""

    rate_hz: float = 1000.0
    gripper_rate_hz: float = 50.0
    tool_sensor: SensorModel = SensorModel(bias=(0.5, 0.05), noise=(0.05, 0.004))  # Franka's estimate
    probe_sensor: SensorModel = SensorModel(bias=(2.0, 0.1), noise=(0.03, 0.002))  # a wrist F/T sensor
    joint_noise: float = 0.0
    seed: int = 0
    start_still_s: float = 0.3
    transit_s: float = 0.25
    hold_s: float = 0.25
    approach_speed: float = 0.1
    min_approach_s: float = 0.1
    ramp_s: float = 0.03
    contact_s: float = 0.25
    retreat_s: float = 0.2


def _smooth(n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n, endpoint=False) + 1.0 / max(n, 1)
    return 3 * s**2 - 2 * s**3


@dataclass
class Signals:
    """The synthesised signals on one time grid: ``t`` ``(N,)`` s, per arm joints ``(N, 7)`` and wrench in E
    ``(N, 6)`` (noise-free), and the contact spans ``[(start, end)]`` (s)."""

    t: np.ndarray
    q: dict[str, np.ndarray]
    wrench_E: dict[str, np.ndarray]
    spans: list[tuple[float, float]]


def synthesise(episode: Episode, robot: RobotConfig, options: RecordingOptions) -> Signals:
    """The noise-free 1 kHz signals of ``episode`` (which must record each poke's commanded ``start_q``).

    Raises:
        ConfigError: the episode lacks the commanded stand-off of a poke.
    """
    dt = 1.0 / options.rate_hz
    probe_arm = robot.arm("probe")
    q_tool = episode.joint_positions["tool"][0]
    q_probe = [probe_arm.home.copy()]
    scale = [0.0]
    spans = []

    def add(path: np.ndarray, force: np.ndarray) -> None:
        q_probe.extend(path)
        scale.extend(force)

    def still(seconds: float, force: float = 0.0) -> None:
        n = max(1, int(round(seconds / dt)))
        add(np.repeat(q_probe[-1][None], n, axis=0), np.full(n, force))

    def move(target: np.ndarray, seconds: float, smooth: bool = True) -> None:
        n = max(1, int(round(seconds / dt)))
        s = _smooth(n) if smooth else np.linspace(1.0 / n, 1.0, n)
        start = q_probe[-1]
        add(start + s[:, None] * (target - start), np.zeros(n))

    wrench_scale_per_poke = []
    still(options.start_still_s)
    for k in range(episode.n_actions):
        command = episode.commanded[k] if episode.commanded else None
        if not command or "start_q" not in command:
            raise ConfigError(f"action {k + 1}: the episode does not record the commanded stand-off (start_q)")
        start_q = np.asarray(command["start_q"], dtype=float)
        stop_q = episode.joint_positions["probe"][k]
        move(start_q, options.transit_s)
        still(options.hold_s)
        travel = float(np.linalg.norm(probe_arm.fk(stop_q)[:3, 3] - probe_arm.fk(start_q)[:3, 3]))
        move(stop_q, max(travel / options.approach_speed, options.min_approach_s), smooth=False)
        n_ramp = max(1, int(round(options.ramp_s / dt)))
        n_hold = max(1, int(round(options.contact_s / dt)))
        first = len(scale)
        ramp = _smooth(n_ramp)
        add(np.repeat(stop_q[None], 2 * n_ramp + n_hold, axis=0), np.concatenate([ramp, np.ones(n_hold), 1 - ramp]))
        wrench_scale_per_poke.append((first, len(scale), k))
        spans.append((first * dt, len(scale) * dt))
        move(start_q, options.retreat_s)
    still(options.hold_s)
    n = len(q_probe)
    t = np.arange(n) * dt
    scale = np.asarray(scale)
    wrench = {arm: np.zeros((n, 6)) for arm in ARMS}
    for first, last, k in wrench_scale_per_poke:
        for arm in ARMS:
            wrench[arm][first:last] = scale[first:last, None] * episode.wrenches[arm][k]
    return Signals(t, {"tool": np.repeat(q_tool[None], n, axis=0), "probe": np.array(q_probe)}, wrench, spans)


def _gripper_topic(topic: str, arm_config, t: np.ndarray, widths: np.ndarray, options: RecordingOptions) -> TopicData:
    step = max(1, int(round(options.rate_hz / options.gripper_rate_hz)))
    idx = np.arange(0, len(t), step)
    half = 0.5 * widths[idx]
    return TopicData(topic, "joint_state", T0_NS + np.round(t[idx] * 1e9).astype(np.int64),
                     {"names": list(arm_config.finger_joint_names), "position": np.stack([half, half], axis=1)})


def recording_topics(episode: Episode, robot: RobotConfig, options: RecordingOptions) -> tuple[list[TopicData], dict]:
    """The bag's topics for ``episode``, and what was drawn (the sensors' biases: the recording's truth)."""
    signals = synthesise(episode, robot, options)
    bias_rng, noise_rng, joint_rng = (np.random.default_rng(s)
                                      for s in np.random.SeedSequence([options.seed, 12]).spawn(3))
    t = signals.t
    t_ns = T0_NS + np.round(t * 1e9).astype(np.int64)
    n = len(t)
    sensors = {"tool": options.tool_sensor, "probe": options.probe_sensor}
    bias = {arm: sensors[arm].draw_bias(bias_rng) for arm in ARMS}
    q = {arm: signals.q[arm] + (joint_rng.normal(size=(n, 7)) * options.joint_noise if options.joint_noise else 0.0)
         for arm in ARMS}
    # Each sensor reads in its own frame: the tool arm's K = E, the probe arm's F/T frame S.
    probe = robot.arm("probe")
    S_T_E = invert(PROBE_EE_T_SENSOR) @ probe.ee_T_E
    readings = {"tool": signals.wrench_E["tool"], "probe": wrench_to_frame(S_T_E, signals.wrench_E["probe"])}
    for arm in ARMS:
        readings[arm] = readings[arm] + bias[arm] + noise_rng.normal(size=(n, 6)) * sensors[arm].sigma()
    widths = {arm: np.interp(t, [0.0, t[-1]], [episode.gripper_widths[arm][0]] * 2) for arm in ARMS}
    topics = [
        TopicData(TOPICS["tool"]["joints"], "franka_state", t_ns, {"q": q["tool"], "K_F_ext_hat_K": readings["tool"]}),
        TopicData(TOPICS["probe"]["joints"], "joint_state", t_ns,
                  {"names": list(probe.joint_names), "position": q["probe"]}),
        TopicData(TOPICS["probe"]["wrench"], "wrench_stamped", t_ns, {"wrench": readings["probe"]},
                  frame_id="probe_ft_sensor"),
        TopicData("/tf_static", "tf_static", t_ns[:1],
                  {"transforms": [("probe_" + probe.ee_link, "probe_ft_sensor", PROBE_EE_T_SENSOR)]}),
    ]
    for arm in ARMS:
        if not robot.arm(arm).fixed:
            topics.append(_gripper_topic(TOPICS[arm]["gripper"], robot.arm(arm), t, widths[arm], options))
    truth = {"bias": {arm: bias[arm].tolist() for arm in ARMS},
             "noise_sigma": {arm: sensors[arm].sigma().tolist() for arm in ARMS},
             "sensor_frames": {"tool": "E (FrankaState K_F_ext_hat_K)", "probe": "probe_ft_sensor"},
             "joint_noise_rad": float(options.joint_noise), "contact_spans_s": [list(s) for s in signals.spans],
             "rate_hz": float(options.rate_hz)}
    return topics, truth


def simulated_robot_file(robot: RobotConfig, objects: dict[str, ObjectRef], folder: Path) -> dict:
    """The robot file (robot.yaml content) describing the simulator's recordings for the set-up ``robot``."""
    import os

    arms = {}
    for arm in ARMS:
        config = robot.arm(arm)
        entry = {k: v for k, v in config.raw.items()}
        entry["joints"] = {"topic": TOPICS[arm]["joints"]}
        if arm == "tool":
            entry["wrench"] = {"topic": TOPICS[arm]["wrench"], "field": "K_F_ext_hat_K"}
        else:
            entry["wrench"] = {"topic": TOPICS[arm]["wrench"], "ee_frame_id": "probe_" + config.ee_link}
        if not config.fixed:
            entry["gripper"] = {"topic": TOPICS[arm]["gripper"]}
        arms[arm] = entry
    objects_out = {}
    for arm in ARMS:
        ref = objects[arm]
        item = {"name": ref.name}
        if ref.mesh:
            item["mesh"] = os.path.relpath(ref.mesh, folder)
            item["scale"] = float(ref.scale)
        objects_out[arm] = item
    return {
        "format": FORMAT, "version": VERSION, "name": robot.name,
        "description": "written by `multiscope simulate`: " + str(robot.raw.get("description", ""))[:200],
        "objects": objects_out,
        "arms": arms,
        "calibration": {"arm": "probe", "tool_E_T_probe_E": pose_to_dict(CALIBRATION_COUPLING)},
    }


def write_simulated_recording(folder: str | Path, fmt: str, episode: Episode, robot: RobotConfig,
                              options: RecordingOptions) -> tuple[Path, Path, dict]:
    """Write ``folder/robot.yaml`` and the bag of ``episode`` (recorded on the set-up ``robot``, as believed).

    Returns:
        ``(bag path, robot file path, what was drawn)``.
    """
    folder = Path(folder)
    robot_path = folder / "robot.yaml"
    data = simulated_robot_file(robot, episode.objects, folder)
    topics, truth = recording_topics(episode, robot, options)
    path = write_bag(bag_path(folder, fmt), fmt, topics)
    write_robot_file(robot_path, data, header="The robot file of a simulated recording (multiscope simulate --bag).")
    return path, robot_path, truth
