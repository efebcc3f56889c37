"""The joint search's compiled profile cost (multiscope.estimator.profile_kernel) against the numpy reference.

The compiled path does the numpy path's arithmetic a candidate at a time (its own
selection of the shortlists, its own 3 x 3 solve), so the two agree to rounding, not to
the bit: the costs are compared relatively, and the shortlists by the contacts they
choose. The candidates are drawn from the prior box, far from any truth, where the
shortlists are least clear-cut, and at the truth.
"""

import dataclasses

import numpy as np
import pytest

from multiscope.arms import ARMS
from multiscope.estimator import profile_kernel
from multiscope.estimator.joint_search import PokeProfile, _translation
from multiscope.transforms import rot_y

pytest.importorskip("numba")

from test_joint_search import TRUTH, _episode  # noqa: E402


@pytest.fixture(scope="module")
def recorded():
    objects, observations, _, config = _episode(0.05)
    assert profile_kernel.available(objects)
    rng = np.random.default_rng(7)
    poses = {arm: rng.uniform(-1, 1, (300, 3)) * objects[arm].prior.half_widths for arm in ARMS}
    for arm in ARMS:
        poses[arm][0] = TRUTH[arm]
    return objects, observations, config, poses


def _frames(poses):
    R_p, t_p = rot_y(poses["probe"][:, 2]), _translation(poses["probe"])
    return R_p, t_p, np.swapaxes(rot_y(poses["tool"][:, 2]), 1, 2), _translation(poses["tool"])


def test_each_pokes_slid_contacts_and_their_costs_match_numpys(recorded):
    objects, observations, config, poses = recorded
    compiled = PokeProfile(objects, observations, config)
    reference = PokeProfile(objects, observations, config, compiled=False)
    frames = _frames(poses)
    for i in range(len(observations)):
        contact, contact_O, cost = compiled._contacts(i, *frames)
        want_contact, want_O, want_cost = reference._contacts_numpy(i, *frames)
        assert cost.shape == want_cost.shape == (300, config.joint_search_cone_shortlist)
        # The same few contacts, in any order: sort each candidate's by cost.
        order, want_order = np.argsort(cost, axis=1), np.argsort(want_cost, axis=1)
        rows = np.arange(300)[:, None]
        np.testing.assert_allclose(cost[rows, order], want_cost[rows, want_order], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(contact[rows, order], want_contact[rows, want_order], rtol=0, atol=1e-10)
        for arm in ARMS:
            np.testing.assert_allclose(contact_O[arm][rows, order], want_O[arm][rows, want_order], rtol=0, atol=1e-10)


@pytest.mark.parametrize("threads", [1, 2])  # the suite runs on one thread a process; a user's default splits
def test_the_profile_cost_and_the_penetration_match_numpys(recorded, threads, monkeypatch):
    monkeypatch.setattr("multiscope.models.sdf.WORKERS", threads)
    objects, observations, config, poses = recorded
    assert len(poses["tool"]) >= 2 * 64  # enough candidates to split
    compiled = PokeProfile(objects, observations, config)
    reference = PokeProfile(objects, observations, config, compiled=False)
    penetration, want_penetration = compiled.penetration(poses), reference.penetration(poses)
    assert np.count_nonzero(want_penetration) > 30  # the prior box holds pairs that overlap
    np.testing.assert_allclose(penetration, want_penetration, rtol=1e-9, atol=1e-9)
    (cost, chosen), (want_cost, want_chosen) = compiled.cost(poses, contacts=True), reference.cost(poses, contacts=True)
    np.testing.assert_allclose(cost, want_cost, rtol=1e-9)
    np.testing.assert_allclose(chosen, want_chosen, rtol=0, atol=1e-10)
    assert cost[0] < np.quantile(cost, 0.01)  # the truth is among the cheapest: the cost is not trivially equal


def test_a_shortlist_as_long_as_the_samples_keeps_every_sample(recorded):
    """n_line >= the samples skips the selection; the kernel must then still match."""
    objects, observations, config, poses = recorded
    config = dataclasses.replace(config, joint_search_line_shortlist=10000)
    few = {arm: poses[arm][:40] for arm in ARMS}
    compiled = PokeProfile(objects, observations, config)
    reference = PokeProfile(objects, observations, config, compiled=False)
    np.testing.assert_allclose(compiled.cost(few), reference.cost(few), rtol=1e-9)


def test_a_short_line_shortlist_that_binds_still_matches_numpy(recorded):
    """The kernel first shortlists contacts over every sample, and goes back to the n_line nearest only where
    that could differ. With n_line 12 the nearest-by-lines restriction changes the shortlist of many
    candidates (checked here in numpy): the kernel must then still give the reference's costs."""
    objects, observations, config, poses = recorded
    config = dataclasses.replace(config, joint_search_line_shortlist=12)
    compiled = PokeProfile(objects, observations, config)
    reference = PokeProfile(objects, observations, config, compiled=False)
    R_p, t_p, R_t_T, t_t = _frames(poses)
    rows = reference.line_rows(R_p, t_p, 0)
    line_cost = np.einsum("krp,krp->kp", rows, rows)
    lines = reference.lines
    points_W = (np.matmul(reference.samples, np.swapaxes(R_p, 1, 2)) + t_p[:, None]) @ lines.E_R_W["probe"][0] \
        + lines.E_t_W["probe"][0]
    tool_O = np.matmul((points_W - lines.E_t_W["tool"][0]) @ lines.E_R_W["tool"][0].T - t_t[:, None],
                       np.swapaxes(R_t_T, 1, 2))
    distance = objects["tool"].geometry.sdf.distance(tool_O.reshape(-1, 3)).reshape(line_cost.shape)
    score = line_cost + (distance / config.refine_surface_sigma) ** 2
    m = config.joint_search_contact_shortlist
    best_all = np.sort(score, axis=1)[:, m - 1]
    near = np.argsort(line_cost, axis=1, kind="stable")[:, :12]
    best_near = np.sort(np.take_along_axis(score, near, axis=1), axis=1)[:, m - 1]
    assert np.count_nonzero(best_near > best_all) > 100  # the restriction binds for most candidates
    np.testing.assert_allclose(compiled.cost(poses), reference.cost(poses), rtol=1e-9)
    for i in range(len(observations)):
        cost, want = compiled._contacts(i, R_p, t_p, R_t_T, t_t)[2], reference._contacts_numpy(i, R_p, t_p, R_t_T, t_t)[2]
        np.testing.assert_allclose(np.sort(cost, axis=1), np.sort(want, axis=1), rtol=1e-9, atol=1e-12)


def test_the_kernels_quickselect_is_the_sorted_kth_value_ties_included():
    rng = np.random.default_rng(11)
    scratch = np.empty(1000)
    for trial in range(500):
        n = int(rng.integers(1, 1000))
        values = rng.random(n)
        if trial % 3 == 0:
            values = np.round(values * 5)  # many ties
        k = int(rng.integers(0, n))
        assert profile_kernel._kth_smallest(values, k, scratch) == np.sort(values)[k]


def test_a_bound_leaves_out_only_pairs_above_it_and_the_rest_to_the_bit(recorded):
    """PokeProfile.cost(bound=b): the search's elite cut. A pair whose partial cost passes b gets inf; every
    other pair's cost is the unbounded one exactly, and a pair left out costs more than b in full."""
    objects, observations, config, poses = recorded
    profile = PokeProfile(objects, observations, config)
    full = profile.cost(poses)
    bound = float(np.quantile(full, 0.3))
    cut = profile.cost(poses, bound=bound)
    kept = np.isfinite(cut)
    assert 0.2 * len(full) < np.count_nonzero(kept) < 0.5 * len(full)
    np.testing.assert_allclose(cut[kept], full[kept], rtol=1e-12, atol=0)  # the same sums (to the bit here)
    assert np.all(full[~kept] > bound)
    assert np.count_nonzero(full <= bound) == np.count_nonzero(kept & (full <= bound))  # none at or below b is lost
