"""Posterior: tempered probabilities over the bank, their calibration, sub-label values."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from blurmap import PatchGrid, PSFBank
from blurmap.posterior import (
    EFFECTIVE_PIXELS,
    calibration_model,
    effective_pixels,
    expected_calibration_error,
    fitted_label_prior,
    posterior,
    refined_value,
    reliability,
)

RNG = np.random.default_rng(0)
COST = RNG.normal(size=(5, 3, 4)) * 0.05


def with_unscored(cost):
    cost = cost.copy()
    cost[:, 1, 2] = np.nan
    return cost


# -- posterior ------------------------------------------------------------------------------

def test_posterior_sums_to_one_and_is_nan_where_not_scored():
    prob = posterior(with_unscored(COST), (21, 21))
    unscored = np.zeros((3, 4), bool)
    unscored[1, 2] = True
    assert np.isnan(prob[:, unscored]).all()
    np.testing.assert_allclose(prob[:, ~unscored].sum(axis=0), 1.0, rtol=1e-12)
    assert np.all((prob[:, ~unscored] >= 0) & (prob[:, ~unscored] <= 1))


def test_posterior_with_n_eff_n_minus_one_is_the_untempered_softmax():
    patch = (1, 45)
    prob = posterior(COST, patch, n_eff=44, shape=np.inf)
    weights = np.exp(-0.5 * 44 * COST)
    np.testing.assert_allclose(prob, weights / weights.sum(axis=0), rtol=1e-10)


def test_posterior_is_unchanged_by_a_constant_added_to_the_costs_of_a_patch():
    shift = RNG.normal(size=(3, 4)) * 100
    np.testing.assert_allclose(posterior(COST + shift, 25), posterior(COST, 25), atol=1e-9)


@pytest.mark.parametrize("shape", [np.inf, None])
def test_posterior_does_not_overflow_on_large_cost_gaps(shape):
    cost = np.array([[0.0], [1e6], [-1e6]])
    prob = posterior(cost, (31, 31), n_eff=960, shape=shape)
    np.testing.assert_allclose(prob[:, 0], [0.0, 0.0, 1.0], atol=1e-12)


def test_posterior_is_a_gamma_mixture_of_tempered_likelihoods():
    gap, n_eff, shape = np.array([[0.0], [0.3]]), 40.0, 2.5
    # the mean over a Gamma law of the exponent t (mean n_eff) of exp(-t gap / 2)
    t = np.random.default_rng(2).gamma(shape, n_eff / shape, size=400_000)
    mixed = np.exp(-0.5 * t * gap[1, 0]).mean()
    prob = posterior(gap, 25, n_eff=n_eff, shape=shape)
    assert prob[1, 0] / prob[0, 0] == pytest.approx(mixed, rel=0.01)


def test_a_large_shape_gives_the_tempered_likelihood():
    tempered = posterior(COST, 25, n_eff=50, shape=np.inf)
    np.testing.assert_allclose(posterior(COST, 25, n_eff=50, shape=1e9), tempered, atol=1e-6)


def test_posterior_uses_the_log_alpha_of_the_least_cost_psf():
    log_alpha = np.where(np.arange(5)[:, None, None] == np.argmin(COST, axis=0), -3.0, 9.0)
    np.testing.assert_allclose(posterior(COST, 25, log_alpha=log_alpha),
                               posterior(COST, 25, log_alpha=np.full((3, 4), -3.0)))
    assert not np.allclose(posterior(COST, 25, log_alpha=np.full((3, 4), -3.0)),
                           posterior(COST, 25, log_alpha=np.full((3, 4), -9.0)))


def test_posterior_takes_per_patch_exponents_and_ignores_them_where_not_scored():
    n_eff = np.full((3, 4), 30.0)
    n_eff[1, 2] = np.nan
    prob = posterior(with_unscored(COST), 25, n_eff=n_eff)
    np.testing.assert_allclose(prob[:, 0, 0], posterior(COST, 25, n_eff=30.0)[:, 0, 0])


def test_posterior_takes_a_grid_for_the_patch_shape():
    grid = PatchGrid.for_image((40, 40), (15, 15))
    np.testing.assert_array_equal(posterior(COST, grid), posterior(COST, (15, 15)))


def test_tempering_flattens_the_posterior():
    cold, warm = posterior(COST, 25, n_eff=24 * 26), posterior(COST, 25)
    assert np.all(warm.max(axis=0) <= cold.max(axis=0) + 1e-12)


def test_posterior_checks_its_inputs():
    partial = COST.copy()
    partial[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="some PSFs of a patch only"):
        posterior(partial, 15)
    with pytest.raises(ValueError, match="n_eff must be a positive number"):
        posterior(COST, 15, n_eff=0)
    with pytest.raises(ValueError, match="n_eff must be a positive number"):
        posterior(COST, 15, n_eff=np.inf)
    with pytest.raises(ValueError, match="PSF axis first"):
        posterior(np.float64(1.0), 15)
    with pytest.raises(ValueError, match="shape must be a positive number"):
        posterior(COST, 15, shape=-1.0)
    with pytest.raises(ValueError, match="not a map of the patches"):
        posterior(COST, 15, n_eff=np.ones((2, 2)))
    with pytest.raises(ValueError, match="log_alpha .* is neither"):
        posterior(COST, 15, log_alpha=np.ones(3))
    with pytest.raises(ValueError, match="finite or NaN"):
        posterior(np.array([[0.0], [np.inf]]), 15)
    with pytest.raises(TypeError, match="patch must be an int or a pair"):
        posterior(COST, "big")
    with pytest.raises(ValueError, match="smaller than 2 pixels"):
        posterior(COST, 1)


# -- effective pixels -----------------------------------------------------------------------

@pytest.mark.parametrize("patches", [[(1, 15), (1, 31), (1, 45), (1, 61)],
                                     [(15, 15), (21, 21), (25, 25), (31, 31)]])
def test_effective_pixels_grow_with_the_patch_more_slowly_than_its_pixels(patches):
    counts = [effective_pixels(p) for p in patches]
    assert counts == sorted(counts) and len(set(counts)) == len(counts)
    ratios = [n / (p[0] * p[1] - 1) for n, p in zip(counts, patches, strict=True)]
    assert ratios == sorted(ratios, reverse=True) and ratios[-1] < 1.1


def test_effective_pixels_follow_the_documented_formula():
    k = EFFECTIVE_PIXELS["2-D"]
    assert effective_pixels(25, log_alpha=-4.0) == pytest.approx(
        k["C"] * 624 ** k["GAMMA"] * np.exp(-4.0 * k["BETA"]))
    k = EFFECTIVE_PIXELS["1-D"]
    assert effective_pixels((45, 1)) == pytest.approx(k["C"] * 44 ** k["GAMMA"])


@pytest.mark.parametrize("bank, model", [
    (PSFBank.gaussian([1.0, 2.0]), "gaussian"), (PSFBank.disk([1.0, 2.0]), "disk"),
    (PSFBank.coded_aperture(np.eye(5), [5.0, 9.0]), "coded aperture"),
    (PSFBank.motion([1, 2]) + PSFBank.motion([2], angle=90), "motion 2-D"),
    (PSFBank.motion([1, 2]) + PSFBank.gaussian([2.0]), "2-D"),
    (PSFBank.gaussian([1.0]) + PSFBank.disk([2.0]), "2-D"),
    (PSFBank.from_arrays([np.ones((3, 3))]), "2-D")])
def test_each_family_of_2d_psfs_has_its_constants_and_any_other_bank_the_pooled_ones(
        bank, model):
    assert calibration_model((21, 21), bank) == model
    assert calibration_model((1, 21), bank) == "1-D"
    k = EFFECTIVE_PIXELS[model]
    assert effective_pixels(21, log_alpha=-5.0, bank=bank) == pytest.approx(
        k["C"] * 440 ** k["GAMMA"] * np.exp(-5.0 * k["BETA"]))
    cost = np.linspace(0.0, 0.02, len(bank))[:, None]
    n_eff = effective_pixels(21, bank=bank)
    weights = (np.exp(-0.5 * n_eff * cost[:, 0]) if np.isinf(k["SHAPE"])
               else (1 + n_eff * cost[:, 0] / (2 * k["SHAPE"])) ** -k["SHAPE"])
    np.testing.assert_allclose(posterior(cost, 21, bank=bank)[:, 0], weights / weights.sum(),
                               rtol=1e-12)


def test_the_families_constants_differ_so_the_bank_matters():
    cost = np.array([[0.0], [0.01], [0.03]])
    gaussian = posterior(cost, 21, bank=PSFBank.gaussian([1.0, 2.0, 3.0]))
    disk = posterior(cost, 21, bank=PSFBank.disk([1.0, 2.0, 3.0]))
    assert abs(gaussian[0, 0] - disk[0, 0]) > 0.01
    with pytest.raises(ValueError, match="bank of 2"):
        posterior(cost, 21, bank=PSFBank.disk([1.0, 2.0]))
    with pytest.raises(TypeError, match="PSFBank"):
        posterior(cost, 21, bank="disk")


def test_effective_pixels_grow_with_alpha_on_2d_patches_within_the_fitted_range():
    counts = effective_pixels((21, 21), log_alpha=[-30.0, -12.0, -6.0, 0.0, 3.0, 9.0])
    assert counts[0] == counts[1] < counts[2] < counts[3] < counts[4] == counts[5]
    assert effective_pixels((21, 21), log_alpha=np.nan) == effective_pixels((21, 21))


# -- calibration measures -------------------------------------------------------------------

def test_reliability_bins_the_confidences_and_counts_them():
    table = reliability([0.05, 0.5, 0.55, 1.0], [True, False, True, True], bins=4)
    assert table.count.tolist() == [1, 0, 2, 1]
    assert table.edges.tolist() == [0.0, 0.25, 0.5, 0.75, 1.0]
    np.testing.assert_allclose(table.confidence[[0, 2, 3]], [0.05, 0.525, 1.0])
    assert np.isnan(table.accuracy[1]) and table.accuracy[2] == 0.5


def test_ece_is_near_zero_for_calibrated_confidences_and_large_for_overconfident_ones():
    rng = np.random.default_rng(1)
    confidence = rng.uniform(0.1, 1.0, 200_000)
    correct = rng.random(confidence.size) < confidence
    assert expected_calibration_error(confidence, correct) < 0.01
    assert expected_calibration_error(np.full(1000, 0.95), correct[:1000]) > 0.3


def test_ece_of_a_known_case():
    ece = expected_calibration_error([0.2, 0.2, 0.8, 0.8], [False, True, True, True], bins=5)
    assert ece == pytest.approx(0.5 * 0.3 + 0.5 * 0.2)


def test_calibration_measures_check_their_inputs():
    with pytest.raises(ValueError, match="differ in shape"):
        expected_calibration_error([0.5, 0.5], [True])
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        expected_calibration_error([1.5], [True])
    with pytest.raises(ValueError, match="booleans"):
        expected_calibration_error([0.5], [2])
    with pytest.raises(ValueError, match="no confidences"):
        expected_calibration_error([], [])
    with pytest.raises(ValueError, match="bins must be a positive integer"):
        reliability([0.5], [True], bins=0)


# -- refined value --------------------------------------------------------------------------

def test_refined_value_is_the_posterior_mean_of_the_values_of_the_family():
    bank = PSFBank.gaussian([0.5, 1.0, 2.0, 3.5])
    prob = np.array([[0.1, 0.0], [0.6, 0.0], [0.3, 0.2], [0.0, 0.8]])
    refined = refined_value(prob, np.array([1, 3]), bank)
    np.testing.assert_allclose(refined, [0.05 + 0.6 + 0.6, 0.4 + 2.8], rtol=1e-12)


def test_refined_value_is_the_bank_value_where_the_posterior_is_sure():
    bank = PSFBank.disk([1.0, 2.0, 3.0])
    prob = np.eye(3)
    np.testing.assert_array_equal(refined_value(prob, np.arange(3), bank), bank.values)


def test_refined_value_is_nan_where_not_estimated_even_with_a_nan_posterior():
    bank = PSFBank.disk([1.0, 2.0, 3.0])
    prob = np.array([[0.2, np.nan], [0.8, np.nan], [0.0, np.nan]])
    refined = refined_value(prob, np.array([1, -1]), bank)
    assert refined[0] == pytest.approx(1.8) and np.isnan(refined[1])


def test_refined_value_stays_within_the_family_of_the_label():
    bank = PSFBank.motion([1, 2, 3]) + PSFBank.motion([2, 3, 4], angle=90)
    prob = np.array([[0.1], [0.2], [0.1], [0.0], [0.3], [0.3]])
    # the mass on the 90 deg PSFs does not pull the 0 deg label
    assert refined_value(prob, np.array([1]), bank)[0] == pytest.approx(2.0)
    assert refined_value(prob, np.array([4]), bank)[0] == pytest.approx(3.5)


@pytest.mark.parametrize("bank", [PSFBank.gaussian([1.0, 2.0]),
                                  PSFBank.from_arrays(np.ones((3, 3, 3)), values=[2, 2, 2])])
def test_refined_value_is_the_bank_value_without_an_order_of_three(bank):
    prob = np.full((len(bank), 2), 1 / len(bank))
    label = np.array([1, 0])
    np.testing.assert_array_equal(refined_value(prob, label, bank), bank.values[label])


def test_refined_value_keeps_the_shape_of_the_label_map():
    bank = PSFBank.gaussian([1.0, 2.0, 3.0])
    prob = posterior(COST[:3], 21)
    label = np.argmax(prob, axis=0)
    refined = refined_value(prob, label, bank)
    assert refined.shape == (3, 4) and np.all((refined >= 1) & (refined <= 3))
    assert refined_value(prob[:, 0, 0], label[0, 0], bank).shape == ()


def test_refined_value_checks_its_inputs():
    bank = PSFBank.gaussian([1.0, 2.0, 3.0])
    prob = np.full((3, 1), 1 / 3)
    with pytest.raises(TypeError, match="bank must be a PSFBank"):
        refined_value(prob, np.array([0]), "gaussian")
    with pytest.raises(TypeError, match="label must be integers"):
        refined_value(prob, np.array([0.0]), bank)
    with pytest.raises(ValueError, match="one probability per PSF"):
        refined_value(prob[:2], np.array([0]), bank)
    with pytest.raises(ValueError, match="label must be -1 or a PSF index"):
        refined_value(prob, np.array([3]), bank)
    with pytest.raises(ValueError, match="non-negative where a label was chosen"):
        refined_value(np.full((3, 1), np.nan), np.array([0]), bank)


# -- the fit ------------------------------------------------------------------------------

def test_the_calibration_benchmark_fits_on_other_scenes_than_it_tests(monkeypatch):
    benchmarks = Path(__file__).parents[1] / "benchmarks"
    monkeypatch.syspath_prepend(str(benchmarks))
    spec = importlib.util.spec_from_file_location("calibration", benchmarks / "calibration.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert len(module.TRAIN_SCENES) >= 5 and len(module.TEST_SCENES) >= 5
    assert not set(module.TRAIN_SCENES) & set(module.TEST_SCENES)


# -- fitted_label_prior ------------------------------------------------------------------------

MOTIONS = PSFBank.motion([1, 2, 3, 4])


def random_posterior(shape, rng, k=4):
    p = rng.dirichlet(np.full(k, 0.3), size=shape)
    return np.moveaxis(p, -1, 0)


def log_likelihood(post, prior):
    return float(np.sum(np.log(np.tensordot(prior, post.reshape(len(prior), -1), axes=1))))


def test_fitted_label_prior_keeps_the_no_blur_share_and_maximises_the_likelihood():
    from scipy.optimize import minimize

    rng = np.random.default_rng(3)
    post = random_posterior((6, 7), rng)
    prior = fitted_label_prior(post, MOTIONS, no_blur=0.6, pseudo_count=0.0, tol=1e-12,
                               max_iter=5000)
    assert prior[0] == pytest.approx(0.6) and prior.sum() == pytest.approx(1.0)
    assert np.all(prior > 0)

    def negative(logits):  # the blurs' shares, free, under the same fixed no-blur share
        shares = np.exp(logits - logits.max())
        return -log_likelihood(post, np.concatenate([[0.6], 0.4 * shares / shares.sum()]))

    best = minimize(negative, np.zeros(3), method="Nelder-Mead",
                    options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20000})
    assert -best.fun <= log_likelihood(post, prior) + 1e-6
    even = np.array([0.6, 0.4 / 3, 0.4 / 3, 0.4 / 3])
    assert log_likelihood(post, prior) > log_likelihood(post, even)


def test_fitted_label_prior_follows_the_blurs_the_map_shows():
    post = np.zeros((4, 10, 10))
    post[0], post[2] = 0.2, 0.8  # every patch: mostly the 3 px motion
    prior = fitted_label_prior(post, MOTIONS, no_blur=0.5)
    assert np.argmax(prior[1:]) == 1 and prior[2] > 0.49
    # the pseudo-count keeps the unseen blurs possible, in proportion to it
    assert prior[1] == pytest.approx(prior[3]) and 0 < prior[1] < 0.01
    assert fitted_label_prior(post, MOTIONS, no_blur=0.5, pseudo_count=0.1)[1] > prior[1]


def test_fitted_label_prior_scales_the_pseudo_count_with_the_patches():
    post = random_posterior((4, 5), np.random.default_rng(5))
    twice = np.concatenate([post, post], axis=1)  # the same map, twice the patches
    for count in (0.0, 0.05):
        assert fitted_label_prior(twice, MOTIONS, pseudo_count=count) == pytest.approx(
            fitted_label_prior(post, MOTIONS, pseudo_count=count), abs=1e-7)


def test_fitted_label_prior_leaves_out_unscored_and_unmasked_patches():
    rng = np.random.default_rng(1)
    post = random_posterior((5, 5), rng)
    where = rng.random((5, 5)) < 0.6
    with_nan = post.copy()
    with_nan[:, ~where] = np.nan
    expected = fitted_label_prior(post[:, where], MOTIONS)
    assert fitted_label_prior(with_nan, MOTIONS) == pytest.approx(expected)
    assert fitted_label_prior(post, MOTIONS, where=where) == pytest.approx(expected)


def test_fitted_label_prior_shares_no_blur_among_duplicates():
    bank = PSFBank.motion([1, 2, 3]) + PSFBank.motion([1, 2], angle=90)
    post = random_posterior((4, 4), np.random.default_rng(2), k=len(bank))
    prior = fitted_label_prior(post, bank, no_blur=0.7)
    assert prior[list(bank.no_blur())].tolist() == pytest.approx([0.35, 0.35])
    assert prior.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("kwargs, error", [
    ({"bank": PSFBank.gaussian([1.0, 2.0])}, ValueError),
    ({"bank": PSFBank.motion([1])}, ValueError),
    ({"no_blur": 1.0}, ValueError),
    ({"no_blur": "most"}, TypeError),
    ({"pseudo_count": -1.0}, ValueError),
    ({"pseudo_count": True}, TypeError),
    ({"where": np.zeros((3, 3), bool)}, ValueError),
    ({"posterior": np.full((3, 3, 3), 1 / 3)}, ValueError),
    ({"posterior": np.full((4, 3, 3), np.inf)}, ValueError),
    ({"posterior": -np.full((4, 3, 3), 0.25)}, ValueError),
    ({"posterior": "probabilities"}, TypeError),
    ({"where": np.ones(9, bool)}, ValueError),
    ({"tol": -1.0}, ValueError),
    ({"max_iter": 0}, ValueError),
    ({"max_iter": 2.5}, TypeError),
])
def test_fitted_label_prior_refuses_bad_input(kwargs, error):
    args = {"posterior": np.full((4, 3, 3), 0.25), "bank": MOTIONS, **kwargs}
    with pytest.raises(error):
        fitted_label_prior(args.pop("posterior"), args.pop("bank"), **args)
