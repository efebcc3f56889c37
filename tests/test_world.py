"""The world apart from the model (multiscope.sim.world_spec, multiscope.sim.mismatch).

- ``ideal`` is no world at all, to the bit (the episode, the truth, a trial's key);
- each source, switched on alone, changes the truth or the recording as its text says, and nothing else;
- the session's inputs (the episode) never hold a draw, and are the same whatever the world says of what
  a robot cannot measure;
- a world file's errors are one line naming the file and the key.
"""

import copy
import json

import numpy as np
import pytest

from multiscope.errors import ConfigError
from multiscope.sim.world_spec import OPTIONAL, SOURCES, WorldSpec, load_world, world_from_dict

pytest.importorskip("pybullet")

from multiscope.episode import episode_to_dict  # noqa: E402
from multiscope.experiments.simulated import simulate_episode  # noqa: E402
from multiscope.models import load_model  # noqa: E402
from multiscope.sim.mismatch import draw_world, offset_vertices, true_model  # noqa: E402

MODELS = {"tool": load_model("wrench"), "probe": load_model("probe")}
SEED = 5
POKES = 3


def _world(**sources) -> WorldSpec:
    """A world with the given sources on (their magnitudes given), every other off."""
    data = {"format": "multiscope.world", "version": 1, "name": "test"}
    data.update({name: {"enabled": True, **values} for name, values in sources.items()})
    return world_from_dict(data, "test.yaml")


def _simulate(world=None, seed=SEED, noise=0.0, random_offset=True):
    return simulate_episode(MODELS["tool"], MODELS["probe"], random_offset=random_offset, seed=seed, aim="nominal",
                            noise=noise, max_pokes=POKES, world=world)


@pytest.fixture(scope="module")
def ideal():
    return _simulate()


def _same_truth(a, b):
    assert {k: v.tolist() for k, v in a.poses.items()} == {k: v.tolist() for k, v in b.poses.items()}
    assert a.contact_points_W.tolist() == b.contact_points_W.tolist()
    assert a.actions == b.actions


# ----------------------------------------------------------------------------- ideal is no world


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_the_ideal_world_records_what_no_world_records_to_the_bit(noise):
    e0, t0 = _simulate(None, noise=noise)
    e1, t1 = _simulate("ideal", noise=noise)
    assert episode_to_dict(e1) == episode_to_dict(e0)
    _same_truth(t1, t0)
    assert t1.meta == t0.meta and "world" not in t1.meta


def test_the_ideal_world_is_every_source_off_and_keys_a_trial_as_before():
    import dataclasses

    from multiscope.estimator.config import EstimatorConfig
    from multiscope.experiments.runner import digest, trial_key
    from multiscope.experiments.trial import TRIAL_VERSION, TrialSpec

    ideal = load_world("ideal")
    assert ideal.is_ideal and set(ideal.sources) == set(SOURCES)
    spec, config = TrialSpec(seed=3, random_offset=True), EstimatorConfig(seed=3)
    fields = {k: v for k, v in dataclasses.asdict(spec).items() if k != "world"}
    old = digest({"config": config.to_dict(), "spec": fields, "context": {}, "trial_version": TRIAL_VERSION})
    assert trial_key(spec, config).endswith(old) and "world" not in trial_key(spec, config)
    realistic = trial_key(dataclasses.replace(spec, world="realistic"), config)
    assert "_world-realistic_" in realistic and not realistic.endswith(old)


def test_the_realistic_world_has_every_source_on_with_its_magnitudes():
    realistic = load_world("realistic")
    assert all(realistic.on(s) for s in SOURCES)
    for source, (_, keys) in SOURCES.items():
        assert set(realistic.sources[source]) == {"enabled", *keys} - {k for s, k in OPTIONAL if s == source}


def test_a_setup_seed_draws_one_base_residual_for_every_trial():
    shared = _world(base_residual={"translation_rms_m": 0.003, "rotation_rms_deg": 0.2, "setup_seed": 7})
    own = _world(base_residual={"translation_rms_m": 0.003, "rotation_rms_deg": 0.2})
    a, b = draw_world(shared, 1).base_error, draw_world(shared, 2).base_error
    assert a.tolist() == b.tolist() and np.linalg.norm(a[:3]) > 1e-4
    assert draw_world(own, 1).base_error.tolist() != draw_world(own, 2).base_error.tolist()
    other = _world(base_residual={"translation_rms_m": 0.003, "rotation_rms_deg": 0.2, "setup_seed": 8})
    assert draw_world(other, 1).base_error.tolist() != a.tolist()
    with pytest.raises(ConfigError, match="setup_seed: expected an integer >= 0"):
        _world(base_residual={"translation_rms_m": 0.003, "rotation_rms_deg": 0.2, "setup_seed": 1.5})


# ----------------------------------------------------------------------------- each source alone


def test_an_ft_bias_shifts_the_recorded_wrench_by_the_bias_and_nothing_else(ideal):
    e0, t0 = ideal
    world = _world(ft_bias={"force_std_N": 0.2, "torque_std_Nm": 0.005})
    e1, t1 = _simulate(world)
    bias = t1.meta["world"]["draws"]["ft_bias"]
    for arm in ("tool", "probe"):
        assert np.allclose(e1.wrenches[arm] - e0.wrenches[arm], bias[arm], atol=1e-12, rtol=0)
        assert np.abs(bias[arm]).max() > 1e-3
        assert e1.joint_positions[arm].tolist() == e0.joint_positions[arm].tolist()
    _same_truth(t1, t0)


def test_a_stated_sensor_is_the_episodes_covariance_and_changes_nothing_measured(ideal):
    e0, t0 = ideal
    world = _world(stated_sensor={"force_std_N": 0.16, "torque_std_Nm": 0.0052})
    e1, t1 = _simulate(world)
    assert e0.sensor_covariance == {}  # the ideal noiseless robot states nothing
    expected = np.diag([0.16**2] * 3 + [0.0052**2] * 3)
    for arm in ("tool", "probe"):
        assert e1.sensor_covariance[arm].shape == (POKES, 6, 6)
        np.testing.assert_allclose(e1.sensor_covariance[arm], np.broadcast_to(expected, (POKES, 6, 6)), rtol=1e-12,
                                   atol=0)
        assert e1.wrenches[arm].tolist() == e0.wrenches[arm].tolist()
        assert e1.joint_positions[arm].tolist() == e0.joint_positions[arm].tolist()
    _same_truth(t1, t0)
    # With --noise the robot states both, in quadrature: the noise model's covariance plus the datasheet's.
    e2, _ = _simulate(world, noise=0.05)
    e3, _ = _simulate(None, noise=0.05)
    for arm in ("tool", "probe"):
        np.testing.assert_allclose(e2.sensor_covariance[arm] - e3.sensor_covariance[arm],
                                   np.broadcast_to(expected, (POKES, 6, 6)), rtol=0, atol=1e-15)


def _execute_same_plans(world):
    """The ideal world's planned pokes executed again in ``world``: (ideal measurements, world's, world's truth)."""
    from multiscope.robot.config import load_robot_config
    from multiscope.session import PokeSession
    from multiscope.sim.executor import SimExecutor, true_offsets

    robot = load_robot_config()
    poses = true_offsets(MODELS, robot, {}, True, SEED)
    with SimExecutor(MODELS, poses, robot=robot, seed=SEED) as sim:
        session = PokeSession(robot, MODELS, q_tool=sim.q_tool, widths=sim.widths, aim="nominal", seed=SEED,
                              max_pokes=POKES)
        plans, ideal = [], []
        while (poke := session.next_poke()) is not None:
            plans.append(poke)
            ideal.append(sim.execute(poke))
            session.observe(poke, ideal[-1])
        ideal_truth = sim.truth()
    drawn = draw_world(world, SEED)
    with SimExecutor(MODELS, poses, robot=robot, seed=SEED, world=drawn) as sim:
        measured = [sim.execute(poke) for poke in plans]
        return ideal, ideal_truth, measured, sim.truth()


def test_encoder_noise_changes_the_recorded_joints_not_the_true_contact():
    ideal, t0, measured, t1 = _execute_same_plans(_world(encoder_noise={"std_rad": 1e-4}))
    _same_truth(t1, t0)  # the same commands: the arms stand where they stood, only their reading is noisy
    pokes = t1.meta["world"]["draws"]["pokes"]
    for arm in ("tool", "probe"):
        diff = np.array([m.q[arm] for m in measured]) - np.array([m.q[arm] for m in ideal])
        assert 1e-6 < np.abs(diff).max() < 1e-3
        assert np.allclose(diff, [p[f"encoder_noise_{arm}_rad"] for p in pokes], atol=1e-15)
        # the wrench estimate is computed at the joints read: it moves, by the noise's order only
        dw = np.array([m.wrench[arm] for m in measured]) - np.array([m.wrench[arm] for m in ideal])
        assert np.abs(dw).max() < 1e-2


def test_joint_offsets_move_the_true_arm_not_the_reading_of_a_still_arm(ideal):
    e0, t0 = ideal
    e1, t1 = _simulate(_world(joint_offsets={"std_rad": 2e-3}))
    offsets = t1.meta["world"]["draws"]["joint_offsets_rad"]
    assert np.abs(offsets["tool"]).max() > 1e-4
    # the tool arm servoes its encoders to the same command: it reads the same, it stands elsewhere
    assert np.allclose(e1.joint_positions["tool"], e0.joint_positions["tool"], atol=1e-12, rtol=0)
    assert t1.poses["tool"].tolist() == t0.poses["tool"].tolist()
    touched = [i for i, (a, b) in enumerate(zip(t0.actions, t1.actions)) if a["contact"] == b["contact"] == "tool"]
    assert touched and np.abs(t1.contact_points_W[touched] - t0.contact_points_W[touched]).max() > 1e-5


def test_a_base_residual_moves_the_probe_arm_in_the_truth_and_the_episode_keeps_the_believed_robot(ideal):
    e0, t0 = ideal
    e1, t1 = _simulate(_world(base_residual={"translation_rms_m": 0.003, "rotation_rms_deg": 0.2}))
    drawn = t1.meta["world"]["draws"]["base_residual"]
    assert drawn["arm"] == "probe" and np.linalg.norm(drawn["translation_m"]) > 1e-4
    assert e1.robot == e0.robot  # the robot records what it believes
    assert e1.joint_positions["tool"].tolist() == e0.joint_positions["tool"].tolist()
    assert t1.poses["tool"].tolist() == t0.poses["tool"].tolist()
    touched = [i for i, (a, b) in enumerate(zip(t0.actions, t1.actions)) if a["contact"] == b["contact"] == "tool"]
    assert touched and np.abs(t1.contact_points_W[touched] - t0.contact_points_W[touched]).max() > 1e-4


def test_the_lowpass_scales_and_quantisation_rounds_the_reading_and_leave_the_joints(ideal):
    e0, _ = ideal
    tau, after = 0.02, 0.03
    e1, t1 = _simulate(_world(ft_lowpass={"time_constant_s": tau, "read_after_s": after}))
    gain = 1 - np.exp(-after / tau)
    assert t1.meta["world"]["draws"]["ft_lowpass_gain"] == pytest.approx(gain)
    e2, _ = _simulate(_world(ft_quantisation={"force_step_N": 0.05, "torque_step_Nm": 0.001}))
    step = np.array([0.05] * 3 + [0.001] * 3)
    for arm in ("tool", "probe"):
        assert np.allclose(e1.wrenches[arm], gain * e0.wrenches[arm], atol=1e-12, rtol=0)
        assert np.allclose(e2.wrenches[arm], np.round(e0.wrenches[arm] / step) * step, atol=1e-12, rtol=0)
        for e in (e1, e2):
            assert e.joint_positions[arm].tolist() == e0.joint_positions[arm].tolist()


def test_ft_noise_and_drift_add_what_truth_records(ideal):
    e0, t0 = ideal
    e1, t1 = _simulate(_world(ft_noise={"force_std_N": 0.05, "torque_std_Nm": 0.001},
                              ft_drift={"force_rate_std_N_per_s": 0.02, "torque_rate_std_Nm_per_s": 0.0005,
                                        "poke_duration_s": 2.0}))
    pokes = t1.meta["world"]["draws"]["pokes"]
    for arm in ("tool", "probe"):
        added = np.array([np.add(p[f"ft_noise_{arm}"], p[f"ft_drift_{arm}"]) for p in pokes])
        assert np.allclose(e1.wrenches[arm] - e0.wrenches[arm], added, atol=1e-12, rtol=0)
        assert e1.joint_positions[arm].tolist() == e0.joint_positions[arm].tolist()
    _same_truth(t1, t0)


def test_a_true_friction_changes_the_wrench_only_through_physics(ideal):
    e0, t0 = ideal
    e1, t1 = _simulate(_world(friction={"mu_range": [0.3, 0.31]}))
    assert 0.3 <= t1.meta["mu"] <= 0.31 and t1.meta["world"]["draws"]["mu"] == t1.meta["mu"]
    assert t1.poses["tool"].tolist() == t0.poses["tool"].tolist()
    for arm in ("tool", "probe"):
        assert e1.joint_positions[arm].tolist() == e0.joint_positions[arm].tolist()
    for i, (a, b) in enumerate(zip(t0.actions, t1.actions)):
        if not a["slipped"] and not b["slipped"]:  # a sticking contact's force is the command's: μ does not show
            assert e1.wrenches["tool"][i].tolist() == e0.wrenches["tool"][i].tolist()


def test_a_compliant_grasp_turns_each_object_by_its_moment_over_the_stiffness_during_the_poke_only(ideal):
    """Each poke's turn is the rigid poke's moment about E (y) over the stiffness, analytically; the truth (the
    pose before the poke) and the tool arm are as in the ideal world; the contact moves, by about the turn times
    its lever, and the recorded wrench with it."""
    from multiscope.robot.config import load_robot_config

    e0, t0 = ideal
    e1, t1 = _simulate(_world(grasp_compliance={"stiffness_Nm_per_rad": 30.0}))
    assert {k: v.tolist() for k, v in t1.poses.items()} == {k: v.tolist() for k, v in t0.poses.items()}
    assert e1.joint_positions["tool"].tolist() == e0.joint_positions["tool"].tolist()
    assert t1.meta["world"]["draws"]["grasp_stiffness_Nm_per_rad"] == 30.0
    robot = load_robot_config()
    pokes = t1.meta["world"]["draws"]["pokes"]
    largest = 0.0
    for i, action in enumerate(t0.actions):
        assert action["contact"] == "tool"
        turns = pokes[i]["grasp_turn_rad"]
        force_W = t0.forces_W["tool"][i]
        for k, (arm, f) in enumerate((("tool", force_W), ("probe", -force_W))):
            W_T_E = robot.arm(arm).fk(e0.joint_positions[arm][i])
            r_E = W_T_E[:3, :3].T @ (t0.contact_points_W[i] - W_T_E[:3, 3])
            moment = np.cross(r_E, W_T_E[:3, :3].T @ f)
            assert turns[k] == pytest.approx(moment[1] / 30.0, rel=1e-6, abs=1e-9)  # PyBullet's link pose vs our FK
        lever = np.linalg.norm(t0.contact_points_W[i] - robot.arm("tool").fk(e0.joint_positions["tool"][i])[:3, 3])
        moved = np.linalg.norm(t1.contact_points_W[i] - t0.contact_points_W[i])
        assert moved <= abs(turns[0]) * lever + abs(turns[1]) * 0.2 + 1e-3
        largest = max(largest, abs(turns[0]))
    assert np.rad2deg(largest) > 0.2  # the pokes do turn the tool
    assert any(not np.allclose(e1.wrenches["tool"][i], e0.wrenches["tool"][i], atol=1e-6) for i in range(POKES))


def test_a_true_mesh_changes_the_gripper_opening_the_robot_measures(ideal):
    e0, _ = ideal
    e1, t1 = _simulate(_world(mesh={"scale_std": 0.0, "surface_offset_range_m": [0.0003, 0.0003]}))
    for arm in ("tool", "probe"):
        assert np.allclose(e1.gripper_widths[arm] - e0.gripper_widths[arm], 0.0006, atol=1e-12)
        assert t1.meta["world"]["draws"]["mesh"][arm] == {"scale": 1.0, "surface_offset_m": 0.0003}
    assert e1.objects == e0.objects  # the robot still names its models


def test_the_offsets_source_draws_the_truth_apart_from_the_prior(ideal):
    e0, t0 = ideal
    world = _world(offsets={"sigma_fraction": 0.3, "y_std_m": 0.0005, "tilt_std_deg": 0.5})
    _, t1 = _simulate(world)
    assert t1.poses["tool"].tolist() != t0.poses["tool"].tolist()
    assert set(t1.meta["world"]["draws"]["hold_out_of_plane"]["tool"]) == {"y_m", "tilt_x_rad", "tilt_z_rad"}
    _, t2 = _simulate(world, random_offset=False)  # given (zero) offsets stay as given
    assert t2.poses["tool"].tolist() == [0.0, 0.0, 0.0]


def test_each_source_draws_from_its_own_stream():
    both = draw_world(_world(ft_bias={"force_std_N": 0.1, "torque_std_Nm": 0.01},
                             joint_offsets={"std_rad": 1e-3}), 7)
    alone = draw_world(_world(joint_offsets={"std_rad": 1e-3}), 7)
    assert both.joint_offsets["probe"].tolist() == alone.joint_offsets["probe"].tolist()
    other = draw_world(_world(joint_offsets={"std_rad": 1e-3}), 8)
    assert other.joint_offsets["probe"].tolist() != alone.joint_offsets["probe"].tolist()


# ----------------------------------------------------------------------------- the session's inputs


def test_the_episode_never_holds_the_world_and_ignores_what_a_robot_cannot_measure(ideal):
    e0, _ = ideal
    bias = {"force_std_N": 0.2, "torque_std_Nm": 0.005}
    e1, t1 = _simulate(_world(ft_bias=bias))
    text = json.dumps(episode_to_dict(e1))
    assert "world" not in e1.meta and "bias" not in text
    drawn = t1.meta["world"]["draws"]["ft_bias"]["tool"]
    assert not any(repr(v) in text for v in drawn)
    # A world file that says other things only where the sources are off, or only in its name and text,
    # gives the same episode.
    data = {"format": "multiscope.world", "version": 1, "name": "other", "description": "another text",
            "ft_bias": {"enabled": True, **bias},
            "friction": {"enabled": False, "mu_range": [0.1, 0.2]}, "mesh": {"enabled": False, "scale_std": 0.05}}
    e2, t2 = _simulate(world_from_dict(data, "other.yaml"))
    assert episode_to_dict(e2) == episode_to_dict(e1)
    assert t2.meta["world"]["draws"] == t1.meta["world"]["draws"]
    # the mesh's truth (how far the surface sits) is not in the episode but through what the gripper reads
    e3, _ = _simulate(_world(mesh={"scale_std": 0.0, "surface_offset_range_m": [0.0, 0.0]}))
    assert episode_to_dict(e3) == episode_to_dict(e0)


# ----------------------------------------------------------------------------- true meshes


def test_a_surface_offset_moves_every_face_of_a_box_by_the_distance():
    import trimesh

    box = trimesh.creation.box(extents=[0.02, 0.01, 0.04])
    moved = offset_vertices(box.vertices, box.faces, box.face_normals, 0.0005)
    assert np.allclose(moved.max(axis=0) - moved.min(axis=0), [0.021, 0.011, 0.041], atol=1e-12)


def test_a_true_model_scales_and_offsets_the_mesh_its_sdf_and_its_grasp_width():
    model = MODELS["tool"]
    true = true_model(model, scale=1.01, surface_offset_m=0.0002)
    assert true.grasp_width == pytest.approx(1.01 * model.grasp_width + 0.0004)
    d, _ = true.sdf(np.asarray(true.mesh.triangles_center))
    # the new surface is the new SDF's zero set, to the grid SDF's own ~0.1 mm
    assert np.median(np.abs(d)) < 5e-5 and np.percentile(np.abs(d), 90) < 1.5e-4
    assert model.mesh is not true.mesh and model.grasp_width != true.grasp_width


# ----------------------------------------------------------------------------- validation


GOOD = {"format": "multiscope.world", "version": 1, "ft_bias": {"enabled": True, "force_std_N": 0.1,
                                                                 "torque_std_Nm": 0.001}}


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(colour="red"), "w.yaml: unknown key 'colour'"),
    (lambda d: d["ft_bias"].update(force_sd=1), "w.yaml: ft_bias.force_sd: unknown key"),
    (lambda d: d["ft_bias"].pop("torque_std_Nm"), "w.yaml: ft_bias.torque_std_Nm: missing"),
    (lambda d: d["ft_bias"].update(force_std_N=-0.1), "w.yaml: ft_bias.force_std_N: expected a number >= 0"),
    (lambda d: d["ft_bias"].update(force_std_N="big"), "w.yaml: ft_bias.force_std_N: expected a number >= 0"),
    (lambda d: d["ft_bias"].update(enabled="yes"), "w.yaml: ft_bias.enabled: expected true or false"),
    (lambda d: d.update(friction={"enabled": True, "mu_range": [0.7, 0.3]}), "w.yaml: friction.mu_range: expected"),
    (lambda d: d.update(mesh=[1, 2]), "w.yaml: mesh: expected a mapping"),
    (lambda d: d.update(format="multiscope.robot"), "w.yaml: format: expected 'multiscope.world'"),
    (lambda d: d.update(version=2), "w.yaml: version: expected 1"),
    (lambda d: d.update(name="two words"), "w.yaml: name: expected a word"),
])
def test_a_bad_world_file_is_refused_in_one_line_naming_the_file_and_the_key(change, message):
    data = copy.deepcopy(GOOD)
    change(data)
    with pytest.raises(ConfigError) as info:
        world_from_dict(data, "w.yaml")
    text = str(info.value)
    assert text.startswith(message) and "\n" not in text


def test_world_files_load_by_name_or_path_and_say_what_is_wrong(tmp_path):
    good = tmp_path / "mine.yaml"
    good.write_text("format: multiscope.world\nversion: 1\nfriction: {enabled: true, mu_range: [0.4, 0.6]}\n")
    world = load_world(str(good))
    assert world.name == "mine" and world.on("friction") and not world.on("ft_bias")
    assert load_world(None).is_ideal and load_world("realistic").name == "realistic"
    with pytest.raises(ConfigError, match="no such file"):
        load_world(str(tmp_path / "none.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: [unclosed\n")
    with pytest.raises(ConfigError, match=f"{bad}: not a readable YAML file"):
        load_world(str(bad))
    bare = tmp_path / "bare.yaml"
    bare.write_text("- 1\n")
    with pytest.raises(ConfigError, match=f"{bare}: expected a mapping"):
        load_world(str(bare))
    assert world.only("friction").on("friction") and not load_world("realistic").only("mesh").on("friction")
    # What the robot states of its sensors is no mismatch: one mismatch alone keeps it.
    assert load_world("realistic").only("mesh").on("stated_sensor")
    with pytest.raises(ConfigError, match="world source 'grip'"):
        world.only("grip")
