"""The patch grid: corners, checks, counts per patch, full-resolution maps, tiles, neighbours."""

import numpy as np
import pytest

from blurmap.grid import NOT_COVERED, PatchGrid


def test_grid_starts_at_zero_and_stops_while_the_patch_fits():
    grid = PatchGrid.for_image((40, 60), (25, 25), step=(12, 7))
    assert grid.rows.tolist() == [0, 12] and grid.cols.tolist() == [0, 7, 14, 21, 28, 35]
    assert PatchGrid.for_image((40, 60), (1, 20), overlap=0.3).step == (1, 14)
    assert PatchGrid.for_image((40, 60), 10).step == (10, 10)
    assert grid.shape == (2, 6) and grid.size == 12 and grid.n_pixels == 625


@pytest.mark.parametrize(("kwargs", "error", "message"), [
    ({"patch": (50, 10)}, ValueError, "larger than the image"),
    ({"patch": (1, 1)}, ValueError, "smaller than 2 pixels"),
    ({"patch": (1, 0)}, ValueError, "smaller than 2 pixels"),
    ({"patch": (1, 20), "step": 0}, ValueError, "step must be at least 1"),
    ({"patch": (1, 20), "overlap": 1.0}, ValueError, r"overlap must be in \[0, 1\)"),
    ({"patch": (1, 20), "overlap": -0.1}, ValueError, r"overlap must be in \[0, 1\)"),
    ({"patch": (1, 20), "overlap": "half"}, TypeError, "overlap must be a number"),
    ({"patch": (1, 20), "step": 2, "overlap": 0.5}, ValueError, "not both"),
    ({"patch": "big"}, TypeError, "patch must be an int or a pair"),
    ({"patch": (1.5, 20)}, TypeError, "patch must be an int or a pair"),
    ({"patch": True}, TypeError, "patch must be an int or a pair"),
    ({"patch": (1, 2, 3)}, TypeError, "patch must be an int or a pair"),
])
def test_bad_grid_options_are_rejected(kwargs, error, message):
    with pytest.raises(error, match=message):
        PatchGrid.for_image((40, 60), **kwargs)


@pytest.mark.parametrize(("shape", "patch", "step"), [
    ((37, 53), (5, 7), (3, 2)), ((40, 60), (1, 9), (1, 4)), ((30, 30), (30, 30), (1, 1)),
    ((20, 25), (4, 4), (4, 4)), ((20, 25), (3, 3), (5, 6))])
def test_mask_counts_match_a_direct_sum(shape, patch, step):
    mask = np.random.default_rng(1).random(shape) < 0.3
    grid = PatchGrid.for_image(shape, patch, step=step)
    direct = [[mask[r:r + patch[0], c:c + patch[1]].sum() for c in grid.cols]
              for r in grid.rows]
    np.testing.assert_array_equal(grid.count_in_patches(mask), direct)
    np.testing.assert_array_equal(grid.patches_inside(mask),
                                  np.array(direct) == patch[0] * patch[1])


def test_to_pixels_gives_each_pixel_its_nearest_patch_and_marks_gaps():
    grid = PatchGrid.for_image((4, 60), (1, 20), step=(1, 25))
    values = np.arange(grid.size, dtype=float).reshape(grid.shape)
    pixels = grid.to_pixels(values, uncovered=-1.0)
    np.testing.assert_array_equal(pixels[:, :20], np.repeat(values[:, :1], 20, axis=1))
    np.testing.assert_array_equal(pixels[:, 25:45], np.repeat(values[:, 1:2], 20, axis=1))
    assert np.all(pixels[:, 20:25] == -1.0) and np.all(pixels[:, 45:] == -1.0)
    np.testing.assert_array_equal(grid.coverage(), pixels != -1.0)
    labels = grid.to_pixels(values.astype(int), uncovered=NOT_COVERED)
    assert labels.dtype.kind == "i" and np.all(labels[:, 20:25] == NOT_COVERED)


def test_overlapping_patches_split_pixels_at_the_midpoint_of_centres():
    grid = PatchGrid.for_image((1, 14), (1, 6), step=(1, 4))  # centres 2.5, 6.5, 10.5
    pixels = grid.to_pixels(np.array([[0, 1, 2]]), uncovered=-9)
    assert pixels[0].tolist() == [0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 2]


@pytest.mark.parametrize("per_tile", [(1, None), (2, 3), (3, 2), (5, 1)])
def test_tiles_hold_every_patch_once_with_the_pixels_it_reads(per_tile):
    image = np.random.default_rng(2).random((23, 31))
    grid = PatchGrid.for_image(image.shape, (5, 4), step=(3, 2))
    windows = grid.windows(image)
    seen = np.zeros(grid.shape, dtype=int)
    for tile in grid.tiles(*per_tile):
        seen[tile.grid] += 1
        region = image[tile.image]
        local = PatchGrid.for_image(region.shape, grid.patch, step=grid.step)
        np.testing.assert_array_equal(local.windows(region), windows[tile.grid])
    assert np.all(seen == 1)


def test_neighbours_are_the_four_connected_pairs():
    grid = PatchGrid.for_image((9, 12), 3)
    pairs = grid.neighbours()
    r, c = np.divmod(pairs, grid.shape[1])
    assert len(pairs) == 3 * 3 + 2 * 4
    assert np.all(np.abs(r[:, 0] - r[:, 1]) + np.abs(c[:, 0] - c[:, 1]) == 1)
    assert len({tuple(p) for p in pairs}) == len(pairs)


def test_a_mask_of_another_shape_is_rejected():
    grid = PatchGrid.for_image((10, 10), 5)
    with pytest.raises(ValueError, match=r"does not match the grid's image \(10, 10\)"):
        grid.count_in_patches(np.ones((10, 11), bool))
    with pytest.raises(ValueError, match="not a map of the grid"):
        grid.to_pixels(np.ones((3, 3)))


def test_linear_to_pixels_interpolates_a_plane_exactly_between_centres():
    grid = PatchGrid.for_image((30, 40), (5, 7), step=(4, 3))
    centre_r, centre_c = grid.centres()
    plane = 0.5 + 0.25 * centre_r[:, None] - 0.125 * centre_c[None, :]
    pixels = grid.to_pixels(plane, kind="linear")
    r, c = np.mgrid[:30, :40]
    inside = ((r >= centre_r[0]) & (r <= centre_r[-1]) & (c >= centre_c[0])
              & (c <= centre_c[-1]) & grid.coverage())
    np.testing.assert_allclose(pixels[inside], (0.5 + 0.25 * r - 0.125 * c)[inside],
                               rtol=0, atol=1e-12)
    assert pixels[0, 0] == plane[0, 0]  # constant beyond the outer centres


def test_linear_to_pixels_leaves_out_missing_centres_and_keeps_labels_nearest():
    grid = PatchGrid.for_image((1, 9), (1, 3), step=2)  # centres 1, 3, 5, 7
    values = np.array([[1.0, np.nan, 3.0, np.nan]])
    pixels = grid.to_pixels(values, kind="linear")[0]
    assert pixels[2] == 1.0 and pixels[4] == 3.0  # renormalised over the finite centres
    assert np.isnan(pixels[8])  # beyond the last centre, which is missing
    assert np.isnan(grid.to_pixels(np.full((1, 4), np.nan), kind="linear")).all()
    labels = np.array([[0, 1, 2, 3]])
    np.testing.assert_array_equal(grid.to_pixels(labels, kind="linear"),
                                  grid.to_pixels(labels))
    with pytest.raises(ValueError, match="kind must be 'nearest' or 'linear'"):
        grid.to_pixels(values, kind="cubic")
