"""What a belief promises: its covariance, its 90 % region, and whether the robot needs more pokes.

An estimate's belief about each object's in-hand pose ``[x, z, theta]`` is a
Gaussian: the mean it reports and the covariance of
:func:`multiscope.estimator.multiscope.mixture_covariance` (the joint refinement's
modes as a mixture), or, when no refinement ran, the final particles' weighted
covariance. Its 90 % credible region is the ellipsoid ``e^T C^-1 e <= chi2_3(0.9)``.

A reported region is a promise: over many trials the truth should lie inside it
about 90 % of the time. :func:`normalised_error` (the NEES) is what a trial checks
it with, and ``multiscope evaluate`` and ``benchmarks/accuracy.py`` report how
often it held.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multiscope.transforms import wrap_angle

#: The 90 % quantiles of the chi-square distribution with 1, 2 and 3 degrees of freedom
#: (scipy.stats.chi2.ppf(0.9, k)): a Gaussian's 90 % interval, disc and ellipsoid.
CHI2_90 = {1: 2.7055, 2: 4.6052, 3: 6.2514}
CHI2_3_90 = CHI2_90[3]
#: A tiny variance (m^2, m^2, rad^2) that keeps a collapsed particle set's covariance invertible.
_EPSILON = 1e-12


def belief_covariance(estimate, arm: str) -> np.ndarray:
    """``(3, 3)`` the covariance an estimate reports (m, m, rad): the refinement's mixture when it ran,
    else the final particles' weighted covariance."""
    if estimate.covariance is not None:
        return np.asarray(estimate.covariance[arm], dtype=float)
    particles, w = estimate.particles[arm], estimate.weights
    centred = particles - w @ particles
    return (centred * w[:, None]).T @ centred + np.eye(3) * _EPSILON


def normalised_error(estimate: np.ndarray, truth: np.ndarray, covariance: np.ndarray) -> float:
    """The NEES ``e^T C^-1 e`` of an in-hand pose error ``e = estimate - truth`` (theta wrapped)."""
    e = np.asarray(estimate, dtype=float) - np.asarray(truth, dtype=float)
    e[2] = wrap_angle(e[2])
    try:
        return float(e @ np.linalg.solve(np.asarray(covariance, dtype=float), e))
    except np.linalg.LinAlgError:
        return float("inf")


@dataclass(frozen=True)
class Tolerance:
    """How close the robot needs each pose: translation (m) and rotation (rad)."""

    translation: float
    rotation: float

    @classmethod
    def parse(cls, text: str, where: str | None = "--tolerance") -> "Tolerance":
        """``"0.2cm,1deg"`` (units m, cm, mm; deg, rad) -> Tolerance.

        Raises:
            ValueError: one line, prefixed with ``where`` (none when ``where`` is None: argparse names the flag).
        """
        parts = [p.strip() for p in str(text).split(",")]
        try:
            if len(parts) != 2:
                raise ValueError(f"expected a translation and a rotation such as 0.2cm,1deg, got {text!r}")
            return cls(_quantity(parts[0], {"m": 1.0, "cm": 0.01, "mm": 0.001}, text),
                       _quantity(parts[1], {"deg": np.pi / 180.0, "rad": 1.0}, text))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}" if where else str(exc)) from None


def _quantity(text: str, units: dict[str, float], whole: str) -> float:
    for unit in sorted(units, key=len, reverse=True):
        if text.endswith(unit):
            try:
                value = float(text[: -len(unit)])
            except ValueError:
                break
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{text!r} must be a positive finite value")
            return value * units[unit]
    raise ValueError(f"{text!r} in {whole!r} needs a unit ({', '.join(units)})")


def region_90(covariance: np.ndarray) -> dict:
    """The 90 % credible region of a ``(3, 3)`` belief, as JSON-ready numbers.

    ``translation_radius``: the 90 % disc of the position's marginal (m, along its widest
    axis); ``rotation_half_width``: the 90 % interval of theta (rad); ``chi2``: the bound on
    ``e^T C^-1 e`` of the 90 % ellipsoid; ``half_widths``: each axis's 90 % marginal interval.
    """
    cov = np.asarray(covariance, dtype=float)
    widest = float(np.max(np.linalg.eigvalsh(cov[:2, :2])))
    return {
        "chi2": CHI2_3_90,
        "half_widths": (np.sqrt(CHI2_90[1] * np.diag(cov))).tolist(),
        "translation_radius": float(np.sqrt(CHI2_90[2] * max(widest, 0.0))),
        "rotation_half_width": float(np.sqrt(CHI2_90[1] * max(cov[2, 2], 0.0))),
    }


def more_pokes_needed(covariances: dict[str, np.ndarray], tolerance: Tolerance, consistent: bool = True) -> bool:
    """Whether either object's 90 % region still reaches beyond ``tolerance``, or the pokes failed their fit
    test (``consistent`` False: :mod:`multiscope.estimator.consistency`; no region is trusted then)."""
    if not consistent:
        return True
    for cov in covariances.values():
        region = region_90(cov)
        if region["translation_radius"] > tolerance.translation or region["rotation_half_width"] > tolerance.rotation:
            return True
    return False
