"""Whether the pokes agree with the belief: the chi-square test of the refined fit, and the widening it asks for.

The joint refinement (:mod:`multiscope.estimator.refine`) whitens every residual by its
standard deviation (the stated sensor noise, the models' floors). If the model is right
and the mode is the true one, the sum of their squares is chi-square distributed with as
many degrees of freedom as there are residual rows beyond the unknowns
(:attr:`~multiscope.estimator.refine.Refinement.dof`: the rows less the parameters the pokes
determine, a real number). A sum far in that distribution's
tail (p-value below ``consistency_alpha``) says that no pose near the mode explains the
pokes at the stated noise: the mode is wrong, or the world differs from the model (a
biased sensor, a base off its calibration, a slip). Either way the belief must not stay
narrow.

The response is the one of weighted least squares with an unknown variance factor
(the Birge ratio): ``s^2 = chi2 / dof`` estimates how much larger the residuals' spread
is than stated, and the belief is formed as if ``Sigma_m`` were ``s^2`` times larger:
each mode's Laplace covariance is scaled by ``s^2`` and the modes' likelihood weights
are tempered, ``exp(-cost / s^2)``, so that other modes the refinement found share the
belief instead of one sharp wrong one (:func:`multiscope.estimator.posterior.mixture_covariance`).
The estimate itself (the best mode) is not moved; the test's verdict is reported with it
and makes :func:`multiscope.estimator.credible.more_pokes_needed` say yes.

scipy's :func:`scipy.stats.chi2.sf` gives the p-value.
"""

from __future__ import annotations

from dataclasses import dataclass

from scipy.stats import chi2 as chi2_distribution


@dataclass(frozen=True)
class FitTest:
    """The chi-square test of one refined fit.

    Attributes:
        chi2: the sum of the squared whitened residuals.
        dof: its degrees of freedom (<= 0: the pokes cannot test the fit; it passes).
        p_value: ``P(X >= chi2)`` for ``X ~ chi2(dof)`` (1 without degrees of freedom).
        consistent: ``p_value >= alpha``.
        inflation: the variance factor the belief was widened by (1 when consistent).
    """

    chi2: float
    dof: float
    p_value: float
    consistent: bool
    inflation: float

    def to_dict(self) -> dict:
        return {"chi2": self.chi2, "dof": self.dof, "p_value": self.p_value, "consistent": self.consistent,
                "inflation": self.inflation}


def fit_test(chi2: float, dof: float, alpha: float) -> FitTest:
    """The test of a fit with whitened ``chi2`` on ``dof`` degrees of freedom at false-alarm rate ``alpha``.

    With ``alpha`` 0 or no degrees of freedom it always passes. When it fails, ``inflation`` is
    ``chi2 / dof`` (at least 1).
    """
    chi2 = float(chi2)
    if dof <= 0 or alpha <= 0:
        return FitTest(chi2, float(dof), 1.0, True, 1.0)
    p = float(chi2_distribution.sf(chi2, dof))
    consistent = p >= alpha
    return FitTest(chi2, float(dof), p, consistent, 1.0 if consistent else max(1.0, chi2 / dof))
