"""A simulated trial end to end (simulator + estimator + evaluation), and its command line."""

import json

import numpy as np
import pytest

pytest.importorskip("pybullet")

from multiscope.cli import main
from multiscope.estimator.config import EstimatorConfig
from multiscope.experiments.evaluate import pose_errors
from multiscope.experiments.trial import TrialSpec, run_trial


def test_wrench_trial_ends_much_closer_than_the_prior_spread():
    spec = TrialSpec(tool="wrench", seed=7, random_offset=True)
    record = run_trial(spec, EstimatorConfig(seed=7))
    assert len(record["steps"]) == 5
    for arm in ("tool", "probe"):
        truth = np.array(record["truth"][arm])
        prior_err = np.mean([pose_errors(p, truth)[0] for p in record["initial"][arm]])
        prior_rot = np.mean([abs(pose_errors(p, truth)[1]) for p in record["initial"][arm]])
        final = record["final"][arm]
        # The record's errors are the estimate's, recomputed here from the numbers it holds.
        assert final["trans_err_cm"] == pytest.approx(pose_errors(np.array(final["estimate"]), truth)[0])
        assert final["trans_err_cm"] < 0.3 * prior_err, (arm, final, prior_err)
        assert abs(final["rot_err_deg"]) < 0.3 * prior_rot, (arm, final, prior_rot)
    # The bolt task, redone here from the record's final estimate and truth, gives the recorded outcome.
    from multiscope.models import load_model
    from multiscope.task import task_for_trial

    outcome = task_for_trial(load_model("wrench"), np.array(record["final"]["tool"]["estimate"]),
                             np.array(record["truth"]["tool"]))
    assert isinstance(record["task_success"], bool) and record["task_success"] == outcome.success
    assert record["task"]["reason"] == outcome.reason


def test_trial_command_prints_errors_and_writes_json_and_picture(tmp_path, capsys):
    out_json, out_png = tmp_path / "t.json", tmp_path / "t.png"
    code = main(["trial", "--tool", "pawl", "--seed", "1", "--random-offset", "--use-actions", "1,2",
                 "--particles", "16", "--json", str(out_json), "--picture", str(out_png)])
    assert code == 0
    text = capsys.readouterr().out
    assert "final  tool" in text and "probe" in text
    record = json.loads(out_json.read_text())
    assert record["format"] == "multiscope.trial" and len(record["steps"]) == 2
    for key in ("truth", "steps", "final", "runtime_s", "config"):
        assert key in record
    assert set(record["steps"][0]["tool"]) >= {"estimate", "trans_err_cm", "rot_err_deg"}
    assert record["task_success"] is None and record["task"] is None  # the pawl has no task
    assert "task   none for pawl" in text
    assert out_png.read_bytes()[:4] == b"\x89PNG" and out_png.stat().st_size > 20_000


def test_trial_command_rejects_bad_input_with_exit_2(tmp_path, capsys):
    assert main(["trial", "--tool", "no_such_tool", "--seed", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no_such_tool" in err
    assert main(["trial", "--offset", "0,0,0", "--random-offset"]) == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("n_opp: -3\n")
    assert main(["trial", "--config", str(bad)]) == 2
    assert "n_opp" in capsys.readouterr().err


def test_a_users_tool_gets_seeded_random_pokes(tmp_path):
    from multiscope.models import load_model

    path = tmp_path / "wrench.stl"  # named like a built-in, but a user's mesh: no named set
    load_model("pawl").mesh.export(path)
    first = run_trial(TrialSpec(tool=str(path), seed=4, use_actions=[0, 1]), EstimatorConfig(seed=4, n_opp=12, scope_steps=3))
    again = run_trial(TrialSpec(tool=str(path), seed=4, use_actions=[0, 1]), EstimatorConfig(seed=4, n_opp=12, scope_steps=3))
    # Chosen for the mesh from its outline: faces first, a corner for the probe's side later.
    assert len(first["actions"]) == 2 and all(name.startswith(("face_", "corner_")) for name in first["actions"])
    assert first["actions"] == again["actions"]
    assert first["final"]["tool"]["estimate"] == again["final"]["tool"]["estimate"]
