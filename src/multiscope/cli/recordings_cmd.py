"""Recordings on the command line: ``import-bag``, ``ft-calibrate``, ``calibrate``, ``simulate-calibration``,
and the options ``multiscope simulate`` takes to write a recording too (``--bag``, ``--base-error``, ...).

Examples::

    multiscope simulate --tool wrench --seed 1 --aim nominal --bag ros1 --out runs/rec
    multiscope import-bag runs/rec/recording.bag --robot runs/rec/robot.yaml --out runs/rec/imported
    multiscope ft-calibrate runs/rec/recording.bag
    multiscope simulate-calibration --base-error 0.012,0,0,0,0,1deg --out runs/cal
    multiscope calibrate runs/cal/recording.bag --robot runs/cal/robot.yaml --write
"""

from __future__ import annotations

import logging

import argparse
import re
from pathlib import Path

import numpy as np

from multiscope import files
from multiscope.arms import ARMS
from multiscope.cli.args import positive_float, positive_int, seed
from multiscope.errors import ConfigError, OutputError, RecordingError

log = logging.getLogger("multiscope")

BAG_FORMATS = ("ros1", "ros2", "ros2-mcap")
#: ``calibrate`` writes no base whose fit leaves more than this RMS (m): joined hands fit to a few mm
#: (the paper: 3-7 mm after), so more means the hands were not joined, or the robot file's coupling is wrong.
MAX_CALIBRATION_RMS = 0.010
#: simulate-calibration's bounds: the joint-state rate (Hz; a Panda's controller runs at 1 kHz), the
#: waypoints of the guided path, and their product (each sample of a leg is one IK solve of ~1 ms).
CALIBRATION_RATE_HZ = (10.0, 1000.0)
MAX_CALIBRATION_WAYPOINTS = 50
MAX_CALIBRATION_SAMPLES = 20_000
_LENGTH = {"": 1.0, "m": 1.0, "cm": 0.01, "mm": 0.001}
_ANGLE = {"": 1.0, "rad": 1.0, "deg": np.pi / 180.0}


def base_error(text: str) -> np.ndarray:
    """``"dx,dy,dz,roll,pitch,yaw"`` -> ``(6,)`` m and rad; lengths may end in m/cm/mm, angles in rad/deg."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 6:
        raise argparse.ArgumentTypeError(f"expected 6 values dx,dy,dz,roll,pitch,yaw (e.g. 0.012,0,0,0,0,1deg), got {text!r}")
    out = []
    for i, part in enumerate(parts):
        m = re.fullmatch(r"([-+0-9.eE]+)\s*([a-z]*)", part)
        units = _LENGTH if i < 3 else _ANGLE
        if not m or m.group(2) not in units:
            raise argparse.ArgumentTypeError(
                f"{part!r}: expected a number{' in m, cm or mm' if i < 3 else ' in rad or deg'} (in {text!r})")
        try:
            value = float(m.group(1)) * units[m.group(2)]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{part!r}: not a number (in {text!r})") from None
        if not np.isfinite(value):
            raise argparse.ArgumentTypeError(f"{part!r}: not finite (in {text!r})")
        out.append(value)
    error = np.array(out)
    if np.linalg.norm(error[:3]) > 0.2 or np.abs(error[3:]).max() > np.deg2rad(30):
        raise argparse.ArgumentTypeError(f"{text!r}: a calibration error is at most 20 cm and 30 deg")
    return error


def _pair(text: str, what: str) -> tuple[float, float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if len(values) != 2 or not all(np.isfinite(v) and v >= 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected {what} (two numbers >= 0), got {text!r}")
    return values[0], values[1]


def force_torque(text: str) -> tuple[float, float]:
    """``"F,T"``: a force (N) and a torque (N*m), both >= 0."""
    return _pair(text, "F,T in N and N·m, e.g. 0.05,0.004")


def time_span(text: str) -> tuple[float, float]:
    """``"start,end"`` s from the bag's start."""
    a, b = _pair(text, "start,end in seconds from the bag's start")
    if not b > a:
        raise argparse.ArgumentTypeError(f"expected start < end, got {text!r}")
    return a, b


def windows(text: str) -> tuple[tuple[float, float], ...]:
    """``"a-b,c-d"``: contact windows (s from the bag's start), in order."""
    out = []
    for part in text.split(","):
        try:
            a, b = (float(v) for v in part.split("-"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected windows like 1.2-1.8,3.0-3.5 (s), got {text!r}") from None
        if not (np.isfinite(a) and np.isfinite(b) and 0 <= a < b) or (out and a < out[-1][1]):
            raise argparse.ArgumentTypeError(f"{part!r}: windows must be 0 <= start < end, in order (in {text!r})")
        out.append((a, b))
    return tuple(out)


def bag_rates(text: str) -> tuple[tuple[str, float], ...]:
    """``"30"`` (every topic) or ``"franka=30,joints=100,ft=1000"``: topic rates (Hz, 30 to 1000)."""
    from multiscope.sim.recording import RATE_KEYS

    out = {}
    for part in text.split(","):
        key, _, value = part.rpartition("=")
        keys = RATE_KEYS if not key else (key.strip(),)
        if any(k not in RATE_KEYS for k in keys):
            raise argparse.ArgumentTypeError(f"{key!r}: expected a rate for one of {', '.join(RATE_KEYS)} (in {text!r})")
        try:
            hz = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{value!r}: expected a rate in Hz (in {text!r})") from None
        if not 30.0 <= hz <= 1000.0:
            raise argparse.ArgumentTypeError(f"{value!r}: a recorded rate is 30 to 1000 Hz (in {text!r})")
        out.update({k: hz for k in keys})
    return tuple(out.items())


def joint_noise(text: str) -> float:
    """Joint-encoder noise sigma (rad), 0 to 0.01."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a standard deviation in rad (e.g. 1e-4), got {text!r}") from None
    if not 0 <= value <= 0.01:
        raise argparse.ArgumentTypeError(f"expected 0 to 0.01 rad, got {text}")
    return value


# ---------------------------------------------------------------------------------------------
# multiscope simulate --bag ...


def add_recording_options(p: argparse.ArgumentParser) -> None:
    """The options ``multiscope simulate`` takes to write a recording, perturb a base or fix the probe."""
    g = p.add_argument_group("recording (see docs/real_robot.md)")
    g.add_argument("--bag", choices=BAG_FORMATS,
                   help="also write the recording a robot would have logged (joints and F/T, --bag-rate) as a ROS 1 bag "
                        "(DIR/recording.bag) or a ROS 2 bag (DIR/recording/, sqlite3 or MCAP), and DIR/robot.yaml")
    g.add_argument("--base-error", type=base_error,
                   help="move the probe arm's true base by dx,dy,dz,roll,pitch,yaw (m, rad; or with mm, cm, deg), "
                        "e.g. 0.012,0,0,0,0,1deg: the truth moves, the episode and robot.yaml keep the nominal base")
    g.add_argument("--joint-noise", type=joint_noise, default=0.0,
                   help="joint-encoder noise sigma (rad) in the recording (default 0)")
    g.add_argument("--ft-noise", type=force_torque,
                   help="white F/T noise sigma F,T (N, N·m) of both arms' wrench sources in the recording "
                        "(default: 0.05,0.004 for the tool arm's Franka estimate, 0.03,0.002 for the probe's F/T sensor)")
    g.add_argument("--bag-rate", type=bag_rates, default=(),
                   help="topic rates in Hz: one for all (e.g. 30, franka_ros's default publish_rate) or per topic "
                        "franka=30,joints=100,ft=1000 (the tool arm's FrankaState, the JointStates, the F/T sensor; "
                        "default 1000; grippers at 50)")
    g.add_argument("--bag-joints", choices=("separate", "one-topic", "shared"), default="separate",
                   help="how the JointStates are laid out: a topic per arm (default); one-topic: both arms and "
                        "fingers on /joint_states, names prefixed tool_/probe_; shared: each arm's joints and "
                        "gripper as two publishers on /<arm>/joint_states, FR3 names (fr3_joint1)")
    g.add_argument("--fixed-probe", action="store_true",
                   help="the probe arm holds the probe rigidly on an F/T mount, no gripper (the paper's Fig. 7)")


def recording_robots(args):
    """``(nominal set-up, true set-up)`` for ``simulate``: the fixed probe and the base error applied."""
    from multiscope.robot.config import load_robot_config
    from multiscope.sim.setups import with_base_error, with_fixed_probe

    nominal = load_robot_config()
    if args.fixed_probe:
        nominal = with_fixed_probe(nominal)
    true = with_base_error(nominal, "probe", args.base_error) if args.base_error is not None else nominal
    return nominal, true


def check_recording_outputs(args, out: Path) -> None:
    """Before the work: the recording's paths are free (a bag is never overwritten), and ``--noise`` is 0.

    A folder that holds an earlier recording (a bag, or its robot.yaml) is refused when the new
    episode would not replace it: the stale bag would sit beside an episode it does not match. It
    is refused rather than removed because a bag may be the only copy of a robot's recording, which
    is why bags are never overwritten either.
    """
    from multiscope.recordings.writer import bag_path

    if not args.bag:
        for flag, given in (("--joint-noise", args.joint_noise), ("--ft-noise", args.ft_noise),
                            ("--bag-rate", args.bag_rate), ("--bag-joints", args.bag_joints != "separate")):
            if given:
                raise ConfigError(f"{flag} is the recording's: give --bag ros1|ros2|ros2-mcap too")
    own = bag_path(out, args.bag) if args.bag else None  # refused below if it exists: never overwritten
    stale = [p for p in {bag_path(out, fmt) for fmt in BAG_FORMATS} if p != own and (p.exists() or p.is_symlink())]
    if not args.bag and (out / "robot.yaml").exists():
        stale.append(out / "robot.yaml")
    if stale:
        names = " and ".join(sorted(p.name for p in stale))
        raise OutputError(f"--out {out}: holds {names} from an earlier recording, which the new episode would not "
                          "match; remove them (multiscope never deletes a recording) or choose another --out")
    if not args.bag:
        return

    if args.noise:
        raise ConfigError(f"--noise {args.noise:g} with --bag: the recording has its own F/T noise (--ft-noise); "
                          "give --noise 0")
    path = bag_path(out, args.bag)
    if path.exists():
        raise OutputError(f"--out {out}: {path} exists already; a bag is never overwritten (remove it, or choose "
                          "another --out)")
    files.check_output_file(out / "robot.yaml", "--out")


def write_recording(args, out: Path, episode, truth, nominal) -> list[Path]:
    """Write the bag and robot.yaml of a simulated episode; the recording's truth goes into ``truth.meta``."""
    from multiscope.sim.recording import RecordingOptions, SensorModel, write_simulated_recording

    from dataclasses import replace

    options = RecordingOptions(joint_noise=args.joint_noise, seed=args.seed, rates=tuple(args.bag_rate),
                               joints_layout=args.bag_joints)
    if args.ft_noise is not None:
        options = replace(options, tool_sensor=SensorModel(options.tool_sensor.bias, args.ft_noise),
                          probe_sensor=SensorModel(options.probe_sensor.bias, args.ft_noise))
    bag, robot_file, drawn = write_simulated_recording(out, args.bag, episode, nominal, options)
    truth.meta["recording"] = drawn
    return [bag, robot_file]


# ---------------------------------------------------------------------------------------------
# Commands


def _load_robot_file(path):
    from multiscope.recordings.robot_file import load_robot_file

    return load_robot_file(path)


def cmd_import_bag(args) -> int:
    from dataclasses import replace

    from multiscope.episode import save_episode
    from multiscope.recordings.bag import seconds
    from multiscope.recordings.importer import import_bag

    out = files.check_output_dir(args.out, "--out")
    files.check_output_file(out / "episode.json", "--out")
    files.check_distinct(out / "episode.json", {"the bag it reads": args.bag, "the robot file": args.robot}, "--out")
    robot_file = _load_robot_file(args.robot)
    if args.windows:
        robot_file = replace(robot_file, contacts=replace(robot_file.contacts, windows=args.windows))
    result = import_bag(args.bag, robot_file)
    episode = result.episode
    print(f"{args.bag}: {result.duration_s:.2f} s, {episode.n_actions} contacts "
          f"({'given by time' if robot_file.contacts.windows else 'found from the wrench'})")
    print("  #  window (s)        |F| tool N  |F| probe N  sigma_F tool  sigma_F probe  (of the average, N)")
    for i, record in enumerate(result.actions):
        a, b = record.window
        forces = [np.linalg.norm(episode.wrenches[arm][i][:3]) for arm in ARMS]
        sig = [np.sqrt(np.diag(episode.sensor_covariance[arm][i])[:3].mean()) for arm in ARMS]
        print(f"  {i + 1:<2d} {a:7.3f}..{b:7.3f}   {forces[0]:9.3f}  {forces[1]:10.3f}  {sig[0]:12.4f}  {sig[1]:13.4f}")
    for s in result.skipped:  # one warning per window left out, naming its time
        log.warning(f"{args.bag}: the contact at {seconds(s['window_s'][0])}..{seconds(s['window_s'][1])} s is left "
                    f"out: {s['reason']}")
    path = out / "episode.json"
    save_episode(episode, path)
    print(f"wrote {path}")
    return 0


def cmd_ft_calibrate(args) -> int:
    from multiscope.recordings.ft import calibrate_sensors

    if args.json:
        files.check_output_file(args.json, "--json")
        files.check_distinct(args.json, {"the bag it reads": args.bag, "the robot file": args.robot}, "--json")
    robot_file = _load_robot_file(args.robot) if args.robot else None
    fits = calibrate_sensors(args.bag, robot_file)
    axes = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
    for fit in fits:
        print(f"{fit['topic']} ({fit['source']}, frame {fit['frame']}): {fit['n_static']} static samples of "
              f"{fit['n']} ({fit['static_s']:.2f} s)")
        print("        " + "".join(f"{a:>11s}" for a in axes) + "   (N, N·m)")
        print("  bias  " + "".join(f"{v:11.4f}" for v in fit["bias"]))
        print("  sigma " + "".join(f"{v:11.4f}" for v in fit["sigma"]))
        if fit["dead"]:
            what = "is all zero" if not any(fit["bias"]) else "never changes"
            log.warning(f"{args.bag}: {fit['topic']} {what} over the whole recording: "
                        "a dead sensor, or a topic that is not the sensor's; its sigma of 0 is no noise fit")
    if args.json:
        files.write_json(args.json, {"format": "multiscope.ft_calibration", "version": 1, "bag": str(args.bag),
                                     "sensors": fits})
        print(f"wrote {args.json}")
    return 0


#: ``calibrate --from-episodes`` writes no base correction less certain than this (m, the translation's
#: standard deviation at the pokes): give more episodes, or poke with a more accurate wrist sensor.
MAX_EPISODE_CALIBRATION_SD = 0.001


def cmd_calibrate(args) -> int:
    from multiscope.recordings.calibration import calibrate_recording
    from multiscope.recordings.robot_file import pose_to_dict, set_base_pose

    if (args.bag is None) == (args.from_episodes is None):
        raise ConfigError("calibrate: give a joined-hands recording or --from-episodes DIR..., one of the two")
    if args.write and args.out:
        raise ConfigError("--write and --out: give one (--write edits the robot file in place)")
    if args.from_episodes is not None:
        return _calibrate_from_episodes(args)
    if args.out:
        files.check_output_file(args.out, "--out")
        files.check_distinct(args.out, {"the robot file": args.robot, "the bag it reads": args.bag}, "--out")
    files.check_distinct(args.robot, {"the bag it reads": args.bag}, "--robot")
    robot_file = _load_robot_file(args.robot)
    result = calibrate_recording(args.bag, robot_file, method=args.method, span=args.span)
    moved, turned = result.shift
    pose = pose_to_dict(result.W_T_base_after)
    label = "RMS" if result.method == "kabsch" else "RMS to the nearest point"
    print(f"{args.bag}: {result.n_points} joined samples, {result.method} fit of the {result.arm} arm's base")
    print(f"  {label} before {result.rms_before * 1000:.2f} mm, after {result.rms_after * 1000:.3f} mm")
    print(f"  the base moves by {moved * 1000:.2f} mm and turns by {np.rad2deg(turned):.3f} deg")
    print(f"  arms.{result.arm}.base_pose_W: xyz {np.round(pose['xyz'], 6).tolist()} m, "
          f"rpy {np.round(pose['rpy'], 6).tolist()} rad")
    note = (f"calibrated by `multiscope calibrate` from {Path(args.bag).name}: RMS {result.rms_before * 1000:.2f} -> "
            f"{result.rms_after * 1000:.3f} mm ({result.method})")
    if (args.write or args.out) and not result.rms_after <= MAX_CALIBRATION_RMS:
        raise RecordingError(f"{args.bag}: {result.rms_after * 1000:.1f} mm RMS remains after the fit (at most "
                             f"{MAX_CALIBRATION_RMS * 1000:g} mm is written): were the hands joined as the robot file's "
                             f"calibration.tool_E_T_probe_E says? {args.robot} is left as it was")
    if args.write or args.out:
        path = set_base_pose(args.robot, result.arm, result.W_T_base_after, note, out=args.out)
        print(f"wrote {path}")
    return 0


def _calibrate_from_episodes(args) -> int:
    """``calibrate --from-episodes``: the probe arm's base from ordinary poking episodes on this set-up."""
    from multiscope.episode import load_episode
    from multiscope.errors import EpisodeError
    from multiscope.estimator.base_calibration import calibrate_from_episodes
    from multiscope.estimator.config import EstimatorConfig, load_config
    from multiscope.estimator.inputs import episode_models
    from multiscope.estimator.result import load_result
    from multiscope.recordings.robot_file import set_base_pose

    robot_file = _load_robot_file(args.robot)
    if args.out:
        files.check_output_file(args.out, "--out")
        files.check_distinct(args.out, {"the robot file": args.robot}, "--out")
    paths = [Path(p) / "episode.json" if Path(p).is_dir() else Path(p) for p in args.from_episodes]
    if len(set(map(str, paths))) != len(paths):
        raise ConfigError("--from-episodes: an episode is named twice; each counts once")
    episodes, models, starts = [], [], []
    for path in paths:
        episode = load_episode(path)
        for arm in ARMS:
            if not np.allclose(episode.robot_config().arm(arm).W_T_base, robot_file.robot.arm(arm).W_T_base,
                               rtol=0, atol=1e-9):
                raise EpisodeError(f"{path}: its {arm} arm's base pose is not {args.robot}'s: it was recorded on "
                                   "another calibration of the set-up, whose correction this is not")
        episodes.append(episode)
        models.append(episode_models(episode, str(path)))
        estimate = path.with_name("estimate.json")
        result = load_result(estimate) if estimate.is_file() else None
        # A start from another episode's estimate would start this one's search from the wrong poses: the episode
        # it names, where that file is here, must be this one (the same bytes).
        named = Path(result.episode) if result is not None and result.episode else None
        if named is not None and named.is_file() and named.resolve() != path.resolve() \
                and named.read_bytes() != path.read_bytes():
            raise EpisodeError(f"{estimate}: it is the estimate of {result.episode}, not of {path} beside it; "
                               "move it or estimate this episode again")
        starts.append({arm: result.final.arm(arm).pose for arm in ARMS} if result is not None else None)

    def said(i, poses):
        print(f"  {paths[i]}: estimated (no estimate.json beside it)", flush=True)

    config = load_config(args.config) if args.config else EstimatorConfig()
    cal = calibrate_from_episodes(episodes, models, config, starts=starts, sources=[str(p) for p in paths],
                                  on_estimate=said)
    sd_t, sd_r = float(np.linalg.norm(cal.sigma[:3])), float(np.linalg.norm(cal.sigma[3:]))
    print(f"{len(paths)} episodes, {cal.pokes} pokes: the probe arm's base moves by {cal.translation_mm:.2f} mm at "
          f"the pokes (sd {1000 * sd_t:.2f} mm) and turns by {cal.rotation_deg:.3f} deg (sd {np.rad2deg(sd_r):.3f} deg)")
    print(f"  whitened fit of every poke: {cal.chi2_before:.1f} before, {cal.chi2_after:.1f} after")
    if args.write or args.out:
        if not sd_t <= MAX_EPISODE_CALIBRATION_SD:
            raise RecordingError(f"--from-episodes: the correction is known to {1000 * sd_t:.2f} mm (sd), more than the "
                                 f"{1000 * MAX_EPISODE_CALIBRATION_SD:g} mm written; give more episodes, or poke with a "
                                 f"more accurate wrist sensor. {args.robot} is left as it was")
        W_T_base = cal.motion @ robot_file.robot.arm("probe").W_T_base
        note = (f"calibrated by `multiscope calibrate --from-episodes` from {len(paths)} episodes ({cal.pokes} pokes): "
                f"moved {cal.translation_mm:.2f} mm at the pokes, sd {1000 * sd_t:.2f} mm")
        print(f"wrote {set_base_pose(args.robot, 'probe', W_T_base, note, out=args.out)}")
    return 0


def cmd_simulate_calibration(args) -> int:
    from multiscope.recordings.writer import bag_path
    from multiscope.sim.calibration_path import PathOptions, write_calibration_recording

    lo, hi = CALIBRATION_RATE_HZ
    if not lo <= args.rate <= hi:
        raise ConfigError(f"--rate {args.rate:g}: expected a joint-state rate from {lo:g} to {hi:g} Hz")
    if not 2 <= args.waypoints <= MAX_CALIBRATION_WAYPOINTS:
        raise ConfigError(f"--waypoints {args.waypoints}: expected 2 to {MAX_CALIBRATION_WAYPOINTS} waypoints")
    samples = int(round(args.waypoints * args.rate))  # one second per leg
    if samples > MAX_CALIBRATION_SAMPLES:
        raise ConfigError(f"--waypoints {args.waypoints} at --rate {args.rate:g} Hz: {samples} samples, each an IK "
                          f"solve; at most {MAX_CALIBRATION_SAMPLES} (fewer waypoints or a lower rate)")
    out = files.check_output_dir(args.out, "--out")
    path = bag_path(out, args.bag)
    if path.exists():
        raise OutputError(f"--out {out}: {path} exists already; a bag is never overwritten (remove it, or choose "
                          "another --out)")
    for name in ("robot.yaml", "calibration_truth.json"):
        files.check_output_file(out / name, "--out")
    options = PathOptions(n_waypoints=args.waypoints, rate_hz=args.rate, seed=args.seed)
    error = args.base_error if args.base_error is not None else np.zeros(6)
    written, truth = write_calibration_recording(out, args.bag, error, options, joint_noise=args.joint_noise,
                                                 fixed_probe=args.fixed_probe)
    print(f"simulated {truth['n_samples']} joined samples over {truth['duration_s']:.1f} s "
          f"({args.waypoints} waypoints, seed {args.seed}); probe arm base off by "
          f"{np.linalg.norm(error[:3]) * 1000:.1f} mm and {np.rad2deg(np.linalg.norm(error[3:])):.2f} deg")
    for p in written:
        print(f"wrote {p}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "import-bag", help="turn a ROS 1/ROS 2 recording into an episode (one action per contact)",
        description="Read a ROS 1 bag or a ROS 2 bag (sqlite3 or MCAP) with the robot file that says where each "
                    "signal is (docs/real_robot.md); find the contacts, zero each arm's F/T from a static window "
                    "before each, average the settled part, and write DIR/episode.json.")
    p.add_argument("bag", type=Path, help="recording.bag, or a ROS 2 bag folder")
    p.add_argument("--robot", type=Path, required=True, help="the robot file (robot.yaml)")
    p.add_argument("--out", required=True, help="folder to write episode.json into")
    p.add_argument("--windows", type=windows, help="give the contact windows by time instead, e.g. 1.2-1.8,3.0-3.5 (s)")
    p.set_defaults(func=cmd_import_bag)

    p = subparsers.add_parser(
        "ft-calibrate", help="print each F/T source's bias and noise per axis",
        description="Fit the bias and Gaussian noise of every wrench in a recording (FrankaState, WrenchStamped) "
                    "over its static samples (no contact; with --robot, the arm still too), in the sensor's frame.")
    p.add_argument("bag", type=Path)
    p.add_argument("--robot", type=Path, help="the robot file: only its wrench topics, and the arms must be still")
    p.add_argument("--json", help="also write the fits as JSON here")
    p.set_defaults(func=cmd_ft_calibrate)

    p = subparsers.add_parser(
        "calibrate", help="calibrate one arm's base against the other from a joined-hands recording",
        description="Both hands rigidly joined (robot file: calibration.tool_E_T_probe_E) and guided through the "
                    "workspace: fit the rigid motion between the joined point's two forward-kinematics paths, print "
                    "the RMS before and after, and (--write) put the corrected base into the robot file.")
    p.add_argument("bag", type=Path, nargs="?", help="the joined-hands recording (or --from-episodes)")
    p.add_argument("--robot", type=Path, required=True, help="the robot file (robot.yaml)")
    p.add_argument("--from-episodes", nargs="+", metavar="DIR",
                   help="instead of a recording: ordinary poking episodes on this set-up (folders with episode.json, "
                        "and estimate.json where made; or episode files): the probe arm's base correction they share")
    p.add_argument("--config", type=Path, help="with --from-episodes: the estimator configuration for the episodes "
                                               "without an estimate.json (default: the defaults)")
    p.add_argument("--method", choices=("kabsch", "icp"), default="kabsch",
                   help="kabsch: synchronised timestamps, closed form (default); icp: registration without them "
                        "(needs small_gicp)")
    p.add_argument("--span", type=time_span, help="use only start,end (s from the bag's start)")
    p.add_argument("--write", action="store_true", help="write the corrected base pose into the robot file")
    p.add_argument("--out", help="write a corrected copy of the robot file here instead")
    p.set_defaults(func=cmd_calibrate)

    p = subparsers.add_parser(
        "simulate-calibration", help="simulate a joined-hands calibration recording (a known base error)",
        description="The two hands joined and guided through the workspace (kinematics only), the probe arm's true "
                    "base off by --base-error. Writes DIR/recording.bag (or DIR/recording/), DIR/robot.yaml with the "
                    "nominal bases, and DIR/calibration_truth.json with the true ones.")
    p.add_argument("--out", required=True, help="folder to write into")
    p.add_argument("--base-error", type=base_error, help="the probe arm's base error dx,dy,dz,roll,pitch,yaw")
    p.add_argument("--bag", choices=BAG_FORMATS, default="ros1", help="bag format (default ros1)")
    p.add_argument("--waypoints", type=positive_int, default=8, help="waypoints of the guided path (default 8)")
    p.add_argument("--rate", type=positive_float, default=100.0, help="joint-state rate, Hz (default 100)")
    p.add_argument("--joint-noise", type=joint_noise, default=0.0, help="joint-encoder noise sigma, rad (default 0)")
    p.add_argument("--fixed-probe", action="store_true", help="the probe arm's set-up has the fixed probe")
    p.add_argument("--seed", type=seed, default=0, help="seed of the path and the noise (default 0)")
    p.set_defaults(func=cmd_simulate_calibration)
