"""Selection: the least-cost PSF of each patch, its alpha, noise level and confidence."""

import numpy as np
import pytest

from blurmap import PatchGrid, PSFBank, identify, score_grid, select, simulate

TEXTURE = np.random.default_rng(0).random((40, 60))


def test_label_is_the_least_cost_psf_and_alpha_its_minimiser():
    bank = PSFBank.motion([1, 2, 3])
    grid = PatchGrid.for_image(TEXTURE.shape, (1, 20), step=(1, 5))
    scores = score_grid(TEXTURE, bank, grid, cache=False)
    bmap = select(scores, bank)
    np.testing.assert_array_equal(bmap.label, np.argmin(scores.cost, axis=0))
    picked = np.take_along_axis(scores.log_alpha, bmap.label[None], axis=0)[0]
    np.testing.assert_allclose(np.log(bmap.alpha), picked, rtol=1e-12)


def test_a_psf_given_twice_splits_the_confidence_in_half():
    psf = np.ones((1, 3)) / 3
    twice = PSFBank.from_arrays([psf, psf], values=[3, 3])
    blurred, _ = simulate(TEXTURE, PSFBank.from_arrays([psf]), layout="uniform:0",
                          noise=0.001, seed=0)
    bmap = identify(blurred, twice, patch=(1, 30), mask=np.ones(blurred.shape, bool),
                    cache=False)
    assert np.all(bmap.label[bmap.estimated] == 0)  # ties go to the first
    np.testing.assert_allclose(bmap.confidence[bmap.estimated], 0.5, atol=1e-9)


def test_confidence_grows_with_the_cost_gap_to_the_runner_up():
    bank = PSFBank.motion([1, 2, 3, 4])
    blurred, _ = simulate(np.random.default_rng(1).random((60, 90)), bank, layout="cols",
                          noise=0.02, seed=1)
    bmap = identify(blurred, bank, patch=(1, 30), step=(1, 10),
                    mask=np.ones(blurred.shape, bool), cache=False)
    ordered = np.sort(bmap.cost, axis=0)
    gap = (ordered[1] - ordered[0]).ravel()
    confidence = bmap.confidence.ravel()
    order = np.argsort(gap)
    assert np.corrcoef(gap[order], confidence[order])[0, 1] > 0.3
    assert np.all((confidence > 1 / len(bank) - 1e-12) & (confidence <= 1))
    assert confidence[order[-10:]].mean() > confidence[order[:10]].mean() + 0.2


def test_select_checks_its_inputs():
    bank = PSFBank.motion([1, 2])
    grid = PatchGrid.for_image(TEXTURE.shape, (1, 20))
    scores = score_grid(TEXTURE, bank, grid, cache=False)
    with pytest.raises(ValueError, match="scores of 2 PSFs for a bank of 3"):
        select(scores, PSFBank.motion([1, 2, 3]))
    with pytest.raises(ValueError, match="not a map of the grid"):
        select(scores, bank, mask=np.ones((2, 2), bool))
