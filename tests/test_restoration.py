"""Restoration: the MAP solve against its dense form, seams, borders, regions and options."""

import dataclasses

import numpy as np
import pytest
from skimage import data
from skimage import restoration as skimage_restoration

from blurmap import PSFBank, deblur, identify, regularize, simulate
from blurmap.bank import gaussian_psf, motion_psf
from blurmap.engine.decomposition import valid_convolution_matrix
from blurmap.grid import PatchGrid
from blurmap.restoration import (
    complete_labels,
    gcv_alpha,
    label_weights,
    map_deconvolution,
)
from blurmap.simulation import blur

CAMERA = data.camera()[100:196, 200:296] / 255.0
BANK = PSFBank.motion([1, 3, 6])


def differences(shape):
    """Dense first differences along rows then columns, as the restoration's D."""
    n = shape[0] * shape[1]
    index = np.arange(n).reshape(shape)
    rows = []
    for first, second in ((index[1:, :], index[:-1, :]), (index[:, 1:], index[:, :-1])):
        block = np.zeros((first.size, n))
        block[np.arange(first.size), first.ravel()] = 1.0
        block[np.arange(first.size), second.ravel()] -= 1.0
        rows.append(block)
    return np.vstack(rows)


@pytest.mark.parametrize("psf_shape", [(2, 3), (1, 4), (3, 3)])
def test_the_map_restoration_is_the_dense_solution_of_its_normal_equations(psf_shape):
    rng = np.random.default_rng(1)
    psf = rng.random(psf_shape) + 0.1
    psf /= psf.sum()
    image = rng.random((6, 7))
    weight = rng.uniform(0.1, 1.0, image.shape)
    alpha = 0.05
    scene_shape = tuple(n + p - 1 for n, p in zip(image.shape, psf.shape, strict=True))
    h = valid_convolution_matrix(psf, image.shape)
    d = differences(scene_shape)
    w = np.diag(weight.ravel())
    dense = np.linalg.solve(h.T @ w @ h + alpha * d.T @ d, h.T @ w @ image.ravel())
    top, left = ((p - 1) // 2 for p in psf.shape)
    expected = dense.reshape(scene_shape)[top:top + 6, left:left + 7]
    found = map_deconvolution(image, psf, alpha=alpha, data_weight=weight, tol=1e-13,
                              iterations=500)
    np.testing.assert_allclose(found, expected, atol=1e-9)


def test_a_region_blurred_by_a_known_psf_comes_back_closer_to_the_truth():
    labels = np.zeros(CAMERA.shape, dtype=np.int64)
    labels[:, 48:] = 2  # the right half moves 6 px
    blurred, _ = simulate(CAMERA, BANK, labels=labels, noise=0.005, seed=0)
    bmap = regularize(identify(blurred, BANK, patch=16, step=8, cache=False), image=blurred)
    restored = deblur(blurred, bmap)
    right = (slice(None), slice(60, 96))
    before = np.mean((blurred[right] - CAMERA[right]) ** 2)
    after = np.mean((restored[right] - CAMERA[right]) ** 2)
    assert after < 0.6 * before


def test_a_region_without_blur_is_kept_as_it_is():
    image = CAMERA + 0.01 * np.random.default_rng(0).standard_normal(CAMERA.shape)
    bmap = uniform_map(image, BANK, 0, patch=16)
    label = bmap.label.copy()
    label[:, 4:] = 2
    restored = deblur(image, dataclasses.replace(bmap, label=label))
    left = (slice(None), slice(0, 40))  # beyond the fade between the two labels
    np.testing.assert_allclose(restored[left], image[left], atol=1e-12)


def uniform_map(image, bank, label, **grid):
    bmap = identify(image, bank, cache=False, **grid)
    return dataclasses.replace(bmap, label=np.full(bmap.grid.shape, label))


def test_a_uniformly_blurred_scene_is_restored_the_same_whatever_the_grid():
    blurred = blur(CAMERA, motion_psf(6)) + 0.005 * np.random.default_rng(0).standard_normal(
        CAMERA.shape)
    maps = [uniform_map(blurred, BANK, 2, patch=16, step=16),
            uniform_map(blurred, BANK, 2, patch=24, step=7)]
    one, other = (deblur(blurred, m, method="gaussian", alpha=1e-3) for m in maps)
    np.testing.assert_allclose(one, other, atol=1e-10)
    # the total variation's weight takes the noise level of windows around the patches
    one, other = (deblur(blurred, m, alpha=1e-3) for m in maps)
    np.testing.assert_allclose(one, other, atol=2e-3)


def test_the_weights_are_a_partition_of_unity_everywhere():
    grid = PatchGrid.for_image((50, 61), (9, 11), step=(7, 13))  # margins and gaps
    labels = np.random.default_rng(0).integers(0, 4, grid.shape)
    weights = label_weights(grid, labels)
    total = sum(weights.values())
    np.testing.assert_allclose(total, 1.0, atol=1e-12)
    assert all(w.min() >= 0 for w in weights.values())
    for k, w in weights.items():  # each label weighs 1 at the centres of its patches
        rows, cols = (np.round(c).astype(int) for c in grid.centres())
        mine = labels == k
        assert np.allclose(w[np.ix_(rows, cols)][mine], 1.0, atol=0.35)


def test_borders_are_valid_no_wrap_around_on_a_step_edge():
    scene = np.zeros((40, 40))
    scene[:, 20:] = 1.0  # the left border dark, the right one bright
    blurred = blur(scene, motion_psf(7))
    ours = map_deconvolution(blurred, motion_psf(7), alpha=1e-3)
    periodic = skimage_restoration.wiener(blurred, motion_psf(7), 1e-3)
    assert np.abs(ours[:, :3]).max() < 0.05
    assert np.abs(periodic[:, :3]).max() > 0.1  # what a periodic model does there


def test_total_variation_restores_a_piecewise_flat_scene_better():
    scene = np.zeros((48, 48))
    scene[10:30, 12:40] = 0.8
    scene[30:, 5:20] = 0.4
    rng = np.random.default_rng(0)
    blurred = blur(scene, gaussian_psf(2.0)) + 0.01 * rng.standard_normal(scene.shape)
    alpha, noise = gcv_alpha(blurred, gaussian_psf(2.0))
    smooth = map_deconvolution(blurred, gaussian_psf(2.0), alpha=alpha)
    sparse = map_deconvolution(blurred, gaussian_psf(2.0), alpha=alpha, method="sparse",
                               tau=np.sqrt(2 * alpha) * noise)
    assert np.mean((sparse - scene) ** 2) < 0.85 * np.mean((smooth - scene) ** 2)  # 0.80


@pytest.mark.parametrize("noise", [0.003, 0.03])
def test_gcv_estimates_the_noise_level(noise):
    rng = np.random.default_rng(0)
    blurred = blur(CAMERA, gaussian_psf(1.5)) + noise * rng.standard_normal(CAMERA.shape)
    _, found = gcv_alpha(blurred, gaussian_psf(1.5))
    assert found == pytest.approx(noise, rel=0.3)


def test_colour_channels_are_restored_one_by_one():
    blurred = blur(CAMERA, motion_psf(3))
    rgb = np.stack([blurred, 0.5 * blurred, 1 - blurred], axis=-1)
    bmap = uniform_map(blurred, BANK, 1, patch=16)
    colour = deblur(rgb, bmap, channel_axis=-1, alpha=1e-3)
    assert colour.shape == rgb.shape
    np.testing.assert_allclose(colour[..., 1], deblur(rgb[..., 1], bmap, alpha=1e-3),
                               atol=1e-12)


def test_patches_not_estimated_take_the_nearest_estimated_label():
    bmap = uniform_map(CAMERA, BANK, 2, patch=16)
    label = bmap.label.copy()
    label[:, 3:] = -1
    label[:, :3] = 1
    filled = complete_labels(dataclasses.replace(bmap, label=label))
    assert (filled == 1).all()
    with pytest.raises(ValueError, match="no estimated patch"):
        complete_labels(dataclasses.replace(bmap, label=np.full(label.shape, -1)))


def test_deblur_checks_its_inputs():
    bmap = uniform_map(CAMERA, BANK, 1, patch=16)
    with pytest.raises(TypeError, match="BlurMap"):
        deblur(CAMERA, "a map")
    with pytest.raises(ValueError, match="not the map's"):
        deblur(CAMERA[:50], bmap)
    with pytest.raises(ValueError, match="method must be one of"):
        deblur(CAMERA, bmap, method="magic")
    for alpha in ("best", -1.0, 0.0):
        with pytest.raises(ValueError, match="alpha must be"):
            deblur(CAMERA, bmap, alpha=alpha)
    with pytest.raises(ValueError, match="positive tau"):
        map_deconvolution(CAMERA, motion_psf(3), alpha=1e-3, method="sparse")
    with pytest.raises(ValueError, match="data_weight"):
        map_deconvolution(CAMERA, motion_psf(3), alpha=1e-3, data_weight=np.ones((3, 3)))
