"""The aperture problem: orientation, projections, profile scores and what identify does."""

import numpy as np
import pytest
from scipy.signal import convolve2d

from blurmap import BlurMap, PSFBank, identify, regularize, simulate
from blurmap.aperture import (
    ANGLES,
    COHERENCE_THRESHOLD,
    applies,
    confusable,
    direction_angles,
    nearest_direction,
    orientation,
    profile_operator,
    projection,
    softened_costs,
    spreads,
)
from blurmap.bank import motion_psf
from blurmap.grid import PatchGrid

# no motion (label 0), horizontal 2..6 px (1..5), vertical 2..6 px (6..10)
MOTION = PSFBank.from_spec("box:1-6+box:2-6@90")
VERTICAL_4 = 8
HORIZONTAL_6 = 5


def planks(shape=(100, 100), *, seed=1, horizontal=True):
    """Boards of random widths and grey levels: edges all along one axis."""
    rng = np.random.default_rng(seed)
    n = shape[0] if horizontal else shape[1]
    widths = rng.integers(3, 8, size=n).cumsum()
    profile = rng.uniform(0.2, 0.8, size=n + 1)[np.searchsorted(widths, np.arange(n))]
    return (np.repeat(profile[:, None], shape[1], axis=1) if horizontal
            else np.repeat(profile[None, :], shape[0], axis=0))


def is_vertical(labels):
    return np.array([MOTION[k].shape[0] > 1 for k in np.ravel(labels)])


@pytest.mark.parametrize("horizontal, angle", [(True, 0.0), (False, np.pi / 2)])
def test_stripes_have_coherence_one_and_the_direction_across_them(horizontal, angle):
    image = planks((40, 40), horizontal=horizontal)
    coherence, found = orientation(image, PatchGrid.for_image(image.shape, 10))
    assert coherence.min() > 0.99
    np.testing.assert_allclose(found, angle, atol=1e-6)


def test_noise_has_no_dominant_orientation():
    image = np.random.default_rng(0).random((60, 60))
    coherence, _ = orientation(image, PatchGrid.for_image(image.shape, 15))
    assert coherence.max() < 0.2


def test_an_oblique_edge_gives_its_normal():
    rows, cols = np.indices((40, 40))
    theta = np.deg2rad(30)
    image = np.tanh(rows * np.cos(theta) + cols * np.sin(theta) - 27)  # an anti-aliased edge
    coherence, angle = orientation(image, PatchGrid.for_image(image.shape, 40))
    assert coherence[0, 0] > 0.95
    assert abs(angle[0, 0] - theta) < np.deg2rad(2)
    assert nearest_direction(angle)[0, 0] == round(30 / (180 / ANGLES))


@pytest.mark.parametrize("psf", [motion_psf(5), motion_psf(4, 90), np.outer([1, 2, 1], [1, 3])])
def test_projections_along_the_axes_are_the_row_and_column_sums(psf):
    psf = psf / psf.sum()
    np.testing.assert_allclose(projection(psf, 0.0), psf.sum(axis=1))
    np.testing.assert_allclose(projection(psf, np.pi / 2), psf.sum(axis=0))
    for angle in direction_angles():
        assert projection(psf, angle).sum() == pytest.approx(1.0)


def test_the_profile_of_a_blurred_stripe_pattern_is_the_profile_blurred_by_the_projection():
    # the model the profile scores rest on: exact along the axes
    image = planks((60, 60), horizontal=True)
    psf = np.outer([1.0, 2.0, 1.0], [1.0, 1.0, 2.0, 1.0])
    psf /= psf.sum()
    blurred = convolve2d(image, psf, mode="valid")
    patch = blurred[10:25, 10:25]
    profile = patch.ravel() @ profile_operator(patch.shape, 0.0)
    sharp_profile = image[:, 0]
    expected = np.convolve(sharp_profile, projection(psf, 0.0), mode="valid")[10:25]
    np.testing.assert_allclose(profile, expected, atol=1e-12)


def test_profile_operator_averages_whole_lines_only():
    operator = profile_operator((9, 9), np.pi / 4)
    np.testing.assert_allclose(operator.sum(axis=0), 1.0)
    counts = (operator > 0).sum(axis=0)
    assert counts.min() >= 0.5 * counts.max()
    np.testing.assert_array_equal(profile_operator((4, 6), 0.0) * 6, np.repeat(np.eye(4), 6, 0))


def test_a_motion_along_the_edges_is_confusable_with_no_motion_only_there():
    table = confusable(MOTION)
    across_rows, across_cols, diagonal = 0, ANGLES // 2, ANGLES // 4
    assert table[across_rows, 0, HORIZONTAL_6] and not table[across_cols, 0, HORIZONTAL_6]
    assert table[across_cols, 0, VERTICAL_4] and not table[across_rows, 0, VERTICAL_4]
    assert table[diagonal, 3, VERTICAL_4]  # 4 px either way look alike at 45 degrees
    assert (table == np.swapaxes(table, 1, 2)).all()
    assert not table[:, np.arange(11), np.arange(11)].any()


@pytest.mark.parametrize("bank", [PSFBank.gaussian([1, 2, 3]), PSFBank.disk([1, 2, 4])])
def test_isotropic_psfs_are_never_confusable_and_maps_keep_no_aperture(bank):
    assert not confusable(bank).any()
    image = planks((40, 40))
    bmap = identify(image + 0.01 * np.random.default_rng(0).random(image.shape), bank,
                    patch=15, cache=False)
    assert bmap.aperture is None and not bmap.ambiguous.any()


def test_measured_coded_aperture_kernels_keep_the_whole_patch_criterion():
    # Their projections are close along some directions (within CONFUSION_RATIO) but never
    # the same, as a motion's and no motion's are: the profile would discard evidence
    from blurmap.datasets import coded_aperture_kernels_path

    bank = PSFBank.load(coded_aperture_kernels_path("FinalKernelResult.mat"))
    assert confusable(bank).any() and not applies(bank, PatchGrid.for_image((40, 40), 15))
    assert applies(MOTION, PatchGrid.for_image((40, 40), 15))
    image = planks((40, 40)) + 0.01 * np.random.default_rng(0).random((40, 40))
    assert identify(image, bank, patch=15, cache=False) == identify(
        image, bank, patch=15, aperture=False, cache=False)


def test_stripes_moving_across_them_are_read_in_their_direction():
    # Horizontal boards moving 4 px vertically: the whole-patch criterion explains their
    # constancy along the rows by a horizontal motion; their profile shows the vertical one
    blurred, _ = simulate(planks(), MOTION, layout="uniform:8", noise=0.01, seed=0)
    before = identify(blurred, MOTION, patch=15, aperture=False, cache=False)
    after = identify(blurred, MOTION, patch=15, cache=False)
    assert after.ambiguous[after.estimated].all()
    assert is_vertical(before.label[before.estimated]).mean() < 0.2
    assert is_vertical(after.label[after.estimated]).mean() > 0.9
    assert np.mean(after.label[after.estimated] == VERTICAL_4) > 0.6


def test_static_stripes_leave_no_motion_and_motion_along_them_tied():
    image = planks() + 0.01 * np.random.default_rng(0).standard_normal((100, 100))
    before = identify(image, MOTION, patch=15, aperture=False, cache=False)
    after = identify(image, MOTION, patch=15, cache=False)
    estimated = after.estimated
    assert np.nanmean(before.confidence) > 0.6  # sure of a motion that is not there
    posterior = after.posterior[:, estimated]
    np.testing.assert_allclose(posterior[0], posterior[HORIZONTAL_6], rtol=1e-6)
    assert np.nanmean(after.confidence) < 0.2
    np.testing.assert_allclose(posterior.sum(axis=0), 1.0)


def test_the_profile_posterior_is_tempered_by_its_own_constants():
    from blurmap.aperture import EDGE_SOFTNESS, PROFILE_TEMPERING
    from blurmap.posterior import posterior

    image = planks() + 0.01 * np.random.default_rng(0).standard_normal((100, 100))
    bmap = identify(image, MOTION, patch=15, cache=False)
    evidence = bmap.aperture
    where = evidence.ambiguous & (evidence.length == evidence.length.max())
    length = int(evidence.length.max())
    cost = softened_costs(evidence.cost, evidence.angle, evidence.ambiguous, MOTION,
                          softness=EDGE_SOFTNESS)
    expected = posterior(cost[:, where], (1, length), n_eff=PROFILE_TEMPERING["C"]
                         * (length - 1) ** PROFILE_TEMPERING["GAMMA"],
                         shape=PROFILE_TEMPERING["SHAPE"])
    np.testing.assert_allclose(bmap.posterior[:, where], expected, rtol=1e-12)


@pytest.mark.parametrize("softness", [0.0, 0.5, 1.0, 3.0])
def test_softened_costs_are_the_least_over_psfs_up_to_the_softness_wider(softness):
    rng = np.random.default_rng(4)
    cost = rng.random((len(MOTION), 3, 4))
    angle = rng.uniform(0, np.pi, (3, 4))
    where = rng.random((3, 4)) < 0.7
    out = softened_costs(cost, angle, where, MOTION, softness=softness)
    width = spreads(MOTION)
    for r, c in zip(*np.nonzero(where), strict=True):
        w = width[nearest_direction(angle[r, c])]
        for k in range(len(MOTION)):
            wider = (w >= w[k] - 1e-9) & (w <= w[k] + softness + 1e-9)
            assert out[k, r, c] == cost[wider, r, c].min()
    np.testing.assert_array_equal(out[:, ~where], cost[:, ~where])


@pytest.mark.parametrize("softness", [-0.5, float("nan")])
def test_softened_costs_refuse_a_negative_softness(softness):
    cost = np.ones((len(MOTION), 1, 1))
    with pytest.raises(ValueError, match="softness"):
        softened_costs(cost, np.zeros((1, 1)), np.ones((1, 1), bool), MOTION,
                       softness=softness)


def test_spreads_are_the_mean_distance_from_the_centre_across_each_direction():
    width = spreads(MOTION)
    assert width.shape == (ANGLES, len(MOTION))
    across_columns = [np.abs(np.arange(n) - (n - 1) / 2).mean() for n in range(2, 7)]
    np.testing.assert_allclose(width[0, 6:], across_columns, atol=0.02)  # vertical
    np.testing.assert_allclose(width[0, :6], 0.0, atol=1e-12)  # none and horizontal


def test_static_soft_edges_tie_no_motion_with_the_short_motions_across_them():
    # Horizontal boards out of focus (Gaussian sigma 0.8): scored as sharp edges, their
    # profile is sure of a short vertical motion; with soft edges no motion ties with it
    from scipy.ndimage import gaussian_filter

    image = gaussian_filter(planks(), 0.8)
    image += 0.01 * np.random.default_rng(0).standard_normal(image.shape)
    evidence = identify(image, MOTION, patch=15, cache=False).aperture
    sharp = evidence.posterior(MOTION, softness=0.0)[:, evidence.ambiguous]
    soft = evidence.posterior(MOTION)[:, evidence.ambiguous]
    assert evidence.ambiguous.all()
    assert (sharp[6:].max(axis=0) > sharp[0]).all()  # a vertical motion, not none
    assert sharp[0].mean() < 0.05 < 0.7 < sharp[6:].sum(axis=0).mean()
    np.testing.assert_allclose(soft[0], soft.max(axis=0), rtol=1e-9)
    np.testing.assert_allclose(soft.sum(axis=0), 1.0)


def test_regularize_takes_the_direction_of_ambiguous_patches_from_their_neighbours():
    # Vertical motion over a natural texture with a band of vertical boards in the middle,
    # whose profile cannot tell a vertical motion from none
    rng = np.random.default_rng(3)
    scene = rng.random((90, 90))
    scene[:, 30:60] = planks((90, 30), horizontal=False)
    blurred, _ = simulate(scene, MOTION, layout=f"uniform:{VERTICAL_4}", noise=0.01, seed=0)
    bmap = identify(blurred, MOTION, patch=15, cache=False)
    band = np.zeros(bmap.grid.shape, dtype=bool)
    band[:, 2:4] = True
    assert bmap.ambiguous[band].all() and not bmap.ambiguous[~band].any()
    smooth = regularize(bmap)
    assert is_vertical(smooth.label[band]).mean() > 0.9
    assert smooth.raw() == bmap


def test_aperture_evidence_survives_a_file(tmp_path):
    blurred, _ = simulate(planks((45, 45)), MOTION, layout="uniform:8", noise=0.01, seed=0)
    bmap = identify(blurred, MOTION, patch=15, cache=False)
    assert bmap.ambiguous.any()
    bmap.save(tmp_path / "m.npz")
    back = BlurMap.load(tmp_path / "m.npz")
    assert back == bmap
    np.testing.assert_array_equal(back.ambiguous, bmap.ambiguous)
    np.testing.assert_array_equal(back.posterior, bmap.posterior)
    data = dict(np.load(tmp_path / "m.npz"))
    data["aperture_cost"] = data["aperture_cost"][:, :1]
    np.savez(tmp_path / "bad.npz", **data)
    with pytest.raises(ValueError, match="aperture_cost"):
        BlurMap.load(tmp_path / "bad.npz")


def test_the_coherence_threshold_separates_boards_from_moving_texture():
    texture = np.random.default_rng(0).random((90, 90))
    moved, _ = simulate(texture, MOTION, layout=f"uniform:{HORIZONTAL_6}", noise=0.01, seed=0)
    grid = PatchGrid.for_image(moved.shape, 15)
    assert orientation(moved, grid)[0].max() < COHERENCE_THRESHOLD
    assert orientation(planks((90, 90)), grid)[0].min() > COHERENCE_THRESHOLD


def test_identify_checks_the_aperture_option():
    image = planks((40, 40))
    with pytest.raises(ValueError, match="aperture must be"):
        identify(image, MOTION, patch=15, aperture="yes", cache=False)
    with pytest.raises(ValueError, match="aperture=True needs 2-D patches"):
        identify(image, PSFBank.motion([1, 2]), patch=(1, 15), aperture=True, cache=False)
    one_d = identify(image, PSFBank.motion([1, 2]), patch=(1, 15), cache=False)
    assert one_d.aperture is None


def test_several_scales_keep_the_aperture_evidence_of_the_full_resolution_patches():
    blurred, _ = simulate(planks(), MOTION, layout="uniform:8", noise=0.01, seed=0)
    bmap = identify(blurred, MOTION, patch=15, scales=(1, 2), cache=False)
    full = bmap.scale == 1
    assert bmap.ambiguous.any() and not bmap.ambiguous[~full].any()
    assert is_vertical(bmap.label[bmap.ambiguous]).mean() > 0.9


def test_profiles_read_a_scene_spectrum_along_their_direction():
    from blurmap.aperture import aperture_evidence
    from blurmap.engine import SceneSpectrum
    from blurmap.scoring import score_grid

    omega = [np.pi * np.arange(n) / n for n in (12, 12)]
    table = np.exp(-(0.2 * omega[0][:, None] ** 2 + 1.5 * omega[1][None, :] ** 2))
    spectrum = SceneSpectrum(table)
    # the profiles across a direction read the 2-D spectrum on its line of frequencies
    w = np.linspace(0, 3, 7)
    np.testing.assert_allclose(spectrum.along(0.0).at(0, w), spectrum.at(w, 0), rtol=1e-9)
    np.testing.assert_allclose(spectrum.along(np.pi / 2).at(0, w), spectrum.at(0, w),
                               rtol=1e-9)
    np.testing.assert_allclose(spectrum.along(np.pi / 4).at(0, w), spectrum.at(w, w),
                               rtol=1e-9)
    seen = []

    def score(image, bank, grid, mask, scene_blur):
        seen.append(scene_blur)
        return score_grid(image, bank, grid, mask=mask, scene_blur=scene_blur, cache=False)

    image = planks() + 0.01 * np.random.default_rng(0).standard_normal((100, 100))
    grid = PatchGrid.for_image(image.shape, (15, 15), step=15)
    evidence = aperture_evidence(image, MOTION, grid, np.ones(grid.shape, bool), score=score,
                                 scene_blur=spectrum)
    assert evidence.ambiguous.any() and seen
    angles = {round(float(np.mod(a, np.pi)), 6) for a in evidence.angle[evidence.ambiguous]}
    assert all(isinstance(s, SceneSpectrum) and s != spectrum for s in seen)
    assert len(seen) <= len(angles) + 1
