"""The texture test: textureless patches rejected, whatever the brightness scale."""

import numpy as np
import pytest
from skimage import data, feature

from blurmap import PSFBank, identify, simulate
from blurmap.grid import PatchGrid
from blurmap.texture import default_min_edges, dynamic_range, edge_map, texture_mask

RNG = np.random.default_rng(0)
TEXTURE = RNG.random((40, 60))


def half_flat(texture=TEXTURE):
    image = np.full((40, 60), 0.5)
    image[20:, :] = texture[20:, :]
    return image


def test_textureless_patches_fail_and_textured_ones_pass():
    image = half_flat()
    mask = texture_mask(image, PatchGrid.for_image(image.shape, 5))
    assert not mask[:3].any()
    assert mask[5:].mean() > 0.9


@pytest.mark.parametrize(("scale", "offset"), [(0.05, 0.0), (255.0, 0.0), (65535.0, -3e4),
                                               (1e-3, 7.0), (3.0, -1.5)])
def test_the_mask_ignores_the_brightness_scale(scale, offset):
    scene = data.camera()[100:300, 100:300] / 255.0
    blurred, _ = simulate(scene, PSFBank.gaussian([1.0, 2.0]), layout="cols", noise=0.01,
                          seed=0)
    grid = PatchGrid.for_image(blurred.shape, 21, step=10)
    reference = texture_mask(blurred, grid)
    assert 0.1 < reference.mean() < 0.9  # a test that can tell the two apart
    np.testing.assert_array_equal(texture_mask(scale * blurred + offset, grid), reference)


def test_a_dark_exposure_keeps_its_share_of_estimated_patches():
    scene = data.camera()[100:300, 100:300] / 255.0
    bank = PSFBank.gaussian([1.0, 2.0])
    blurred, _ = simulate(scene, bank, layout="cols", noise=0.01, seed=0)
    bright = identify(blurred, bank, patch=21, step=10, cache=False)
    dark = identify(0.05 * blurred, bank, patch=21, step=10, cache=False)
    np.testing.assert_array_equal(dark.mask, bright.mask)
    np.testing.assert_array_equal(dark.label, bright.label)


def test_dynamic_range_is_robust_to_a_few_hot_pixels():
    image = RNG.random((100, 100))
    hot = image.copy()
    hot[::50, ::50] = 1e6
    low, high = dynamic_range(hot)
    assert 0 <= low < 0.02 and 0.98 < high <= 1.0
    grid = PatchGrid.for_image(image.shape, 10)
    assert np.mean(texture_mask(hot, grid) == texture_mask(image, grid)) > 0.9


@pytest.mark.parametrize("workers", [1, 3])
def test_banded_edges_match_a_single_pass(workers):
    scene = data.camera() / 255.0
    whole = feature.canny(scene.astype(np.float32), sigma=1.0, mode="nearest",
                          low_threshold=0.1 * np.ptp(dynamic_range(scene)),
                          high_threshold=0.2 * np.ptp(dynamic_range(scene)))
    banded = edge_map(scene, band_rows=100, workers=workers)
    assert np.mean(whole != banded) < 1e-4
    assert np.array_equal(banded, edge_map(scene, band_rows=100, workers=1))


def test_min_edges_sets_the_edge_pixels_a_patch_needs():
    image = half_flat()
    grid = PatchGrid.for_image(image.shape, 5)
    counts = grid.count_in_patches(edge_map(image))
    for needed in (0, 1, 5, 25):
        np.testing.assert_array_equal(texture_mask(image, grid, min_edges=needed),
                                      counts >= needed)
    assert default_min_edges((25, 25)) == 12 and default_min_edges((1, 45)) == 1


@pytest.mark.parametrize(("kwargs", "error", "message"), [
    ({"min_edges": -5}, ValueError, "min_edges must be at least 0"),
    ({"min_edges": 0.5}, TypeError, "min_edges must be an int"),
    ({"min_edges": True}, TypeError, "min_edges must be an int"),
    ({"sigma": -1.0}, ValueError, "canny_sigma must be in"),
    ({"sigma": "wide"}, TypeError, "canny_sigma must be a number"),
])
def test_bad_texture_options_are_rejected(kwargs, error, message):
    image = half_flat()
    with pytest.raises(error, match=message):
        texture_mask(image, PatchGrid.for_image(image.shape, 5), **kwargs)


def test_texture_mask_needs_a_grid():
    with pytest.raises(TypeError, match="grid must be a PatchGrid"):
        texture_mask(TEXTURE, (5, 5))
