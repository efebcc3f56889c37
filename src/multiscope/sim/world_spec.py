"""The world apart from the model: a small versioned YAML file saying how the simulated robot differs from its model.

The estimator's models (meshes, kinematics, friction, the sensor's noise) are its own
configuration; what the simulator's world is made of is this description, drawn anew per
trial (:mod:`multiscope.sim.mismatch`). Two are shipped, and any other file may be given by
its path (``--world FILE|ideal|realistic``):

- ``ideal``: every source off, today's world exactly (the records are those of no world at all);
- ``realistic``: every source on at a magnitude whose source (a datasheet, the paper, a
  published measurement, or "assumed" and why) its comment states.

Format (version 1)::

    format: multiscope.world
    version: 1
    name: realistic                  # optional: the name reports use (default: the file's stem)
    description: ...                 # optional
    base_residual:   {enabled: true, translation_rms_m: 0.003, rotation_rms_deg: 0.2}   # setup_seed: N (optional)
    joint_offsets:   {enabled: true, std_rad: 0.001}
    encoder_noise:   {enabled: true, std_rad: 2.0e-5}
    ft_bias:         {enabled: true, force_std_N: 0.15, torque_std_Nm: 0.005}
    ft_drift:        {enabled: true, force_rate_std_N_per_s: 0.02, torque_rate_std_Nm_per_s: 0.0005, poke_duration_s: 2.0}
    ft_lowpass:      {enabled: true, time_constant_s: 0.016, read_after_s: 0.05}
    ft_quantisation: {enabled: true, force_step_N: 0.01, torque_step_Nm: 0.0005}
    ft_noise:        {enabled: true, force_std_N: 0.035, torque_std_Nm: 0.001}
    friction:        {enabled: true, mu_range: [0.3, 0.7]}
    mesh:            {enabled: true, scale_std: 0.003, surface_offset_range_m: [-0.0002, 0.0002]}
    offsets:         {enabled: true, sigma_fraction: 0.5, y_std_m: 0.0005, tilt_std_deg: 0.5}
    stated_sensor:   {enabled: true, force_std_N: 0.16, torque_std_Nm: 0.0052}

Every source is optional (absent is off) and has its own switch ``enabled``; its magnitudes are
required when it is on and checked when given. Unknown keys are refused. What each source
does is :data:`SOURCES`' text (and :mod:`multiscope.sim.mismatch`).

Errors are one line naming the file and the key (:class:`~multiscope.errors.ConfigError`).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from multiscope.errors import ConfigError

WORLD_FORMAT = "multiscope.world"
WORLD_VERSION = 1
WORLDS_DIR = Path(__file__).with_name("worlds")
SHIPPED = ("ideal", "realistic")
DEFAULT_WORLD = "ideal"


def _nonneg(value) -> str | None:
    return None if _number(value) and value >= 0 else "a number >= 0"


def _positive(value) -> str | None:
    return None if _number(value) and value > 0 else "a number > 0"


def _fraction(value) -> str | None:
    return None if _number(value) and 0 < value <= 1 else "a number in (0, 1]"


def _small_scale(value) -> str | None:
    return None if _number(value) and 0 <= value < 0.1 else "a number in [0, 0.1) (a relative scale error)"


def _mu_range(value) -> str | None:
    ok = (isinstance(value, list) and len(value) == 2 and all(_number(v) for v in value)
          and 0 < value[0] <= value[1] <= 2)
    return None if ok else "[lo, hi] with 0 < lo <= hi <= 2"


def _offset_range(value) -> str | None:
    ok = (isinstance(value, list) and len(value) == 2 and all(_number(v) for v in value)
          and -0.005 <= value[0] <= value[1] <= 0.005)
    return None if ok else "[lo, hi] in metres with -0.005 <= lo <= hi <= 0.005"


def _seed(value) -> str | None:
    return None if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2**63 else \
        "an integer >= 0"


#: Keys a source may leave out even when it is on.
OPTIONAL = {("base_residual", "setup_seed")}


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


#: source -> (what it does, {key: (check, unit text)}), in the order the sources are drawn and applied.
SOURCES: dict[str, tuple[str, dict]] = {
    "base_residual": (
        "the probe arm's base off what the robot believes after calibration: a translation and a rotation "
        "(rotation vector) drawn per trial, each axis Gaussian with the 3-D RMS given; with setup_seed, drawn "
        "once from it, the same in every trial (one set-up poked many times)",
        {"translation_rms_m": (_nonneg, "m"), "rotation_rms_deg": (_nonneg, "deg"),
         "setup_seed": (_seed, "an integer")}),
    "joint_offsets": (
        "per-joint offsets of the true arms against the URDF (true = encoder + offset), drawn per trial and arm",
        {"std_rad": (_nonneg, "rad")}),
    "encoder_noise": (
        "white Gaussian noise on every recorded joint reading, per poke",
        {"std_rad": (_nonneg, "rad")}),
    "ft_bias": (
        "a residual bias of each wrist's wrench after zeroing, constant over a trial, drawn per arm",
        {"force_std_N": (_nonneg, "N"), "torque_std_Nm": (_nonneg, "N·m")}),
    "ft_drift": (
        "a drift during each poke: a rate drawn per poke and arm, times the poke's duration",
        {"force_rate_std_N_per_s": (_nonneg, "N/s"), "torque_rate_std_Nm_per_s": (_nonneg, "N·m/s"),
         "poke_duration_s": (_positive, "s")}),
    "ft_lowpass": (
        "a first-order low-pass of the reading: the contact wrench is read read_after_s after its step, "
        "so it reads 1 - exp(-read_after_s / time_constant_s) of it",
        {"time_constant_s": (_positive, "s"), "read_after_s": (_positive, "s")}),
    "ft_quantisation": (
        "the reading rounded to the sensor's resolution, per channel",
        {"force_step_N": (_positive, "N"), "torque_step_Nm": (_positive, "N·m")}),
    "ft_noise": (
        "white Gaussian noise of fixed size on each wrist's reading, per poke (apart from --noise, and not "
        "stated to the estimator)",
        {"force_std_N": (_nonneg, "N"), "torque_std_Nm": (_nonneg, "N·m")}),
    "friction": (
        "the true friction coefficient, drawn per trial uniformly over mu_range (the estimator keeps its own)",
        {"mu_range": (_mu_range, "[lo, hi]")}),
    "mesh": (
        "the true meshes differ from the models: scaled about O by 1 + a Gaussian scale error, and their "
        "surface offset by a uniform draw (a printing tolerance), per trial and object",
        {"scale_std": (_small_scale, "relative"), "surface_offset_range_m": (_offset_range, "[lo, hi] m")}),
    "offsets": (
        "the true in-hand offsets, where drawn at random, from a Gaussian about the nominal grasp (sigma the "
        "prior's half-width times sigma_fraction) clipped to the prior, not the estimator's uniform prior; "
        "and always a small offset along E's y and a tilt out of the x-z plane",
        {"sigma_fraction": (_fraction, "of the prior's half-width"), "y_std_m": (_nonneg, "m"),
         "tilt_std_deg": (_nonneg, "deg")}),
    "stated_sensor": (
        "not a mismatch: what the robot states of its wrists' accuracy (a datasheet's repeatability and noise), "
        "recorded as each poke's sensor covariance (added to --noise's); the drawn errors themselves stay in "
        "the truth",
        {"force_std_N": (_positive, "N"), "torque_std_Nm": (_positive, "N·m")}),
    "grasp_compliance": (
        "the held objects turn in the fingers under a poke's moment, about the axis through the pads (E's y): "
        "each by the contact force's moment about its E over a torsional stiffness, while the poke pushes "
        "(elastic: each is back where it was after the poke)",
        {"stiffness_Nm_per_rad": (_positive, "N·m/rad")}),
}
TOP_KEYS = ("format", "version", "name", "description", *SOURCES)
#: The sources that say what the robot states, not how the world differs: kept on in :meth:`WorldSpec.only`.
STATED = ("stated_sensor",)
#: The sources that make the world differ from the model.
MISMATCHES = tuple(s for s in SOURCES if s not in STATED)


@dataclass(frozen=True)
class WorldSpec:
    """A world description: for each source, whether it is on and its magnitudes.

    Attributes:
        name: what reports call it (``ideal``, ``realistic`` or the file's stem).
        source: where it came from (a shipped name or a path), for messages and records.
        sources: source -> its settings (``{"enabled": bool, key: value, ...}``), every source of :data:`SOURCES`.
        description: free text.
    """

    name: str
    source: str
    sources: dict = field(default_factory=dict)
    description: str = ""

    def on(self, source: str) -> bool:
        return bool(self.sources.get(source, {}).get("enabled", False))

    @property
    def is_ideal(self) -> bool:
        """Whether every source is off: the world is the model's (today's simulator, to the bit)."""
        return not any(self.on(s) for s in SOURCES)

    def get(self, source: str, key: str) -> float:
        return self.sources[source][key]

    def only(self, source: str) -> "WorldSpec":
        """This world with every mismatch but ``source`` switched off (to measure one mismatch alone); what the
        robot states (:data:`STATED`) stays as it is."""
        if source not in SOURCES:
            raise ConfigError(f"world source {source!r}: expected one of {', '.join(SOURCES)}")
        sources = {s: {**v, "enabled": v.get("enabled", False) and (s == source or s in STATED)}
                   for s, v in self.sources.items()}
        return WorldSpec(f"{self.name}-only-{source}", self.source, sources, self.description)

    def to_dict(self) -> dict:
        """The description as its file holds it (with every source, off ones too)."""
        return {"format": WORLD_FORMAT, "version": WORLD_VERSION, "name": self.name,
                "description": self.description, **{s: dict(self.sources[s]) for s in SOURCES}}

    def digest(self) -> str:
        """A short digest of what the world does (the sources that are on, and their magnitudes)."""
        active = {s: self.sources[s] for s in SOURCES if self.on(s)}
        return hashlib.sha256(json.dumps(active, sort_keys=True).encode()).hexdigest()[:10]


def world_from_dict(data, where: str) -> WorldSpec:
    """Check a parsed world file and return it; ``where`` names the file in errors.

    Raises:
        ConfigError: one line naming ``where`` and the bad key.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping with format: {WORLD_FORMAT}, got {type(data).__name__}")
    for key in data:
        if key not in TOP_KEYS:
            raise ConfigError(f"{where}: unknown key {key!r} (expected one of {', '.join(TOP_KEYS)})")
    if data.get("format") != WORLD_FORMAT:
        raise ConfigError(f"{where}: format: expected {WORLD_FORMAT!r}, got {data.get('format')!r}")
    if data.get("version") != WORLD_VERSION:
        raise ConfigError(f"{where}: version: expected {WORLD_VERSION}, got {data.get('version')!r}")
    name = data.get("name", Path(where).stem)
    if not isinstance(name, str) or not name.strip() or any(c in name for c in "/\\ "):
        raise ConfigError(f"{where}: name: expected a word (no spaces or slashes), got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{where}: description: expected text, got {type(description).__name__}")
    sources = {}
    for source, (_, keys) in SOURCES.items():
        given = data.get(source, {"enabled": False})
        if not isinstance(given, dict):
            raise ConfigError(f"{where}: {source}: expected a mapping with 'enabled' and its magnitudes, "
                              f"got {type(given).__name__}")
        for key in given:
            if key != "enabled" and key not in keys:
                raise ConfigError(f"{where}: {source}.{key}: unknown key (expected enabled, {', '.join(keys)})")
        if not isinstance(given.get("enabled"), bool):
            raise ConfigError(f"{where}: {source}.enabled: expected true or false, got {given.get('enabled')!r}")
        settings = {"enabled": given["enabled"]}
        for key, (check, unit) in keys.items():
            if key not in given:
                if given["enabled"] and (source, key) not in OPTIONAL:
                    raise ConfigError(f"{where}: {source}.{key}: missing (the source is on; {unit})")
                continue
            problem = check(given[key])
            if problem:
                raise ConfigError(f"{where}: {source}.{key}: expected {problem} ({unit}), got {given[key]!r}")
            value = given[key]
            settings[key] = ([float(v) for v in value] if isinstance(value, list)
                             else int(value) if check is _seed else float(value))
        sources[source] = settings
    return WorldSpec(name=name, source=where, sources=sources, description=description)


def world_path(spec: str | Path) -> Path:
    """The file of a shipped world's name, or ``spec`` as a path."""
    if str(spec) in SHIPPED:
        return WORLDS_DIR / f"{spec}.yaml"
    return Path(spec)


def load_world(spec: str | Path | WorldSpec | None = None) -> WorldSpec:
    """A world by shipped name (``ideal``, ``realistic``) or file path; None is ``ideal``.

    Raises:
        ConfigError: no such file, not YAML, or not a valid world (one line naming the file and key).
    """
    import yaml

    if isinstance(spec, WorldSpec):
        return spec
    spec = DEFAULT_WORLD if spec is None else spec
    path = world_path(spec)
    where = str(spec) if str(spec) in SHIPPED else str(path)
    if not path.is_file():
        raise ConfigError(f"--world {spec}: no such file (give ideal, realistic or a world YAML file)")
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"{where}: not a readable YAML file ({' '.join(str(exc).split())})") from None
    return world_from_dict(data, where)
