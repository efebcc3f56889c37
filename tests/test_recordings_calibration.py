"""Arm-to-arm base calibration: the closed-form fit, a simulated joined-hands recording, the robot file rewritten."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("rosbags")

from multiscope.cli import main  # noqa: E402
from multiscope.errors import RecordingError  # noqa: E402
from multiscope.recordings.calibration import calibrate_bases, fit_rigid, rms  # noqa: E402
from multiscope.recordings.robot_file import CalibrationSpec, load_robot_file  # noqa: E402
from multiscope.robot.config import load_robot_config  # noqa: E402
from multiscope.robot.kinematics import xyz_rpy_to_matrix  # noqa: E402
from multiscope.sim.recording import CALIBRATION_COUPLING  # noqa: E402

ERROR = "0.012,0,0,0,0,1deg"


def test_fit_rigid_recovers_a_random_motion_exactly():
    rng = np.random.default_rng(8)
    points = rng.normal(size=(50, 3)) * 0.2
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
    T[:3, 3] = rng.normal(size=3) * 0.05
    moved = points @ T[:3, :3].T + T[:3, 3]
    fit = fit_rigid(points, moved)
    assert np.allclose(fit, T, atol=1e-12)
    assert rms(points @ fit[:3, :3].T + fit[:3, 3], moved) < 1e-12


def test_a_path_along_a_line_cannot_fix_the_rotation():
    robot = load_robot_config()
    tool = robot.arm("tool")
    q = np.repeat(tool.home[None], 20, axis=0)  # the hands never move
    q_probe = np.repeat(robot.arm("probe").home[None], 20, axis=0)
    with pytest.raises(RecordingError, match="moved along a line"):
        calibrate_bases(robot, CalibrationSpec("probe", CALIBRATION_COUPLING), q, q_probe, source="bag")


def _pose_error(pose: dict, truth: dict) -> tuple[float, float]:
    A = xyz_rpy_to_matrix(pose["xyz"], pose["rpy"])
    B = xyz_rpy_to_matrix(truth["xyz"], truth["rpy"])
    angle = np.arccos(np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1, 1))
    return float(np.linalg.norm(A[:3, 3] - B[:3, 3])), float(angle)


@pytest.fixture(scope="module")
def calibration_recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal")
    assert main(["simulate-calibration", "--base-error", ERROR, "--waypoints", "5", "--rate", "50", "--seed", "2",
                 "--out", str(out)]) == 0
    return out


def test_calibrate_recovers_a_known_base_error_and_writes_it(calibration_recording, capsys, tmp_path):
    out = calibration_recording
    truth = json.loads((out / "calibration_truth.json").read_text())["W_T_base_true"]["probe"]
    original = (out / "robot.yaml").read_text()
    before = load_robot_file(out / "robot.yaml").robot.arm("probe").W_T_base
    assert _pose_error({"xyz": before[:3, 3].tolist(), "rpy": [0, 0, np.pi]}, truth)[0] == pytest.approx(0.012)
    capsys.readouterr()
    corrected = tmp_path / "robot_calibrated.yaml"
    assert main(["calibrate", str(out / "recording.bag"), "--robot", str(out / "robot.yaml"),
                 "--out", str(corrected)]) == 0
    text = capsys.readouterr().out
    rms_before, rms_after = (float(v) for v in
                             text.split("RMS before ")[1].split(" mm")[0:1] + text.split("after ")[1].split(" mm")[0:1])
    assert 8.0 < rms_before < 20.0 and rms_after < 0.01  # mm: the paper's 1-1.5 cm before
    assert "moves by 12.00 mm and turns by 1.000 deg" in text
    assert (out / "robot.yaml").read_text() == original  # --out leaves the robot file alone
    calibrated = load_robot_file(corrected)
    W_T_base = calibrated.robot.arm("probe").W_T_base
    from multiscope.recordings.robot_file import pose_to_dict

    shift, angle = _pose_error(pose_to_dict(W_T_base), truth)
    assert shift < 1e-3 and angle < np.deg2rad(0.1)
    assert shift < 1e-6  # noiseless paths: the closed form is exact
    text = corrected.read_text()
    assert text.startswith("# The robot file of a simulated calibration recording")  # comments kept
    assert "# calibrated by `multiscope calibrate` from recording.bag: RMS" in text
    # The tool arm's base and everything else are as they were.
    assert np.allclose(calibrated.robot.arm("tool").W_T_base, load_robot_file(out / "robot.yaml").robot.arm("tool").W_T_base)
    # Calibrating again with the corrected file: nothing left to correct.
    assert main(["calibrate", str(out / "recording.bag"), "--robot", str(corrected), "--write"]) == 0
    assert "RMS before 0.00 mm" in capsys.readouterr().out


def test_icp_without_timestamps_recovers_the_base_too(calibration_recording, capsys):
    pytest.importorskip("small_gicp")
    out = calibration_recording
    truth = json.loads((out / "calibration_truth.json").read_text())["W_T_base_true"]["probe"]
    from multiscope.recordings.calibration import calibrate_recording
    from multiscope.recordings.robot_file import pose_to_dict

    result = calibrate_recording(out / "recording.bag", load_robot_file(out / "robot.yaml"), method="icp")
    shift, angle = _pose_error(pose_to_dict(result.W_T_base_after), truth)
    assert shift < 1e-3 and angle < np.deg2rad(0.1)
    assert result.rms_before > 5e-3 and result.rms_after < 2e-4
