"""Bad input never crashes and never silently lies.

Each test gives the command line something a user could plausibly get wrong and
checks the four things that matter: exit code 2, one line on stderr that names the
file or flag and the problem, no traceback, and no earlier file damaged (nor any
temporary file left behind). One section per class of mistake.
"""

import errno
import json
import os
import pathlib
import stat
import sys

import numpy as np
import pytest

from multiscope import files
from multiscope.arms import ARMS
from multiscope.cli import build_parser, main
from multiscope.cli.estimate_cmd import _config
from multiscope.episode import episode_from_dict, load_episode
from multiscope.errors import ConfigError, EpisodeError, MultiscopeError, OutputError
from multiscope.estimator.config import EstimatorConfig, config_from_dict


# ---------------------------------------------------------------------------------------------
# Helpers


def run(capsys, *argv):
    """``multiscope ARGV`` in-process: ``(exit code, stdout, stderr)``; argparse's own exits included."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def assert_user_error(result, *needles):
    """Exit code 2, exactly one stderr line holding every needle, no traceback; returns that line."""
    code, out, err = result
    assert code == 2, (code, out[-500:], err)
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert "Traceback" not in err and "Traceback" not in out
    for needle in needles:
        assert str(needle) in err, (needle, err)
    return err


def snapshot(folder):
    """Every file under ``folder`` with its bytes: to show that a failed command changed nothing."""
    return {p.relative_to(folder): p.read_bytes() for p in sorted(pathlib.Path(folder).rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def episode_dir(tmp_path_factory):
    """A simulated hex-key episode of 2 random pokes (episode.json, truth.json)."""
    pytest.importorskip("pybullet")
    out = tmp_path_factory.mktemp("episode")
    assert main(["simulate", "--tool", "hex_key", "--actions", "2", "--random-offset", "--seed", "5", "--out", str(out)]) == 0
    return out


@pytest.fixture
def episode_data(episode_dir):
    return json.loads((episode_dir / "episode.json").read_text())


def write_episode(path, data):
    path.write_text(json.dumps(data))
    return path


# ---------------------------------------------------------------------------------------------
# Writes


def test_simulate_out_that_cannot_be_a_folder(tmp_path, capsys):
    pytest.importorskip("pybullet")
    a_file = tmp_path / "results"
    a_file.write_text("earlier results\n")
    assert_user_error(run(capsys, "simulate", "--seed", "1", "--out", a_file), f"--out {a_file}", "is a file")
    assert_user_error(run(capsys, "simulate", "--seed", "1", "--out", a_file / "ep"), "lies under", "which is a file")
    (tmp_path / "ep").mkdir()
    (tmp_path / "ep" / "episode.json").mkdir()  # a folder where the episode file must go
    assert_user_error(run(capsys, "simulate", "--seed", "1", "--out", tmp_path / "ep"), "episode.json", "is a folder")
    assert snapshot(tmp_path) == {pathlib.Path("results"): b"earlier results\n"}


def test_an_output_never_overwrites_an_input(episode_dir, tmp_path, capsys):
    episode = tmp_path / "episode.json"
    episode.write_bytes((episode_dir / "episode.json").read_bytes())
    before = snapshot(tmp_path)
    for alias in (episode, tmp_path / "." / "episode.json"):
        code, out, err = run(capsys, "estimate", episode, "--out", alias)
        assert_user_error((code, out, err), f"--out {alias}", "the same file as the episode it reads")
    truth = episode_dir / "truth.json"
    assert_user_error(run(capsys, "evaluate", episode, truth, "--json", episode), "--json", "the result it reads")
    assert snapshot(tmp_path) == before


def test_a_huge_number_of_actions_is_refused_not_a_hang(tmp_path, capsys):
    assert_user_error(run(capsys, "simulate", "--seed", "1", "--actions", "1000000", "--out", tmp_path / "ep"),
                      "--actions", "1 to 100 actions", "1000000")
    assert_user_error(run(capsys, "trial", "--actions", "0"), "--actions", "got 0")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
def test_simulate_out_in_proc_is_refused_before_simulating(capsys):
    pytest.importorskip("pybullet")
    code, out, err = run(capsys, "simulate", "--seed", "1", "--out", "/proc/x")
    assert_user_error((code, out, err), "--out /proc/x", "cannot write in /proc")
    assert out == ""  # refused before any simulation


@pytest.mark.parametrize("command", [["tools"], ["segment", "wrench"], ["trial"], ["simulate", "--seed", "1", "--out", "EP"]])
@pytest.mark.parametrize("picture,needle", [("o/", "is a folder"), ("scene.xyz", "extension .xyz"),
                                            ("scene", "no extension"), ("FILE/scene.png", "is a file, not a folder")])
def test_pictures_are_checked_before_any_work(tmp_path, capsys, command, picture, needle):
    if command[0] in ("trial", "simulate"):
        pytest.importorskip("pybullet")
    (tmp_path / "o").mkdir()
    (tmp_path / "FILE").write_text("keep me")
    argv = [a.replace("EP", str(tmp_path / "ep")) for a in command]
    code, out, err = run(capsys, *argv, "--picture", tmp_path / picture if picture != "o/" else f"{tmp_path}/o/")
    assert_user_error((code, out, err), "--picture", needle)
    assert out == ""  # nothing listed, segmented, simulated or estimated first
    assert snapshot(tmp_path) == {pathlib.Path("FILE"): b"keep me"}  # no o/.png, no scene.png, no episode


def test_estimate_out_is_checked_before_estimating(episode_dir, tmp_path, capsys):
    (tmp_path / "a_file").write_text("x")
    for out_path, needle in ((tmp_path / "a_file" / "R.json", "is a file, not a folder"),
                             (tmp_path, "is a folder"), (f"{tmp_path}/new/", "is a folder")):
        code, out, err = run(capsys, "estimate", episode_dir / "episode.json", "--out", out_path)
        assert_user_error((code, out, err), "--out", needle)
        assert "action 1" not in out  # the estimator never ran
    assert not (tmp_path / "new").exists()


def test_folder_without_write_permission_is_refused(tmp_path, capsys, monkeypatch):
    def no_permission(*args, **kwargs):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    monkeypatch.setattr(files.tempfile, "mkstemp", no_permission)  # as in a read-only folder (root ignores chmod)
    code, out, err = run(capsys, "config", "--out", tmp_path / "c.yaml")
    assert_user_error((code, out, err), f"--out {tmp_path / 'c.yaml'}", f"cannot write in {tmp_path}", "Permission denied")
    assert out == "" and list(tmp_path.iterdir()) == []


def test_output_that_is_a_device_is_refused():
    with pytest.raises(OutputError, match="not a regular file"):
        files.check_output_file("/dev/null", "--out")


def _full_disk(monkeypatch, after_bytes=10):
    """Every write through pathlib writes ``after_bytes`` and then fails as on a full disk."""
    real = pathlib.Path.write_bytes

    def write_bytes(self, data):
        real(self, data[:after_bytes])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(pathlib.Path, "write_bytes", write_bytes)


def test_full_disk_keeps_the_earlier_file_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "episode.json"
    target.write_text('{"earlier": true}\n')
    _full_disk(monkeypatch)
    with pytest.raises(OutputError, match="No space left on device"):
        files.write_json(target, {"new": list(range(100))})
    assert snapshot(tmp_path) == {pathlib.Path("episode.json"): b'{"earlier": true}\n'}


def test_estimate_on_a_full_disk_keeps_the_earlier_result(episode_dir, tmp_path, capsys, monkeypatch):
    result = tmp_path / "R.json"
    assert run(capsys, "estimate", episode_dir / "episode.json", "--out", result, "--particles", "8",
               "--use-actions", "1")[0] == 0
    earlier = result.read_bytes()
    _full_disk(monkeypatch)
    code, out, err = run(capsys, "estimate", episode_dir / "episode.json", "--out", result, "--particles", "8",
                         "--use-actions", "1", "--seed", "9")
    assert_user_error((code, out, err), str(result), "cannot write", "No space left on device")
    assert snapshot(tmp_path) == {pathlib.Path("R.json"): earlier}
    json.loads(earlier)  # still a valid result


def test_data_that_cannot_be_json_never_touches_the_file(tmp_path):
    target = tmp_path / "R.json"
    target.write_text("earlier\n")
    with pytest.raises(ValueError):
        files.write_json(target, {"score": float("nan")})
    assert snapshot(tmp_path) == {pathlib.Path("R.json"): b"earlier\n"}


def test_written_files_get_ordinary_permissions(tmp_path):
    umask = os.umask(0o022)
    try:
        files.write_json(tmp_path / "new.json", {"a": 1})
        assert stat.S_IMODE((tmp_path / "new.json").stat().st_mode) == 0o644
        old = tmp_path / "old.json"
        old.write_text("{}")
        old.chmod(0o600)
        files.write_json(old, {"a": 2})
        assert stat.S_IMODE(old.stat().st_mode) == 0o600 and json.loads(old.read_text()) == {"a": 2}
    finally:
        os.umask(umask)


def test_episode_writer_leaves_no_tmp_file(episode_dir):
    names = sorted(p.name for p in episode_dir.iterdir())
    assert names == ["episode.json", "truth.json"]


# ---------------------------------------------------------------------------------------------
# Numbers and nesting in JSON


@pytest.mark.parametrize("text,needle", [
    ('{"format": "multiscope.episode", "version": ' + "9" * 400 + "}", "400-digit integer"),
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ("[" * 500 + "]" * 500, "nested too deeply"),  # parses, but no multiscope file nests so deep
    ('{"format": "multiscope.episode", "version": 1, "actions": [[[1e400]]]}', ""),
])
def test_inspect_huge_numbers_and_deep_nesting(tmp_path, capsys, text, needle):
    path = tmp_path / "episode.json"
    path.write_text(text)
    assert_user_error(run(capsys, "inspect", path), path, needle)
    assert path.read_text() == text


def test_evaluate_reads_its_result_with_the_same_checks(episode_dir, tmp_path, capsys):
    truth = episode_dir / "truth.json"
    binary = tmp_path / "binary.json"
    binary.write_bytes(bytes(range(256)))
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    empty = tmp_path / "empty.json"
    empty.write_text("  \n")
    assert_user_error(run(capsys, "evaluate", tmp_path, truth), tmp_path, "is a folder", "an estimate result file")
    assert_user_error(run(capsys, "evaluate", binary, truth), binary, "not a text file")
    assert_user_error(run(capsys, "evaluate", deep, truth), deep, "nested too deeply")
    assert_user_error(run(capsys, "evaluate", empty, truth), empty, "empty file")
    no_steps = tmp_path / "no_steps.json"
    no_steps.write_text(json.dumps({"format": "multiscope.estimate", "version": 2, "steps": []}))
    assert_user_error(run(capsys, "evaluate", no_steps, truth), no_steps, "steps: empty")


def test_a_ragged_or_overflowing_array_in_an_episode_names_the_field(episode_data):
    episode_data["actions"][0]["wrench"]["tool"] = [[1.0, 2.0], [3.0]]
    with pytest.raises(EpisodeError, match=r"actions\[0\]\.wrench\.tool: expected numbers of shape \[6\], got uneven"):
        episode_from_dict(episode_data, source="e.json")
    episode_data["actions"][0]["wrench"]["tool"] = [10**400, 0, 0, 0, 0, 0]
    with pytest.raises(EpisodeError, match=r"actions\[0\]\.wrench\.tool: a number too large for a float"):
        episode_from_dict(episode_data, source="e.json")


# ---------------------------------------------------------------------------------------------
# Settings


@pytest.mark.parametrize("command", [["segment", "wrench"], ["simulate", "--out", "X"], ["trial"],
                                     ["estimate", "E", "--out", "X"]])
def test_negative_seed_names_the_flag(tmp_path, capsys, command):
    argv = [a.replace("X", str(tmp_path / "x")).replace("E", str(tmp_path / "e.json")) for a in command]
    err = assert_user_error(run(capsys, *argv, "--seed", "-1"), "--seed", "got -1", "0 to 2**63 - 1")
    assert "usage:" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("flags,needles", [
    (["--particles", "0"], ["--particles", "2 to 4000", "got 0"]),
    (["--particles", "1"], ["--particles", "got 1"]),
    (["--particles", "99999"], ["--particles", "got 99999"]),
    (["--losses", ""], ["--losses ''", "letters from P, C, F, W, M"]),
    (["--losses", "PQ"], ["--losses 'PQ'"]),
    (["--noise", "1.5"], ["--noise", "[0, 1)", "1.5"]),
    (["--noise", "nan"], ["--noise", "nan"]),
    (["--offset", "0,0"], ["--offset", "three finite numbers"]),
])
def test_trial_flags_are_validated_before_any_work(tmp_path, capsys, flags, needles):
    pytest.importorskip("pybullet")
    code, out, err = run(capsys, "trial", "--json", tmp_path / "t.json", *flags)
    assert_user_error((code, out, err), *needles)
    assert "MultiSCOPE trial" not in out and not (tmp_path / "t.json").exists()


@pytest.mark.parametrize("text,needles", [
    ("elite_fraction: 2.0\n", ["elite_fraction = 2.0", "< 1"]),
    ("elite_fraction: 0.99\nn_opp: 4\n", ["elite_fraction = 0.99", "could never move"]),
    ("friction_angle_sigma_deg: 0\n", ["friction_angle_sigma_deg = 0", "> 0"]),
    ("n_penetration_points: 0\n", ["n_penetration_points = 0", ">= 1"]),
    ("n_opp: true\n", ["n_opp = True", "expected an integer"]),
    ("n_opp: 60.5\n", ["n_opp = 60.5", "expected an integer"]),
    ("noise_initial: [.nan, 0.004, 0.05]\n", ["noise_initial[0] = nan", "finite"]),
    ("noise_initial: [0.004, 0.004]\n", ["noise_initial = [0.004, 0.004]", "three numbers"]),
    ("noise_final: [0.1, 0.0004, 0.005]\n", ["noise_final[0] = 0.1", "larger than noise_initial[0]"]),
    ("sigma_force: 1e-3\n", ["sigma_force = '1e-3'", "expected a number", "write 1.0e-3"]),
    ("n_opp: '60'\n", ["n_opp = '60'", "remove the quotes"]),
    ("scale_force: 3e2\n", ["scale_force = '3e2'", "write 3.0e+2"]),
    ("sigma_force: 1.0e-300\n", ["sigma_force = 1e-300", ">= 1e-06"]),
    ("mu: -0.4\n", ["mu = -0.4", ">= 0.01"]),
    ("scale_contact: 1.0e+200\n", ["scale_contact = 1e+200", "<= 1000000"]),
    ("scope_steps: 1000000000\n", ["scope_steps = 1000000000", "<= 1000"]),
    ("losses: {memory: 'no'}\n", ["losses.memory = 'no'", "true or false"]),
    ("losses: {penetration: false, contact: false, force: false, wrench: false, memory: false}\n", ["every loss is off"]),
    ("clp_stay_fraction: 0.7\nclp_neighbour_fraction: 0.5\n", ["clp_stay_fraction + clp_neighbour_fraction", "more than 1"]),
    ("n_face: 12\nmax_clp: 10\n", ["n_face = 12", "more than max_clp = 10"]),
    ("losses: ''\n", ["losses ''", "letters"]),
    ("memory_mode: lines2\n", ["memory_mode = 'lines2'", "'cloud', 'lines' or 'both'"]),
    ("n_op: 40\n", ["unknown option n_op", "did you mean n_opp"]),
    ("seed: -3\n", ["seed = -3", ">= 0"]),
    ("- 1\n- 2\n", ["expected a mapping"]),
    ("n_opp: [unclosed\n", ["not valid YAML (line 2"]),
])
def test_config_values_that_would_crash_or_hang_are_refused(tmp_path, capsys, text, needles):
    path = tmp_path / "my.yaml"
    path.write_text(text)
    out = tmp_path / "printed.yaml"
    out.write_text("earlier\n")
    assert_user_error(run(capsys, "config", "--config", path, "--out", out), path, *needles)
    assert out.read_text() == "earlier\n"


def test_binary_folder_and_missing_config_files(tmp_path, capsys):
    binary = tmp_path / "c.yaml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    assert_user_error(run(capsys, "config", "--config", binary), binary, "not a text file")
    assert_user_error(run(capsys, "config", "--config", tmp_path), tmp_path, "is a folder, expected a configuration file")
    assert_user_error(run(capsys, "config", "--config", tmp_path / "none.yaml"), "configuration file not found")


# Each field of EstimatorConfig with a value of the wrong type, and one outside its range.
WRONG_TYPE = {int: "12", float: "0.5", bool: 1, str: 3, tuple: 0.004}
OUT_OF_RANGE = {
    "seed": -1, "n_opp": 1, "n_opp_search": 4001, "n_pairs_scored": 0, "scope_steps": 0, "cpf_steps_first": 1001,
    "cpf_steps": 0, "n_face": 97, "clp_init": "everywhere", "n_random_clp": 0, "clp_motion_radius": 0.0,
    "top_k_clp": 0, "mu": 0.0, "n_fc": 2, "sigma_force": 0.0, "sigma_torque": 1e9, "kappa": -1.0,
    "friction_angle_sigma_deg": 91.0, "eps_pp": -1, "scale_penetration": 0.0, "penetration_depth": -0.001,
    "scale_contact": 0.0, "scale_force": float("inf"), "scale_wrench": 0.0, "scale_memory": -1.0,
    "n_penetration_points": 0, "memory_mode": "all", "line_miss_penalty": -1.0, "noise_initial": [0.0, 0.004, 0.05],
    "noise_final": [0.0004, float("nan"), 0.005], "noise_action_decay": 0.0, "probe_noise_ratio": 0.0,
    "elite_fraction": 1.0, "resample_temperature": 0.5, "delta_c": 0.0, "dropout_noise_gain": 0.5, "estimate": "median",
    "losses": {"wrench": "yes"}, "min_contact_force": -0.1, "refine": "yes", "refine_modes": 0,
    "refine_line_sigma": 0.0, "refine_surface_sigma": 1.0, "refine_angle_sigma_deg": 0.0, "refine_robust_scale": 0.0,
    "refine_max_evaluations": 1, "refine_restart_residual": -1.0, "refine_restarts": -1, "refine_prior_starts": -1, "refine_accept_residual": 0.0, "refine_model": "likelihood", "refine_cone": "round",
    "clp_stay_fraction": 1.0, "clp_neighbour_fraction": -0.1, "max_clp": 0, "grasp_finger_grid": 0.0,
    "grasp_pad_grid": 0.5, "joint_search": "yes", "joint_search_from": 0, "joint_search_candidates": 9,
    "joint_search_iterations": 0, "joint_search_elite_fraction": 0.6, "joint_search_spread_first": 0.0,
    "joint_search_spread_last": 2.5, "joint_search_modes": 21, "joint_search_sample_spacing": 0.0001,
    "joint_search_line_shortlist": 0, "joint_search_penetration_weight": -1.0, "joint_search_margin": -0.5,
    "joint_search_contact_shortlist": 0, "joint_search_cone_shortlist": 0, "joint_search_slide_sigma": 0.0,
    "joint_search_penetration_tolerance": 0.02, "joint_search_penetration_points": 0, "refine_restart_evaluations": 0,
    "mode_separation": [0.003, 0.0, 0.05], "covariance_floor": [0.0005, 0.0005, -0.01],
    "consistency_alpha": 0.6, "filter_belief": "always", "free_space": "yes", "free_space_tolerance": -0.001,
    "free_space_sigma": 0.0, "free_space_step": 0.0,
}


def test_every_config_field_is_checked_by_type_and_range():
    import dataclasses

    fields = [f.name for f in dataclasses.fields(EstimatorConfig)]
    assert set(OUT_OF_RANGE) == set(fields)  # a new field needs its bad value here
    defaults = EstimatorConfig().to_dict()
    for name in fields:
        kind = type(defaults[name]) if not isinstance(defaults[name], (list, dict)) else tuple
        bad_type = {"losses": 7, "clp_init": 3, "memory_mode": 3, "estimate": 3}.get(name, WRONG_TYPE.get(kind, "x"))
        for bad in (bad_type, OUT_OF_RANGE[name]):
            with pytest.raises(ConfigError) as info:
                config_from_dict({name: bad}, where="my.yaml")
            message = str(info.value)
            assert message.startswith(f"my.yaml: {name}") and "\n" not in message, (name, bad, message)
    # The same checks guard a config built in Python, when the estimator validates it.
    with pytest.raises(ConfigError, match=r"config: n_opp = 0: expected >= 2"):
        EstimatorConfig(n_opp=0).validate()


def test_config_seed_is_kept_unless_seed_is_given(tmp_path):
    path = tmp_path / "my.yaml"
    path.write_text("seed: 7\nn_opp: 30\n")
    parser = build_parser()
    base = ["estimate", "ep.json", "--out", "r.json", "--config", str(path)]
    assert _config(parser.parse_args(base)).seed == 7
    assert _config(parser.parse_args([*base, "--seed", "3"])).seed == 3
    assert _config(parser.parse_args([*base, "--particles", "20"])).n_opp == 20
    assert _config(parser.parse_args(base)).n_opp == 30
    assert _config(parser.parse_args(["estimate", "ep.json", "--out", "r.json"])).seed == 0


# ---------------------------------------------------------------------------------------------
# Implausible episodes


def _with_covariance(data, matrix):
    for action in data["actions"]:
        action["sensor_covariance"] = {arm: matrix.tolist() for arm in ARMS}
    return data


@pytest.mark.parametrize("matrix,needles", [
    (1e-300 * np.eye(6), ["implausibly small", "1e-150"]),
    (1e300 * np.eye(6), ["implausibly large", "1e+150"]),
    (np.diag([0.01] * 5 + [0.0]), ["singular", "positive definite"]),
    (np.diag([0.01] * 5 + [-0.01]), ["not positive semi-definite"]),
    (np.array([[0.01 if i == j else (0.001 if (i, j) == (0, 1) else 0.0) for j in range(6)] for i in range(6)]),
     ["not symmetric"]),
])
def test_implausible_sensor_covariance_is_refused_by_inspect_and_estimate(episode_data, tmp_path, capsys, matrix, needles):
    path = write_episode(tmp_path / "episode.json", _with_covariance(episode_data, matrix))
    field = "actions[0].sensor_covariance.tool"
    assert_user_error(run(capsys, "inspect", path), path, field, *needles)
    code, out, err = run(capsys, "estimate", path, "--out", tmp_path / "R.json")
    assert_user_error((code, out, err), path, field)
    assert not (tmp_path / "R.json").exists()


def test_arm_bases_far_apart_are_refused(episode_data, tmp_path, capsys):
    far = json.loads(json.dumps(episode_data))
    far["robot"]["arms"]["probe"]["base_pose_W"]["xyz"][0] = 1e6
    path = write_episode(tmp_path / "far.json", far)
    assert_user_error(run(capsys, "inspect", path), "robot.arms.probe.base_pose_W.xyz", "expected metres, at most 10 m")

    # Bases 3 m apart pass the robot's own check, but then the objects cannot touch.
    apart = json.loads(json.dumps(episode_data))
    apart["robot"]["arms"]["probe"]["base_pose_W"]["xyz"][0] += 3.0
    path = write_episode(tmp_path / "apart.json", apart)
    for command in (["inspect", path], ["estimate", path, "--out", tmp_path / "R.json"]):
        code, out, err = run(capsys, *command)
        assert_user_error((code, out, err), path, "actions[0]: the hands are", "cannot touch", "base_pose_W")
        assert "action 1:" not in out
    assert not (tmp_path / "R.json").exists()


@pytest.mark.parametrize("objects,needles", [
    ({"tool": {"name": "hammer", "mesh": None, "scale": 1.0}}, ["objects.tool.name", "unknown object 'hammer'", "wrench"]),
    ({"probe": {"name": "x.stl", "mesh": None, "scale": 1.0}}, ["objects.probe.name", "unknown object 'x.stl'"]),
    ({"tool": {"name": "part", "mesh": "meshes/part.stl", "scale": 1.0}}, ["objects.tool.mesh", "part.stl", "no such file"]),
])
def test_objects_estimate_cannot_load_fail_inspect(episode_data, tmp_path, capsys, objects, needles):
    episode_data["objects"].update(objects)
    path = write_episode(tmp_path / "episode.json", episode_data)
    assert_user_error(run(capsys, "inspect", path), path, *needles)
    assert_user_error(run(capsys, "estimate", path, "--out", tmp_path / "R.json"), path, *needles)


def test_inspect_says_ready_for_a_good_episode(episode_dir, capsys):
    code, out, err = run(capsys, "inspect", episode_dir / "episode.json", "--truth", episode_dir / "truth.json")
    assert code == 0 and err == ""
    assert "valid episode, 2 actions" in out and out.rstrip().endswith(f"ready for `multiscope estimate {episode_dir / 'episode.json'}`")


def test_result_says_when_the_data_fit_no_pose(episode_dir, episode_data, tmp_path, capsys):
    good = tmp_path / "good.json"
    code, out, err = run(capsys, "estimate", episode_dir / "episode.json", "--out", good, "--particles", "16")
    assert code == 0 and err == ""
    fit = json.loads(good.read_text())["fit"]
    assert fit["fits"] is True and fit["actions"] == 2 and fit["score_per_action"] < fit["limit_per_action"] == 20.0
    assert json.loads(good.read_text())["warnings"] == []

    # Wrenches no poke of these objects can make: random, and large (each force 3 N: the two arms feel one
    # contact's size, or the episode is refused before any estimate).
    rng = np.random.default_rng(0)
    for action in episode_data["actions"]:
        for arm in ARMS:
            wrench = rng.normal(size=6) * 2.0
            wrench[:3] *= 3.0 / np.linalg.norm(wrench[:3])
            action["wrench"][arm] = wrench.tolist()
    path = write_episode(tmp_path / "random.json", episode_data)
    bad = tmp_path / "bad.json"
    code, out, err = run(capsys, "estimate", path, "--out", bad, "--particles", "16")
    assert code == 0
    assert err.count("\n") == 1 and err.startswith("multiscope estimate: warning: the data fit no pose well"), err
    record = json.loads(bad.read_text())
    assert record["fit"]["fits"] is False and record["fit"]["score_per_action"] > 20.0
    assert record["warnings"] == [record["fit"]["warning"]] and "far above the 20" in record["warnings"][0]


def test_fit_report_of_an_infinite_score_is_valid_json():
    from types import SimpleNamespace

    from multiscope.estimator.api import fit_report

    report = fit_report([SimpleNamespace(score=float("inf"))])
    assert report["fits"] is False and report["score"] is None and "no valid grasp" in report["warning"]
    json.dumps(report, allow_nan=False)
    assert fit_report([SimpleNamespace(score=3.0), SimpleNamespace(score=30.0)])["score_per_action"] == 15.0


# ---------------------------------------------------------------------------------------------
# Meshes across commands


@pytest.fixture(scope="module")
def mesh_project(tmp_path_factory):
    """A project folder with the pawl as a user's STL in millimetres, under mesh/."""
    from multiscope.models import load_model

    root = tmp_path_factory.mktemp("project")
    (root / "mesh").mkdir()
    mesh = load_model("pawl").mesh.copy()
    mesh.apply_scale(1000.0)
    mesh.export(root / "mesh" / "part.stl")
    return root


def test_a_relative_mesh_given_to_simulate_is_found_by_estimate(mesh_project, tmp_path, capsys, monkeypatch):
    pytest.importorskip("pybullet")
    monkeypatch.chdir(mesh_project)
    code, out, err = run(capsys, "simulate", "--tool", "mesh/part.stl", "--units", "mm", "--actions", "1",
                         "--seed", "1", "--out", "ep")
    assert code == 0, err
    stored = json.loads((mesh_project / "ep" / "episode.json").read_text())["objects"]["tool"]
    assert stored == {"name": "part", "mesh": "../mesh/part.stl", "scale": 0.001}

    monkeypatch.chdir(tmp_path)  # somewhere else entirely
    episode = mesh_project / "ep" / "episode.json"
    assert load_episode(episode).objects["tool"].mesh == str(mesh_project / "mesh" / "part.stl")
    code, out, err = run(capsys, "inspect", episode)
    assert code == 0 and "ready for" in out, err
    code, out, err = run(capsys, "estimate", episode, "--out", "R.json", "--particles", "8")
    assert code == 0 and err == "", err
    assert "tool part" in out and json.loads((tmp_path / "R.json").read_text())["steps"][0]["action"] == 0

    # The episode folder moved together with its meshes still works.
    moved = tmp_path / "moved"
    (moved / "mesh").mkdir(parents=True)
    (moved / "mesh" / "part.stl").write_bytes((mesh_project / "mesh" / "part.stl").read_bytes())
    (moved / "ep").mkdir()
    (moved / "ep" / "episode.json").write_bytes(episode.read_bytes())
    assert load_episode(moved / "ep" / "episode.json").objects["tool"].mesh == str(moved / "mesh" / "part.stl")


def test_a_cached_model_names_the_file_it_was_loaded_from(mesh_project, tmp_path):
    from multiscope.models import load_model

    copy = tmp_path / "other_name.stl"
    copy.write_bytes((mesh_project / "mesh" / "part.stl").read_bytes())
    first = load_model(str(mesh_project / "mesh" / "part.stl"), units="mm")
    second = load_model(str(copy), units="mm")  # the same bytes: a cache hit
    assert second.surface_points is first.surface_points
    assert (second.name, second.info["source"], second.info["path"]) == ("other_name", str(copy), str(copy))
    assert first.info["path"] == str(mesh_project / "mesh" / "part.stl")


def test_units_on_simulate_are_for_mesh_files(capsys, tmp_path):
    pytest.importorskip("pybullet")
    assert_user_error(run(capsys, "simulate", "--units", "mm", "--seed", "1", "--out", tmp_path / "ep"),
                      "--units/--scale are for mesh files", "--tool wrench")
    assert_user_error(run(capsys, "simulate", "--scale", "-2", "--seed", "1", "--out", tmp_path / "ep"), "--scale", "-2")
    assert not (tmp_path / "ep").exists()


def test_a_mesh_over_pybullets_limit_is_simplified_for_the_simulator():
    pytest.importorskip("pybullet")
    import trimesh

    from multiscope.models.mesh_io import ModelWarning
    from multiscope.sim._pybullet import connect_direct, p
    from multiscope.sim.shapes import MAX_INDICES, fits_pybullet, pybullet_mesh

    sphere = trimesh.creation.icosphere(subdivisions=7, radius=0.05)  # 327 680 triangles
    assert not fits_pybullet(len(sphere.vertices), len(sphere.faces))
    with pytest.warns(ModelWarning, match=rf"big: 327680 triangles are more than PyBullet takes \({MAX_INDICES // 3}\)"):
        vertices, faces = pybullet_mesh(sphere, "big")
    assert fits_pybullet(len(vertices), len(faces)) and len(faces) > 100_000
    radii = np.linalg.norm(vertices, axis=1)
    assert np.allclose(radii, 0.05, atol=5e-4)  # within a cluster of the true surface
    assert trimesh.Trimesh(vertices, faces).area == pytest.approx(sphere.area, rel=1e-3)
    client = connect_direct()
    try:
        assert p.createVisualShape(p.GEOM_MESH, vertices=vertices.tolist(), indices=faces.reshape(-1).tolist(),
                                   physicsClientId=client) >= 0
        assert p.createCollisionShape(p.GEOM_MESH, vertices=vertices.tolist(), physicsClientId=client) >= 0
    finally:
        p.disconnect(physicsClientId=client)
    small = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    v, f = pybullet_mesh(small)
    assert np.array_equal(v, small.vertices) and np.array_equal(f, small.faces)


# ---------------------------------------------------------------------------------------------
# Messages


def test_picture_action_out_of_range_writes_nothing(tmp_path, capsys):
    pytest.importorskip("pybullet")
    assert_user_error(run(capsys, "simulate", "--seed", "1", "--out", tmp_path / "ep", "--picture-action", "0"),
                      "--picture-action", "got 0")
    code, out, err = run(capsys, "simulate", "--seed", "1", "--out", tmp_path / "ep", "--picture", tmp_path / "s.png",
                         "--picture-action", "7")
    assert_user_error((code, out, err), "--picture-action 7", "the episode has 5 actions", "1..5")
    assert "action -1" not in err and list(tmp_path.iterdir()) == []
    assert_user_error(run(capsys, "simulate", "--seed", "1", "--actions", "2", "--out", tmp_path / "ep",
                          "--picture-action", "3"), "--picture-action 3", "2 actions")


def test_messages_use_good_grammar(tmp_path, capsys):
    err = assert_user_error(run(capsys, "inspect", tmp_path), "is a folder, expected an episode file")
    assert " a episode" not in err
    assert_user_error(run(capsys, "inspect", tmp_path / "none.json"), "episode file not found")


def test_argparse_errors_are_one_line(capsys):
    err = assert_user_error(run(capsys, "estimate", "e.json", "--idle-timeout", "-1"), "multiscope estimate: error:",
                            "--idle-timeout", "see multiscope estimate --help")
    assert "usage:" not in err
    assert_user_error(run(capsys, "estimate"), "give an episode file, or --follow DIR")
    assert_user_error(run(capsys, "estimate", "e.json"), "--out", "required")
    assert_user_error(run(capsys, "no-such-command"), "invalid choice")


# ---------------------------------------------------------------------------------------------
# An uncaught exception is a bug, said in one line with where the trace went


def test_a_bug_is_one_line_with_the_saved_trace(tmp_path, capsys, monkeypatch):
    from multiscope.cli import models_cmd

    def broken(args):
        raise RuntimeError("something inside went wrong\nsecond line")

    monkeypatch.setenv("MULTISCOPE_CRASH_DIR", str(tmp_path / "crashes"))
    monkeypatch.setattr(models_cmd, "run_tools", broken)
    code, out, err = run(capsys, "tools")
    assert code == 1
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("multiscope tools: internal error (a bug in multiscope; please report it): "
                          "RuntimeError: something inside went wrong second line; the full trace is in ")
    (report,) = (tmp_path / "crashes").iterdir()
    assert str(report) in err
    text = report.read_text()
    assert "Traceback (most recent call last)" in text and "in broken" in text and "command line: multiscope tools" in text


def test_a_warning_from_any_library_is_one_line(capsys, monkeypatch):
    import warnings

    from multiscope.cli import models_cmd

    def noisy(args):
        warnings.warn("overflow encountered\nin exp", RuntimeWarning)
        return 0

    monkeypatch.setattr(models_cmd, "run_tools", noisy)
    code, out, err = run(capsys, "tools")
    assert code == 0 and err == "multiscope tools: warning: RuntimeWarning: overflow encountered in exp\n"


def test_every_multiscope_error_is_a_one_line_message():
    for cls in (ConfigError, EpisodeError, OutputError):
        assert issubclass(cls, MultiscopeError)
