"""Recording kernels against references: noise fits, spikes, windows, static windows, wrench frames, /tf_static."""

import numpy as np
import pytest

from multiscope.recordings import signal as S
from multiscope.recordings.frames import StaticTransforms, wrench_adjoint, wrench_to_frame
from multiscope.robot.kinematics import xyz_rpy_to_matrix


def test_noise_fit_recovers_bias_and_sigma_within_sampling_error():
    rng = np.random.default_rng(3)
    bias = np.array([1.5, -0.7, 2.2, 0.05, -0.12, 0.03])
    sigma = np.array([0.05, 0.08, 0.03, 0.004, 0.002, 0.006])
    n = 4000
    fit = S.fit_noise(bias + rng.normal(size=(n, 6)) * sigma)
    # The mean's standard error is sigma / sqrt(n), the standard deviation's sigma / sqrt(2 n).
    assert np.all(np.abs(fit.bias - bias) < 4 * sigma / np.sqrt(n))
    assert np.all(np.abs(fit.sigma / sigma - 1) < 4 / np.sqrt(2 * n))
    assert fit.n == n and abs(fit.n_eff / n - 1) < 0.1


def test_effective_count_of_correlated_noise():
    rng = np.random.default_rng(4)
    n, rho = 20000, 0.8
    e = rng.normal(size=(n, 3))
    x = np.empty_like(e)
    x[0] = e[0]
    for i in range(1, n):  # AR(1)
        x[i] = rho * x[i - 1] + e[i]
    expected = n * (1 - rho) / (1 + rho)
    assert abs(S.effective_count(x) / expected - 1) < 0.1
    assert abs(S.effective_count(e) / n - 1) < 0.05


def test_robust_sigma_ignores_a_contact():
    rng = np.random.default_rng(5)
    t = np.arange(3000) / 1000.0
    w = rng.normal(size=(3000, 6)) * 0.05
    w[1000:1500, 2] += 3.0 * np.clip((t[1000:1500] - 1.0) / 0.05, 0, 1)  # a ramped 3 N contact
    assert np.allclose(S.robust_sigma(w), 0.05, rtol=0.1)


def test_find_spike_flags_a_glitch_not_a_ramp():
    rng = np.random.default_rng(6)
    w = rng.normal(size=(2000, 6)) * 0.05
    w[500:900, 0] += np.clip(np.arange(400) / 50.0, 0, 1) * 3.0  # a contact ramp of 3 N over 50 ms
    sigma = np.full(6, 0.05)
    assert S.find_spike(w, sigma, 20.0, 30.0) is None
    w[1234, 4] += 5.0  # a torque glitch of 5 N*m
    assert S.find_spike(w, sigma, 20.0, 30.0) == (1234, 4)


def test_runs_join_short_gaps_and_drop_short_spans():
    t = np.arange(1000) / 100.0
    mask = np.zeros(1000, bool)
    mask[100:200] = True
    mask[203:250] = True  # 30 ms after the first: joined
    mask[600:603] = True  # 30 ms long: dropped
    mask[800:900] = True
    spans = S.runs(t, mask, merge_gap_s=0.05, min_duration_s=0.1)
    assert spans == [(1.0, 2.49), (8.0, 8.99)]
    both, lone = S.overlaps([(1.0, 2.0), (5.0, 6.0)], [(1.5, 2.5), (8.0, 9.0)])
    assert both == [(1.5, 2.0)]
    assert lone == [("a", (5.0, 6.0)), ("b", (8.0, 9.0))]


def test_static_window_is_the_latest_clean_span():
    t = np.arange(2000) / 1000.0
    ok = np.ones(2000, bool)
    ok[1500:1600] = False  # the arm moves
    i0, i1 = S.static_window(t, ok, end_time=1.7, length_s=0.2)
    assert t[i1 - 1] == pytest.approx(1.499) and t[i0] == pytest.approx(1.3, abs=0.0015)
    assert S.static_window(t, ok, end_time=0.1, length_s=0.2) is None


def test_still_mask_sees_motion():
    t = np.arange(1000) / 1000.0
    q = np.zeros((1000, 7))
    q[400:600, 3] = np.linspace(0, 0.1, 200)
    q[600:, 3] = 0.1
    still = S.still_mask(t, q, 0.05, 1e-3)
    assert still[:370].all() and still[640:].all() and not still[420:580].any()


def test_wrench_to_frame_matches_a_point_force():
    rng = np.random.default_rng(7)
    E_T_S = xyz_rpy_to_matrix([0.01, -0.02, 0.05], [0.3, -0.2, 0.9])
    point_S, force_S = rng.normal(size=3) * 0.1, rng.normal(size=3)
    wrench_S = np.concatenate([force_S, np.cross(point_S, force_S)])
    point_E = E_T_S[:3, :3] @ point_S + E_T_S[:3, 3]
    force_E = E_T_S[:3, :3] @ force_S
    expected = np.concatenate([force_E, np.cross(point_E, force_E)])
    assert np.allclose(wrench_to_frame(E_T_S, wrench_S), expected, atol=1e-12)
    assert np.allclose(wrench_adjoint(E_T_S) @ wrench_S, expected, atol=1e-12)


def test_static_transforms_chain_and_inverse():
    A = xyz_rpy_to_matrix([0.1, 0, 0], [0, 0, 0.5])
    B = xyz_rpy_to_matrix([0, 0.2, 0.03], [0.1, 0, 0])
    tf = StaticTransforms([("base", "hand", A), ("/hand", "sensor", B)])
    assert np.allclose(tf.lookup("base", "sensor"), A @ B)
    assert np.allclose(tf.lookup("sensor", "base"), np.linalg.inv(A @ B))
    assert tf.lookup("base", "elsewhere") is None
