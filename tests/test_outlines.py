"""refine_outlines: the band it rescores, its smaller windows' centres, its outlines against
regularize's on a scene where only the outline is in doubt, its refusals; place_outlines:
the split windows against the whole ones on a straight outline, what it moves."""

import dataclasses

import numpy as np
import pytest
from scipy import ndimage

from blurmap import PatchGrid, PSFBank, identify, regularize, simulate
from blurmap.outlines import (
    SplitEvidence,
    _band,
    _band_posterior,
    _band_unary,
    _outline_normals,
    _repeated,
    _rescorable,
    _sharp_of,
    _small_patch,
    _window_crop,
    _WindowEvidence,
    place_outlines,
    refine_outlines,
    straight_splits,
)
from blurmap.regularize import _MAX_UNARY, energy_problem
from blurmap.simulation import patch_truth
from cli_runs import identify_args, regularization

BANK = PSFBank.motion([1, 3, 6])


@pytest.fixture(scope="module")
def ellipse_scene():
    """A 6 px horizontal motion inside an ellipse, over a static texture of the same
    statistics: the raw and regularised maps are right but for the outline."""
    scene = ndimage.gaussian_filter(np.random.default_rng(7).random((90, 120)), 0.7)
    rows, cols = np.mgrid[:90, :120]
    labels = np.where((rows - 45) ** 2 / 30 ** 2 + (cols - 60) ** 2 / 35 ** 2 <= 1, 2, 0)
    image, truth = simulate(scene, BANK, labels=labels, noise=0.01, seed=0)
    bmap = identify(image, BANK, patch=15, step=3, cache=False)
    return image, bmap, patch_truth(truth, bmap.grid) != 0


def shares(labels, moving):
    """The object's patches found moving, and the moving patches in the object."""
    found = labels != 0
    return (found & moving).sum() / moving.sum(), (found & moving).sum() / found.sum()


def test_refined_outlines_recover_the_ring_regularize_loses(ellipse_scene):
    image, bmap, moving = ellipse_scene
    before_inside, before_precision = shares(regularize(bmap, image=image,
                                                        label_prior=0.5).label, moving)
    refined = refine_outlines(bmap, image, label_prior=0.5, cache=False)
    inside, precision = shares(refined.label, moving)
    assert before_precision > 0.95 and before_inside < 0.66  # the object shrunk by a ring
    assert inside > before_inside + 0.07 and precision > 0.9
    record = refined.regularization
    assert record["outlines"]["patch"] == (7, 7) and record["outlines"]["changed"] > 0
    assert record["label_prior"] == pytest.approx([0.5, 0.25, 0.25])
    assert refined.timings["outlines_s"] > 0


def test_a_map_with_no_outline_is_regularize_s(ellipse_scene):
    image, bmap, _ = ellipse_scene
    static = np.zeros(bmap.grid.shape, dtype=int)
    band, other = _band(static, 0, 2)
    assert not band.any() and np.array_equal(other, static)
    # a prior that leaves no blurred patch: the outlines have nothing to move
    prior = np.array([1 - 2e-9, 1e-9, 1e-9])
    refined = refine_outlines(bmap, image, label_prior=prior, cache=False)
    plain = regularize(bmap, image=image, label_prior=prior)
    assert np.array_equal(refined.label, plain.label) and (refined.label == 0).all()
    assert refined.regularization["outlines"]["changed"] == 0
    assert refined.regularization["outlines"]["rounds"] == 0
    assert refined.regularization["outlines"]["settled"] == "no outline"


def test_textureless_patches_near_an_outline_keep_the_label_prior():
    scene = ndimage.gaussian_filter(np.random.default_rng(7).random((90, 120)), 0.7)
    scene[:, 90:] = 0.5  # a flat strip beside the object: no evidence there
    rows, cols = np.mgrid[:90, :120]
    labels = np.where((rows - 45) ** 2 / 30 ** 2 + (cols - 60) ** 2 / 35 ** 2 <= 1, 2, 0)
    image, _ = simulate(scene, BANK, labels=labels, noise=0.0, seed=0)
    bmap = identify(image, BANK, patch=15, step=3, cache=False)
    assert not bmap.estimated[:, -5:].any()
    refined = refine_outlines(bmap, image, label_prior=0.5, cache=False)
    assert np.mean(refined.label[:, -5:] != 0) < 0.1
    assert refined.regularization["outlines"]["rescored"] <= bmap.estimated.sum()


def test_the_band_lies_within_reach_of_the_outline_on_both_sides():
    labels = np.zeros((9, 12), dtype=int)
    labels[2:7, 6:] = 2
    band, other = _band(labels, 0, 2)
    moving = labels != 0
    outside = ndimage.distance_transform_edt(~moving)
    inside = ndimage.distance_transform_edt(moving)
    assert np.array_equal(band, np.where(moving, inside <= 2, outside <= 2))
    assert band[4, 4] and band[4, 7] and not band[4, 3] and not band[0, 0]
    assert (other == 2).all()  # the sharp side's label across is the region's


def test_the_band_unary_leaves_two_labels_and_the_rest_untouched():
    rng = np.random.default_rng(0)
    unary = rng.random((3, 4, 5))
    band = np.zeros((4, 5), dtype=bool)
    band[1, 2] = True
    other = np.full((4, 5), 2)
    p_sharp = np.full((3, 4, 5), 0.8)
    changed = _band_unary(unary, band, other, np.zeros(3, dtype=int),
                          _WindowEvidence(p_sharp))
    assert np.array_equal(changed[:, ~band], unary[:, ~band])
    assert changed[1, 1, 2] == _MAX_UNARY
    assert changed[0, 1, 2] == pytest.approx(-np.log(0.8 * 0.5))
    assert changed[2, 1, 2] == pytest.approx(-np.log(0.2 * 0.5))


@pytest.mark.parametrize("patch, step", [(25, 5), ((21, 15), (3, 4)), ((1, 45), (1, 9))])
def test_the_smaller_windows_share_the_patches_centres(patch, step):
    grid = PatchGrid.for_image((101, 160), patch, step=step)
    small = _small_patch(grid.patch, None)
    crop = _window_crop(grid, small)
    windows = PatchGrid.for_image(np.zeros((101, 160))[crop].shape, small, step=grid.step)
    assert windows.shape == grid.shape
    for centre, window_centre, start in zip(grid.centres(), windows.centres(), crop, strict=True):
        assert np.array_equal(window_centre + start.start, centre)


def test_the_default_windows_are_half_the_patch_of_its_parity():
    assert _small_patch((25, 25), None) == (13, 13)
    assert _small_patch((21, 16), None) == (11, 8)
    assert _small_patch((1, 45), None) == (1, 23)
    with pytest.raises(ValueError, match="too small to halve"):
        _small_patch((3, 3), None)
    with pytest.raises(ValueError, match="under 2 pixels"):
        _small_patch((3, 3), (1, 1))


def test_energy_problem_solves_to_regularize_s_map(ellipse_scene):
    image, bmap, _ = ellipse_scene
    problem = energy_problem(bmap, image=image, label_prior=0.5)
    solution = problem.solve(problem.unary)
    assert np.array_equal(solution.labels, regularize(bmap, image=image,
                                                      label_prior=0.5).label)


def test_the_band_unary_takes_a_prior_per_patch_and_label():
    unary = np.random.default_rng(0).random((3, 4, 5))
    band = np.zeros((4, 5), dtype=bool)
    band[1, 2] = band[3, 0] = True
    other = np.full((4, 5), 2)
    prior = np.full((3, 4, 5), 0.5)
    prior[2, 1, 2], prior[2, 3, 0] = 0.9, 0.2
    changed = _band_unary(unary, band, other, np.zeros(3, dtype=int),
                          _WindowEvidence(np.full((3, 4, 5), 0.8)), prior)
    assert changed[0, 1, 2] == pytest.approx(-np.log(0.8 * 0.9))
    assert changed[2, 1, 2] == pytest.approx(-np.log(0.2 * 0.1))
    assert changed[0, 3, 0] == pytest.approx(-np.log(0.8 * 0.2))
    assert changed[2, 3, 0] == pytest.approx(-np.log(0.2 * 0.8))


def test_the_band_under_the_label_prior_is_its_share_of_the_two_labels(ellipse_scene):
    image, bmap, _ = ellipse_scene
    shared = [0.6, 0.2, 0.2]  # no blur against either motion: 0.6 / 0.8
    under_prior = refine_outlines(bmap, image, label_prior=shared, band_no_blur=None,
                                  cache=False)
    as_number = refine_outlines(bmap, image, label_prior=shared, band_no_blur=0.75,
                                cache=False)
    assert np.array_equal(under_prior.label, as_number.label)
    assert under_prior.regularization["outlines"]["band_no_blur"] == "label prior"
    assert as_number.regularization["outlines"]["band_no_blur"] == 0.75
    assert not np.array_equal(as_number.label,
                              refine_outlines(bmap, image, label_prior=shared,
                                              cache=False).label)
    per_patch = np.broadcast_to(np.array(shared)[:, None, None], (3, *bmap.grid.shape))
    again = refine_outlines(bmap, image, label_prior=per_patch, band_no_blur=None,
                            cache=False)
    assert np.array_equal(again.label, under_prior.label)
    even = refine_outlines(bmap, image, band_no_blur=None, cache=False)
    assert np.array_equal(even.label, refine_outlines(bmap, image, cache=False).label)


def test_a_prior_per_patch_moves_the_outline_where_it_says(ellipse_scene):
    image, bmap, moving = ellipse_scene
    left = np.arange(bmap.grid.shape[1]) < bmap.grid.shape[1] // 2
    prior = np.empty((3, *bmap.grid.shape))
    prior[0] = np.where(left, 0.9, 0.1)  # sharp on the left, the motion's on the right
    prior[1] = 0.01
    prior[2] = 1 - prior[0] - prior[1]
    plain = refine_outlines(bmap, image, label_prior=prior, cache=False).label != 0
    under = refine_outlines(bmap, image, label_prior=prior, band_no_blur=None,
                            cache=False).label != 0
    assert under[:, left].sum() < plain[:, left].sum()
    assert under[:, ~left].sum() > plain[:, ~left].sum()


@pytest.mark.parametrize("change, error", [
    ({"bank": PSFBank.gaussian([1.0, 2.0])}, ValueError),
    ({"image": np.zeros((10, 10))}, ValueError),
    ({"image": "photo.png"}, TypeError),
    ({"patch": 15}, ValueError),
    ({"patch": 8}, ValueError),
    ({"reach": 0}, ValueError),
    ({"reach": 1.5}, TypeError),
    ({"rounds": 0}, ValueError),
    ({"band_no_blur": 0.0}, ValueError),
    ({"band_no_blur": 1.5}, ValueError),
    ({"band_no_blur": "prior"}, TypeError),
    ({"band_no_blur": True}, TypeError),
    ({"smoothness": -1.0}, ValueError),
    ({"bmap": "map"}, TypeError),
])
def test_refine_outlines_refuses_bad_input(ellipse_scene, change, error):
    image, bmap, _ = ellipse_scene
    args = {"bmap": bmap, "image": image, **change}
    if "bank" in args:
        args["bmap"] = identify(image, args.pop("bank"), patch=15, step=15, cache=False)
    with pytest.raises(error):
        refine_outlines(args.pop("bmap"), args.pop("image"), cache=False, **args)


def test_refine_outlines_refuses_a_map_of_several_scales():
    rng = np.random.default_rng(0)
    image = rng.random((96, 96))
    bank = PSFBank.motion([1, 2, 12])
    bmap = identify(image, bank, patch=15, step=5, scales=(1, 2), cache=False)
    with pytest.raises(ValueError, match="one scale"):
        refine_outlines(bmap, image, cache=False)


def test_cli_fitted_prior_and_outlines(tmp_path, ellipse_scene):
    from blurmap import BlurMap
    from blurmap.cli import main

    image, _, _ = ellipse_scene
    common = identify_args(tmp_path, image, "box:1,3,6", step="3")
    out = tmp_path / "out"
    assert main([*common, "--regularize", "--no-blur-prior", "0.5", "--fitted-prior",
                 "--outlines", "--out", str(out)]) == 0
    record = regularization(out)
    assert record["label_prior_fit"].startswith("the blurs' shares fitted")
    assert record["outlines"]["patch"] == [7, 7]
    assert record["label_prior"][0] == pytest.approx(0.5)
    assert record["label_prior"][2] > record["label_prior"][1]  # the 6 px motion it shows
    saved = BlurMap.load(out / "blurmap.npz")
    assert saved.regularization["outlines"]["changed"] == record["outlines"]["changed"]
    assert main(["regularize", str(out), "--outlines", "--no-cache", "--out",
                 str(tmp_path / "again")]) == 0
    again = regularization(tmp_path / "again")
    assert again["label_prior"] is None and "label_prior_fit" not in again
    assert "outlines" in again
    bad = tmp_path / "bad"
    for options in (["--outlines"], ["--regularize", "--fitted-prior"],
                    ["--fitted-prior", "--no-blur-prior", "0.5"],
                    ["--regularize", "--outlines", "--scales", "1,2"]):
        assert main([*common, *options, "--out", str(bad)]) == 2
    assert main([*common[:3], "gaussian:1,2", *common[4:], "--regularize", "--outlines",
                 "--out", str(bad)]) == 2
    assert main(["regularize", str(out), "--outlines", "--no-contrast", "--out",
                 str(bad)]) == 2
    assert not bad.exists()


def test_cli_option_errors_name_the_option(tmp_path, capsys):
    from blurmap.cli import main

    common = identify_args(tmp_path, np.tile(np.linspace(0, 1, 64), (48, 1)), "box:1,3,6",
                           name="flat.npy")
    assert main([*common, "--fitted-prior", "--out", str(tmp_path / "bad")]) == 2
    assert "--fitted-prior is an option of the regularised map" in capsys.readouterr().err
    assert main([*common, "--regularize", "--outlines", "--scales", "1,2", "--out",
                 str(tmp_path / "bad")]) == 2
    assert "--scales 1" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    # no textured patch: the blurs share the rest evenly, and the record says why
    out = tmp_path / "flat"
    assert main([*common, "--regularize", "--no-blur-prior", "0.5", "--fitted-prior",
                 "--out", str(out)]) == 0
    record = regularization(out)
    assert record["label_prior_fit"].startswith("even")
    assert record["label_prior"] == pytest.approx([0.5, 0.25, 0.25])


def test_the_windows_under_an_image_s_own_spectrum_stay_out_of_the_disk_cache(
        ellipse_scene, tmp_path):
    image, _, _ = ellipse_scene
    own = identify(image, BANK, patch=15, step=3, scene_blur="sharpest", cache=False)
    refine_outlines(own, image, label_prior=0.5, cache=tmp_path / "own")
    assert not any((tmp_path / "own").rglob("*.npz"))
    blurred = identify(image, BANK, patch=15, step=3, scene_blur=0.3, cache=False)
    refine_outlines(blurred, image, label_prior=0.5, cache=tmp_path / "fixed")
    assert any((tmp_path / "fixed").rglob("*.npz"))


def test_the_rounds_settle_whatever_their_count(ellipse_scene):
    image, bmap, _ = ellipse_scene
    maps = [refine_outlines(bmap, image, label_prior=0.5, rounds=n, cache=False)
            for n in (12, 13)]
    assert maps[0].regularization["outlines"]["settled"] in ("converged", "cycle")
    assert np.array_equal(maps[0].label, maps[1].label)
    one = refine_outlines(bmap, image, label_prior=0.5, rounds=1, cache=False)
    assert one.regularization["outlines"]["rounds"] == 1
    assert not np.array_equal(one.label, maps[0].label)  # the later rounds move it further


def test_the_regions_move_at_most_growth_times_reach_from_the_first_map(ellipse_scene,
                                                                      monkeypatch):
    import sys

    outlines = sys.modules["blurmap.outlines"]
    image, bmap, _ = ellipse_scene
    first = regularize(bmap, image=image, label_prior=0.5).label
    free = refine_outlines(bmap, image, label_prior=0.5, reach=1, cache=False).label
    monkeypatch.setattr(outlines, "GROWTH", 1)  # tighter than the regions want to move
    near = _band(first, (0,), 1)[0]
    assert not np.array_equal(free[~near], first[~near])
    held = refine_outlines(bmap, image, label_prior=0.5, reach=1, cache=False).label
    assert np.array_equal(held[~near], first[~near])


def test_the_energy_recorded_is_regularize_s_and_the_band_s_apart(ellipse_scene):
    from blurmap.regularize import energy

    image, bmap, _ = ellipse_scene
    problem = energy_problem(bmap, image=image, label_prior=0.5)
    refined = refine_outlines(bmap, image, label_prior=0.5, cache=False)
    record = refined.regularization
    assert record["energy"] == pytest.approx(
        energy(refined.label, problem.unary, problem.pairwise, problem.weights))
    plain = regularize(bmap, image=image, label_prior=0.5).regularization["energy"]
    assert record["energy"] >= plain - 1e-6  # regularize's labels minimise its own energy
    assert record["outlines"]["band_energy"] != pytest.approx(record["energy"])


def test_two_no_blur_psfs_are_one_sharp_side():
    """A bank holding no blur twice (horizontal and vertical families from 1 px): either is
    sharp, and the refined patches take the one of the motion's family."""
    bank = PSFBank.motion([1, 3, 6]) + PSFBank.motion([1, 3, 6], angle=90)
    assert bank.no_blur() == (0, 3)
    assert _sharp_of(bank, (0, 3)).tolist() == [0, 0, 0, 3, 3, 3]
    scene = ndimage.gaussian_filter(np.random.default_rng(7).random((90, 120)), 0.7)
    rows, cols = np.mgrid[:90, :120]
    labels = np.where((rows - 45) ** 2 / 30 ** 2 + (cols - 60) ** 2 / 35 ** 2 <= 1, 5, 0)
    image, truth = simulate(scene, bank, labels=labels, noise=0.01, seed=0)
    bmap = identify(image, bank, patch=15, step=3, cache=False)
    moving = patch_truth(truth, bmap.grid) != 0
    sharp = np.isin(regularize(bmap, image=image, label_prior=0.5).label, (0, 3))
    refined = refine_outlines(bmap, image, label_prior=0.5, cache=False)
    assert refined.regularization["outlines"]["rounds"] > 0
    found = ~np.isin(refined.label, (0, 3))
    assert (found & moving).sum() > (~sharp & moving).sum()
    assert (found & moving).sum() / found.sum() > 0.9


def test_the_smaller_windows_follow_the_map_s_settings():
    """Scored where the map estimated, under its scene prior, method and noise floor."""
    rng = np.random.default_rng(4)
    scene = ndimage.gaussian_filter(rng.random((60, 80)), 0.7)
    scene[:, 60:] = 0.5
    image, _ = simulate(scene, BANK, labels=np.zeros(scene.shape, int), noise=0.02, seed=0)
    stored = np.clip(np.round(image * 255), 0, 255).astype(np.uint8)
    bmap = identify(stored, BANK, patch=15, step=3, scene_blur=0.4, dither=0.01,
                    method="fourier", cache=False)
    posterior = _band_posterior(bmap.raw(), stored, (7, 7), (0,), cache=False)
    assert np.array_equal(np.isfinite(posterior).all(axis=0), bmap.estimated)
    crop = stored[_window_crop(bmap.grid, (7, 7))]
    same = identify(crop, BANK, patch=7, step=3, mask=bmap.estimated, scene_blur=0.4,
                    dither=0.01, method="fourier", scales=1, aperture=False,
                    cache=False).posterior
    expected = np.clip(same[0] / (same[0] + same), 1e-12, 1 - 1e-12)
    assert np.allclose(posterior, expected, equal_nan=True)
    for changed in ({"scene_blur": 0.0}, {"dither": 0.0}, {"method": "exact"}):
        options = {"scene_blur": 0.4, "dither": 0.01, "method": "fourier", **changed}
        other = identify(crop, BANK, patch=7, step=3, mask=bmap.estimated, scales=1,
                         aperture=False, cache=False, **options).posterior
        assert not np.allclose(same, other, equal_nan=True), changed


def test_ambiguous_patches_are_left_out_of_the_band():
    from types import SimpleNamespace

    sharp_side = np.full((3, 2, 2), 0.5)
    sharp_side[:, 0, 1] = np.nan
    ambiguous = np.array([[False, False], [True, False]])
    keep = _rescorable(SimpleNamespace(ambiguous=ambiguous), _WindowEvidence(sharp_side))
    assert keep.tolist() == [[True, False], [False, True]]


def test_one_d_patches_are_refined_too(ellipse_scene):
    image, _, _ = ellipse_scene
    bmap = identify(image, BANK, patch=(1, 31), step=(1, 4), cache=False)
    refined = refine_outlines(bmap, image, label_prior=0.5, cache=False)
    assert refined.regularization["outlines"]["patch"] == (1, 15)
    assert refined.regularization["outlines"]["rounds"] > 0
    rows, cols = (np.rint(c).astype(int) for c in bmap.grid.centres())
    inside = ((rows[:, None] - 45) ** 2 / 30 ** 2 + (cols[None] - 60) ** 2 / 35 ** 2) <= 1
    before = regularize(bmap, image=image, label_prior=0.5).label != 0
    after = refined.label != 0
    assert (after & inside).sum() > (before & inside).sum()
    assert (after & inside).sum() / after.sum() > 0.8


def test_a_cycle_is_settled_on_the_bands_of_all_its_states():
    states = [np.full((2, 3), k) for k in range(3)]
    bands = [np.zeros((2, 3), bool) for _ in range(3)]
    for k, band in enumerate(bands):
        band[k % 2, k] = True
    assert _repeated(states, bands, np.full((2, 3), 7)) == (None, None)
    assert _repeated(states, bands, states[2]) == ("converged", None)
    settled, band = _repeated(states, bands, states[1])  # back to the state of round 1
    assert settled == "cycle" and np.array_equal(band, bands[1] | bands[2])
    settled, band = _repeated(states, bands, states[0])
    assert np.array_equal(band, bands[0] | bands[1] | bands[2])


@pytest.fixture(scope="module")
def straight_edge():
    """A static texture on the left, the same moving 5 px vertically on the right: the
    outline is the column between them."""
    scene = ndimage.gaussian_filter(np.random.default_rng(0).random((60, 80)), 0.7)
    bank = PSFBank.motion([1, 5], angle=90)
    labels = np.zeros(scene.shape, int)
    labels[:, 40:] = 1
    image, _ = simulate(scene, bank, labels=labels, noise=0.01, seed=0)
    bmap = identify(image, bank, patch=15, step=3, cache=False)
    side = bmap.grid.centres()[1] - 39.5  # px from the outline, > 0 on the moving side
    return image, bmap, side


def test_split_windows_read_the_moving_side_of_an_outline_as_moving(straight_edge):
    image, bmap, side = straight_edge
    windows = _band_posterior(bmap, image, (7, 7), (0,), cache=False)[1]
    split = SplitEvidence(bmap, image, (7, 7), (0,))
    rows, cols = np.nonzero(bmap.estimated)
    p_sharp = split.p_sharp(np.ones(len(rows), int), rows, cols, np.zeros(len(rows)))
    near = (side[cols] > 0) & (side[cols] < 3)  # a third of the window or less is static
    assert np.median(windows[rows[near], cols[near]]) > 0.5  # read as one blur: sharp
    assert np.median(p_sharp[near]) < 0.2
    static = side[cols] < -4  # the windows lie on the static side
    assert np.median(p_sharp[static]) > 0.7 and np.median(windows[rows, cols][static]) > 0.7


def test_place_outlines_moves_the_outline_patches_toward_the_truth(straight_edge):
    image, bmap, side = straight_edge
    truth = np.broadcast_to(side > 0, bmap.grid.shape)
    regularised = regularize(bmap, image=image, label_prior=0.5)
    placed = place_outlines(regularised, image)
    moved = placed.label != regularised.label
    assert placed.regularization["placed"] == {"patch": (7, 7), "band_no_blur": 0.5,
                                               "changed": int(moved.sum())}
    near, _ = _band(regularised.label, (0,), 1)
    assert moved.any() and not (moved & ~near).any()
    assert np.mean(placed.label == truth) > np.mean(regularised.label == truth) + 0.02
    assert np.allclose(placed.posterior.sum(axis=0), 1.0)


def test_place_outlines_needs_a_regularised_map(straight_edge):
    image, bmap, _ = straight_edge
    with pytest.raises(ValueError, match="needs a regularised map"):
        place_outlines(bmap, image)
    with pytest.raises(TypeError, match="must be a BlurMap"):
        place_outlines(bmap.label, image)


def test_straight_splits_are_distinct_halves_at_each_orientation():
    sides, centre, angle = straight_splits((5, 7))
    assert sides.shape[1:] == (5, 7) and len(sides) == len(centre) == len(angle)
    assert sides.any(axis=(1, 2)).all() and not sides.all(axis=(1, 2)).any()
    assert np.array_equal(centre, sides[:, 2, 3])
    for index in np.unique(angle):
        flat = sides[angle == index].reshape(-1, 35)
        assert len(np.unique(flat, axis=0)) == len(flat)
    right = sides[angle == 0]  # the far side on the right: whole columns
    assert len(right) == 6 and (right == right[:, :1]).all()


def test_outline_normals_point_to_the_blurred_side():
    labels = np.zeros((4, 6), int)
    labels[:, 3:] = 2
    assert np.allclose(_outline_normals(labels, (0,), (3, 3)), 0.0)
    assert np.allclose(_outline_normals(labels.T, (0,), (3, 3)), np.pi / 2)
    assert np.allclose(_outline_normals(labels[:, ::-1], (0,), (3, 3)), np.pi)


def test_labels_that_come_back_near_an_earlier_round_close_a_cycle():
    first, second = np.zeros((10, 20), int), np.ones((10, 20), int)
    bands = [np.eye(10, 20, k=k, dtype=bool) for k in range(2)]
    near_first = first.copy()
    near_first[0, 0] = 1  # 1 patch of 200: within NEAR_CYCLE of the first round
    settled, band = _repeated([first, second], bands, near_first)
    assert settled == "cycle" and np.array_equal(band, bands[0] | bands[1])
    near_first[0, :5] = 1
    assert _repeated([first, second], bands, near_first) == (None, None)
    near_second = second.copy()
    near_second[0, 0] = 0  # near the last round's labels: a new state, not a cycle
    assert _repeated([first, second], bands, near_second) == (None, None)


def test_split_evidence_is_nan_off_the_scored_patches_and_even_for_no_blur(straight_edge):
    image, bmap, _ = straight_edge
    label = bmap.label.copy()
    label[0, 0] = -1  # as if the first patch had no texture
    split = SplitEvidence(dataclasses.replace(bmap, label=label), image, (7, 7), (0,))
    assert not split.scored[0, 0] and split.scored[0, 1]
    found = split.p_sharp(np.array([1, 1, 0]), np.array([0, 0, 1]), np.array([0, 1, 1]))
    assert np.isnan(found[0]) and 0 < found[1] < 1 and found[2] == 0.5
