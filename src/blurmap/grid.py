"""The patch grid: where the patches of an image are, and every piece of geometry about them.

Patches of ``patch`` pixels start at rows ``0, s1, 2 s1, ...`` and columns ``0, s2, ...`` while
they fit in the image. Everything that depends on that layout (counts of mask pixels per
patch, full-resolution maps, neighbours, tiles of the image with their halo) lives here, so no
other module recomputes it.
"""

import functools
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

# Codes of a full-resolution label map (see :meth:`PatchGrid.to_pixels`)
NOT_ESTIMATED = -1
NOT_COVERED = -2


def as_pair(value, name):
    """An int or a pair of ints -> a pair of ints.

    Examples
    --------
    >>> as_pair(5, "patch"), as_pair([1, 45], "patch")
    ((5, 5), (1, 45))
    """
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        return (int(value), int(value))
    try:
        pair = tuple(value)
        ok = len(pair) == 2 and all(
            isinstance(v, (int, np.integer, float, np.floating))
            and not isinstance(v, (bool, np.bool_)) and float(v) == int(v) for v in pair)
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise TypeError(f"{name} must be an int or a pair of ints, got {value!r}")
    return (int(pair[0]), int(pair[1]))


@dataclass(frozen=True)
class Tile:
    """A step-aligned block of the grid and the image rows and columns its patches read.

    Attributes
    ----------
    grid : (slice, slice)
        Rows and columns of the grid.
    image : (slice, slice)
        Pixels those patches cover: the block of steps plus its halo of ``patch - step``.
    """

    grid: tuple
    image: tuple


@dataclass(frozen=True)
class PatchGrid:
    """A regular grid of patches over an image.

    Parameters
    ----------
    image_shape : (int, int)
    patch : (int, int)
        Patch shape (rows, cols).
    step : (int, int)
        Grid step (rows, cols).

    Use :meth:`for_image` to build one from user input (it checks it).

    Examples
    --------
    >>> grid = PatchGrid.for_image((10, 30), (1, 10), overlap=0.5)
    >>> grid.cols.tolist(), grid.step, grid.shape
    ([0, 5, 10, 15, 20], (1, 5), (10, 5))
    """

    image_shape: tuple
    patch: tuple
    step: tuple

    @classmethod
    def for_image(cls, image_shape, patch, *, step=None, overlap=None):
        """The grid of ``patch`` patches over an image, from an int or pair for each option.

        Parameters
        ----------
        image_shape : tuple of int
        patch : int or (int, int)
        step : int or (int, int), optional
            Default the patch (no overlap).
        overlap : float in [0, 1), optional
            Instead of ``step``: ``step = max(1, round(patch * (1 - overlap)))`` per axis.

        Raises
        ------
        ValueError
            Patch under 2 pixels or larger than the image, step under 1, overlap outside
            [0, 1), both step and overlap.
        TypeError
            A patch, step or overlap that is not a number or pair of ints.
        """
        image_shape = tuple(int(n) for n in image_shape)
        patch = as_pair(patch, "patch")
        if min(patch) < 1 or patch[0] * patch[1] < 2:
            raise ValueError(f"patch {patch} is smaller than 2 pixels")
        if patch[0] > image_shape[0] or patch[1] > image_shape[1]:
            raise ValueError(f"patch {patch} is larger than the image {image_shape}")
        if step is not None and overlap is not None:
            raise ValueError("give step or overlap, not both")
        if overlap is not None:
            if isinstance(overlap, (bool, np.bool_)) or not isinstance(
                    overlap, (int, float, np.integer, np.floating)):
                raise TypeError(f"overlap must be a number, got {overlap!r}")
            if not 0 <= overlap < 1:
                raise ValueError(f"overlap must be in [0, 1), got {overlap}")
            step = tuple(max(1, round(n * (1 - overlap))) for n in patch)
        step = patch if step is None else as_pair(step, "step")
        if min(step) < 1:
            raise ValueError(f"step must be at least 1, got {step}")
        return cls(image_shape, patch, step)

    # -- where the patches are ----------------------------------------------------------------

    @functools.cached_property
    def rows(self):
        """Top rows of the patches, ndarray of int."""
        return np.arange(0, self.image_shape[0] - self.patch[0] + 1, self.step[0])

    @functools.cached_property
    def cols(self):
        """Left columns of the patches, ndarray of int."""
        return np.arange(0, self.image_shape[1] - self.patch[1] + 1, self.step[1])

    @property
    def shape(self):
        """``(rows, cols)`` of the grid."""
        return (len(self.rows), len(self.cols))

    @property
    def size(self):
        """Number of patches."""
        return len(self.rows) * len(self.cols)

    @property
    def n_pixels(self):
        """Pixels per patch, N."""
        return self.patch[0] * self.patch[1]

    @property
    def dense(self):
        """True for a step of 1 in both axes (every patch position)."""
        return self.step == (1, 1)

    def centres(self):
        """Row and column coordinates of the patch centres (pixels, float).

        Examples
        --------
        >>> PatchGrid.for_image((4, 6), (2, 3)).centres()[1].tolist()
        [1.0, 4.0]
        """
        return (self.rows + (self.patch[0] - 1) / 2, self.cols + (self.patch[1] - 1) / 2)

    def neighbours(self):
        """Pairs of 4-connected neighbouring patches, as flat (row-major) grid indices.

        Returns
        -------
        ndarray of int, shape (E, 2)
            Horizontal pairs first, then vertical ones; ``i < j`` in each pair.

        Examples
        --------
        >>> PatchGrid.for_image((2, 3), (1, 2), step=1).neighbours().tolist()
        [[0, 1], [2, 3], [0, 2], [1, 3]]
        """
        index = np.arange(self.size).reshape(self.shape)
        across = np.stack([index[:, :-1].ravel(), index[:, 1:].ravel()], axis=1)
        down = np.stack([index[:-1].ravel(), index[1:].ravel()], axis=1)
        return np.concatenate([across, down])

    def nearest_patch(self, row, col):
        """Grid index ``(i, j)`` of the patch whose centre is nearest pixel ``(row, col)``.

        Examples
        --------
        >>> PatchGrid.for_image((10, 10), 4, step=3).nearest_patch(9, 0)
        (2, 0)
        """
        if not (0 <= row < self.image_shape[0] and 0 <= col < self.image_shape[1]):
            raise ValueError(f"pixel ({row}, {col}) is outside the image {self.image_shape}")
        index = [int(np.argmin(np.abs(centres - at)))
                 for centres, at in zip(self.centres(), (row, col), strict=True)]
        return index[0], index[1]

    def windows(self, image):
        """A read-only strided view (rows, cols, n1, n2) of the patches of ``image``."""
        self._check_image(image, "image")
        return sliding_window_view(image, self.patch)[::self.step[0], ::self.step[1]]

    def tiles(self, rows_per_tile, cols_per_tile=None):
        """Step-aligned blocks of the grid, with the image region (and halo) each one reads.

        Parameters
        ----------
        rows_per_tile : int
            Grid rows per tile.
        cols_per_tile : int, optional
            Grid columns per tile; default all.

        Returns
        -------
        list of Tile
            In row-major order; together they hold every patch once.

        Examples
        --------
        >>> grid = PatchGrid.for_image((10, 10), 4, step=2)
        >>> [(t.grid[0], t.image[0]) for t in grid.tiles(2)]
        [(slice(0, 2, None), slice(0, 6, None)), (slice(2, 4, None), slice(4, 10, None))]
        """
        per_col = len(self.cols) if cols_per_tile is None else cols_per_tile
        if rows_per_tile < 1 or per_col < 1:
            raise ValueError("tiles need at least one grid row and column")
        tiles = []
        for r0 in range(0, len(self.rows), rows_per_tile):
            r1 = min(r0 + rows_per_tile, len(self.rows))
            for c0 in range(0, len(self.cols), per_col):
                c1 = min(c0 + per_col, len(self.cols))
                tiles.append(Tile(
                    grid=(slice(r0, r1), slice(c0, c1)),
                    image=(slice(int(self.rows[r0]), int(self.rows[r1 - 1]) + self.patch[0]),
                           slice(int(self.cols[c0]), int(self.cols[c1 - 1]) + self.patch[1]))))
        return tiles

    # -- masks and maps -----------------------------------------------------------------------

    def count_in_patches(self, mask):
        """Number of True pixels of a pixel ``mask`` in each patch.

        A summed-area table kept only at the rows and columns where patches start or end:
        one pass over the mask.

        Examples
        --------
        >>> PatchGrid.for_image((4, 6), (2, 3), step=(2, 3)).count_in_patches(np.ones((4, 6)))
        array([[6, 6],
               [6, 6]])
        """
        mask = np.asarray(mask)
        self._check_image(mask, "mask")
        return self._sums(mask != 0, np.int64)

    def sum_in_patches(self, values):
        """Sum of a float image ``values`` over each patch (float64, grid shape).

        Examples
        --------
        >>> grid = PatchGrid.for_image((2, 4), (2, 2), step=(2, 2))
        >>> grid.sum_in_patches(np.arange(8.0).reshape(2, 4)).tolist()
        [[10.0, 18.0]]
        """
        values = np.asarray(values, dtype=np.float64)
        self._check_image(values, "values")
        return self._sums(values, np.float64)

    def _sums(self, values, dtype):
        rows, cols, patch = self.rows, self.cols, self.patch
        row_edges = np.union1d(rows, rows + patch[0])
        col_edges = np.union1d(cols, cols + patch[1])
        table = _prefix_sums_at(_prefix_sums_at(values, row_edges, 0, dtype), col_edges, 1,
                                dtype)
        r0, r1 = np.searchsorted(row_edges, rows), np.searchsorted(row_edges, rows + patch[0])
        c0, c1 = np.searchsorted(col_edges, cols), np.searchsorted(col_edges, cols + patch[1])
        r0, r1 = r0[:, None], r1[:, None]
        return table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]

    def patches_inside(self, pixel_mask):
        """Patches whose every pixel is True in ``pixel_mask`` (bool, grid shape)."""
        return self.count_in_patches(pixel_mask) == self.n_pixels

    def coverage(self):
        """Pixels that lie in at least one patch (bool, image shape).

        Examples
        --------
        >>> PatchGrid.for_image((3, 7), (3, 3), step=4).coverage()[0].tolist()
        [True, True, True, False, True, True, True]
        """
        covered_r = self._nearest_along(0)[1]
        covered_c = self._nearest_along(1)[1]
        return np.outer(covered_r, covered_c)

    def to_pixels(self, values, *, kind="nearest", uncovered=np.nan):
        """A full-resolution map of a field of the grid.

        Parameters
        ----------
        values : ndarray, grid shape
        kind : {"nearest", "linear"}, optional
            "nearest": each pixel takes the value of the patch centred nearest. "linear":
            float values are interpolated bilinearly between the four patch centres around
            the pixel, NaN centres left out (the weights of the others renormalised; NaN
            where all four are NaN), constant beyond the outer centres. Integer and boolean
            values (labels, masks) are always nearest.
        uncovered : scalar, optional
            Value of the pixels that no patch covers (margins, and gaps where the step
            exceeds the patch).

        Returns
        -------
        ndarray, image shape
            Float for float values, else the values' type.

        Examples
        --------
        >>> grid = PatchGrid.for_image((2, 7), (2, 3), step=4)
        >>> grid.to_pixels(np.array([[1.0, 2.0]]), uncovered=0)[0].tolist()
        [1.0, 1.0, 1.0, 0.0, 2.0, 2.0, 2.0]
        >>> grid = PatchGrid.for_image((1, 7), (1, 3), step=2)
        >>> grid.to_pixels(np.array([[1.0, 2.0, 5.0]]), kind="linear")[0].tolist()
        [1.0, 1.0, 1.5, 2.0, 3.5, 5.0, 5.0]
        """
        if kind not in ("nearest", "linear"):
            raise ValueError(f"kind must be 'nearest' or 'linear', got {kind!r}")
        values = np.asarray(values)
        if values.shape != self.shape:
            raise ValueError(f"values of shape {values.shape} are not a map of the grid "
                             f"{self.shape}")
        index_r, covered_r = self._nearest_along(0)
        index_c, covered_c = self._nearest_along(1)
        if kind == "linear" and np.issubdtype(values.dtype, np.floating):
            out = self._bilinear(values.astype(np.float64))
        else:
            out = values[np.ix_(index_r, index_c)]
            if np.issubdtype(out.dtype, np.floating):
                out = out.astype(np.float64)
        return np.where(np.outer(covered_r, covered_c), out, uncovered)

    def _bilinear(self, values):
        """Bilinear interpolation of ``values`` between the patch centres, NaN-aware."""
        (low_r, high_r, frac_r), (low_c, high_c, frac_c) = (self._between_centres(axis)
                                                             for axis in (0, 1))
        total = np.zeros(self.image_shape)
        weight = np.zeros(self.image_shape)
        finite = np.isfinite(values)
        filled = np.where(finite, values, 0.0)
        for rows, w_r in ((low_r, 1.0 - frac_r), (high_r, frac_r)):
            for cols, w_c in ((low_c, 1.0 - frac_c), (high_c, frac_c)):
                w = np.outer(w_r, w_c) * finite[np.ix_(rows, cols)]
                total += w * filled[np.ix_(rows, cols)]
                weight += w
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(weight > 0, total / weight, np.nan)

    def _between_centres(self, axis):
        """Per pixel along one axis: the centres below and above it, and its fraction of
        the way from the one to the other (clamped beyond the outer centres)."""
        centres = self.centres()[axis]
        pixels = np.arange(self.image_shape[axis], dtype=np.float64)
        if len(centres) == 1:
            zero = np.zeros(len(pixels), dtype=int)
            return zero, zero, np.zeros(len(pixels))
        position = np.clip((pixels - centres[0]) / self.step[axis], 0, len(centres) - 1)
        low = np.minimum(np.floor(position).astype(int), len(centres) - 2)
        return low, low + 1, position - low

    def _nearest_along(self, axis):
        """Per pixel along one axis: the nearest patch centre's index, and whether it covers."""
        length, starts, size = self.image_shape[axis], (self.rows, self.cols)[axis], \
            self.patch[axis]
        pixels = np.arange(length)
        if len(starts) > 1:
            index = np.rint((pixels - (size - 1) / 2) / self.step[axis]).astype(int)
        else:
            index = np.zeros(length, dtype=int)
        index = np.clip(index, 0, len(starts) - 1)
        first = starts[index]
        return index, (pixels >= first) & (pixels < first + size)

    def _check_image(self, array, name):
        if array.shape != self.image_shape:
            raise ValueError(f"{name} of shape {array.shape} does not match the grid's image "
                             f"{self.image_shape}")


def _prefix_sums_at(values, edges, axis, dtype):
    """Sums of ``values`` over ``[0, e)`` along ``axis``, for each of the sorted ``edges``."""
    starts = np.union1d([0], edges)
    starts = starts[starts < values.shape[axis]]
    strips = np.add.reduceat(values, starts, axis=axis, dtype=dtype)
    sums = np.cumsum(strips, axis=axis)  # sums over [0, end of strip i)
    ends = np.append(starts[1:], values.shape[axis])
    zero = np.zeros_like(np.take(sums, [0], axis=axis))
    sums = np.concatenate([zero, sums], axis=axis)  # index 0: the empty sum
    where = np.where(edges == 0, 0, np.searchsorted(ends, edges) + 1)
    return np.take(sums, where, axis=axis)
