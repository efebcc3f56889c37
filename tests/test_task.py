"""The bolt task (paper Sec. IV-D): planned from an estimate, executed with the truth, checked on the real meshes."""

import json

import numpy as np
import pytest

from multiscope.cli import main
from multiscope.models import load_model
from multiscope.task import bolt_target, cylinder_target, jaw_of, run_task, task_for_trial
from multiscope.task.approach import goal_depth
from multiscope.task.targets import wrench_jaw
from multiscope.transforms import invert, matrix_to_pose2d, pose2d_to_matrix

TRUTH = np.array([0.012, -0.008, np.deg2rad(6.0)])  # a true in-hand pose well inside the prior


@pytest.fixture(scope="module")
def wrench():
    return load_model("wrench")


def _in_tool(truth, dx=0.0, dz=0.0, dtheta=0.0):
    """An estimate off the truth by (dx, dz) along the tool's own axes and dtheta about its grasp point."""
    return matrix_to_pose2d(pose2d_to_matrix(truth) @ pose2d_to_matrix([dx, dz, dtheta]))


def _about_head(truth, degrees, half_size):
    """An estimate off the truth by a turn about the point where the plan puts the head's centre."""
    T = np.eye(4)
    T[2, 3] = goal_depth(wrench_jaw(), half_size)
    return matrix_to_pose2d(pose2d_to_matrix(truth) @ T @ pose2d_to_matrix([0, 0, np.deg2rad(degrees)]) @ invert(T))


def test_the_jaw_and_targets_have_the_papers_clearances(wrench):
    jaw = jaw_of(wrench)
    assert jaw.opening == pytest.approx(0.0127)
    assert bolt_target().clearance(jaw) == pytest.approx(0.0019, abs=1e-9)
    assert cylinder_target().clearance(jaw) == pytest.approx(0.0035, abs=1e-9)
    assert jaw_of(load_model("pawl")) is None


def test_a_wrench_at_the_true_pose_surrounds_the_head(wrench):
    outcome = run_task(wrench, TRUTH, TRUTH, bolt_target(), jaw_of(wrench))
    assert outcome.success and outcome.contact is None
    x_mm, depth_mm = outcome.head_in_jaw_mm
    assert x_mm == pytest.approx(0.0, abs=1e-6)
    # Centred: 1.9 mm of clearance on each side, measured on the meshes.
    assert outcome.clearance_mm == pytest.approx(1.9, abs=1e-3)
    assert 0.9 < outcome.engagement <= 1.0 and 0 < depth_mm < 13.0


def test_shifted_across_the_jaw_by_2_5_mm_it_fails_and_by_1_5_mm_it_does_not(wrench):
    jaw = jaw_of(wrench)
    for dx in (0.0025, -0.0025):
        outcome = run_task(wrench, _in_tool(TRUTH, dx=dx), TRUTH, bolt_target(), jaw)
        assert not outcome.success
        assert outcome.contact["segment"] == "insert" and outcome.contact["moving"] == "tool"
        assert outcome.contact["static"] == "bolt head"
        # It touches as the jaw tips reach the head: the 20 mm stand-off, give or take the rounding.
        assert outcome.contact["travel_mm"] == pytest.approx(20.0, abs=0.3)
    ok = run_task(wrench, _in_tool(TRUTH, dx=0.0015), TRUTH, bolt_target(), jaw)
    assert ok.success and ok.clearance_mm == pytest.approx(0.4, abs=1e-3)


def test_rotated_so_that_a_jaw_hits_the_head_it_fails(wrench):
    jaw = jaw_of(wrench)
    # One degree about the grasp point moves the jaw 2.5 mm sideways, 145 mm out: a jaw hits the head.
    outcome = run_task(wrench, TRUTH + [0.0, 0.0, np.deg2rad(1.0)], TRUTH, bolt_target(), jaw)
    assert not outcome.success and outcome.contact["static"] == "bolt head"
    # Turned about the head itself, 30 degrees sweeps a jaw across the head's corner on the way in,
    # while 10 degrees there still fits the 1.9 mm clearance.
    turned = run_task(wrench, _about_head(TRUTH, 30.0, 0.00445), TRUTH, bolt_target(), jaw)
    assert not turned.success and turned.contact["segment"] == "insert"
    assert run_task(wrench, _about_head(TRUTH, 10.0, 0.00445), TRUTH, bolt_target(), jaw).success


def test_the_cylinder_accepts_3_mm_and_the_bolt_does_not(wrench):
    jaw = jaw_of(wrench)
    estimate = _in_tool(TRUTH, dx=0.003)
    cylinder = run_task(wrench, estimate, TRUTH, cylinder_target(), jaw)
    assert cylinder.success and cylinder.clearance_mm == pytest.approx(0.5, abs=1e-3)
    assert not run_task(wrench, estimate, TRUTH, bolt_target(), jaw).success
    assert not run_task(wrench, _in_tool(TRUTH, dx=0.004), TRUTH, cylinder_target(), jaw).success


def test_an_error_along_the_slot_is_tolerated_up_to_the_planned_margin(wrench):
    jaw = jaw_of(wrench)
    # The goal depth leaves 4.3 mm either way: 3 mm is fine, 5 mm short or long is not.
    assert run_task(wrench, _in_tool(TRUTH, dz=0.003), TRUTH, bolt_target(), jaw).success
    assert run_task(wrench, _in_tool(TRUTH, dz=-0.003), TRUTH, bolt_target(), jaw).success
    short = run_task(wrench, _in_tool(TRUTH, dz=0.005), TRUTH, bolt_target(), jaw)
    assert not short.success and short.contact is None and short.engagement < 0.5
    deep = run_task(wrench, _in_tool(TRUTH, dz=-0.005), TRUTH, bolt_target(), jaw)
    assert not deep.success and deep.contact["segment"] == "insert"
    # Far off along the slot the wrench comes down onto the head from above.
    onto = run_task(wrench, _in_tool(TRUTH, dz=-0.04), TRUTH, bolt_target(), jaw)
    assert not onto.success and onto.contact["segment"] == "descend"


def test_tools_without_a_jaw_have_no_task():
    assert task_for_trial(load_model("gear"), TRUTH, TRUTH) is None


def _write_result(path, estimate, episode=None):
    step = {"action": 4, "tool": {"estimate": list(estimate)}, "probe": {"estimate": [0.0, 0.0, 0.0]}}
    record = {"format": "multiscope.estimate", "version": 1, "steps": [step]}
    if episode:
        record["episode"] = episode
    path.write_text(json.dumps(record))


def _write_truth(path, pose):
    path.write_text(json.dumps({"format": "multiscope.truth", "version": 1,
                                "poses": {"tool": list(pose), "probe": [0.0, 0.0, 0.0]}, "actions": []}))


def test_task_command_prints_the_outcome_and_writes_json_and_picture(tmp_path, capsys):
    result, truth, out, png = tmp_path / "r.json", tmp_path / "truth.json", tmp_path / "task.json", tmp_path / "t.png"
    _write_result(result, _in_tool(TRUTH, dx=0.003))
    _write_truth(truth, TRUTH)
    assert main(["task", str(result), str(truth), "--tool", "wrench", "--json", str(out), "--picture", str(png)]) == 0
    assert "FAILURE: the tool touched the bolt head" in capsys.readouterr().out
    record = json.loads(out.read_text())
    assert record["format"] == "multiscope.task" and record["success"] is False and record["action"] == 4
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 20_000
    assert main(["task", str(result), str(truth), "--tool", "wrench", "--target", "cylinder"]) == 0
    assert "SUCCESS: the jaws surround the cylinder head" in capsys.readouterr().out


def test_task_command_rejects_bad_input_in_one_line(tmp_path, capsys):
    result, truth = tmp_path / "r.json", tmp_path / "truth.json"
    _write_result(result, TRUTH, episode="gone/episode.json")
    _write_truth(truth, TRUTH)
    cases = [
        (["task", str(result), str(truth)], "gone/episode.json"),  # no tool known
        (["task", str(result), str(truth), "--tool", "pawl"], "no task"),
        (["task", str(truth), str(truth), "--tool", "wrench"], "multiscope.estimate"),
        (["task", str(result), str(truth), "--tool", "wrench", "--action", "2"], "--action 2"),
        (["task", str(result), str(tmp_path / "none.json"), "--tool", "wrench"], "none.json"),
    ]
    for argv, expected in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and expected in err, (argv, err)
