"""appearance_prior: the gain on an object whose blur is weakly seen, its Gaussian models
against scipy's (of the look and of the regions' positions), its features against a direct
computation, its rounds, its refusals."""

import dataclasses

import numpy as np
import pytest
from scipy import ndimage, stats

from blurmap import PatchGrid, PSFBank, identify, outlines, regularize, simulate
from blurmap.appearance import (
    REGION_WEIGHT,
    AppearancePrior,
    PrunedRegions,
    appearance_prior,
    label_log_densities,
    labels_energy,
    patch_features,
    prune_regions,
    refine_with_appearance,
    region_log_densities,
)
from blurmap.outlines import refine_outlines
from blurmap.regularize import energy, energy_problem
from blurmap.simulation import patch_truth
from cli_runs import identify_args, regularization
from test_outlines import shares

BANK = PSFBank.motion([1, 3, 6])


def texture_and_ellipse():
    """A texture of unit variance (90 x 120) and an ellipse in its middle."""
    texture = ndimage.gaussian_filter(np.random.default_rng(3).random((90, 120)), 0.7)
    rows, cols = np.mgrid[:90, :120]
    inside = (rows - 45) ** 2 / 30 ** 2 + (cols - 60) ** 2 / 40 ** 2 <= 1
    return (texture - texture.mean()) / texture.std(), inside


@pytest.fixture(scope="module")
def faint_object():
    """An ellipse of faint texture moving 6 px over a brighter, contrasted static texture:
    its blur is seen on a third of its patches, its look tells it apart everywhere."""
    texture, inside = texture_and_ellipse()
    scene = np.where(inside, 0.25 + 0.03 * texture, 0.5 + 0.15 * texture)
    image, truth = simulate(scene, BANK, labels=np.where(inside, 2, 0), noise=0.01, seed=0)
    bmap = identify(image, BANK, patch=15, step=3, cache=False)
    return image, bmap, patch_truth(truth, bmap.grid) != 0


@pytest.fixture(scope="module")
def tinted_object():
    """The faint object of ``faint_object`` over the same faint texture: red inside, cyan
    outside, of one luminance. Grey, only the blur changes its look; in colour, its hue."""
    texture, inside = texture_and_ellipse()
    luminance = np.array([0.2125, 0.7154, 0.0721])
    tint = np.where(inside[..., None], [0.2, -0.1, -0.1], [-0.2, 0.1, 0.1])
    scene = 0.5 + 0.02 * texture[..., None] + tint - (tint @ luminance)[..., None]
    labels = np.where(inside, 2, 0)
    channels = [simulate(scene[..., c], BANK, labels=labels, noise=0.01, seed=c)
                for c in range(3)]
    rgb = np.stack([image for image, _ in channels], axis=-1)
    bmap = identify(rgb, BANK, patch=15, step=3, channel_axis=-1, cache=False)
    return rgb, rgb @ luminance, bmap, patch_truth(channels[0][1], bmap.grid) != 0


def test_the_appearance_fills_an_object_whose_blur_is_weakly_seen(faint_object):
    image, bmap, moving = faint_object
    before_inside, before_precision = shares(regularize(bmap, image=image,
                                                        label_prior=0.7).label, moving)
    found = appearance_prior(bmap, image, label_prior=0.7)
    inside, precision = shares(regularize(bmap, image=image, label_prior=found.prior).label,
                               moving)
    assert before_inside < 0.45 and before_precision > 0.95
    assert inside > before_inside + 0.15 and precision > 0.95
    assert found.settled and 2 <= found.rounds <= 10
    assert found.prior.shape == (len(BANK), *bmap.grid.shape)
    assert np.all(found.prior > 0) and np.allclose(found.prior.sum(axis=0), 1)


def test_settled_labels_are_those_of_the_prior_returned(faint_object):
    image, bmap, _ = faint_object
    found = appearance_prior(bmap, image, label_prior=0.7)
    again = regularize(bmap, image=image, label_prior=found.prior).label
    assert found.settled and np.array_equal(again, found.labels)


def test_the_prior_feeds_refine_outlines(faint_object):
    image, bmap, moving = faint_object
    found = appearance_prior(bmap, image, label_prior=0.7)
    refined = refine_outlines(bmap, image, label_prior=found.prior, cache=False)
    assert refined.regularization["label_prior"] == "per patch"
    assert shares(refined.label, moving)[0] >= shares(found.labels, moving)[0] - 0.02


def test_given_labels_are_fitted_first(faint_object):
    image, bmap, moving = faint_object
    refined = refine_outlines(bmap, image, label_prior=0.7, cache=False)
    found = appearance_prior(bmap, image, label_prior=0.7, labels=refined.label, rounds=1)
    assert found.rounds == 1 and not found.settled
    assert np.array_equal(found.labels, refined.label)
    densities = (label_log_densities(patch_features(image, bmap.grid), refined.label, 3)
                 + REGION_WEIGHT * region_log_densities(refined.label, 3))
    expected = np.log([0.7, 0.15, 0.15])[:, None, None] + 0.5 * densities
    expected = np.exp(expected - expected.max(axis=0))
    assert np.allclose(found.prior, expected / expected.sum(axis=0), atol=1e-9)
    again = shares(refine_outlines(bmap, image, label_prior=found.prior, cache=False).label,
                   moving)
    before = shares(refined.label, moving)  # 0.66 of the object at a precision of 0.88
    assert again[0] > before[0] + 0.05 and again[1] > before[1] - 0.02


def test_refine_with_appearance_is_its_recipe(faint_object):
    image, bmap, _ = faint_object
    first = refine_outlines(bmap, image, label_prior=0.7, smoothness=1.5, cache=False)
    looks = appearance_prior(bmap, image, label_prior=0.7, labels=first.label, rounds=1)
    expected = refine_outlines(bmap, image, label_prior=looks.prior, band_no_blur=None,
                               smoothness=1.5, cache=False)
    found = refine_with_appearance(bmap, image, label_prior=0.7, refinements=1,
                                   smoothness=1.5, prune=False, place=False, cache=False)
    assert np.array_equal(found.label, expected.label)
    assert found.regularization["appearance"] == {
        "weight": 0.5, "region_weight": 1.0, "colour": False,
        "label_prior": pytest.approx([0.7, 0.15, 0.15]),
        "refinements": 1, "settled": bool(np.array_equal(expected.label, first.label)),
        "pruned": None, "defocus": None, "placed": None}
    assert found.regularization["outlines"]["band_no_blur"] == "label prior"
    assert found.regularization["smoothness"] == 1.5 and found.timings["appearance_s"] > 0
    even = refine_with_appearance(bmap, image, label_prior=0.7, refinements=1,
                                  band_no_blur=0.5, smoothness=1.5, prune=False, place=False,
                                  cache=False)
    assert np.array_equal(even.label, refine_outlines(
        bmap, image, label_prior=looks.prior, smoothness=1.5, cache=False).label)


def test_refine_with_appearance_keeps_the_faint_object_and_drops_the_background(
        faint_object):
    image, bmap, moving = faint_object
    refined = shares(refine_outlines(bmap, image, label_prior=0.7, cache=False).label,
                     moving)  # 0.66 of the object, at a precision of 0.88
    found = refine_with_appearance(bmap, image, label_prior=0.7, cache=False)
    inside, precision = shares(found.label, moving)  # 0.66, 1.0
    assert inside > refined[0] - 0.03 and precision > refined[1] + 0.08
    assert found.regularization["appearance"]["refinements"] == 2


def test_refine_with_appearance_stops_once_the_labels_repeat(faint_object):
    image, bmap, _ = faint_object
    # weight 0: the look adds nothing, so the second refinement repeats the first's
    # labels (rounds=1: refine_outlines' rescoring rounds within each refinement)
    frozen = refine_with_appearance(bmap, image, label_prior=0.7, weight=0, rounds=1,
                                    refinements=4, cache=False)
    record = frozen.regularization["appearance"]
    assert record["settled"] and record["refinements"] < 4


def test_refine_with_appearance_reads_colour(tinted_object):
    rgb, grey, bmap, moving = tinted_object
    colour = shares(refine_with_appearance(bmap, rgb, channel_axis=-1, label_prior=0.7,
                                           cache=False).label, moving)
    plain = shares(refine_with_appearance(bmap, grey, label_prior=0.7, cache=False).label,
                   moving)
    assert colour[0] > plain[0] + 0.04 and colour[1] > 0.93  # 0.69 (0.94) against 0.60


@pytest.mark.parametrize(("change", "error", "match"), [
    ({"band_no_blur": 1.0}, ValueError, "band_no_blur"),
    ({"band_no_blur": "prior"}, TypeError, "band_no_blur"),
    ({"refinements": 0}, ValueError, "refinements"),
    ({"refinements": 1.5}, TypeError, "refinements"),
    ({"weight": -1.0}, ValueError, "weight"),
    ({"region_weight": -0.5}, ValueError, "region_weight"),
    ({"channel_axis": -1}, ValueError, "channel_axis"),
    ({"reach": 0}, ValueError, "reach"),
])
def test_refine_with_appearance_refuses_bad_input(faint_object, change, error, match):
    image, bmap, _ = faint_object
    with pytest.raises(error, match=match):
        refine_with_appearance(bmap, image, cache=False, **change)


def model_energy(bmap, image, labels, **options):
    """The energy prune_regions lowers, from its parts: regularize's energy under the
    label prior weighed by the look and regions of ``labels`` themselves."""
    looks = appearance_prior(bmap, image, labels=labels, rounds=1, label_prior=0.7).prior
    problem = energy_problem(bmap, image=image, label_prior=looks, **options)
    return energy(labels, problem.unary, problem.pairwise, problem.weights)


def without(labels, region):
    return np.where(region, 0, labels)


@pytest.fixture(scope="module")
def false_block(faint_object):
    """The faint object's labels from refine_with_appearance (the part its blur is seen
    on) and a block of motion 3 px in the static corner, where nothing moves."""
    image, bmap, moving = faint_object
    found = refine_with_appearance(bmap, image, label_prior=0.7, prune=False, cache=False)
    block = np.zeros_like(moving)
    block[:4, :4] = True
    assert not (block & moving).any() and not (found.label[:6, :6] != 0).any()
    return image, bmap, found.label != 0, np.where(block, 1, found.label), block


def test_prune_regions_removes_the_false_block_and_keeps_the_object(false_block):
    image, bmap, found, labels, block = false_block
    pruned = prune_regions(bmap, image, labels, label_prior=0.7)
    assert isinstance(pruned, PrunedRegions)
    assert pruned.removed == [16] and np.array_equal(pruned.labels, without(labels, block))
    assert pruned.energy == pytest.approx(model_energy(bmap, image, pruned.labels), rel=1e-12)
    assert labels_energy(bmap, image, labels, label_prior=0.7) == pytest.approx(
        model_energy(bmap, image, labels), rel=1e-12)
    assert pruned.energy < model_energy(bmap, image, labels)
    # no region left lowers the energy: the object's removal raises it
    assert model_energy(bmap, image, without(pruned.labels, found)) > pruned.energy


def test_prune_regions_takes_the_pairwise_options(false_block):
    image, bmap, _, labels, block = false_block
    pruned = prune_regions(bmap, image, labels, label_prior=0.7, smoothness=3.0)
    assert pruned.energy == pytest.approx(
        model_energy(bmap, image, pruned.labels, smoothness=3.0), rel=1e-12)


def test_prune_regions_leaves_labels_with_no_region_to_remove(faint_object):
    image, bmap, moving = faint_object
    still = np.zeros(bmap.grid.shape, int)
    pruned = prune_regions(bmap, image, still, label_prior=0.7)
    assert pruned.removed == [] and np.array_equal(pruned.labels, still)


def test_refine_with_appearance_prunes_its_last_map(faint_object):
    image, bmap, _ = faint_object
    kept = refine_with_appearance(bmap, image, label_prior=0.7, prune=False, cache=False)
    found = refine_with_appearance(bmap, image, label_prior=0.7, cache=False)
    expected = prune_regions(bmap, image, kept.label, label_prior=0.7)
    assert found.regularization["appearance"]["pruned"] == expected.removed
    assert np.array_equal(found.label, expected.labels)


def test_a_pruned_map_records_its_energy_and_its_posterior_given_the_neighbours(
        false_block, monkeypatch):
    image, bmap, _, labels, _ = false_block
    refined = refine_with_appearance(bmap, image, label_prior=0.7, prune=False, cache=False)
    # every refinement gives the labels with the false block
    monkeypatch.setattr(outlines, "_refine_outlines",
                        lambda *args, **kwargs: with_labels(refined, labels))
    found = refine_with_appearance(bmap, image, label_prior=0.7, refinements=1,
                                   place=False, cache=False)
    assert found.regularization["appearance"]["pruned"] == [16]
    assert found.regularization["energy"] == pytest.approx(
        model_energy(bmap, image, found.label), rel=1e-12)
    assert found.regularization["outlines"] == refined.regularization["outlines"]
    assert np.allclose(found.posterior.sum(axis=0), 1.0)
    assert found.timings["appearance_s"] > 0 and "outlines_s" in found.timings


def with_labels(bmap, labels):
    return dataclasses.replace(bmap, label=labels, regularization=dict(bmap.regularization),
                               timings=dict(bmap.timings))


@pytest.mark.parametrize(("bank", "labels", "error", "match"), [
    (PSFBank.motion([2, 3]), None, ValueError, "no-blur"),
    (None, np.zeros((3, 3), int), ValueError, "shape"),
    (None, "labels", TypeError, "ints"),
])
def test_prune_regions_refuses_bad_input(faint_object, bank, labels, error, match):
    image, bmap, _ = faint_object
    if bank is not None:
        bmap = identify(image, bank, patch=15, step=6, cache=False)
        labels = np.zeros(bmap.grid.shape, int)
    with pytest.raises(error, match=match):
        prune_regions(bmap, image, labels)
    with pytest.raises(TypeError, match="BlurMap"):
        prune_regions("map", image, labels)
    with pytest.raises(TypeError, match="BlurMap"):
        labels_energy("map", image, labels)


def test_refine_with_appearance_refuses_what_is_not_a_map(faint_object):
    with pytest.raises(TypeError, match="BlurMap"):
        refine_with_appearance("map", faint_object[0])


@pytest.mark.parametrize(("labels", "error", "match"), [
    (np.zeros((3, 3), int), ValueError, "shape"),
    ("labels", TypeError, "ints"),
    (None, TypeError, "ints"),  # replaced below by a float array of the grid's shape
    (-1, ValueError, "every patch"),
])
def test_bad_labels_are_refused(faint_object, labels, error, match):
    image, bmap, _ = faint_object
    if labels is None:
        labels = np.zeros(bmap.grid.shape)
    elif isinstance(labels, int):
        labels = np.full(bmap.grid.shape, labels)
    with pytest.raises(error, match=match):
        appearance_prior(bmap, image, labels=labels)


def test_no_weight_gives_the_label_prior_back(faint_object):
    image, bmap, _ = faint_object
    found = appearance_prior(bmap, image, label_prior=0.7, weight=0)
    assert found.settled and found.rounds == 2
    assert np.allclose(found.prior, np.array([0.7, 0.15, 0.15])[:, None, None])
    assert np.array_equal(found.labels, regularize(bmap, image=image, label_prior=0.7).label)


def test_one_round_is_not_said_to_settle(faint_object):
    image, bmap, _ = faint_object
    found = appearance_prior(bmap, image, rounds=1)
    assert isinstance(found, AppearancePrior) and found.rounds == 1 and not found.settled
    uniform = regularize(bmap, image=image).label
    assert np.array_equal(found.labels, uniform)


def test_regularize_options_reach_every_round(faint_object):
    image, bmap, _ = faint_object
    free = appearance_prior(bmap, image, label_prior=0.7, smoothness=0.0)
    raw_under_prior = np.argmax(np.log(bmap.posterior) + np.log(free.prior), axis=0)
    assert np.array_equal(free.labels[bmap.estimated], raw_under_prior[bmap.estimated])


def test_colour_finds_more_of_an_object_of_another_hue(tinted_object):
    rgb, grey, bmap, moving = tinted_object
    found = {}
    for name, image, axis in (("grey", grey, None), ("colour", rgb, -1)):
        prior = appearance_prior(bmap, image, channel_axis=axis, label_prior=0.7).prior
        found[name] = shares(regularize(bmap, image=grey, label_prior=prior).label, moving)
    assert found["colour"][0] > found["grey"][0] + 0.03
    assert found["colour"][1] > 0.95


def test_colour_features_are_each_channel_s_mean():
    rgb = np.random.default_rng(4).random((20, 24, 3))
    grid = PatchGrid.for_image((20, 24), 8, step=4)
    grey = rgb.mean(axis=-1)
    features = patch_features(grey, grid, means=[rgb[..., c] for c in range(3)])
    assert features.shape == (*grid.shape, 5)
    assert np.isclose(features[1, 2, 0], rgb[4:12, 8:16, 0].mean())
    assert np.allclose(features[..., 3:], patch_features(grey, grid)[..., 1:])


def test_label_densities_are_the_gaussians_of_the_labels():
    rng = np.random.default_rng(0)
    features = rng.normal(size=(6, 7, 3))
    features[:3] += 4.0
    labels = np.zeros((6, 7), int)
    labels[3:] = 2
    densities = label_log_densities(features, labels, 3, shrinkage=0.0)
    points = features.reshape(-1, 3)
    for k in (0, 2):
        mine = features[labels == k]
        exact = stats.multivariate_normal(mine.mean(axis=0), np.cov(mine.T, bias=True))
        assert np.allclose(densities[k].ravel(), exact.logpdf(points), atol=1e-4)
    pooled = stats.multivariate_normal(points.mean(axis=0), np.cov(points.T, bias=True))
    assert np.allclose(densities[1].ravel(), pooled.logpdf(points), atol=1e-4)
    assert np.all(densities[0][:3] > densities[2][:3])  # each label's patches prefer it


def test_shrinkage_pulls_a_small_label_toward_the_pooled_model():
    rng = np.random.default_rng(1)
    features = rng.normal(size=(10, 10, 2))
    labels = np.zeros((10, 10), int)
    labels[0, :3] = 1
    loose = label_log_densities(features, labels, 2, shrinkage=0.0)[1]
    pulled = label_log_densities(features, labels, 2, shrinkage=100.0)[1]
    pooled = label_log_densities(features, np.zeros_like(labels), 2)[1]
    assert np.abs(pulled - pooled).mean() < np.abs(loose - pooled).mean()


def test_region_densities_are_mixtures_of_each_region_s_gaussian():
    labels = np.zeros((12, 16), int)
    labels[1:5, 1:6] = 1  # two regions of label 1: 20 and 9 patches
    labels[7:10, 10:13] = 1
    densities = region_log_densities(labels, 3, shrinkage=0.0)
    positions = np.indices(labels.shape).reshape(2, -1).T
    regions, _ = ndimage.label(labels == 1)
    mixture = np.zeros(len(positions))
    for region in (1, 2):
        mine = positions[regions.ravel() == region]
        gaussian = stats.multivariate_normal(mine.mean(axis=0), np.cov(mine.T, bias=True))
        mixture += len(mine) / 29 * gaussian.pdf(positions)
    assert np.allclose(densities[1].ravel(), np.log(mixture), atol=1e-4)
    whole = stats.multivariate_normal(positions.mean(axis=0), np.cov(positions.T, bias=True))
    assert np.allclose(densities[2].ravel(), whole.logpdf(positions), atol=1e-4)  # no patch
    background = positions[labels.ravel() == 0]  # one region, around the others
    around = stats.multivariate_normal(background.mean(axis=0), np.cov(background.T, bias=True))
    assert np.allclose(densities[0].ravel(), around.logpdf(positions), atol=1e-4)


def test_the_regions_pull_an_arm_of_a_label_back_and_a_gap_in():
    labels = np.zeros((20, 40), int)
    labels[5:15, 5:17] = 1  # a block of label 1 with a long arm to the right
    labels[9:11, 17:37] = 1
    labels[9, 10] = 0  # and a gap in the block
    densities = region_log_densities(labels, 2)
    lean = densities[1] - densities[0]
    assert lean[9, 10] > lean[9, 35]  # the gap leans to the block's label more than the arm
    assert lean[9, 10] > 0 > lean[2, 35]


def test_the_regions_weigh_the_prior_where_the_look_cannot(faint_object):
    image, bmap, moving = faint_object
    # one texture everywhere: only where a patch lies tells its label
    alike = 0.5 + 0.1 * np.random.default_rng(5).random(image.shape)
    labels = moving.astype(int) * 2

    def lean(region_weight):
        prior = appearance_prior(bmap, alike, labels=labels, rounds=1,
                                 region_weight=region_weight).prior
        lean = np.log(prior[2]) - np.log(prior[0])
        return lean[moving].mean() - lean[~moving].mean()

    look = lean(0.0)
    assert lean(region_weight=1.0) > look + 0.3  # about 0.5 nats more per unit here
    assert lean(region_weight=2.0) > lean(region_weight=1.0) + 0.3


def test_refine_with_appearance_records_its_region_weight(faint_object):
    image, bmap, _ = faint_object
    found = refine_with_appearance(bmap, image, label_prior=0.7, region_weight=2.0,
                                   refinements=1, cache=False)
    assert found.regularization["appearance"]["region_weight"] == 2.0
    plain = refine_with_appearance(bmap, image, label_prior=0.7, refinements=1, cache=False)
    assert plain.regularization["appearance"]["region_weight"] == REGION_WEIGHT


def test_patch_features_are_the_windows_brightness_contrast_and_gradient():
    image = np.random.default_rng(2).random((21, 30))
    grid = PatchGrid.for_image(image.shape, (7, 9), step=(7, 3))
    features = patch_features(image, grid)
    assert features.shape == (*grid.shape, 3)
    rows, cols = np.gradient(image)
    r, c = grid.rows[2], grid.cols[4]
    window = np.s_[r:r + 7, c:c + 9]
    expected = [image[window].mean(), np.log(image[window].std() + 1e-6),
                np.log((rows[window] ** 2 + cols[window] ** 2).mean() + 1e-6)]
    assert np.allclose(features[2, 4], expected)


def test_one_row_of_pixels():
    row = np.random.default_rng(5).random((1, 120))
    bmap = identify(row, BANK, patch=(1, 20), step=(1, 5), cache=False)
    features = patch_features(row, bmap.grid)
    slope = np.gradient(row[0]) ** 2
    assert np.isclose(features[0, 3, 2], np.log(slope[15:35].mean() + 1e-6))
    found = appearance_prior(bmap, row, label_prior=0.7)
    assert found.prior.shape == (len(BANK), 1, bmap.grid.shape[1])


def test_region_densities_refuse_labels_out_of_range_and_empty_grids():
    with pytest.raises(ValueError, match="0..1"):
        region_log_densities(np.full((3, 3), 2), 2)
    with pytest.raises(ValueError, match="grid"):
        region_log_densities(np.zeros((0, 3), int), 2)


def test_label_densities_refuse_labels_out_of_range_and_other_shapes():
    features = np.zeros((3, 4, 3))
    with pytest.raises(ValueError, match="0..1"):
        label_log_densities(features, np.full((3, 4), 2), 2)
    with pytest.raises(ValueError, match="shape"):
        label_log_densities(features, np.zeros((4, 3), int), 2)


def test_a_flat_image_gives_finite_priors():
    image = np.full((30, 30), 0.5)
    image[:, 15:] = 0.7
    bmap = identify(np.random.default_rng(0).random((30, 30)), BANK, patch=9, step=3,
                    cache=False)
    found = appearance_prior(bmap, image, label_prior=0.7)
    assert np.all(np.isfinite(found.prior)) and np.allclose(found.prior.sum(axis=0), 1)


@pytest.mark.parametrize(("options", "error", "match"), [
    ({"weight": -1.0}, ValueError, "weight"),
    ({"weight": "high"}, TypeError, "weight"),
    ({"region_weight": -1.0}, ValueError, "region_weight"),
    ({"region_weight": None}, TypeError, "region_weight"),
    ({"rounds": 0}, ValueError, "rounds"),
    ({"rounds": 2.5}, TypeError, "rounds"),
    ({"label_prior": 1.5}, ValueError, "between|probability|prior"),
    ({"image": np.zeros((30, 30))}, TypeError, "image"),
    ({"smoothness": -1.0}, ValueError, "smoothness"),
])
def test_bad_options_are_refused(options, error, match):
    image = np.random.default_rng(0).random((30, 30))
    bmap = identify(image, BANK, patch=9, step=3, cache=False)
    with pytest.raises(error, match=match):
        appearance_prior(bmap, image, **options)


def test_a_colour_image_needs_its_channel_axis():
    image = np.random.default_rng(0).random((30, 30))
    bmap = identify(image, BANK, patch=9, step=3, cache=False)
    with pytest.raises(ValueError, match="shape"):
        appearance_prior(bmap, np.stack([image] * 3, axis=-1))
    with pytest.raises(ValueError, match="channel_axis"):
        appearance_prior(bmap, image, channel_axis=-1)


@pytest.mark.parametrize(("image", "error", "match"), [
    (np.random.default_rng(1).random((30, 31)), ValueError, "shape"),
    (np.full((30, 30), np.nan), ValueError, "NaN"),
    ("photo.png", TypeError, "array"),
])
def test_bad_images_are_refused(image, error, match):
    bmap = identify(np.random.default_rng(0).random((30, 30)), BANK, patch=9, step=3,
                    cache=False)
    with pytest.raises(error, match=match):
        appearance_prior(bmap, image)


@pytest.mark.slow
def test_cli_appearance(tmp_path, faint_object):
    from blurmap.cli import main

    image, _, _ = faint_object
    common = identify_args(tmp_path, image, "box:1,3,6", step="3")
    out = tmp_path / "out"
    assert main([*common, "--regularize", "--no-blur-prior", "0.7", "--appearance",
                 "--out", str(out)]) == 0
    record = regularization(out)
    assert record["appearance"]["weight"] == 0.5 and record["appearance"]["settled"]
    assert record["appearance"]["colour"] is False
    assert record["appearance"]["label_prior"] == pytest.approx([0.7, 0.15, 0.15])
    assert record["label_prior"] == "per patch"
    plain = tmp_path / "plain"
    assert main([*common, "--regularize", "--no-blur-prior", "0.7", "--out", str(plain)]) == 0
    from blurmap import BlurMap

    found = [(BlurMap.load(tmp_path / d / "blurmap.npz").label != 0).sum()
             for d in ("out", "plain")]
    assert found[0] > found[1]  # the faint object is found on more patches
    assert record["appearance"]["fitted to"] == "rounds of regularize"
    assert main(["regularize", str(out), "--appearance", "--outlines", "--no-blur-prior",
                 "0.7", "--no-cache", "--out", str(tmp_path / "again")]) == 0
    again = regularization(tmp_path / "again")
    assert again["appearance"]["fitted to"] == "the refined map" and "outlines" in again
    assert 1 <= again["appearance"]["refinements"] <= 2
    assert again["outlines"]["band_no_blur"] == "label prior"
    expected = refine_with_appearance(BlurMap.load(out / "blurmap.npz"), image,
                                      label_prior=0.7, cache=False)
    assert np.array_equal(BlurMap.load(tmp_path / "again" / "blurmap.npz").label,
                          expected.label)
    assert again["appearance"]["pruned"] == expected.regularization["appearance"]["pruned"]
    assert main(["regularize", str(out), "--appearance", "--outlines", "--no-blur-prior",
                 "0.7", "--no-prune", "--no-cache", "--out", str(tmp_path / "kept")]) == 0
    assert regularization(tmp_path / "kept")["appearance"]["pruned"] is None
    assert main(["regularize", str(out), "--appearance", "--outlines", "--no-blur-prior",
                 "0.7", "--no-place", "--no-cache", "--out", str(tmp_path / "unplaced")]) == 0
    assert regularization(tmp_path / "unplaced")["appearance"]["placed"] is None
    assert again["appearance"]["placed"] == expected.regularization["appearance"]["placed"]
    bad = tmp_path / "bad"
    assert main(["regularize", str(out), "--appearance", "--no-prune", "--no-cache",
                 "--out", str(bad)]) == 2
    assert main(["regularize", str(out), "--appearance", "--no-place", "--no-cache",
                 "--out", str(bad)]) == 2
    assert main([*common, "--appearance", "--out", str(bad)]) == 2
    assert main(["regularize", str(out), "--appearance", "--no-contrast", "--out",
                 str(bad)]) == 2
    assert not bad.exists()


@pytest.mark.slow
def test_cli_appearance_in_colour(tmp_path, tinted_object):
    from blurmap import BlurMap
    from blurmap.cli import main

    rgb, grey, bmap, _ = tinted_object
    out = tmp_path / "out"
    assert main([*identify_args(tmp_path, rgb, "box:1,3,6", name="tinted.npy", step="3"),
                 "--regularize", "--no-blur-prior", "0.7", "--appearance",
                 "--out", str(out)]) == 0
    record = regularization(out)
    assert record["appearance"]["colour"] is True
    labels = BlurMap.load(out / "blurmap.npz").label
    expected = {name: regularize(bmap, image=grey, label_prior=appearance_prior(
        bmap, image, channel_axis=axis, label_prior=0.7).prior).label
        for name, image, axis in (("colour", rgb, -1), ("grey", grey, None))}
    assert np.array_equal(labels, expected["colour"])
    assert not np.array_equal(labels, expected["grey"])
    assert main(["regularize", str(out), "--appearance", "--out", str(tmp_path / "again")]) == 0
    again = regularization(tmp_path / "again")
    assert again["appearance"]["colour"] is True
    assert main(["regularize", str(out), "--appearance", "--outlines", "--no-blur-prior",
                 "0.7", "--no-cache", "--out", str(tmp_path / "refined")]) == 0
    assert regularization(tmp_path / "refined")["appearance"]["colour"] is True
    expected = refine_with_appearance(bmap, rgb, channel_axis=-1, label_prior=0.7,
                                      cache=False).label
    assert np.array_equal(BlurMap.load(tmp_path / "refined" / "blurmap.npz").label, expected)


def test_refine_with_appearance_places_its_outlines_after_the_pruning(false_block,
                                                                     monkeypatch):
    image, bmap, _, labels, block = false_block
    refined = refine_with_appearance(bmap, image, label_prior=0.7, prune=False, place=False,
                                     cache=False)
    monkeypatch.setattr(outlines, "_refine_outlines",
                        lambda *args, **kwargs: with_labels(refined, labels))
    unplaced = refine_with_appearance(bmap, image, label_prior=0.7, refinements=1,
                                      place=False, cache=False)
    placed = refine_with_appearance(bmap, image, label_prior=0.7, refinements=1, cache=False)
    assert placed.regularization["appearance"]["pruned"] == [16]  # pruned as unplaced
    moved = placed.label != unplaced.label
    assert placed.regularization["appearance"]["placed"] == int(moved.sum()) > 0
    near, _ = outlines._band(unplaced.label, (0,), 1)
    assert not (moved & ~near).any() and not (placed.label[block] != 0).any()
    assert placed.regularization["energy"] == pytest.approx(
        model_energy(bmap, image, placed.label), rel=1e-12)
    assert np.allclose(placed.posterior.sum(axis=0), 1.0)
