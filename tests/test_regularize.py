"""Regularisation: the MRF's terms, its two minimisers against brute force, the complete map."""

import itertools
import sys

import numpy as np
import pytest

from blurmap import BlurMap, PatchGrid, PSFBank, identify, simulate
from blurmap.posterior import no_blur_prior
from blurmap.regularize import (
    DEFAULT_SMOOTHNESS,
    _icm,
    _MinConvolution,
    _move_segments,
    conditional_posterior,
    energy,
    grid_weights,
    minimise_energy,
    pairwise_matrix,
    regularize,
    unary_from_posterior,
    uniform_weights,
)

BANK = PSFBank.motion([1, 2, 3, 4])
SOLVERS = ["trws", "expansion"]


def needs_solver(solver):
    if solver == "expansion":
        pytest.importorskip("maxflow")


def weights_of(shape, value, connectivity=4):
    return value * uniform_weights(shape, connectivity=connectivity)


def brute_force_minimum(unary, pairwise, weights):
    """The least energy over every labelling, all at once."""
    n_labels, rows, cols = unary.shape
    x = np.array(list(itertools.product(range(n_labels), repeat=rows * cols)))
    x = x.reshape(-1, rows, cols)
    total = np.take_along_axis(unary[None], x[:, None], axis=1).sum(axis=(1, 2, 3))
    for k, (dr, dc) in enumerate([(0, 1), (1, 0), (1, 1), (1, -1)][:len(weights)]):
        here = (slice(0, rows - dr), slice(max(0, -dc), cols - max(0, dc)))
        there = (slice(dr, rows), slice(max(0, dc), cols - max(0, -dc)))
        pairs = pairwise[x[(slice(None), *here)], x[(slice(None), *there)]]
        total += (weights[k][here] * pairs).sum(axis=(1, 2))
    best = total.min()
    assert best == pytest.approx(energy(x[np.argmin(total)], unary, pairwise, weights))
    return best


def random_metric(n_labels, rng):
    """The shortest-path closure of random costs: symmetric, zero diagonal, a metric."""
    costs = rng.uniform(0.2, 1.5, (n_labels, n_labels))
    costs = np.minimum(costs, costs.T)
    np.fill_diagonal(costs, 0)
    for k in range(n_labels):
        costs = np.minimum(costs, costs[:, [k]] + costs[[k], :])
    return costs


def two_regions(shape, n_labels, *, noise, seed):
    """Unaries of a left/right split into labels 1 and n_labels - 2, with Gaussian noise."""
    truth = np.where(np.arange(shape[1]) < shape[1] // 2, 1, n_labels - 2)
    truth = np.broadcast_to(truth, shape)
    unary = np.abs(np.arange(n_labels)[:, None, None] - truth[None]) * 0.5
    unary = unary + noise * np.random.default_rng(seed).normal(size=unary.shape)
    return truth, unary - unary.min(axis=0)


@pytest.fixture(scope="module")
def raw_map():
    image, _ = simulate(np.random.default_rng(0).random((30, 120)), BANK, layout="cols",
                        noise=0.01, seed=0)
    textured = np.ones(image.shape, bool)
    textured[10:20, 40:80] = False  # a hole of unestimated patches
    return image, identify(image, BANK, patch=(1, 20), step=(1, 10), mask=textured,
                           cache=False)


# -- the terms of the energy ---------------------------------------------------------------------

def test_linear_pairwise_is_a_metric_where_a_change_of_family_costs_the_most():
    bank = PSFBank.motion([1, 2, 3, 4, 5]) + PSFBank.motion([2, 3], angle=90)
    cost = pairwise_matrix(bank, truncation=3)
    assert cost[0, 1] == pytest.approx(1 / 3) and cost[0, 4] == 1.0
    assert cost[0, 5] == 1.0 > cost[0, 1]
    np.testing.assert_array_equal(cost, cost.T)
    assert np.all(np.diag(cost) == 0)
    assert np.all(cost[:, :, None] <= cost[:, None, :] + cost.T[None, :, :] + 1e-12)
    np.testing.assert_array_equal(pairwise_matrix(bank, "potts"), 1 - np.eye(len(bank)))


def test_unary_is_flat_where_the_posterior_is_missing():
    posterior = np.full((3, 2, 2), 1 / 3)
    posterior[:, 0, 0] = [0.7, 0.2, 0.1]
    posterior[:, 1, 1] = np.nan
    unary = unary_from_posterior(posterior, where=np.array([[True, True], [False, True]]))
    np.testing.assert_allclose(unary[:, 0, 0], -np.log([0.7, 0.2, 0.1]))
    np.testing.assert_array_equal(unary[:, 1, 0], 0)
    np.testing.assert_array_equal(unary[:, 1, 1], 0)


def test_contrast_weights_lower_the_cost_across_an_image_edge():
    image = np.random.default_rng(0).random((40, 40)) * 0.1
    image[:, 20:] += 1.0
    grid = PatchGrid.for_image(image.shape, 5)
    weights = grid_weights(grid, image=image)
    across = weights[0][:, 3]  # patches of columns 15..19 and 20..24
    elsewhere = np.delete(weights[0][:, :-1], 3, axis=1)
    assert across.max() < 0.05 and elsewhere.min() > 0.9
    assert weights.min() >= 0 and weights.max() <= 1
    np.testing.assert_array_equal(weights[0][:, -1], 0)
    np.testing.assert_array_equal(weights[1][-1], 0)


def test_energy_counts_each_edge_once_with_its_weight():
    labels = np.array([[0, 1], [1, 1]])
    unary = np.zeros((2, 2, 2))
    weights = weights_of((2, 2), 2.0, connectivity=8)
    # edges that change label: right (0,0)-(0,1), down (0,0)-(1,0), diagonal (0,0)-(1,1)
    assert energy(labels, unary, 1 - np.eye(2), weights) == pytest.approx(4 + 2 / np.sqrt(2))


# -- the minimisers ------------------------------------------------------------------------------

@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("kind", ["potts", "linear", "metric"])
def test_solvers_reach_the_brute_force_minimum_on_tiny_grids(solver, kind):
    needs_solver(solver)
    rng = np.random.default_rng(7)
    exact = 0
    for _ in range(12):
        unary = rng.uniform(0, 2, (3, 2, 3))
        pairwise = {"potts": 1 - np.eye(3), "linear": pairwise_matrix(
            PSFBank.motion([1, 2, 3]), truncation=2), "metric": random_metric(3, rng)}[kind]
        weights = weights_of((2, 3), rng.uniform(0.2, 1.5))
        best = brute_force_minimum(unary, pairwise, weights)
        found = minimise_energy(unary, pairwise, weights, solver=solver)
        assert found.energy == pytest.approx(energy(found.labels, unary, pairwise, weights))
        assert found.energy >= best - 1e-9
        assert found.energy <= 2 * best + 1e-9  # expansion's bound for Potts, met by both
        exact += found.energy == pytest.approx(best, abs=1e-9)
    assert exact >= 11


@pytest.mark.parametrize("kind", ["potts", "linear", "metric"])
def test_trws_messages_are_the_min_convolution_of_the_pairwise_cost(kind):
    rng = np.random.default_rng(11)
    bank = PSFBank.motion([3, 1, 2, 5, 4]) + PSFBank.motion([2, 3, 4], angle=90)
    pairwise = {"potts": 1 - np.eye(8), "linear": pairwise_matrix(bank),
                "metric": random_metric(8, rng)}[kind]
    edge = rng.uniform(0, 2, (4, 30))
    convolve = _MinConvolution(pairwise, edge)
    h = rng.uniform(0, 3, (2, 8, 10))
    h -= h.min(axis=1, keepdims=True)
    expected = (h[:, :, None, :] + edge[2:, None, None, 5:15] * pairwise[None, :, :, None])
    np.testing.assert_allclose(convolve(h, slice(2, 4), slice(5, 15)), expected.min(axis=1))


def test_trws_is_exact_on_a_chain():
    rng = np.random.default_rng(3)
    for _ in range(5):
        unary = rng.uniform(0, 2, (4, 1, 6))
        pairwise = random_metric(4, rng)
        weights = weights_of((1, 6), 1.0)
        best = brute_force_minimum(unary, pairwise, weights)
        assert minimise_energy(unary, pairwise, weights).energy == pytest.approx(best)


def test_trws_on_the_8_connected_grid_reaches_the_brute_force_minimum():
    rng = np.random.default_rng(5)
    unary = rng.uniform(0, 2, (2, 3, 3))
    weights = weights_of((3, 3), 0.6, connectivity=8)
    best = brute_force_minimum(unary, 1 - np.eye(2), weights)
    assert minimise_energy(unary, 1 - np.eye(2), weights).energy == pytest.approx(best)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize(("shape", "connectivity"), [((1, 1), 4), ((1, 5), 4), ((5, 1), 4),
                                                     ((1, 4), 8), ((4, 1), 8), ((2, 4), 8)])
def test_solvers_handle_grids_of_one_row_column_or_patch(solver, shape, connectivity):
    needs_solver(solver)
    unary = np.random.default_rng(2).uniform(0, 2, (3, *shape))
    weights = weights_of(shape, 0.7, connectivity)
    best = brute_force_minimum(unary, 1 - np.eye(3), weights)
    found = minimise_energy(unary, 1 - np.eye(3), weights, solver=solver)
    assert found.labels.shape == shape and found.energy == pytest.approx(best)


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_noisy_two_region_map_is_recovered(solver):
    needs_solver(solver)
    truth, unary = two_regions((24, 32), 6, noise=0.6, seed=0)
    raw = np.argmin(unary, axis=0)
    assert np.mean(raw == truth) < 0.6
    found = minimise_energy(unary, pairwise_matrix(PSFBank.motion(range(1, 7))),
                            weights_of(truth.shape, 2.0), solver=solver)
    assert np.mean(found.labels == truth) > 0.99


@pytest.mark.parametrize("solver", SOLVERS)
def test_holes_take_the_label_of_their_neighbours(solver):
    needs_solver(solver)
    unary = np.tile([2.0, 0.0, 3.0], (9, 1)).T.reshape(3, 3, 3).copy()
    unary[:, 1, 1] = 0.0
    found = minimise_energy(unary, 1 - np.eye(3), weights_of((3, 3), 0.5), solver=solver)
    np.testing.assert_array_equal(found.labels, 1)


def test_trws_gets_within_a_percent_of_the_graph_cut():
    pytest.importorskip("maxflow")
    truth, unary = two_regions((30, 40), 8, noise=1.0, seed=1)
    pairwise = pairwise_matrix(PSFBank.motion(range(1, 9)))
    weights = weights_of(truth.shape, 1.0)
    cut = minimise_energy(unary, pairwise, weights, solver="expansion").energy
    assert minimise_energy(unary, pairwise, weights).energy <= 1.01 * cut


def test_trws_marginals_are_probabilities_whose_mode_is_mostly_the_label():
    truth, unary = two_regions((12, 16), 5, noise=0.8, seed=2)
    found = minimise_energy(unary, 1 - np.eye(5), weights_of(truth.shape, 1.0))
    np.testing.assert_allclose(found.marginals.sum(axis=0), 1)
    assert np.mean(np.argmax(found.marginals, axis=0) == found.labels) > 0.95


def test_conditional_posterior_peaks_at_a_local_minimum():
    truth, unary = two_regions((10, 10), 4, noise=0.5, seed=3)
    pairwise, weights = 1 - np.eye(4), weights_of(truth.shape, 1.0)
    labels = minimise_energy(unary, pairwise, weights).labels
    posterior = conditional_posterior(labels, unary, pairwise, weights)
    np.testing.assert_allclose(posterior.sum(axis=0), 1)
    np.testing.assert_array_equal(np.argmax(posterior, axis=0), labels)


def test_segment_moves_relabel_a_whole_region_that_single_changes_cannot():
    unary = np.zeros((3, 6, 6))
    unary[1:] = 0.1  # label 0 is a little better everywhere
    labels = np.zeros((6, 6), dtype=np.int64)
    labels[:, 2:4] = 2  # a stripe: every patch of it has more neighbours inside than out
    pairwise, weights = 1 - np.eye(3), weights_of((6, 6), 1.0)
    np.testing.assert_array_equal(_icm(labels, unary, pairwise, weights, 3), labels)
    moved = _move_segments(labels, unary, pairwise, weights, rounds=3)
    np.testing.assert_array_equal(moved, 0)
    assert energy(moved, unary, pairwise, weights) < energy(labels, unary, pairwise, weights)


def test_expansion_without_pymaxflow_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "maxflow", None)
    with pytest.raises(ImportError, match=r"needs PyMaxflow: pip install blurmap\[mrf\]"):
        minimise_energy(np.zeros((2, 2, 2)), 1 - np.eye(2), np.zeros((2, 2, 2)),
                        solver="expansion")


# -- the regularised map -------------------------------------------------------------------------

def test_smoothness_zero_keeps_the_raw_labels_where_estimated(raw_map):
    _, bmap = raw_map
    smooth = regularize(bmap, smoothness=0)
    np.testing.assert_array_equal(smooth.label[bmap.estimated], bmap.label[bmap.estimated])


@pytest.mark.parametrize("solver", SOLVERS)
def test_the_regularised_map_labels_every_patch(raw_map, solver):
    needs_solver(solver)
    image, bmap = raw_map
    assert (bmap.label < 0).any()
    smooth = regularize(bmap, image=image, solver=solver)
    assert (smooth.label >= 0).all() and smooth.estimated.all()
    np.testing.assert_array_equal(smooth.value, BANK.values[smooth.label])
    np.testing.assert_array_equal(np.isnan(smooth.alpha), ~bmap.scores.scored)
    np.testing.assert_array_equal(np.isnan(smooth.noise_sigma), ~bmap.scores.scored)
    assert np.all((smooth.confidence > 0) & (smooth.confidence <= 1))
    assert smooth.label is not bmap.label and (bmap.label < 0).any()  # the raw map unchanged
    np.testing.assert_allclose(smooth.posterior.sum(axis=0), 1)
    np.testing.assert_array_equal(
        smooth.confidence, np.take_along_axis(smooth.posterior, smooth.label[None], 0)[0])
    record = smooth.regularization
    assert record["solver"] == solver and record["contrast"] is True
    assert record["smoothness"] == DEFAULT_SMOOTHNESS and record["pairwise"] == "linear"
    assert record["energy"] > 0 and bmap.regularization is None


@pytest.mark.parametrize("connectivity", [4, 8])
def test_more_iterations_and_8_neighbours_are_recorded(raw_map, connectivity):
    _, bmap = raw_map
    smooth = regularize(bmap, iterations=2, connectivity=connectivity)
    record = smooth.regularization
    assert record["iterations"] == 2 and record["connectivity"] == connectivity
    assert (smooth.label >= 0).all()


def test_regularisation_fills_the_hole_from_its_neighbours(raw_map):
    _, bmap = raw_map
    smooth = regularize(bmap, smoothness=3.0)
    hole = ~bmap.estimated
    left, right = smooth.label[:, 4:6], smooth.label[:, 9:11]  # columns around the hole
    assert set(np.unique(smooth.label[hole])) <= set(np.unique(left)) | set(np.unique(right))


def test_regularize_checks_its_inputs_before_any_work(raw_map):
    image, bmap = raw_map
    cases = [
        (TypeError, "smoothness must be a number", {"smoothness": "strong"}),
        (TypeError, "smoothness must be a number", {"smoothness": True}),
        (ValueError, "smoothness must be a finite number >= 0", {"smoothness": -1.0}),
        (ValueError, "smoothness must be a finite number >= 0", {"smoothness": float("nan")}),
        (ValueError, "pairwise must be one of potts, linear", {"pairwise": "quadratic"}),
        (ValueError, r"pairwise of shape \(3, 3\) for a bank of 4 PSFs",
         {"pairwise": 1 - np.eye(3)}),
        (ValueError, "pairwise must be symmetric", {"pairwise": np.triu(1 - np.eye(4))}),
        (ValueError, "pairwise must be non-negative", {"pairwise": np.eye(4) - 1}),
        (ValueError, "pairwise must be zero on its diagonal", {"pairwise": np.ones((4, 4))}),
        (ValueError, r"image of shape \(30, 60\) is not the map's image \(30, 120\)",
         {"image": image[:, :60]}),
        (ValueError, "image has NaN or infinite pixels", {"image": np.full(image.shape, np.nan)}),
        (TypeError, "image must be an array", {"image": "photo.png"}),
        (ValueError, "solver must be one of auto, trws, expansion", {"solver": "icm"}),
        (ValueError, "connectivity must be 4 or 8", {"connectivity": 6}),
        (ValueError, "iterations must be a positive integer", {"iterations": 2.5}),
    ]
    for error, message, options in cases:
        with pytest.raises(error, match=message) as caught:
            regularize(bmap, **options)
        assert "\n" not in str(caught.value)


def test_minimise_energy_checks_its_inputs():
    unary, pairwise, weights = np.zeros((2, 2, 3)), 1 - np.eye(2), np.zeros((2, 2, 3))
    with pytest.raises(ValueError, match="unary must be finite"):
        minimise_energy(np.full((2, 2, 3), np.inf), pairwise, weights)
    with pytest.raises(ValueError, match=r"weights of shape \(3, 2, 3\)"):
        minimise_energy(unary, pairwise, np.zeros((3, 2, 3)))
    with pytest.raises(ValueError, match="weights must be finite and non-negative"):
        minimise_energy(unary, pairwise, -np.ones((2, 2, 3)))
    with pytest.raises(ValueError, match="iterations must be a positive integer"):
        minimise_energy(unary, pairwise, weights, iterations=0)


def test_refined_values_are_the_posterior_mean_within_the_family(raw_map):
    _, bmap = raw_map
    smooth = regularize(bmap, smoothness=2.0)
    family = np.array(bmap.bank.families)
    prob = smooth.posterior
    i, j = np.unravel_index(np.argmax(prob.max(axis=0) < 0.9), smooth.label.shape)
    members = family == family[smooth.label[i, j]]
    expected = (prob[members, i, j] @ bmap.bank.values[members]) / prob[members, i, j].sum()
    assert smooth.value_refined[i, j] == pytest.approx(expected, rel=1e-12)
    assert np.all(np.isfinite(smooth.value_refined))  # every patch, holes included


def test_a_regularised_map_keeps_its_record_in_its_file(raw_map, tmp_path):
    _, bmap = raw_map
    smooth = regularize(bmap)
    smooth.save(tmp_path / "map.npz")
    loaded = BlurMap.load(tmp_path / "map.npz")
    assert loaded == smooth and loaded.regularization == smooth.regularization


def test_regularizing_a_regularised_map_starts_again_from_its_raw_labels(raw_map):
    _, bmap = raw_map
    once = regularize(bmap, smoothness=2.0)
    again = regularize(once, smoothness=2.0)
    np.testing.assert_array_equal(again.label, once.label)
    np.testing.assert_array_equal(again.posterior, once.posterior)
    zero = regularize(once, smoothness=0.0)  # the raw labels where estimated, not once's
    np.testing.assert_array_equal(zero.label[bmap.estimated], bmap.label[bmap.estimated])


def test_the_map_of_an_8_bit_image_gets_the_defaults_for_photographs(raw_map, tmp_path):
    from blurmap.eight_bit import PHOTO_CONNECTIVITY, PHOTO_SMOOTHNESS

    defocus = PSFBank.gaussian([0.5, 1.0, 2.0])
    image, _ = simulate(np.random.default_rng(1).random((45, 90)), defocus, layout="cols",
                        noise=0.01, seed=0)
    eight_bit = np.round(image.clip(0, 1) * 255).astype(np.uint8)
    photo = identify(eight_bit, defocus, patch=15, step=5, cache=False)
    floats = identify(eight_bit / 255.0, defocus, patch=15, step=5, cache=False)
    assert photo.settings["eight_bit"] and not floats.settings["eight_bit"]
    record = regularize(photo).regularization
    assert (record["smoothness"], record["connectivity"]) == (PHOTO_SMOOTHNESS,
                                                              PHOTO_CONNECTIVITY)
    assert (PHOTO_SMOOTHNESS, PHOTO_CONNECTIVITY) != (DEFAULT_SMOOTHNESS, 4)
    record = regularize(floats).regularization
    assert (record["smoothness"], record["connectivity"]) == (DEFAULT_SMOOTHNESS, 4)
    chosen = regularize(photo, smoothness=1.0, connectivity=4).regularization
    assert (chosen["smoothness"], chosen["connectivity"]) == (1.0, 4)
    # measured on defocus only: a motion map of an 8-bit image keeps the float defaults
    motion_image, motion_map = raw_map
    motion = identify(np.round(motion_image.clip(0, 1) * 255).astype(np.uint8), BANK,
                      patch=(1, 20), step=(1, 10), mask=motion_map.mask, cache=False)
    assert motion.settings["eight_bit"]
    assert regularize(motion).regularization["smoothness"] == DEFAULT_SMOOTHNESS
    # the settings travel with the file, so a saved map is regularised the same way
    photo.save(tmp_path / "photo.npz")
    loaded = BlurMap.load(tmp_path / "photo.npz")
    assert loaded == photo and loaded.settings == photo.settings
    assert regularize(loaded) == regularize(photo)


# -- the label prior -----------------------------------------------------------------------------

def test_a_label_prior_is_bayes_rule_on_each_patch_without_smoothness(raw_map):
    _, bmap = raw_map
    prior = np.array([0.7, 0.1, 0.1, 0.1])
    smooth = regularize(bmap, smoothness=0, label_prior=prior)
    estimated = bmap.estimated
    expected = np.argmax(bmap.posterior[:, estimated] * prior[:, None], axis=0)
    np.testing.assert_array_equal(smooth.label[estimated], expected)
    assert (smooth.label[~estimated] == 0).all()  # no evidence there: the prior's mode
    assert (smooth.label[estimated] != bmap.label[estimated]).any()  # it did move labels
    assert smooth.regularization["label_prior"] == pytest.approx(prior.tolist())
    # a uniform prior is no prior; a number is the prior of the no-blur PSF
    plain = regularize(bmap, smoothness=2.0)
    assert plain.regularization["label_prior"] is None
    np.testing.assert_array_equal(regularize(bmap, smoothness=2.0, label_prior=[3] * 4).label,
                                  plain.label)
    np.testing.assert_array_equal(regularize(bmap, smoothness=2.0, label_prior=0.7).label,
                                  regularize(bmap, smoothness=2.0, label_prior=prior).label)


def test_a_label_prior_per_patch_acts_on_its_own_patches(raw_map):
    _, bmap = raw_map
    strong = np.array([0.9, 0.1 / 3, 0.1 / 3, 0.1 / 3])
    per_patch = np.full((4, *bmap.grid.shape), 0.25)
    left = np.zeros(bmap.grid.shape, bool)
    left[:, : bmap.grid.shape[1] // 2] = True
    per_patch[:, left] = strong[:, None]
    smooth = regularize(bmap, smoothness=0, label_prior=per_patch)
    expected = np.where(left, np.argmax(np.nan_to_num(bmap.posterior) * strong[:, None, None],
                                        axis=0), bmap.label)
    estimated = bmap.estimated
    np.testing.assert_array_equal(smooth.label[estimated], expected[estimated])
    assert (smooth.label[left & estimated] != bmap.label[left & estimated]).any()
    assert smooth.regularization["label_prior"] == "per patch"
    with pytest.raises(ValueError, match="grid"):
        regularize(bmap, label_prior=per_patch[:, :-1])


def test_no_blur_prior_shares_the_rest_evenly():
    assert no_blur_prior(BANK).tolist() == pytest.approx([0.5, 1 / 6, 1 / 6, 1 / 6])
    bank = PSFBank.motion([2, 3]) + PSFBank.motion([1], angle=90)
    assert bank.no_blur() == (2,) and no_blur_prior(bank, 0.8).tolist() == pytest.approx(
        [0.1, 0.1, 0.8])
    both = PSFBank.from_spec("box:1-3+box:1-3@90")  # two families from 1 px: no blur twice
    assert both.no_blur() == (0, 3)
    assert no_blur_prior(both, 0.5).tolist() == pytest.approx([0.25, 0.125, 0.125] * 2)
    with pytest.raises(ValueError, match="besides"):
        no_blur_prior(PSFBank.motion([1]))
    with pytest.raises(ValueError, match="no no-blur PSF"):
        no_blur_prior(PSFBank.gaussian([1.0, 2.0]))
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        no_blur_prior(BANK, 1.0)
    with pytest.raises(TypeError, match="number"):
        no_blur_prior(BANK, "half")


@pytest.mark.parametrize("bad, error, match", [
    ([0.5, 0.5], ValueError, "shape"), ([1, 0, 1, 1], ValueError, "positive"),
    ([1, np.nan, 1, 1], ValueError, "positive"), (1.5, ValueError, r"\(0, 1\)"),
    ("half", TypeError, "label_prior"), ({"a": 1}, TypeError, "label_prior"),
    (True, TypeError, "label_prior")])
def test_a_bad_label_prior_is_refused(raw_map, bad, error, match):
    _, bmap = raw_map
    with pytest.raises(error, match=match):
        regularize(bmap, label_prior=bad)
