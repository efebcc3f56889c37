"""Estimator configuration: one typed, documented place for every constant.

The defaults are the ones the README's figures were measured with. A run writes
the full configuration it used next to its results (``EstimatorConfig.to_dict``),
and ``load_config`` reads the same keys back from a YAML or JSON file; unknown
keys and bad values are :class:`~multiscope.errors.ConfigError` naming the file
and the key.

The paper leaves particle counts, step counts, loss weights, the noise schedule
and which particle is "the estimate" open; the choices here are documented next
to each field.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from multiscope.errors import ConfigError

LOSS_NAMES = ("penetration", "contact", "force", "wrench", "memory")
LOSS_LETTERS = {"P": "penetration", "C": "contact", "F": "force", "W": "wrench", "M": "memory"}


@dataclass
class Losses:
    """Which losses enter the pair score (the paper's ablations switch them off)."""

    penetration: bool = True  # L_P, Eq. 1
    contact: bool = True  # L_C, Eq. 2
    force: bool = True  # L_F, Eq. 3
    wrench: bool = True  # L_Gamma, Eq. 5
    memory: bool = True  # L_M, Eq. 9

    @classmethod
    def from_letters(cls, letters: str) -> "Losses":
        """``"P+C+F"`` or ``"PCF"`` or ``"full"`` -> Losses (letters P, C, F, W, M)."""
        text = letters.strip().upper().replace("+", "").replace(",", "")
        if text == "FULL":
            return cls()
        bad = [c for c in text if c not in LOSS_LETTERS]
        if bad or not text:
            raise ConfigError(f"--losses {letters!r}: expected letters from P, C, F, W, M (or 'full')")
        return cls(**{name: (letter in text) for letter, name in LOSS_LETTERS.items()})

    def letters(self) -> str:
        on = [letter for letter, name in LOSS_LETTERS.items() if getattr(self, name)]
        return "full" if len(on) == len(LOSS_LETTERS) else "+".join(on)


@dataclass
class EstimatorConfig:
    """Every constant of CPFGrasp, SCOPE and MultiSCOPE (SI units)."""

    seed: int = 0

    # --- particles and steps -------------------------------------------------
    n_opp: int = 60  # object-pose particles per object (the paper's n_pp)
    # Each action's first step adds n_opp_search - n_opp fresh prior draws to the carried
    # n_opp (so the first action starts from those 100 draws alone).
    n_opp_search: int = 160
    n_pairs_scored: int = 256  # best cross pairs (by the cheap losses) that also get L_P
    scope_steps: int = 20  # SCOPE steps per action (N_os), as in SCOPE
    cpf_steps_first: int = 6  # CPFGrasp steps at the first SCOPE step of an action
    cpf_steps: int = 2  # warm-started CPFGrasp steps at later SCOPE steps
    n_face: int = 3  # CLP seeds per segmented face (N_face)
    clp_init: str = "faces"  # "faces" (Alg. 1) or "random" (the Fig. 11 ablation)
    n_random_clp: int = 60  # CLPs per OPP when clp_init == "random"
    clp_motion_radius: float = 0.004  # m, the CLP motion model's neighbourhood
    top_k_clp: int = 6  # CLPs per OPP used in the pairwise sums of L_C and L_F

    # --- measurement model --------------------------------------------------
    mu: float = 0.5  # friction coefficient of the linearised cone (one value, used everywhere)
    n_fc: int = 8  # friction-cone generators
    sigma_force: float = 0.05  # N, default Sigma_m when the episode has no sensor covariance
    sigma_torque: float = 0.004  # N*m
    # A poke whose force (on either arm) is below this, or below 5 sigma of its force noise,
    # touched nothing and is not a measurement (it is skipped with a message).
    min_contact_force: float = 0.5  # N
    kappa: float = 1.0  # CLP weight s_i ~ exp(-kappa * loss_i)
    # A prior on the friction angle (deg): penalises tangential force as 0.5*(angle/sigma)^2.
    # None (the default) is the paper's flat cone. A real poke's force follows its command,
    # not the surface normal, so the prior only holds for oracle-aimed pokes. See docs/estimator.md.
    friction_angle_sigma_deg: float | None = None

    # --- pair score (Eqs. 1-3, 5, 9): loss / scale, summed ------------------
    losses: Losses = field(default_factory=Losses)
    eps_pp: int = 2  # points in penetration tolerated (epsilon_pp)
    scale_penetration: float = 2.0  # points
    penetration_depth: float = 0.001  # m, a point deeper than this counts as penetrating
    scale_contact: float = 0.002  # m
    scale_force: float = 0.3  # N
    scale_wrench: float = 1.0  # whitened wrench units
    scale_memory: float = 0.0015  # m
    n_penetration_points: int = 48  # surface points per object near its contact, for L_P
    # Memory of earlier actions: "cloud" is the paper's contact cloud (Eqs. 8-9);
    # "lines" scores each candidate pair against the lines of action measured in
    # earlier actions (exact, see docs/estimator.md); "both" adds the two.
    memory_mode: str = "lines"
    line_miss_penalty: float = 10.0  # score units, for a line of action that misses the object

    # --- noise model, divergence, memory ------------------------------------
    noise_initial: tuple[float, float, float] = (0.004, 0.004, float(np.deg2rad(3.0)))  # x, z (m), theta (rad)
    noise_final: tuple[float, float, float] = (0.0004, 0.0004, float(np.deg2rad(0.3)))
    noise_action_decay: float = 0.7  # each later action starts with a smaller noise
    probe_noise_ratio: float = 0.6  # probe noise relative to the tool's
    elite_fraction: float = 0.25  # of n_opp: best pairs kept from the previous step (preventing divergence)
    delta_c: float = 4.0  # memory dropout when S_C0 > delta_c * max(S_C-1, 1); see docs/estimator.md
    dropout_noise_gain: float = 3.0
    estimate: str = "weighted_mean"  # "weighted_mean" of the final pairs or "best" pair

    # --- joint refinement (estimator/refine.py) -------------------------------
    refine: bool = True  # polish the filter's best modes against every poke at once
    refine_modes: int = 3  # distinct modes of the final pairs refined; the lowest cost wins
    refine_line_sigma: float = 0.0003  # m, a contact's distance from a measured line of action (floor)
    refine_surface_sigma: float = 0.0003  # m, a contact's distance from each surface
    refine_angle_sigma_deg: float = 2.0  # deg beyond the friction cone
    refine_robust_scale: float = 3.0  # whitened residual where the soft-L1 loss turns linear
    refine_max_evaluations: int = 300
    refine_restart_residual: float = 3.0  # restart the refinement when a whitened residual is beyond this
    refine_restarts: int = 9  # starts per object, turned about its contact over the prior's theta range

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["noise_initial"] = list(self.noise_initial)
        out["noise_final"] = list(self.noise_final)
        return out

    def validate(self, where: str = "config") -> "EstimatorConfig":
        positive_ints = ("n_opp", "n_pairs_scored", "scope_steps", "cpf_steps_first", "cpf_steps", "n_face", "n_fc", "top_k_clp")
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"{where}: {name} = {value!r}: expected a positive integer")
        for name in ("mu", "sigma_force", "sigma_torque", "min_contact_force", "kappa", "clp_motion_radius", "scale_contact", "scale_force",
                     "scale_wrench", "scale_memory", "scale_penetration", "delta_c"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ConfigError(f"{where}: {name} = {value!r}: expected a positive number")
        if self.clp_init not in ("faces", "random"):
            raise ConfigError(f"{where}: clp_init = {self.clp_init!r}: expected 'faces' or 'random'")
        if self.memory_mode not in ("cloud", "lines", "both"):
            raise ConfigError(f"{where}: memory_mode = {self.memory_mode!r}: expected 'cloud', 'lines' or 'both'")
        if self.estimate not in ("weighted_mean", "best"):
            raise ConfigError(f"{where}: estimate = {self.estimate!r}: expected 'weighted_mean' or 'best'")
        return self


def config_from_dict(data: dict, where: str = "config") -> EstimatorConfig:
    """Build a validated config from plain data (unknown keys are errors)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of option names to values")
    known = {f.name for f in dataclasses.fields(EstimatorConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown option(s) {', '.join(unknown)}")
    values = dict(data)
    if "losses" in values:
        losses = values["losses"]
        if isinstance(losses, str):
            values["losses"] = Losses.from_letters(losses)
        elif isinstance(losses, dict):
            bad = sorted(set(losses) - set(LOSS_NAMES))
            if bad:
                raise ConfigError(f"{where}: losses: unknown loss(es) {', '.join(bad)}")
            values["losses"] = Losses(**{k: bool(v) for k, v in losses.items()})
        else:
            raise ConfigError(f"{where}: losses: expected letters like 'P+C+F' or a mapping")
    for key in ("noise_initial", "noise_final"):
        if key in values:
            try:
                values[key] = tuple(float(v) for v in values[key])
                assert len(values[key]) == 3
            except (TypeError, ValueError, AssertionError):
                raise ConfigError(f"{where}: {key}: expected three numbers [x, z, theta]") from None
    try:
        return EstimatorConfig(**values).validate(where)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def load_config(path: str | Path) -> EstimatorConfig:
    """Read an estimator configuration from a YAML or JSON file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such configuration file")
    text = path.read_text()
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as exc:  # noqa: BLE001 - any parse failure is the user's file
        raise ConfigError(f"{path}: cannot parse: {str(exc).splitlines()[0]}") from None
    return config_from_dict(data or {}, where=str(path))
