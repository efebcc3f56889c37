"""One trial's draw from a world description: the true robot, objects, friction and sensors, apart from the model.

:func:`draw_world` turns a :class:`~multiscope.sim.world_spec.WorldSpec` and a trial's seed
into a :class:`WorldDraw`; the simulator (:class:`~multiscope.sim.executor.SimExecutor`)
acts through it, and nothing above the simulator reads it: the session and the estimator see
what the robot measured (the episode), and the draws go to truth.json (``Truth.meta["world"]``).

Randomness: every source has its own stream, ``SeedSequence([seed, WORLD_STREAM, k])`` with ``k``
the source's index in :data:`~multiscope.sim.world_spec.SOURCES`, none of the streams the
simulator and the session already use. So switching one source on or off leaves every other
draw, and, in the ideal world, every bit of the records, as they were.

How each source acts (frames and units as in DESIGN.md):

- ``base_residual``: the probe arm's true base is the believed one moved by ``[t; r]`` (m, rotation
  vector in W about the base's origin); its commanded push, a direction in its own base frame,
  turns with it.
- ``joint_offsets``: true joints = encoder reading + offset, both arms (the arm servoes its
  encoders to the command, so it stands at command + offset).
- ``encoder_noise``: each recorded joint reading gets white noise (the wrench estimate is
  computed with the joints as read).
- ``ft_*``: per arm and poke, ``reading = quantise(gain * contact wrench + bias + drift + white)``
  (``gain`` the low-pass's ``1 - exp(-read_after / tau)``); a poke that touched nothing reads
  the bias, drift and noise alone.
- ``friction``: the true μ of the trial.
- ``mesh``: the true mesh is the model's scaled about O by ``s`` and its surface offset by ``d``
  (each vertex moved so that every face around it moves ``d`` along its normal); the gripper then
  closes to ``s * grasp_width + 2 d``, which it reports.
- ``offsets``: random true offsets from a clipped Gaussian (see the spec), and an offset along E's
  y and a tilt about E's x and z axes for the held objects (the estimator's SE(2) cannot hold
  them; scoring compares the in-plane pose).
- ``grasp_compliance``: while a poke pushes, each held object turns about its E's y axis (the axis
  through the pads) by ``tau_y / k``, ``tau_y`` the contact force's moment about E (in E) and ``k``
  the stiffness; the poke is executed again with both objects turned (the contact, the force and
  the probe's stop are the turned objects'), and they turn back after it. The truth is the pose
  before the poke; the turn of each poke goes to truth.json.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from multiscope.arms import ARMS
from multiscope.sim.world_spec import SOURCES, WorldSpec, load_world

#: The world's streams: ``SeedSequence([seed, WORLD_STREAM, k])``, apart from every other stream.
WORLD_STREAM = 2201
#: A set-up's own stream (``SeedSequence([setup_seed, WORLD_STREAM, SETUP_STREAM])``): what every trial on it shares.
SETUP_STREAM = 1000
N_JOINTS = 7


def source_rng(seed: int, source: str) -> np.random.Generator:
    """The stream of one source for a trial's ``seed``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), WORLD_STREAM, list(SOURCES).index(source)]))


@dataclass
class WorldDraw:
    """What one trial drew from its world; None/empty for a source that is off.

    Attributes:
        spec: the world description.
        seed: the trial's seed.
        base_error: ``(6,)`` ``[t (m); rotation vector (rad)]`` of the probe arm's true base against the believed.
        joint_offsets: arm -> ``(7,)`` rad, true joints minus encoder readings.
        ft_bias: arm -> ``(6,)`` residual bias after zeroing (N, N·m), in E.
        lowpass_gain: the share of a contact wrench's step the reading shows.
        mu: the true friction coefficient.
        mesh: arm -> ``{"scale": s, "surface_offset_m": d}``.
        hold: arm -> ``{"y_m", "tilt_x_rad", "tilt_z_rad"}``, out of the x-z plane.
        grasp_stiffness: N·m/rad, the grasps' torsional stiffness about E's y (None: rigid).
        pokes: per poke, what was drawn then (the drift and the noise added), for truth.json.
    """

    spec: WorldSpec
    seed: int
    base_error: np.ndarray | None = None
    joint_offsets: dict[str, np.ndarray] = field(default_factory=dict)
    ft_bias: dict[str, np.ndarray] = field(default_factory=dict)
    lowpass_gain: float | None = None
    mu: float | None = None
    mesh: dict[str, dict] = field(default_factory=dict)
    hold: dict[str, dict] = field(default_factory=dict)
    grasp_stiffness: float | None = None
    pokes: list[dict] = field(default_factory=list)
    _poke_rngs: dict = field(default_factory=dict, repr=False)

    @property
    def is_ideal(self) -> bool:
        return self.spec.is_ideal

    # ------------------------------------------------------------------ the true set-up

    def true_robot(self, robot):
        """``robot`` (the set-up before the world) with the probe arm's base residual applied."""
        if self.base_error is None:
            return robot
        from multiscope.sim.setups import with_base_error

        rpy = Rotation.from_rotvec(self.base_error[3:]).as_euler("xyz")
        return with_base_error(robot, "probe", np.r_[self.base_error[:3], rpy])

    def push_rotation(self) -> np.ndarray | None:
        """``(3, 3)`` how the probe arm's commanded directions turn in the true world (None: they do not)."""
        return None if self.base_error is None else Rotation.from_rotvec(self.base_error[3:]).as_matrix()

    def true_models(self, models: dict) -> dict:
        """arm -> the true object: the model itself, or its mesh scaled and offset (see the module docstring)."""
        if not self.mesh:
            return models
        return {arm: true_model(models[arm], **self.mesh[arm]) if arm in self.mesh else models[arm] for arm in ARMS}

    def extra_E_T_O(self, arm: str) -> np.ndarray | None:
        """``(4, 4)`` applied after the in-plane pose (``E_T_O = E_T_plane @ this``), or None."""
        h = self.hold.get(arm)
        if h is None:
            return None
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xz", [h["tilt_x_rad"], h["tilt_z_rad"]]).as_matrix()
        T[1, 3] = h["y_m"]
        return T

    def draw_offset(self, model, arm: str, mount=None) -> np.ndarray | None:
        """A random true offset from the world's distribution (None: the estimator's prior, as without a world)."""
        if not self.spec.on("offsets"):
            return None
        from multiscope.prior import DEFAULT_PRIOR
        from multiscope.sim.executor import MAX_OFFSET_DRAWS
        from multiscope.sim.world import hold_problem
        from multiscope.errors import ConfigError

        rng = self._rng("offsets", f"pose-{arm}")
        half = DEFAULT_PRIOR[arm].half_widths
        sigma = self.spec.get("offsets", "sigma_fraction") * half
        problem = None
        for _ in range(MAX_OFFSET_DRAWS):
            pose = np.clip(sigma * rng.standard_normal(3), -half, half)
            problem = hold_problem(model, pose, mount)
            if problem is None:
                return pose
        raise ConfigError(f"{arm} {model.name!r}: no valid world offset in {MAX_OFFSET_DRAWS} draws; last: {problem}")

    # ------------------------------------------------------------------ what the sensors read

    def encoder_reading(self, arm: str, q_true: np.ndarray, poke: int | None) -> np.ndarray:
        """``(7,)`` what the encoders report for true joints ``q_true`` (``poke`` None: before the first poke)."""
        q = np.asarray(q_true, dtype=float)
        if arm in self.joint_offsets:
            q = q - self.joint_offsets[arm]
        if self.spec.on("encoder_noise"):
            noise = self.spec.get("encoder_noise", "std_rad") * self._poke_rng("encoder_noise").standard_normal(N_JOINTS)
            q = q + noise
            self._poke_record(poke, f"encoder_noise_{arm}_rad", noise)
        return q

    def joint_command(self, arm: str, q_command: np.ndarray) -> np.ndarray:
        """``(7,)`` where the arm stands when its encoders read ``q_command``."""
        if arm not in self.joint_offsets:
            return q_command
        return np.asarray(q_command, dtype=float) + self.joint_offsets[arm]

    def wrench_reading(self, arm: str, wrench: np.ndarray, poke: int) -> np.ndarray:
        """``(6,)`` the wrist's reading of a true contact wrench ``[F; T]`` (N, N·m, in E), before any --noise."""
        g = np.asarray(wrench, dtype=float)
        if self.lowpass_gain is not None:
            g = self.lowpass_gain * g
        if arm in self.ft_bias:
            g = g + self.ft_bias[arm]
        spec = self.spec
        if spec.on("ft_drift"):
            rate = self._poke_rng("ft_drift").standard_normal(6) * np.repeat(
                [spec.get("ft_drift", "force_rate_std_N_per_s"), spec.get("ft_drift", "torque_rate_std_Nm_per_s")], 3)
            drift = rate * spec.get("ft_drift", "poke_duration_s")
            g = g + drift
            self._poke_record(poke, f"ft_drift_{arm}", drift)
        if spec.on("ft_noise"):
            noise = self._poke_rng("ft_noise").standard_normal(6) * np.repeat(
                [spec.get("ft_noise", "force_std_N"), spec.get("ft_noise", "torque_std_Nm")], 3)
            g = g + noise
            self._poke_record(poke, f"ft_noise_{arm}", noise)
        return g

    def stated_covariance(self) -> np.ndarray | None:
        """``(6, 6)`` the sensor covariance the robot states of its wrists (``stated_sensor``), or None."""
        if not self.spec.on("stated_sensor"):
            return None
        return np.diag(np.repeat([self.spec.get("stated_sensor", "force_std_N"),
                                  self.spec.get("stated_sensor", "torque_std_Nm")], 3) ** 2)

    def quantise(self, wrench: np.ndarray) -> np.ndarray:
        """``(6,)`` the reading at the sensor's resolution (unchanged when ``ft_quantisation`` is off)."""
        if not self.spec.on("ft_quantisation"):
            return wrench
        step = np.repeat([self.spec.get("ft_quantisation", "force_step_N"),
                          self.spec.get("ft_quantisation", "torque_step_Nm")], 3)
        return np.round(np.asarray(wrench, dtype=float) / step) * step

    def grasp_turn(self, W_T_E: np.ndarray, contact_W: np.ndarray, force_W: np.ndarray) -> float:
        """rad: how far a held object turns about its E's y under ``force_W`` (N, on the object) at ``contact_W``
        (``grasp_compliance``; 0 when rigid)."""
        if self.grasp_stiffness is None:
            return 0.0
        R, t = W_T_E[:3, :3], W_T_E[:3, 3]
        moment_E = np.cross(R.T @ (np.asarray(contact_W) - t), R.T @ np.asarray(force_W))
        return float(moment_E[1] / self.grasp_stiffness)

    def record_turn(self, poke: int, turns: dict) -> None:
        """Record a poke's grasp turns (arm -> rad) for truth.json."""
        self._poke_record(poke, "grasp_turn_rad", np.array([turns[arm] for arm in ARMS]))

    # ------------------------------------------------------------------ the record

    def to_dict(self) -> dict:
        """What truth.json records of the world: its name, file, digest, settings and every draw."""
        out = {"name": self.spec.name, "source": self.spec.source, "digest": self.spec.digest(),
               "sources_on": [s for s in SOURCES if self.spec.on(s)], "settings": self.spec.to_dict(), "draws": {}}
        d = out["draws"]
        if self.base_error is not None:
            d["base_residual"] = {"arm": "probe", "translation_m": self.base_error[:3].tolist(),
                                  "rotation_vector_rad": self.base_error[3:].tolist()}
        if self.joint_offsets:
            d["joint_offsets_rad"] = {arm: v.tolist() for arm, v in self.joint_offsets.items()}
        if self.ft_bias:
            d["ft_bias"] = {arm: v.tolist() for arm, v in self.ft_bias.items()}
        if self.lowpass_gain is not None:
            d["ft_lowpass_gain"] = self.lowpass_gain
        if self.mu is not None:
            d["mu"] = self.mu
        if self.mesh:
            d["mesh"] = {arm: dict(v) for arm, v in self.mesh.items()}
        if self.hold:
            d["hold_out_of_plane"] = {arm: dict(v) for arm, v in self.hold.items()}
        if self.grasp_stiffness is not None:
            d["grasp_stiffness_Nm_per_rad"] = self.grasp_stiffness
        if self.pokes:
            d["pokes"] = [dict(p) for p in self.pokes]
        return out

    # ------------------------------------------------------------------ helpers

    def _rng(self, source: str, what: str) -> np.random.Generator:
        """A sub-stream of ``source`` for one kind of draw (fixed per name, whatever else is drawn)."""
        key = (source, what)
        if key not in self._poke_rngs:
            k = list(SOURCES).index(source)
            tag = int.from_bytes(what.encode()[:8].ljust(8, b"\0"), "little")
            self._poke_rngs[key] = np.random.default_rng(np.random.SeedSequence([self.seed, WORLD_STREAM, k, tag]))
        return self._poke_rngs[key]

    def _poke_rng(self, source: str) -> np.random.Generator:
        return self._rng(source, "per-poke")

    def _poke_record(self, poke: int | None, key: str, value: np.ndarray) -> None:
        if poke is None:
            return
        while len(self.pokes) <= poke:
            self.pokes.append({})
        self.pokes[poke][key] = np.asarray(value, dtype=float).tolist()


def draw_world(world, seed: int) -> WorldDraw | None:
    """A trial's draw from ``world`` (a :class:`WorldSpec`, a shipped name or a path); None for no world."""
    if world is None:
        return None
    spec = load_world(world)
    draw = WorldDraw(spec=spec, seed=int(seed))
    on = spec.on
    if on("base_residual"):
        setup = spec.sources["base_residual"].get("setup_seed")
        # One set-up poked many times: its residual from the set-up's seed, the same in every trial.
        rng = (source_rng(seed, "base_residual") if setup is None else
               np.random.default_rng(np.random.SeedSequence([int(setup), WORLD_STREAM, SETUP_STREAM])))
        t = spec.get("base_residual", "translation_rms_m") / np.sqrt(3) * rng.standard_normal(3)
        r = np.deg2rad(spec.get("base_residual", "rotation_rms_deg")) / np.sqrt(3) * rng.standard_normal(3)
        draw.base_error = np.r_[t, r]
    if on("joint_offsets"):
        rng = source_rng(seed, "joint_offsets")
        draw.joint_offsets = {arm: spec.get("joint_offsets", "std_rad") * rng.standard_normal(N_JOINTS) for arm in ARMS}
    if on("ft_bias"):
        rng = source_rng(seed, "ft_bias")
        sigma = np.repeat([spec.get("ft_bias", "force_std_N"), spec.get("ft_bias", "torque_std_Nm")], 3)
        draw.ft_bias = {arm: sigma * rng.standard_normal(6) for arm in ARMS}
    if on("ft_lowpass"):
        draw.lowpass_gain = float(1.0 - np.exp(-spec.get("ft_lowpass", "read_after_s")
                                               / spec.get("ft_lowpass", "time_constant_s")))
    if on("friction"):
        lo, hi = spec.get("friction", "mu_range")
        draw.mu = float(source_rng(seed, "friction").uniform(lo, hi))
    if on("mesh"):
        rng = source_rng(seed, "mesh")
        lo, hi = spec.get("mesh", "surface_offset_range_m")
        draw.mesh = {arm: {"scale": float(1.0 + spec.get("mesh", "scale_std") * rng.standard_normal()),
                           "surface_offset_m": float(rng.uniform(lo, hi))} for arm in ARMS}
    if on("offsets"):
        rng = source_rng(seed, "offsets")
        y, tilt = spec.get("offsets", "y_std_m"), np.deg2rad(spec.get("offsets", "tilt_std_deg"))
        draw.hold = {arm: {"y_m": float(y * rng.standard_normal()), "tilt_x_rad": float(tilt * rng.standard_normal()),
                           "tilt_z_rad": float(tilt * rng.standard_normal())} for arm in ARMS}
    if on("grasp_compliance"):
        draw.grasp_stiffness = float(spec.get("grasp_compliance", "stiffness_Nm_per_rad"))
    return draw


# ---------------------------------------------------------------------------------------------
# True meshes


def offset_vertices(vertices: np.ndarray, faces: np.ndarray, face_normals: np.ndarray, distance: float,
                    max_factor: float = 3.0) -> np.ndarray:
    """``(V, 3)`` vertices moved so that every face around each moves ``distance`` (m) along its outward normal.

    Per vertex, the least-squares displacement ``v`` with ``n_f · v = distance`` for each adjacent
    face ``f`` (exact at a corner of up to three independent planes; ``distance * n`` on a smooth
    surface), dropping directions no face constrains, and capped at ``max_factor * |distance|``
    (a knife edge's miter would run away).
    """
    vertices = np.asarray(vertices, dtype=float)
    if distance == 0:
        return vertices.copy()
    A = np.zeros((len(vertices), 3, 3))
    b = np.zeros((len(vertices), 3))
    outer = np.einsum("fi,fj->fij", face_normals, face_normals)
    for k in range(3):
        np.add.at(A, faces[:, k], outer)
        np.add.at(b, faces[:, k], face_normals)
    w, U = np.linalg.eigh(A)
    keep = w > 1e-3 * w[:, -1:]
    inv = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
    disp = np.einsum("vij,vj,vkj,vk->vi", U, inv, U, b) * distance
    norm = np.linalg.norm(disp, axis=1, keepdims=True)
    cap = max_factor * abs(distance)
    disp = np.where(norm > cap, disp * cap / np.maximum(norm, 1e-300), disp)
    return vertices + disp


def true_model(model, scale: float = 1.0, surface_offset_m: float = 0.0):
    """``model`` as the world holds it: its mesh scaled about O by ``scale``, then its surface offset by
    ``surface_offset_m`` (m, outward positive), with a matching signed distance and grasp width.

    Only what the simulator reads changes (mesh, sdf, grasp_width, tip); the estimator never gets it.
    """
    import trimesh

    mesh = model.mesh
    vertices = np.asarray(mesh.vertices, dtype=float) * scale
    faces = np.asarray(mesh.faces)
    vertices = offset_vertices(vertices, faces, np.asarray(mesh.face_normals, dtype=float), surface_offset_m)
    true_mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    base_sdf = model.sdf

    def sdf(points_O):
        d, g = base_sdf(np.asarray(points_O, dtype=float) / scale)
        return scale * d - surface_offset_m, g

    tip = None if model.tip is None else np.asarray(model.tip) * scale
    return dataclasses.replace(model, mesh=true_mesh, sdf=sdf, tip=tip,
                               grasp_width=float(scale * model.grasp_width + 2 * surface_offset_m),
                               info={**(model.info or {}), "world_mesh": {"scale": scale,
                                                                          "surface_offset_m": surface_offset_m}})
