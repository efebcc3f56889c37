"""CPFGrasp: the contact-location particle filter for a grasped object, batched.

For every object-pose particle (OPP) at once, a set of contact-location particles
(CLPs) lives on the object's surface (indices into the surface samples). Each CLP
is scored by how well a friction-cone force at that point explains the measured
wrist wrench (the batched QP of :mod:`multiscope.estimator.cone_qp`), then
resampled and moved to a nearby surface sample. Nothing here loops over
particles in Python.

Shapes: ``n`` OPPs, ``C`` CLPs per OPP. Frames: CLP indices are into the object
frame O's samples; outputs are in the arm's end-effector frame E.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multiscope.estimator.cone_qp import friction_cone_generators, solve_contact_wrench
from multiscope.estimator.config import EstimatorConfig
from multiscope.estimator.geometry import ObjectGeometry
from multiscope.estimator.resampling import log_normalize, resample_rows
from multiscope.transforms import rotate_vectors, transform_points


@dataclass(frozen=True)
class ClpState:
    """CPFGrasp's output for ``n`` OPPs with ``C`` CLPs each.

    Attributes:
        idx: ``(n, C)`` CLP sample indices (object frame O).
        points_E: ``(n, C, 3)`` CLP positions in E (m).
        forces_E: ``(n, C, 3)`` best friction-cone force at each CLP, in E (N), on the object.
        loss: ``(n, C)`` measurement loss of each CLP (whitened, plus the friction-angle prior).
        scores: ``(n, C)`` normalised weights ``s_i`` (rows sum to 1).
        wrench_error: ``(n,)`` ``eps_Gamma = sum_i s_i |Gamma_i - Gamma_EE|`` (Eq. 4), the norm whitened
            by ``Sigma_m`` and including the friction-angle prior when it is on.
    """

    idx: np.ndarray
    points_E: np.ndarray
    forces_E: np.ndarray
    loss: np.ndarray
    scores: np.ndarray
    wrench_error: np.ndarray


def initial_clps(geometry: ObjectGeometry, n_opp: int, config: EstimatorConfig, rng: np.random.Generator,
                 max_clp: int | None = None) -> np.ndarray:
    """CLP seeds ``(n_opp, C)``: ``n_face`` per segmented face, or uniformly at random.

    With more faces than ``max_clp / n_face`` (``max_clp`` defaults to ``config.max_clp``),
    each OPP gets a random subset of the faces (a different one per OPP), so every face
    is still seeded somewhere.
    """
    max_clp = config.max_clp if max_clp is None else max_clp
    if config.clp_init == "random":
        count = min(config.n_random_clp, len(geometry.points_O))
        return rng.integers(0, len(geometry.points_O), size=(n_opp, count))
    faces = geometry.faces
    n_faces_per_opp = max(1, min(len(faces), max_clp // config.n_face))
    if n_faces_per_opp == len(faces):
        chosen = np.broadcast_to(np.arange(len(faces)), (n_opp, len(faces)))
    else:
        chosen = np.argsort(rng.random((n_opp, len(faces))), axis=1)[:, :n_faces_per_opp]
    return geometry.random_in_faces(np.repeat(chosen, config.n_face, axis=1), rng)  # (n, C)


_CONFIGURED = object()
#: The widest friction cone a CLP gets (an edge's widening is capped here), rad.
MAX_CONE_HALF_ANGLE = np.deg2rad(80.0)


def cone_mu(geometry: ObjectGeometry, mu: float) -> np.ndarray | None:
    """``(M,)`` each surface sample's friction coefficient: ``mu`` with the cone widened by the sample's
    ``cone_extra`` (a sharp edge's), capped at :data:`MAX_CONE_HALF_ANGLE`; None where no sample is widened.
    Computed once per geometry and ``mu`` (CPFGrasp asks at every step, for thousands of CLPs)."""
    store = geometry.__dict__.setdefault("_cone_mu", {})
    if mu not in store:
        extra = geometry.cone_extra
        store[mu] = np.tan(np.minimum(np.arctan(mu) + extra, MAX_CONE_HALF_ANGLE)) if extra.any() else None
    return store[mu]


def score_clps(geometry: ObjectGeometry, E_T_O: np.ndarray, idx: np.ndarray, wrench_E: np.ndarray,
               whitening: np.ndarray, config: EstimatorConfig, friction_sigma=_CONFIGURED) -> ClpState:
    """Evaluate the measurement model at the CLPs ``idx`` ``(n, C)`` under poses ``E_T_O`` ``(n, 4, 4)``.

    ``friction_sigma`` (rad, or None for the flat cone) overrides the configured
    friction-angle prior, e.g. widened by the sensor noise.
    """
    if friction_sigma is _CONFIGURED:
        friction_sigma = None if config.friction_angle_sigma_deg is None else np.deg2rad(config.friction_angle_sigma_deg)
    n, c = idx.shape
    points_E = transform_points(E_T_O, geometry.points_O[idx])
    inward_E = -rotate_vectors(E_T_O, geometry.normals_O[idx])
    # On a sharp edge the normal is anywhere between its faces': the cone widens by half their angle.
    widened = cone_mu(geometry, config.mu)
    mu = widened[idx].reshape(-1) if widened is not None and geometry.cone_extra[idx].any() else config.mu
    generators = friction_cone_generators(inward_E.reshape(-1, 3), mu, config.n_fc)
    solution = solve_contact_wrench(points_E.reshape(-1, 3), generators, wrench_E, whitening)
    loss = solution.loss.reshape(n, c)
    forces_E = solution.force.reshape(n, c, 3)
    if friction_sigma is not None:
        norm = np.linalg.norm(forces_E, axis=-1)
        cos = np.einsum("ncj,ncj->nc", forces_E, inward_E) / np.maximum(norm, 1e-12)
        angle = np.arccos(np.clip(cos, -1.0, 1.0))
        angle = np.where(norm > 1e-9, np.maximum(angle - geometry.cone_extra[idx], 0.0), 0.0)
        loss = loss + 0.5 * (angle / friction_sigma) ** 2
    scores = log_normalize(-config.kappa * loss, axis=1)
    # |Gamma_i - Gamma_EE| in whitened units is sqrt(2 * residual loss); with the
    # friction-angle prior on, its penalty counts too, so a pose whose normals only
    # explain the wrench through a large friction angle is scored as worse.
    wrench_error = np.einsum("nc,nc->n", scores, np.sqrt(2.0 * np.maximum(loss, 0.0)))
    return ClpState(idx, points_E, forces_E, loss, scores, wrench_error)


def cpfgrasp(geometry: ObjectGeometry, E_T_O: np.ndarray, idx: np.ndarray, wrench_E: np.ndarray,
             whitening: np.ndarray, config: EstimatorConfig, rng: np.random.Generator, steps: int,
             friction_sigma=_CONFIGURED) -> ClpState:
    """Run ``steps`` CPFGrasp iterations for all OPPs at once.

    Each iteration weights the CLPs by the measurement model, resamples each OPP's
    CLPs systematically, and applies the motion model: a CLP stays
    (``clp_stay_fraction``, 40 %), moves to a random surface neighbour within
    ``clp_motion_radius`` (``clp_neighbour_fraction``, 40 %), or jumps to a random
    point of its own face (the rest), so a face is explored end to end in a
    few steps while the best CLPs are refined in place. The state returned is
    the last weighting, not resampled.

    Args:
        geometry: the object's samples and neighbour lists.
        E_T_O: ``(n, 4, 4)`` OPP poses.
        idx: ``(n, C)`` initial CLP indices (seeds or last step's CLPs).
        wrench_E: ``(6,)`` measured external wrench ``[F; T]`` at E, in E.
        whitening: ``(6, 6)`` ``Sigma_m^{-1/2}``.
    """
    state = score_clps(geometry, E_T_O, idx, wrench_E, whitening, config, friction_sigma)
    stay, stay_or_near = config.clp_stay_fraction, config.clp_stay_fraction + config.clp_neighbour_fraction
    for _ in range(steps - 1):
        cols = resample_rows(state.scores, rng)
        idx = np.take_along_axis(state.idx, cols, axis=1)
        u = rng.random(idx.shape)
        k = geometry.neighbors.shape[1]
        near = geometry.neighbors[idx, rng.integers(0, k, size=idx.shape)]
        jump = geometry.random_on_same_face(idx, rng)
        idx = np.where(u < stay, idx, np.where(u < stay_or_near, near, jump))
        state = score_clps(geometry, E_T_O, idx, wrench_E, whitening, config, friction_sigma)
    return state


def top_clps(state: ClpState, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``k`` best-scoring CLPs per OPP: points ``(n, k, 3)``, forces ``(n, k, 3)`` (E), renormalised scores ``(n, k)``."""
    k = min(k, state.scores.shape[1])
    order = np.argsort(-state.scores, axis=1)[:, :k]
    scores = np.take_along_axis(state.scores, order, axis=1)
    scores = scores / np.maximum(scores.sum(axis=1, keepdims=True), 1e-300)
    points = np.take_along_axis(state.points_E, order[..., None], axis=1)
    forces = np.take_along_axis(state.forces_E, order[..., None], axis=1)
    return points, forces, scores


def contact_estimate(state: ClpState) -> np.ndarray:
    """Score-weighted mean contact point per OPP ``(n, 3)`` in E (Eq. 8 without the pair score)."""
    return np.einsum("nc,ncj->nj", state.scores, state.points_E)
