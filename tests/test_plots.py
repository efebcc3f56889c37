"""The trial picture's 90 % regions: the ellipse a reported covariance draws, in the picture's units."""

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")

from matplotlib.patches import Ellipse  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402

from multiscope.experiments.plots import _region  # noqa: E402


def test_region_is_the_90_percent_ellipse_of_the_marginal_in_cm_and_degrees():
    # x sd 2 mm, theta sd 1 deg, correlated: the x-theta plane's ellipse.
    sx, st, rho = 0.002, np.deg2rad(1.0), 0.6
    cov = np.diag([sx**2, 0.004**2, st**2])
    cov[0, 2] = cov[2, 0] = rho * sx * st
    fig, ax = plt.subplots()
    _region(ax, cov, np.array([0.5, 0.0, -1.0]), 0, 2)
    (patch,) = [p for p in ax.patches if isinstance(p, Ellipse)]
    block = np.array([[0.2**2, rho * 0.2 * 1.0], [rho * 0.2 * 1.0, 1.0**2]])  # cm^2, cm*deg, deg^2
    values, vectors = np.linalg.eigh(block)
    assert patch.center == pytest.approx((0.5, -1.0))
    assert patch.width == pytest.approx(2 * np.sqrt(4.6052 * values[1]), rel=1e-6)  # along the long axis
    assert patch.height == pytest.approx(2 * np.sqrt(4.6052 * values[0]), rel=1e-6)
    long_axis = np.array([np.cos(np.deg2rad(patch.angle)), np.sin(np.deg2rad(patch.angle))])
    assert abs(long_axis @ vectors[:, 1]) == pytest.approx(1.0, abs=1e-9)
    plt.close(fig)
