"""Estimator configuration: one typed, documented place for every constant.

The defaults are the ones the README's figures were measured with. A run writes
the full configuration it used next to its results (``EstimatorConfig.to_dict``),
and ``load_config`` reads the same keys back from a YAML or JSON file; unknown
keys and bad values are :class:`~multiscope.errors.ConfigError` naming the file
and the key.

Every field states its type and range in its annotation, and
:meth:`EstimatorConfig.validate` checks them with pydantic: a schema library
rather than hand-written checks, because the rules then sit on the fields they
govern (a new field cannot be added without saying its range), types are strict
(``true`` is not a count, ``"1e-3"`` is not a number, ``NaN`` is not a scale),
and every error names its field, nested ones included (``losses.memory``). The
config stays a plain dataclass, so the estimator reads it as before. The few
rules that relate fields to each other are checked after the schema, in
:func:`_check_relations`.

The fields are grouped into the sections of :data:`SECTIONS` (the filter, the losses,
the refinement, the joint search, the models, and the alternatives kept for ablations):
each field's metadata names its section, unit and meaning, and its range is its
annotation, so the reference (docs/configuration.md and ``multiscope config``'s
comments, :mod:`multiscope.estimator.config_reference`) is generated, never written by
hand. A file may group its keys by section or list them flat (the form of the records,
which ``to_dict`` keeps); the estimator reads the flat attributes either way.

The paper leaves particle counts, step counts, loss weights, the noise schedule
and which particle is "the estimate" open; the choices here are documented next
to each field.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BeforeValidator, ConfigDict, Field, Strict, TypeAdapter, ValidationError, with_config

from multiscope import files
from multiscope.episode import MAX_SENSOR_SIGMA, MIN_SENSOR_SIGMA
from multiscope.errors import ConfigError

#: Seeds are non-negative 64-bit integers (what numpy's generators take and JSON keeps exact).
MAX_SEED = 2**63 - 1
#: Particle counts: every tool particle is scored against every probe particle, so the
#: work and memory grow with the square; 4000 is ~16 million pairs per step.
MAX_PARTICLES = 4000

def _from_numpy(value):
    """numpy scalars (``np.int64(16)``, ``np.float32(0.4)``) as the Python numbers they stand for."""
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def _number(**bounds):
    """A finite float within ``bounds``; strict: it takes ints (1 is 1.0) but never text or booleans."""
    return Annotated[float, BeforeValidator(_from_numpy), Strict(), Field(allow_inf_nan=False, **bounds)]


def _integer(**bounds):
    """An int within ``bounds``; strict: never a float, text or a boolean."""
    return Annotated[int, BeforeValidator(_from_numpy), Strict(), Field(**bounds)]


Seed = _integer(ge=0, le=MAX_SEED)
Count = _integer(ge=1)
NonNegativeInt = _integer(ge=0)
Particles = _integer(ge=2, le=MAX_PARTICLES)
Steps = _integer(ge=1, le=1000)
Flag = Annotated[bool, Strict()]
# Scales and weights are bounded to [1e-9, 1e6]: far beyond that the score's
# exponentials overflow (a contact scale of 1e200 does).
Positive = _number(ge=1e-9, le=1e6)
NonNegative = _number(ge=0, le=1e6)
SensorSigma = _number(ge=MIN_SENSOR_SIGMA, le=MAX_SENSOR_SIGMA)  # N or N·m, as an episode's Sigma_m may state
NoiseStep = _number(gt=0, le=1.0)  # m for x and z, rad for theta
Fraction = _number(ge=0, lt=1)
Noise3 = tuple[NoiseStep, NoiseStep, NoiseStep]

LOSS_NAMES = ("penetration", "contact", "force", "wrench", "memory")
LOSS_LETTERS = {"P": "penetration", "C": "contact", "F": "force", "W": "wrench", "M": "memory"}


@dataclass
class Losses:
    """Which losses enter the pair score (the paper's ablations switch them off)."""

    penetration: Flag = True  # L_P, Eq. 1
    contact: Flag = True  # L_C, Eq. 2
    force: Flag = True  # L_F, Eq. 3
    wrench: Flag = True  # L_Gamma, Eq. 5
    memory: Flag = True  # L_M, Eq. 9

    @classmethod
    def from_letters(cls, letters: str, where: str = "--losses") -> "Losses":
        """``"P+C+F"`` or ``"PCF"`` or ``"full"`` -> Losses (letters P, C, F, W, M)."""
        if not isinstance(letters, str):
            raise ConfigError(f"{where}: expected letters like 'P+C+F' or 'full', got {letters!r}")
        text = letters.strip().upper().replace("+", "").replace(",", "")
        if text == "FULL":
            return cls()
        bad = [c for c in text if c not in LOSS_LETTERS]
        if bad or not text:
            raise ConfigError(f"{where} {letters!r}: expected letters from P, C, F, W, M (or 'full')")
        return cls(**{name: (letter in text) for letter, name in LOSS_LETTERS.items()})

    def letters(self) -> str:
        on = [letter for letter, name in LOSS_LETTERS.items() if getattr(self, name)]
        return "full" if len(on) == len(LOSS_LETTERS) else "+".join(on)


#: The configuration's sections, in the order a file and the reference list them:
#: the key a file writes (``filter: {n_opp: 60}``) and what the section holds. The
#: names differ from every field's (``losses`` and ``joint_search`` are fields), so a
#: key at the top of a file is a section or a field, never both.
SECTIONS = {
    "filter": "The particle filter: particle counts, SCOPE and CPFGrasp steps, the noise schedule, resampling and "
              "memory dropout.",
    "scoring": "The losses: which losses enter the pair score, and the scale each is divided by before they are "
               "summed.",
    "refinement": "The joint refinement (estimator/refine.py): the filter's best modes polished against every poke "
                  "at once, with restarts.",
    "search": "The joint search (estimator/joint_search.py): a cross-entropy search over both poses against every "
              "poke at once, whose best pairs join the refinement's starts.",
    "models": "The physical and sensor models: friction, the sensor's noise, what counts as a contact, CPFGrasp's "
              "motion model, the grasp rule's point grids and the models' own uncertainty.",
    "ablations": "The alternatives kept for ablations and comparisons: each default is the method the figures use.",
}


def _key(default, section: str, unit: str, meaning: str, *, factory=None):
    """A field with its reference: its section (a key of :data:`SECTIONS`), unit ("—" for none) and meaning."""
    metadata = {"section": section, "unit": unit, "meaning": meaning}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


@with_config(ConfigDict(extra="forbid"))
@dataclass
class EstimatorConfig:
    """Every constant of CPFGrasp, SCOPE and MultiSCOPE (SI units).

    Each annotation is the field's type and range (see the module docstring);
    :meth:`validate` checks them and the relations between fields. Each field's
    metadata gives its section (:data:`SECTIONS`), unit and meaning: the reference
    that ``multiscope config`` and docs/configuration.md are generated from. The
    fields keep the order the records were always written in, so ``to_dict`` and
    its digest stay the same; the sections are a view of them.
    """

    seed: Seed = _key(
        0, "filter", "—", "Seed of the estimator's random generator (the same seed, the same estimate).")

    # --- particles and steps -------------------------------------------------
    n_opp: Particles = _key(60, "filter", "—", "Object-pose particles per object (the paper's n_pp).")
    n_opp_search: Particles = _key(
        160, "filter", "—",
        "Each action's first step adds n_opp_search - n_opp fresh prior draws to the n_opp carried over "
        "(none when n_opp_search <= n_opp).")
    n_pairs_scored: Count = _key(
        256, "filter", "—", "Best cross pairs (by the cheap losses) that are also scored for penetration.")
    scope_steps: Steps = _key(20, "filter", "—", "SCOPE steps per action (N_os).")
    cpf_steps_first: Steps = _key(6, "filter", "—", "CPFGrasp steps at the first SCOPE step of an action.")
    cpf_steps: Steps = _key(2, "filter", "—", "Warm-started CPFGrasp steps at each later SCOPE step.")
    n_face: _integer(ge=1, le=96) = _key(
        3, "filter", "—", "CLP seeds per segmented face (N_face), of at most max_clp CLPs per OPP.")
    clp_init: Literal["faces", "random"] = _key(
        "faces", "ablations", "—",
        "How CLPs are seeded: on each segmented face (Alg. 1), or at random points (the Fig. 11 ablation).")
    n_random_clp: Count = _key(60, "ablations", "—", "CLPs per OPP when clp_init is random.")
    clp_motion_radius: _number(gt=0, le=0.1) = _key(
        0.004, "models", "m", "Neighbourhood within which CPFGrasp's motion model moves a CLP along the surface.")
    top_k_clp: Count = _key(6, "filter", "—", "CLPs per OPP used in the pairwise sums of L_C and L_F.")

    # --- measurement model --------------------------------------------------
    mu: _number(ge=0.01, le=10) = _key(
        0.5, "models", "—", "Friction coefficient of the linearised friction cone (one value, used everywhere).")
    n_fc: _integer(ge=3, le=64) = _key(8, "models", "—", "Generators of the linearised friction cone.")
    sigma_force: SensorSigma = _key(
        0.05, "models", "N", "Force noise (standard deviation) of Sigma_m when an episode states no sensor covariance.")
    sigma_torque: SensorSigma = _key(
        0.004, "models", "N·m",
        "Torque noise (standard deviation) of Sigma_m when an episode states no sensor covariance.")
    # A poke whose force (on either arm) is below this, or below 5 sigma of its force noise,
    # touched nothing and is not a measurement (it is skipped with a message).
    min_contact_force: _number(ge=0, le=100) = _key(
        0.5, "models", "N",
        "A poke whose force on either arm is below this (or below 5 sigma of its noise) touched nothing and is "
        "skipped.")
    kappa: Positive = _key(1.0, "filter", "1/score", "CLP weight s_i ~ exp(-kappa * loss_i) in CPFGrasp.")
    # None (the default) is the paper's flat cone. A real poke's force follows its command,
    # not the surface normal, so the prior only holds for oracle-aimed pokes. See docs/estimator.md.
    friction_angle_sigma_deg: _number(gt=0, le=90) | None = _key(
        None, "ablations", "deg",
        "A prior on the friction angle, penalising tangential force as 0.5*(angle/sigma)^2; null is the paper's "
        "flat cone.")

    # --- pair score (Eqs. 1-3, 5, 9): loss / scale, summed ------------------
    losses: Losses = _key(
        None, "scoring", "—",
        "Which losses enter the pair score: letters of P, C, F, W, M (or full), or a mapping of penetration, "
        "contact, force, wrench, memory to true/false.", factory=Losses)
    eps_pp: NonNegativeInt = _key(2, "scoring", "points", "Points in penetration tolerated by L_P (epsilon_pp).")
    scale_penetration: Positive = _key(2.0, "scoring", "points", "Scale of L_P in the pair score.")
    penetration_depth: _number(ge=0, le=0.1) = _key(
        0.001, "scoring", "m", "A surface point deeper than this inside the other object counts as penetrating.")
    scale_contact: Positive = _key(0.002, "scoring", "m", "Scale of L_C in the pair score.")
    scale_force: Positive = _key(0.3, "scoring", "N", "Scale of L_F in the pair score.")
    scale_wrench: Positive = _key(1.0, "scoring", "whitened", "Scale of L_Gamma (in whitened wrench units).")
    scale_memory: Positive = _key(
        0.0015, "scoring", "m", "Scale of the contact-cloud memory L_M (memory_mode cloud or both).")
    n_penetration_points: Count = _key(
        48, "scoring", "—", "Surface points per object, near its contact, tested for L_P.")
    # "lines" is exact (docs/estimator.md); "cloud" is the paper's contact cloud (Eqs. 8-9).
    memory_mode: Literal["cloud", "lines", "both"] = _key(
        "lines", "ablations", "—",
        "Memory of earlier actions: the lines of action measured (lines), the paper's contact cloud (cloud), "
        "or the two added (both).")
    line_miss_penalty: NonNegative = _key(
        10.0, "scoring", "score", "Score of a measured line of action that misses the object (the lines memory).")

    # --- noise model, divergence, memory ------------------------------------
    noise_initial: Noise3 = _key(
        (0.004, 0.004, float(np.deg2rad(3.0))), "filter", "m, m, rad",
        "Motion noise (x, z, theta) at the first SCOPE step of the first action.")
    noise_final: Noise3 = _key(
        (0.0004, 0.0004, float(np.deg2rad(0.3))), "filter", "m, m, rad",
        "Motion noise (x, z, theta) at an action's last SCOPE step, each at most noise_initial's.")
    noise_action_decay: _number(gt=0, le=1) = _key(
        0.7, "filter", "—",
        "Each later action starts from noise_initial times this per action (not below noise_final).")
    probe_noise_ratio: Positive = _key(0.6, "filter", "—", "The probe's motion noise relative to the tool's.")
    # The estimate and the refinement still weigh exp(-score). See docs/estimator.md, "The global search".
    resample_temperature: _number(ge=1.0, le=1000.0) = _key(
        1.0, "filter", "—", "Resampling weights are exp(-score / T) within an action; T > 1 keeps more modes alive.")
    elite_fraction: Fraction = _key(
        0.25, "filter", "—",
        "Fraction of n_opp: the best pairs kept unperturbed from the previous step (preventing divergence).")
    delta_c: Positive = _key(
        4.0, "filter", "—",
        "Memory dropout when an action's first contact score S_C0 exceeds delta_c * max(S_C-1, 1).")
    dropout_noise_gain: _number(ge=1, le=100) = _key(
        3.0, "filter", "—", "Factor by which the motion noise widens after a memory dropout.")
    estimate: Literal["weighted_mean", "best"] = _key(
        "weighted_mean", "ablations", "—",
        "The filter's estimate: the weighted mean of the final pairs, or the best pair.")

    # --- joint refinement (estimator/refine.py) -------------------------------
    refine: Flag = _key(True, "refinement", "—", "Polish the filter's best modes against every poke at once.")
    # "wrench": each arm's wrench under its Sigma_m, a contact and a force per poke. See docs/estimator.md.
    refine_model: Literal["wrench", "lines"] = _key(
        "lines", "ablations", "—",
        "The refinement's measurement model: each arm's line of action and a contact per poke (lines), or each "
        "arm's wrench under Sigma_m (wrench).")
    # "smooth": ObjectGeometry.smooth_cone_violation, with a slope along the surface.
    refine_cone: Literal["smooth", "samples"] = _key(
        "samples", "ablations", "—",
        "The lines model's friction-cone residual: the nearest samples' cones (samples), or a kernel-weighted "
        "soft minimum over nearby cones (smooth).")
    refine_modes: _integer(ge=1, le=20) = _key(
        3, "refinement", "—", "Distinct modes of the final pairs refined; the lowest cost wins.")
    refine_line_sigma: _number(ge=1e-6, le=0.1) = _key(
        0.0003, "refinement", "m", "Floor of a contact's standard deviation from its measured line of action.")
    refine_surface_sigma: _number(ge=1e-6, le=0.1) = _key(
        0.0003, "refinement", "m", "Standard deviation of a contact's distance from each object's surface.")
    refine_angle_sigma_deg: _number(ge=0.01, le=90) = _key(
        2.0, "refinement", "deg", "Standard deviation of a force's angle beyond the friction cone.")
    refine_robust_scale: Positive = _key(
        3.0, "refinement", "whitened", "Whitened residual at which the soft-L1 loss turns linear.")
    refine_max_evaluations: _integer(ge=5, le=100000) = _key(
        300, "refinement", "—", "Solver evaluations for each refined mode.")
    refine_restart_residual: Positive = _key(
        3.0, "refinement", "whitened", "Restart the refinement when a whitened residual is beyond this.")
    refine_accept_residual: Positive = _key(
        5.0, "refinement", "whitened",
        "Keep the filter's estimate when the best refinement leaves a whitened residual beyond this.")
    refine_restarts: _integer(ge=0, le=100) = _key(
        9, "refinement", "—", "Restarts per object, turned about its contact over the prior (0: none).")
    refine_prior_starts: _integer(ge=0, le=100) = _key(
        4, "refinement", "—", "Extra starts drawn from the prior box, each with a short budget.")
    refine_restart_evaluations: _integer(ge=1, le=100000) = _key(
        40, "refinement", "—", "Solver evaluations for each restart and each prior start.")
    mode_separation: Noise3 = _key(
        (0.003, 0.003, float(np.deg2rad(3.0))), "refinement", "m, m, rad",
        "Modes farther apart than this in either object are distinct (the filter's refined, the search's handed on).")
    # The grid SDF's error near sharp features (up to ~0.4 mm), a probe tip finer than the grid.
    # What a filter without the refinement reports as its belief: posterior.Posterior.filter_belief.
    filter_belief: Literal["refined", "particles"] = _key(
        "refined", "refinement", "—",
        "Without the refinement (refine off), the belief reported about the filter's estimate: a refinement "
        "started from it, its covariance (widened by the fit test) and its offset from the estimate (refined), "
        "or the final particles' weighted covariance (particles: collapsed, as the paper's).")
    # Tested on the refinement's whitened residuals: estimator/consistency.py.
    consistency_alpha: _number(ge=0.0, le=0.5) = _key(
        0.01, "refinement", "—",
        "The chi-square test's false-alarm rate: below this p-value the pokes fit no pose of the belief, and it is "
        "widened (0: never test).")
    # A miss as evidence (estimator/free_space.py): the probe's swept path was free space.
    free_space: Flag = _key(
        True, "refinement", "—",
        "Count a poke that touched nothing against the pose pairs under which the probe would have crossed the "
        "tool along its recorded path (the joint search's and the refined modes' costs).")
    free_space_tolerance: _number(ge=0.0, le=0.01) = _key(
        0.0005, "refinement", "m", "How deep the probe may seem to cross the tool on a miss before it costs (the "
        "guarded move's detection depth, the models' error).")
    free_space_sigma: _number(ge=1e-5, le=0.01) = _key(
        0.0005, "refinement", "m",
        "Depth beyond the tolerance that costs one standard deviation (the models' floor: a thin tool is crossed "
        "a few millimetres deep at most).")
    free_space_step: _number(ge=0.0002, le=0.02) = _key(
        0.002, "refinement", "m", "Spacing of the positions checked along a miss's path.")
    covariance_floor: Noise3 = _key(
        (0.0005, 0.0005, float(np.deg2rad(0.5))), "models", "m, m, rad",
        "What the models themselves leave uncertain (x, z, theta), added to a reported covariance.")

    # --- the joint search (estimator/joint_search.py) ---------------------------
    # Its best distinct pairs join the refinement's starts (the lowest refined cost still wins).
    joint_search: Flag = _key(True, "search", "—", "Run the joint search over both poses against every poke at once.")
    joint_search_from: _integer(ge=1, le=1000) = _key(
        2, "search", "pokes", "The first poke count it runs at (one poke leaves a valley).")
    joint_search_candidates: _integer(ge=10, le=MAX_PARTICLES) = _key(
        400, "search", "—", "Pose pairs drawn per iteration.")
    joint_search_iterations: _integer(ge=1, le=200) = _key(15, "search", "—", "Cross-entropy iterations.")
    joint_search_elite_fraction: _number(ge=0.01, le=0.5) = _key(
        0.1, "search", "—", "Fraction of the candidates kept each iteration; the rest are redrawn around them.")
    joint_search_spread_first: _number(gt=0, le=2) = _key(
        0.25, "search", "—",
        "The redraw's standard deviation at the first iteration, as a fraction of the prior's half-widths.")
    joint_search_spread_last: _number(gt=0, le=2) = _key(
        0.08, "search", "—",
        "The redraw's standard deviation at the last iteration (geometric in between), at most the first's.")
    joint_search_modes: _integer(ge=1, le=20) = _key(4, "search", "—", "Distinct pairs handed to the refinement.")
    # Where the pokes leave a valley, the filter's modes choose.
    joint_search_margin: NonNegative = _key(
        1.0, "search", "whitened cost",
        "A joint mode replaces the filter's refined best only when its cost is lower by this (1: a likelihood "
        "ratio of e).")
    joint_search_sample_spacing: _number(ge=0.0005, le=0.02) = _key(
        0.003, "search", "m", "Spacing of the probe's surface samples tried as contacts.")
    # 400 of the probe's ~1000 thinned samples, not 96: the probe pushes along its own axis, so many samples lie near
    # both lines, and under 8 % noise the 96 nearest left the true contact out (docs/results/line-shortlist).
    joint_search_line_shortlist: _integer(ge=1, le=10000) = _key(
        400, "search", "—", "Samples nearest both lines of action kept, per poke and pair.")
    joint_search_penetration_weight: NonNegative = _key(
        2.0, "search", "cost per point",
        "Cost of each probe point inside the tool, per penetration tolerance of depth.")
    joint_search_contact_shortlist: _integer(ge=1, le=10000) = _key(
        8, "search", "—", "Of the line shortlist, the samples slid by one linear step.")
    joint_search_cone_shortlist: _integer(ge=1, le=10000) = _key(
        3, "search", "—", "Of those, the best whose friction cones are tested.")
    joint_search_slide_sigma: _number(ge=1e-5, le=0.1) = _key(
        0.002, "search", "m", "How far the linear step may slide a contact (a standard deviation).")
    joint_search_penetration_tolerance: _number(ge=1e-6, le=0.01) = _key(
        0.0005, "search", "m", "A probe point deeper than this inside the tool counts as penetrating.")
    joint_search_penetration_points: _integer(ge=1, le=100000) = _key(
        120, "search", "—", "Probe points tested for penetration (evenly thinned).")

    # --- model constants: CLP motion, CLP seeds, the grasp rule's point grids ---
    # The two fractions of CPFGrasp's motion model add up to at most 1; the rest jump to a random
    # point of the CLP's own face.
    clp_stay_fraction: Fraction = _key(
        0.4, "models", "—", "Probability that CPFGrasp's motion model leaves a resampled CLP where it is.")
    clp_neighbour_fraction: Fraction = _key(
        0.4, "models", "—",
        "Probability that it moves a CLP to a surface neighbour within clp_motion_radius (else to a random point "
        "of its face).")
    max_clp: _integer(ge=1, le=MAX_PARTICLES) = _key(
        96, "filter", "—", "CLP seeds per OPP at most (then a random subset of faces each).")
    grasp_finger_grid: _number(ge=0.0005, le=0.02) = _key(
        0.003, "models", "m", "Spacing of the finger and palm points of the grasp rule.")
    grasp_pad_grid: _number(ge=0.0005, le=0.02) = _key(
        0.002, "models", "m", "Spacing of the pad points of the grasp rule.")

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        for name in ("noise_initial", "noise_final", "mode_separation", "covariance_floor"):
            out[name] = list(getattr(self, name))
        return out

    def validate(self, where: str = "config") -> "EstimatorConfig":
        """Check every field's type and range and the relations between fields; returns self.

        Raises:
            ConfigError: one line, ``<where>: <field> = <value>: <what was expected>``.
        """
        _validated(dataclasses.asdict(self), where)
        return self


@functools.cache
def _schema() -> TypeAdapter:
    return TypeAdapter(EstimatorConfig)


def _validated(values: dict, where: str, spelled: dict | None = None) -> EstimatorConfig:
    """Build an :class:`EstimatorConfig` from plain values through the schema and the relations.

    ``spelled`` maps a field to how the file wrote it (``"filter.n_opp"``), for the error messages.
    """
    try:
        config = _schema().validate_python(values)
    except ValidationError as exc:
        raise ConfigError(_describe(exc.errors()[0], where, spelled or {})) from None
    _check_relations(config, where)
    return config


_EXPECTED = {
    "int_type": "expected an integer",
    "float_type": "expected a number",
    "bool_type": "expected true or false",
    "string_type": "expected text",
    "finite_number": "expected a finite number",
    "tuple_type": "expected a list of three numbers [x, z, theta]",
    "dataclass_type": "expected a mapping",
    "dataclass_exact_type": "expected a mapping",
}
_BOUNDS = {"greater_than": "> {gt}", "greater_than_equal": ">= {ge}", "less_than": "< {lt}", "less_than_equal": "<= {le}"}


def _describe(error: dict, where: str, spelled: dict) -> str:
    """One line for a pydantic error: the file, the field path (as the file wrote it), the value and what was expected."""
    kind = error.get("type", "")
    # A union's branch names ("function-after[...]", "none") are pydantic's, not the user's.
    parts = [p for p in error.get("loc", ()) if not (isinstance(p, str) and (p in ("none", "float") or "[" in p))]
    if parts and isinstance(parts[0], str):
        parts[0] = spelled.get(parts[0], parts[0])
    name = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in parts).lstrip(".") or "(top level)"
    if kind in ("unexpected_keyword_argument", "extra_forbidden"):
        known = LOSS_NAMES if len(parts) > 1 else [f.name for f in dataclasses.fields(EstimatorConfig)]
        close = difflib.get_close_matches(str(parts[-1]), known, n=1)
        hint = f"did you mean {close[0]}? " if close else ""
        return f"{where}: unknown option {name} ({hint}`multiscope config` lists them all)"
    value = error.get("input")
    if kind in ("too_short", "too_long") or (kind == "missing" and parts and isinstance(parts[-1], int)):
        # a noise triple of the wrong length: report the whole field
        field_parts = parts[:-1] if isinstance(parts[-1], int) else parts
        name = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in field_parts).lstrip(".")
        return f"{where}: {name} = {_short(list(value) if isinstance(value, tuple) else value)}: " \
               "expected three numbers [x, z, theta]"
    if isinstance(value, float) and not np.isfinite(value):
        message = "expected a finite number"
    elif kind in _BOUNDS:
        message = "expected " + _BOUNDS[kind].format(**error.get("ctx", {}))
    else:
        message = _EXPECTED.get(kind, error.get("msg", "invalid").replace("Input should be", "expected"))
    hint = ""
    if isinstance(value, str) and _looks_numeric(value):
        if kind == "float_type" and "e" in value.lower():
            hint = f" (YAML reads {value} as text; write {_yaml_float(value)}: a decimal point, and a sign in the exponent)"
        else:
            hint = " (a number in quotes is text: remove the quotes)"
    return f"{where}: {name} = {_short(value)}: {message}{hint}"


def _looks_numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _yaml_float(text: str) -> str:
    """``"1e-3"`` -> ``"1.0e-3"``, ``"1e5"`` -> ``"1.0e+5"``: the form YAML 1.1 reads as a number."""
    mantissa, _, exponent = text.strip().lower().partition("e")
    if "." not in mantissa:
        mantissa += ".0"
    if exponent and exponent[0] not in "+-":
        exponent = "+" + exponent
    return mantissa + (f"e{exponent}" if exponent else "")


def _short(value, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_relations(config: EstimatorConfig, where: str) -> None:
    """The rules that tie fields together (the schema checks each field alone)."""
    if not any(getattr(config.losses, name) for name in LOSS_NAMES):
        raise ConfigError(f"{where}: losses: every loss is off; the score would ignore the data (keep at least one)")
    for i, (first, last) in enumerate(zip(config.noise_initial, config.noise_final)):
        if last > first:
            raise ConfigError(f"{where}: noise_final[{i}] = {last!r} is larger than noise_initial[{i}] = {first!r}: "
                              "the noise shrinks over an action, from noise_initial to noise_final")
    if config.joint_search_spread_last > config.joint_search_spread_first:
        raise ConfigError(f"{where}: joint_search_spread_last = {config.joint_search_spread_last!r} is larger than "
                          f"joint_search_spread_first = {config.joint_search_spread_first!r}: the search narrows")
    if config.clp_stay_fraction + config.clp_neighbour_fraction > 1.0:
        raise ConfigError(f"{where}: clp_stay_fraction + clp_neighbour_fraction = "
                          f"{config.clp_stay_fraction!r} + {config.clp_neighbour_fraction!r} is more than 1 "
                          "(they are the motion model's probabilities to stay and to move to a neighbour)")
    if config.n_face > config.max_clp:
        raise ConfigError(f"{where}: n_face = {config.n_face!r} is more than max_clp = {config.max_clp!r}: "
                          "each OPP seeds at most max_clp CLPs, n_face on every face it seeds")
    n_elite = max(1, int(round(config.elite_fraction * config.n_opp)))
    if n_elite >= config.n_opp:
        raise ConfigError(f"{where}: elite_fraction = {config.elite_fraction!r} keeps all {config.n_opp} particles "
                          f"(n_opp) unperturbed, so the filter could never move; lower it or raise n_opp")


def config_from_dict(data, where: str = "config") -> EstimatorConfig:
    """Build a validated config from plain data (a YAML or JSON mapping; unknown keys are errors).

    The data are grouped by section (``{"filter": {"n_opp": 60}, "scoring": {"losses": "P+C+F"}}``,
    the sections of :data:`SECTIONS`, each key in its own), flat (``{"n_opp": 60}``, the form of
    the records and of earlier files), or a mix of the two; a key given twice, flat and in its
    section, is an error naming both. ``losses`` may be letters (``"P+C+F"``, ``"full"``) or a
    mapping of loss names to booleans; ``noise_initial``, ``noise_final``, ``mode_separation`` and
    ``covariance_floor`` are lists of three numbers (m, m, rad).

    Raises:
        ConfigError: one line naming ``where``, the key (as the data spell it) and the problem.
    """
    values, spelled = _flatten(data, where)
    losses_name = spelled.get("losses", "losses")
    if isinstance(values.get("losses"), str):
        values["losses"] = dataclasses.asdict(Losses.from_letters(values["losses"], where=f"{where}: {losses_name}"))
    elif "losses" in values and not isinstance(values["losses"], dict):
        raise ConfigError(f"{where}: {losses_name} = {_short(values['losses'])}: "
                          "expected letters like 'P+C+F' or a mapping")
    for key in ("noise_initial", "noise_final", "mode_separation", "covariance_floor"):
        if isinstance(values.get(key), list):
            values[key] = tuple(values[key])
    return _validated(values, where, spelled)


def section_of(name: str) -> str:
    """The section (a key of :data:`SECTIONS`) that field ``name`` belongs to."""
    return _field_sections()[name]


def fields_by_section() -> dict[str, list[str]]:
    """Each section's fields, in the class's order; every section of :data:`SECTIONS`, in its order."""
    grouped: dict[str, list[str]] = {section: [] for section in SECTIONS}
    for name, section in _field_sections().items():
        grouped[section].append(name)
    return grouped


@functools.cache
def _field_sections() -> dict[str, str]:
    return {f.name: f.metadata["section"] for f in dataclasses.fields(EstimatorConfig)}


def _flatten(data, where: str) -> tuple[dict, dict]:
    """Grouped or flat data -> (flat values, how the data spelled each field, e.g. ``"filter.n_opp"``)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of option names to values, got {type(data).__name__}")
    sections = _field_sections()
    values: dict = {}
    spelled: dict = {}

    def put(name, value, spelling):
        if name in values:
            raise ConfigError(f"{where}: {name} is given twice, as {spelled[name]} and as {spelling}: keep one")
        values[name] = value
        spelled[name] = spelling

    for key, value in data.items():
        if not isinstance(key, str):
            raise ConfigError(f"{where}: option names must be text, got {_short(key)}")
        if key in sections:
            put(key, value, key)
            continue
        if key not in SECTIONS:
            kind = "section" if isinstance(value, dict) else "option"
            raise ConfigError(f"{where}: unknown {kind} {key} ({_did_you_mean(key, [*SECTIONS, *sections])}"
                              "`multiscope config` lists them all)")
        if value is None:  # `filter:` with nothing under it
            continue
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: {key} = {_short(value)}: expected a mapping of the {key} section's options")
        for name, inner in value.items():
            if not isinstance(name, str):
                raise ConfigError(f"{where}: {key}: option names must be text, got {_short(name)}")
            home = sections.get(name)
            if home is None:
                own = [n for n, s in sections.items() if s == key]
                close = (difflib.get_close_matches(name, own, n=1)
                         or difflib.get_close_matches(name, list(sections), n=1))
                hint = f"did you mean {sections[close[0]]}.{close[0]}? " if close else ""
                raise ConfigError(f"{where}: unknown option {key}.{name} ({hint}`multiscope config` lists them all)")
            if home != key:
                raise ConfigError(f"{where}: {key}.{name}: {name} belongs in section {home} (write {home}.{name})")
            put(name, inner, f"{key}.{name}")
    return values, spelled


def _did_you_mean(word: str, known) -> str:
    close = difflib.get_close_matches(word, list(known), n=1)
    return f"did you mean {close[0]}? " if close else ""


def load_config(path: str | Path) -> EstimatorConfig:
    """Read an estimator configuration from a YAML or JSON file (``.json`` is JSON, anything else YAML).

    Raises:
        ConfigError: the file is missing, a folder, binary, unparsable, or holds a bad value.
    """
    source = str(path)
    text = files.read_text(path, "configuration", ConfigError)
    if Path(path).suffix.lower() == ".json":
        data = files.parse_json(text, source, "configuration", ConfigError)
    else:
        data = files.parse_yaml(text, source, ConfigError)
    if data is None:
        data = {}
    return config_from_dict(data, where=source)


#: The named methods (``--method``): configurations shipped in ``estimator/methods/``.
METHODS = ("ours", "paper")


def method_config(name: str) -> EstimatorConfig:
    """The configuration of a named method: ``ours`` (the defaults) or ``paper`` (MultiSCOPE as published).

    Raises:
        ConfigError: an unknown name.
    """
    if name not in METHODS:
        raise ConfigError(f"--method {name!r}: expected one of {', '.join(METHODS)}")
    return load_config(Path(__file__).with_name("methods") / f"{name}.yaml")


def chosen_config(config_path: str | Path | None, method: str | None) -> EstimatorConfig:
    """``--config FILE`` or ``--method NAME`` (or the defaults): one or the other, never both.

    Raises:
        ConfigError: both given (start from a method's file instead: ``multiscope config --method paper
        --out my.yaml``), an unknown method, or a bad file.
    """
    if config_path is not None and method is not None:
        raise ConfigError(f"--config {config_path} and --method {method}: give one (to change a method, "
                          f"write it out with `multiscope config --method {method} --out FILE`, edit it, "
                          "and pass --config FILE)")
    if method is not None:
        return method_config(method)
    return load_config(config_path) if config_path is not None else EstimatorConfig()

