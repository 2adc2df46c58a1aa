"""The texture test: which patches carry enough edges to tell PSFs apart (the paper's Canny test).

Textureless patches carry no information about the PSF and must come out as "not estimated".
The test is invariant to the brightness scale: Canny's thresholds are scikit-image's defaults
(0.1 and 0.2) times the image's own dynamic range, so ``a * image + b`` (``a > 0``) gives the
same mask as ``image`` (a dark exposure, a float image outside [0, 1], 16-bit data scaled by
hand), as the labels themselves are.
"""

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from skimage import feature

from .checks import as_float_image, check_count, check_real
from .execution import blas_threads
from .grid import PatchGrid

# Canny's hysteresis thresholds on the gradient, as fractions of the dynamic range
LOW_THRESHOLD, HIGH_THRESHOLD = 0.1, 0.2
# The dynamic range: between these percentiles (a few hot pixels or highlights do not
# compress it), on at most this many pixels taken on a regular lattice
RANGE_PERCENTILES = (0.5, 99.5)
RANGE_SAMPLES = 1 << 16
# Grey levels per dynamic range seen by Canny (see _levels)
LEVELS = float(1 << 20)


def dynamic_range(image):
    """``(low, high)``: the image's 0.5th and 99.5th percentiles (``min, max`` if equal).

    Measured on a regular lattice of at most about 65 000 pixels, so it depends on the
    image only and costs little on large ones.

    Examples
    --------
    >>> dynamic_range(np.linspace(0, 1, 10001).reshape(1, -1))
    (0.005, 0.995)
    """
    stride = max(1, int(np.ceil(np.sqrt(image.size / RANGE_SAMPLES))))
    sample = image[::stride, ::stride]
    low, high = (float(v) for v in np.percentile(sample, RANGE_PERCENTILES))
    if high <= low:
        low, high = float(image.min()), float(image.max())
    return low, high


def edge_map(image, *, sigma=1.0, band_rows=256, workers=None):
    """Canny edges with thresholds relative to the image's dynamic range.

    The thresholds are ``(0.1, 0.2) * (high - low)`` for the range of
    :func:`dynamic_range` (scikit-image's defaults on an image spanning [0, 1]); Canny sees
    the image on a grid of 2^20 levels of that range, so the edges are exactly those of
    ``a * image + b``. The borders
    are replicated, as MATLAB's ``edge`` does (and scikit-image then skips the two extra
    smoothing passes of its default zero padding).

    The image is processed in bands of ``band_rows`` rows with a margin of ``8 sigma + 8``
    rows on each side, in parallel threads (scipy's filters release the GIL), so memory
    stays flat and every core works. The bands depend on the image's shape only, so the
    edges do not depend on the thread count; only hysteresis chains that would cross more
    than a margin can differ from a single pass.

    Parameters
    ----------
    image : ndarray, 2-D float
    sigma : float, optional
        Gaussian smoothing of the detector.
    band_rows : int, optional
        Rows per band (at least ``8`` margins).
    workers : int, optional
        Threads; default the BLAS thread count.

    Returns
    -------
    ndarray of bool, image shape

    Examples
    --------
    >>> img = np.zeros((20, 20)); img[:, 10:] = 1.0
    >>> bool(edge_map(img)[:, 9:11].any()), bool(edge_map(img)[:, :5].any())
    (True, False)
    >>> bool(np.array_equal(edge_map(img), edge_map(300 * img + 7)))
    True
    """
    low, high = dynamic_range(image)
    edges = np.empty(image.shape, dtype=bool)

    def one_band(band):
        top, bottom, lo, hi = band
        edges[top:bottom] = band_edges(image[lo:hi], band, low, high, sigma=sigma)

    bands = edge_bands(image.shape[0], sigma=sigma, band_rows=band_rows)
    with ThreadPoolExecutor(max_workers=min(len(bands), workers or blas_threads())) as pool:
        list(pool.map(one_band, bands))
    return edges


def edge_bands(n_rows, *, sigma=1.0, band_rows=256):
    """The bands of rows that :func:`edge_map` computes apart: ``(top, bottom, lo, hi)``,
    the rows ``top:bottom`` read from the image's rows ``lo:hi`` (a margin of
    ``8 sigma + 8`` rows on each side; one band for a short image)."""
    margin = int(np.ceil(8 * sigma)) + 8
    band_rows = max(int(band_rows), 8 * margin)
    if n_rows <= band_rows + 2 * margin:
        return [(0, n_rows, 0, n_rows)]
    return [(top, min(top + band_rows, n_rows), max(0, top - margin),
             min(n_rows, top + band_rows + margin)) for top in range(0, n_rows, band_rows)]


def band_edges(rows, band, low, high, *, sigma=1.0):
    """Canny's edges of the rows ``top:bottom`` of a band from the image's rows ``lo:hi``
    (``rows``), with the thresholds of the image's dynamic range ``low, high``."""
    top, bottom, lo, _ = band
    edges = feature.canny(_levels(rows, low, high), sigma=sigma, mode="nearest",
                          low_threshold=LOW_THRESHOLD * LEVELS,
                          high_threshold=HIGH_THRESHOLD * LEVELS)
    return edges[top - lo:bottom - lo]


def _levels(band, low, high):
    """The band on a grid of ``LEVELS`` steps per dynamic range, as float32 integers.

    Far finer than any sensor, and exact in float32, so Canny (twice as fast in float32)
    sees the same numbers for ``a * image + b``: even exact ties of its non-maximum
    suppression (steps on pixel edges) then break the same way.
    """
    levels = np.multiply(band - low, LEVELS / (high - low),
                         out=np.empty(band.shape, np.float32), casting="same_kind")
    return np.rint(levels, out=levels)


def default_min_edges(patch):
    """Default edge-pixel count below which a patch is 'not estimated': 2 % of its pixels.

    Examples
    --------
    >>> default_min_edges((25, 25)), default_min_edges((1, 45))
    (12, 1)
    """
    return max(1, (patch[0] * patch[1]) // 50)


def check_texture_options(min_edges, sigma):
    """The checked ``(min_edges, sigma)`` of :func:`texture_mask` (``min_edges`` may be None)."""
    if min_edges is not None:
        min_edges = check_count(min_edges, "min_edges")
    return min_edges, check_real(sigma, "canny_sigma", low=0.0)


def texture_mask(image, grid, *, min_edges=None, sigma=1.0):
    """The paper's texture test: patches with at least ``min_edges`` Canny edge pixels.

    Parameters
    ----------
    image : array_like or dask.array.Array, 2-D
        A dask array is read band by band, never whole
        (:func:`blurmap.scale_out.texture_counts`).
    grid : PatchGrid
        The patches, e.g. ``PatchGrid.for_image(image.shape, 25, step=12)``.
    min_edges : int, optional
        Edge pixels a patch needs; default :func:`default_min_edges` (2 % of its pixels, at
        least 1). 0 passes every patch.
    sigma : float, optional
        Gaussian smoothing of the Canny detector.

    Returns
    -------
    ndarray of bool, grid shape
        The patches to estimate: pass it as ``identify(..., mask=...)``.

    Notes
    -----
    Invariant to ``image -> a * image + b`` with ``a > 0``: see :func:`edge_map`.

    Examples
    --------
    >>> image = np.zeros((40, 40)); image[:, 20:] = 1.0
    >>> texture_mask(image, PatchGrid.for_image(image.shape, 10))[0].tolist()
    [False, True, True, False]
    """
    if not isinstance(grid, PatchGrid):
        raise TypeError(f"grid must be a PatchGrid, got {type(grid).__name__}")
    min_edges, sigma = check_texture_options(min_edges, sigma)
    from .scale_out import is_dask_array, lazy_edge_mask, lazy_float_grey  # imports this

    if is_dask_array(image):
        return lazy_edge_mask(lazy_float_grey(image, None), grid, min_edges=min_edges,
                              sigma=sigma)
    image = as_float_image(image)
    return edge_mask(image, grid, min_edges=min_edges, sigma=sigma)


def edge_mask(image, grid, *, min_edges, sigma):
    """:func:`texture_mask` on a checked float image and checked options."""
    needed = default_min_edges(grid.patch) if min_edges is None else min_edges
    return grid.count_in_patches(edge_map(image, sigma=sigma)) >= needed
