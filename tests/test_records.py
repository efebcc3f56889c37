"""The typed records (estimate result, trial record): exact round trips, the JSON the code wrote before
(tests/data/old_records.json, written by the code before the records were typed), the frames a robot reads,
their readers' one-line errors, and ``multiscope export``."""

import json
from pathlib import Path

import numpy as np
import pytest

from fingerprint import fingerprint

from multiscope.arms import ARMS
from multiscope.cli import main
from multiscope.estimator import fast_paths
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.result import EstimateResult, load_result
from multiscope.experiments.record import TrialRecord
from multiscope.robot.config import load_robot_config

OLD = json.loads((Path(__file__).parent / "data" / "old_records.json").read_text())


def _one_line(capsys, argv, *needles):
    assert main([str(a) for a in argv]) == 2, argv
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for needle in needles:
        assert str(needle) in err, (needle, err)
    return err


def _fresh_result():
    from multiscope.episode import episode_from_dict
    from multiscope.estimator.api import estimate_episode
    from multiscope.estimator.credible import Tolerance
    from multiscope.models import load_model

    unchanged = json.loads((Path(__file__).parent / "data" / "unchanged.json").read_text())
    case = unchanged["cases"][OLD["estimate"]["case"]]
    episode = episode_from_dict(case["episode"])
    models = {"tool": load_model("wrench"), "probe": load_model("probe")}
    # The fit test (estimator/consistency.py), the misses' evidence and the line shortlist's 400 came after these
    # were recorded: with the old settings, the records are the old ones.
    config = EstimatorConfig(seed=case["seed"], consistency_alpha=0.0, free_space=False, joint_search_line_shortlist=96,
                             **unchanged["config"])
    # The numpy references: the arithmetic these were recorded with (multiscope/estimator/fast_paths.py).
    fast_paths.ENABLED = False
    try:
        estimates, driver = estimate_episode(episode, models, config)
    finally:
        fast_paths.ENABLED = True
    return EstimateResult.from_estimates(estimates, config, tolerance=Tolerance(*OLD["estimate"]["tolerance"]),
                                         robot=episode.robot_config(), skipped=driver.skipped,
                                         episode="episode.json")


@pytest.fixture(scope="module")
def fresh_result():
    return _fresh_result()


def _without_new_keys(record: dict) -> dict:
    """A record without what the fit test added after the old records were written: each step's ``fit``
    (a trial record), the result's ``fit.chi2_test`` and the configuration's ``consistency_alpha`` and
    ``filter_belief``; and the configuration's keys for misses as evidence (``free_space*``)."""
    out = json.loads(json.dumps(record))
    for step in out.get("steps", []):
        step.pop("fit", None)
    out.get("fit", {}).pop("chi2_test", None)
    for key in ("consistency_alpha", "filter_belief", "free_space", "free_space_tolerance", "free_space_sigma",
                "free_space_step"):
        out.get("config", {}).pop(key, None)
    return out


def _without_frames(record: dict) -> dict:
    """A version 3 result as version 2 wrote it: no E_T_O or ee_T_O."""
    out = _without_new_keys(record)
    out["version"] = 2
    for entry in [s[arm] for s in out["steps"] for arm in ARMS] + [out["final"][arm] for arm in ARMS]:
        entry.pop("E_T_O")
        entry.pop("ee_T_O")
    return out


def test_an_old_result_reads_and_writes_back_to_the_same_text():
    old = OLD["estimate"]["result"]
    result = EstimateResult.from_dict(old, "old.json")
    assert result.version == 2 and result.to_dict() == old
    assert json.dumps(result.to_dict(), indent=1) == json.dumps(old, indent=1)  # the keys' order too
    assert EstimateResult.from_dict(result.to_dict(), "again") == result


def test_a_fresh_result_round_trips_and_is_the_old_json_plus_its_frames(fresh_result):
    record = fresh_result.to_dict()
    assert EstimateResult.from_dict(record, "fresh") == fresh_result
    assert EstimateResult.from_dict(json.loads(json.dumps(record)), "fresh") == fresh_result
    if fingerprint() != OLD["fingerprint"]:
        pytest.skip("recorded in another numeric environment (tests/fingerprint.py): bit-for-bit holds only in one")
    from multiscope.experiments.runner import comparable

    assert json.dumps(comparable(_without_frames(record)), indent=1) == \
        json.dumps(comparable(OLD["estimate"]["result"]), indent=1)


def test_the_quaternions_are_the_estimate_to_1e_12(fresh_result):
    """Recomputed here without scipy: E_T_O = [R_y(theta), (x, 0, z)], the quaternion's matrix by formula."""
    robot = load_robot_config()

    def quat_matrix(q):
        x, y, z, w = q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])

    entries = [s.arm(arm) for s in fresh_result.steps for arm in ARMS] + [fresh_result.final.arm(a) for a in ARMS]
    for i, entry in enumerate(entries):
        arm = ARMS[i % 2]
        x, z, theta = entry.estimate
        E_T_O = np.eye(4)
        E_T_O[:3, :3] = [[np.cos(theta), 0, np.sin(theta)], [0, 1, 0], [-np.sin(theta), 0, np.cos(theta)]]
        E_T_O[:3, 3] = [x, 0, z]
        q = np.array(entry.E_T_O.quaternion)
        assert abs(np.linalg.norm(q) - 1) < 1e-12 and q[3] >= 0
        np.testing.assert_allclose(quat_matrix(q), E_T_O[:3, :3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(entry.E_T_O.xyz, E_T_O[:3, 3], rtol=0, atol=1e-12)
        ee_T_O = robot.arm(arm).ee_T_E @ E_T_O
        assert entry.ee_T_O.parent == "panda_hand" and entry.ee_T_O.child == f"{arm}_object"
        np.testing.assert_allclose(quat_matrix(entry.ee_T_O.quaternion), ee_T_O[:3, :3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(entry.ee_T_O.xyz, ee_T_O[:3, 3], rtol=0, atol=1e-12)


def test_a_trial_record_reads_back_exactly_and_a_fresh_one_is_the_old_json(monkeypatch):
    pytest.importorskip("pybullet")
    monkeypatch.setattr(fast_paths, "ENABLED", False)  # the numpy references: the arithmetic of the old record
    from multiscope.experiments.runner import comparable
    from multiscope.experiments.trial import TrialSpec, run_trial

    old = OLD["trial"]["record"]
    record = TrialRecord.from_dict(old, "old.json")
    assert json.dumps(record.to_dict(), indent=1) == json.dumps(old, indent=1)
    assert TrialRecord.from_dict(record.to_dict(), "again") == record
    fresh = run_trial(TrialSpec(**OLD["trial"]["spec"]),
                      EstimatorConfig(seed=0, consistency_alpha=0.0, free_space=False, joint_search_line_shortlist=96,
                                      **OLD["trial"]["config"]))
    typed = TrialRecord.from_dict(fresh, "fresh")
    assert typed.to_dict() == fresh and TrialRecord.from_dict(typed.to_dict(), "fresh") == typed
    if fingerprint() != OLD["fingerprint"]:
        pytest.skip("recorded in another numeric environment (tests/fingerprint.py): bit-for-bit holds only in one")
    assert json.dumps(comparable(_without_new_keys(fresh)), indent=1) == \
        json.dumps(comparable(_without_new_keys(old)), indent=1)


@pytest.mark.parametrize("edit, needles", [
    (lambda r: r["steps"][1].update(action=r["steps"][0]["action"]), ["steps[1].action", "repeats"]),
    (lambda r: r["steps"][0]["tool"].update(estimate=[0.0, 1e6, 0.0]), ["steps[0].tool.estimate", "beyond"]),
    (lambda r: r["steps"][0]["tool"]["E_T_O"].update(quaternion=[0.0, 0.6, 0.0, 0.8]), ["steps[0].tool.E_T_O"]),
    (lambda r: r["steps"][0]["tool"]["E_T_O"].update(quaternion=[0.0, 1.0, 0.0, 1.0]), ["unit quaternion"]),
    (lambda r: r["final"]["probe"].pop("ee_T_O"), ["final.probe.ee_T_O: missing"]),
    (lambda r: r["steps"][0]["probe"].update(covariance=[[1.0, 0.0, 0.0]] * 3), ["positive definite"]),
    (lambda r: r["steps"][0].update(runtime_s=float("inf")), ["steps[0].runtime_s"]),
    (lambda r: r["final"]["tool"].update(estimate=[0.0, 0.0, 0.1]), ["final.tool.E_T_O", "away from the estimate"]),
    (lambda r: [r["final"]["tool"].update(estimate=[0.0, 0.0, 0.1]), r.update(version=2)] and
     [r["final"][a].pop(k) for a in ARMS for k in ("E_T_O", "ee_T_O")] and
     [s[a].pop(k) for s in r["steps"] for a in ARMS for k in ("E_T_O", "ee_T_O")],
     ["final.tool.estimate", "last step"]),
])
def test_the_result_reader_names_the_file_and_field(fresh_result, tmp_path, edit, needles):
    from multiscope.errors import ResultError

    record = fresh_result.to_dict()
    edit(record)
    path = tmp_path / "r.json"
    path.write_text(json.dumps(record))
    with pytest.raises(ResultError) as info:
        load_result(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: ")
    for needle in needles:
        assert needle in message, (needle, message)


def test_the_trial_reader_names_the_field():
    from multiscope.errors import RecordError

    old = json.loads(json.dumps(OLD["trial"]["record"]))
    old["steps"][0]["tool"]["particles"][0] = [0.0, "x", 0.0]
    with pytest.raises(RecordError, match=r"^t.json: steps\[0\].tool.particles: "):
        TrialRecord.from_dict(old, "t.json")
    old = json.loads(json.dumps(OLD["trial"]["record"]))
    old["final"]["probe"]["estimate"] = [0.0, 0.0, 0.5]
    with pytest.raises(RecordError, match="final.probe.estimate: .* is not the last step's"):
        TrialRecord.from_dict(old, "t.json")


# ---------------------------------------------------------------------------------------------
# multiscope export


@pytest.fixture()
def result_file(fresh_result, tmp_path):
    path = tmp_path / "result.json"
    path.write_text(json.dumps(fresh_result.to_dict(), indent=1))
    return path


def _read_tf(path: Path, ros: int) -> list:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    with AnyReader([path], default_typestore=store) as reader:
        connections = [c for c in reader.connections if c.topic == "/tf_static"]
        assert [c.msgtype for c in connections] == ["tf2_msgs/msg/TFMessage"]
        messages = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=connections)]
    assert len(messages) == 1
    return [(t.header.frame_id, t.child_frame_id, [t.transform.translation.x, t.transform.translation.y,
                                                     t.transform.translation.z],
             [t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w])
            for t in messages[0].transforms]


@pytest.mark.parametrize("ros", [1, 2])
def test_export_writes_a_tf_static_bag_that_reads_back_to_the_final_frames(fresh_result, result_file, tmp_path,
                                                                           capsys, ros):
    out = tmp_path / ("objects.bag" if ros == 1 else "objects_tf")
    assert main(["export", str(result_file), "--tf-bag", str(out), "--ros", str(ros)]) == 0
    assert "wrote" in capsys.readouterr().out
    got = _read_tf(out, ros)
    want = [(f.parent, f.child, f.xyz, f.quaternion) for f in (fresh_result.final.arm(a).ee_T_O for a in ARMS)]
    assert got == want  # bit for bit: doubles written as they are in the result
    assert [g[:2] for g in got] == [("panda_hand", "tool_object"), ("panda_hand", "probe_object")]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left behind


def test_export_writes_a_yaml_a_launch_file_reads(fresh_result, result_file, tmp_path, capsys):
    import yaml

    out = tmp_path / "objects.yaml"
    assert main(["export", str(result_file), "--yaml", str(out)]) == 0
    data = yaml.safe_load(out.read_text())
    for arm in ARMS:
        frame = fresh_result.final.arm(arm).ee_T_O
        assert data["objects"][arm] == {"parent": frame.parent, "child": frame.child, "xyz": frame.xyz,
                                        "quaternion": frame.quaternion}


def test_export_refuses_bad_input_in_one_line(result_file, tmp_path, capsys):
    truncated = tmp_path / "cut.json"
    truncated.write_text(result_file.read_text()[:500])
    other = tmp_path / "truth.json"
    other.write_text(json.dumps({"format": "multiscope.truth", "version": 1}))
    old = tmp_path / "v2.json"
    old.write_text(json.dumps(OLD["estimate"]["result"]))
    bag = tmp_path / "o.bag"
    _one_line(capsys, ["export", truncated, "--yaml", tmp_path / "o.yaml"], truncated, "truncated")
    _one_line(capsys, ["export", other, "--yaml", tmp_path / "o.yaml"], other, "format", "multiscope.estimate")
    _one_line(capsys, ["export", old, "--tf-bag", bag, "--ros", "1"], old, "version: 2", "estimate the episode again")
    _one_line(capsys, ["export", result_file, "--yaml", result_file], "--yaml", "the result it reads")
    _one_line(capsys, ["export", result_file, "--tf-bag", result_file, "--ros", "1"], "--tf-bag",
              "the result it reads")
    _one_line(capsys, ["export", result_file, "--tf-bag", bag], "--ros")
    _one_line(capsys, ["export", result_file], "--tf-bag", "--yaml")
    _one_line(capsys, ["export", tmp_path / "none.json", "--yaml", tmp_path / "o.yaml"], "none.json")
    assert not bag.exists() and not (tmp_path / "o.yaml").exists()
    assert json.loads(result_file.read_text())["format"] == "multiscope.estimate"
