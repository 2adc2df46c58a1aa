"""Local blur identification over an image: patch grid, texture test, chunked scoring.

Data flow: image -> patches (a strided view, copied one chunk at a time) -> scores from
:mod:`blurmap.engine` for every PSF -> the :class:`BlurMap`.
"""

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from skimage import color, feature, util

from . import engine, io
from .bank import PSFBank
from .cache import resolve_cache
from .scoring import score_grid
from .threads import blas_threads

DEFAULT_ALPHA_RANGE = (1e-12, 1e4)
DEFAULT_ALPHA_PER_DECADE = 2


@dataclass
class BlurMap:
    """The result of :func:`identify`: one PSF label per patch and what it means.

    Attributes
    ----------
    label : ndarray of int, shape (rows, cols)
        Index of the chosen PSF in ``bank``; -1 where the patch was not estimated.
    value : ndarray of float
        ``bank.values[label]`` (in ``bank.unit``); NaN where not estimated.
    alpha : ndarray of float
        The fitted ``alpha = sigma_b^2 / sigma_x^2`` of the chosen PSF; NaN where not estimated.
    noise_sigma : ndarray of float
        ``sqrt(S(alpha) / N)``, the fitted noise standard deviation; NaN where not estimated.
    cost : ndarray of float, shape (K, rows, cols)
        ``min over alpha of log GL`` for each PSF and patch. NaN for the patches that were not
        scored: those failing the texture test (unless ``score_rejected=True``) and those
        whose pixels are all equal.
    confidence : ndarray of float
        Posterior probability of the chosen label under a uniform prior over the bank, from
        the generalized (profile) likelihood ``GL^(-(N-1)/2)``: ``softmax(-(N-1)/2 * cost)``
        over the K PSFs. Near 1: no other PSF of the bank explains the patch nearly as well.
        NaN where not estimated.
    rows, cols : ndarray of int
        Top-left pixel coordinates of the patches of the grid.
    patch, step : tuple of int
        Patch shape and grid step, ``(rows, cols)``.
    bank : PSFBank
        The candidate PSFs.
    textured : ndarray of bool
        Passed the texture test (patches with no texture are not estimated).
    alpha_at_edge : ndarray of bool
        The optimum of the chosen PSF sat on an end of the searched alpha range. log GL has
        finite limits at both ends: at the low end the noise is below what the patch resolves
        (``noise_sigma`` tends to 0, the label stays valid), at the high end the patch is all
        noise (every PSF scores alike, ``confidence`` is about 1/K).
    image_shape : tuple of int
        Shape of the analysed image.
    method : str
        "exact" or "fourier".
    timings : dict
        Seconds per stage: ``texture_s`` (Canny test), ``decompose_s`` (decompositions, from
        the cache when warm), ``score_s`` (everything after), within it ``projection_s`` (the
        projections ``U^T y``) and ``search_s`` (the alpha search), summed over threads;
        ``total_s``; plus the projection route and the modes projected.
    """

    label: np.ndarray
    value: np.ndarray
    alpha: np.ndarray
    noise_sigma: np.ndarray
    cost: np.ndarray
    confidence: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    patch: tuple
    step: tuple
    bank: PSFBank
    textured: np.ndarray
    alpha_at_edge: np.ndarray
    image_shape: tuple
    method: str = "exact"
    timings: dict = field(default_factory=dict)

    @property
    def estimated(self):
        """Boolean grid of the patches that received a label."""
        return self.label >= 0

    def to_pixels(self, field="value"):
        """A full-resolution map: each pixel takes the field of the patch centred nearest to it.

        Pixels that no patch covers (margins, gaps when the step exceeds the patch) and
        patches not estimated are NaN (-1 for ``field="label"``).

        Examples
        --------
        >>> bank = PSFBank.motion([1, 3])
        >>> img = np.random.default_rng(0).random((8, 12))
        >>> bmap = identify(img, bank, patch=(1, 6), texture=None, cache=False)
        >>> bmap.to_pixels().shape
        (8, 12)
        """
        grid = getattr(self, field)
        if grid.shape != self.label.shape:
            raise ValueError(f"field {field!r} is not a map of the patch grid")
        index_r, inside_r = _nearest_patch(self.image_shape[0], self.rows, self.patch[0])
        index_c, inside_c = _nearest_patch(self.image_shape[1], self.cols, self.patch[1])
        out = grid[np.ix_(index_r, index_c)]
        covered = np.outer(inside_r, inside_c)
        if np.issubdtype(out.dtype, np.integer):
            return np.where(covered, out, -1)
        return np.where(covered, out.astype(np.float64), np.nan)

    def save(self, path):
        """Write the fields to ``.npz`` (the bank as ``bank_psfs``, ``bank_values``, ...).

        Examples
        --------
        >>> import tempfile, pathlib
        >>> img = np.random.default_rng(0).random((8, 20))
        >>> bmap = identify(img, PSFBank.motion([1, 2]), patch=(1, 10), cache=False)
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "map.npz"
        >>> bmap.save(path)
        >>> bool(np.array_equal(BlurMap.load(path).label, bmap.label))
        True
        """
        psfs = np.empty(len(self.bank), dtype=object)
        psfs[:] = list(self.bank.psfs)
        io.write_npz(
            path, label=self.label, value=self.value, alpha=self.alpha,
            noise_sigma=self.noise_sigma, cost=self.cost, confidence=self.confidence,
            rows=self.rows, cols=self.cols, patch=np.array(self.patch),
            step=np.array(self.step), textured=self.textured,
            alpha_at_edge=self.alpha_at_edge, image_shape=np.array(self.image_shape),
            method=np.str_(self.method), bank_psfs=psfs, bank_values=self.bank.values,
            bank_unit=np.str_(self.bank.unit), bank_name=np.str_(self.bank.name),
            bank_descriptions=np.array(self.bank.descriptions, dtype=str),
        )

    @classmethod
    def load(cls, path):
        """Read a map written by :meth:`save`."""
        data = io.load_npz(path)
        try:
            bank = PSFBank(list(data["bank_psfs"]), data["bank_values"],
                           unit=str(data["bank_unit"]), name=str(data["bank_name"]),
                           descriptions=data["bank_descriptions"].tolist())
            return cls(
                label=data["label"], value=data["value"], alpha=data["alpha"],
                noise_sigma=data["noise_sigma"], cost=data["cost"],
                confidence=data["confidence"], rows=data["rows"], cols=data["cols"],
                patch=tuple(int(v) for v in data["patch"]),
                step=tuple(int(v) for v in data["step"]), bank=bank,
                textured=data["textured"], alpha_at_edge=data["alpha_at_edge"],
                image_shape=tuple(int(v) for v in data["image_shape"]),
                method=str(data["method"]),
            )
        except KeyError as err:
            raise ValueError(f"{str(path)!r} is not a blurmap file: no {err}") from None


def _nearest_patch(length, starts, size):
    """For each pixel along one axis: index of the nearest patch centre, and whether it covers."""
    pixels = np.arange(length)
    if len(starts) > 1:
        spacing = starts[1] - starts[0]
        index = np.rint((pixels - (size - 1) / 2 - starts[0]) / spacing).astype(int)
    else:
        index = np.zeros(length, dtype=int)
    index = np.clip(index, 0, len(starts) - 1)
    first = starts[index]
    return index, (pixels >= first) & (pixels < first + size)


# -- input checks ---------------------------------------------------------------------------

def as_float_image(image, *, channel_axis=None):
    """Check an image and return it as a 2-D float64 array (colour -> luminance).

    Integer images are scaled to [0, 1] as scikit-image does (``img_as_float``); float images
    are kept as they are.

    Examples
    --------
    >>> as_float_image(np.array([[0, 255], [128, 64]], dtype=np.uint8)).max()
    np.float64(1.0)
    """
    if not isinstance(image, np.ndarray):
        if isinstance(image, (str, bytes)) or not hasattr(image, "__array__"):
            raise TypeError(f"image must be a numpy array, got {type(image).__name__}")
        image = np.asarray(image)
    if image.dtype == bool or not (np.issubdtype(image.dtype, np.integer)
                                   or np.issubdtype(image.dtype, np.floating)):
        raise TypeError(f"image must have an integer or float dtype, got {image.dtype}")
    if channel_axis is not None:
        image = _to_luminance(image, channel_axis)
    if image.ndim != 2:
        hint = " (a colour image needs channel_axis)" if image.ndim == 3 else ""
        raise ValueError(f"image must be 2-D, got shape {image.shape}{hint}")
    if image.size == 0:
        raise ValueError(f"image is empty (shape {image.shape})")
    if image.dtype.kind in "ui":
        image = util.img_as_float64(image)
    image = np.asarray(image, dtype=np.float64)  # no copy of a float64 image
    if not np.all(np.isfinite(image)):
        raise ValueError("image has NaN or infinite pixels")
    if image.min() == image.max():
        raise ValueError("image is constant: there is no texture to identify a blur from")
    return image


def _to_luminance(image, channel_axis):
    if image.ndim != 3:
        raise ValueError(f"channel_axis given but the image has shape {image.shape}")
    image = np.moveaxis(image, channel_axis, -1)
    channels = image.shape[-1]
    if channels == 1:
        return image[..., 0]
    if channels == 4:
        image = image[..., :3]
    elif channels != 3:
        raise ValueError(f"expected 1, 3 or 4 channels on channel_axis, got {channels}")
    if image.dtype.kind in "ui":
        image = util.img_as_float64(image)
    return color.rgb2gray(image)


def _pair(value, name):
    """An int or a pair of ints -> a pair of ints."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        pair = (int(value), int(value))
    else:
        try:
            pair = tuple(int(v) for v in value)
            ok = len(pair) == 2 and all(float(v) == int(v) for v in value)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise TypeError(f"{name} must be an int or a pair of ints, got {value!r}")
    return pair


def patch_grid(image_shape, patch, *, step=None, overlap=None):
    """Top-left corners of the patch grid: rows 0, s1, 2 s1, ... while the patch fits.

    Parameters
    ----------
    image_shape : tuple of int
    patch : int or (int, int)
    step : int or (int, int), optional
        Grid step; default the patch size (no overlap).
    overlap : float in [0, 1), optional
        Alternative to ``step``: ``step = max(1, round(patch * (1 - overlap)))`` per axis.

    Returns
    -------
    rows, cols : ndarray of int
    patch, step : tuple of int

    Examples
    --------
    >>> rows, cols, patch, step = patch_grid((10, 30), (1, 10), overlap=0.5)
    >>> cols.tolist(), step
    ([0, 5, 10, 15, 20], (1, 5))
    """
    patch = _pair(patch, "patch")
    if min(patch) < 1 or patch[0] * patch[1] < 2:
        raise ValueError(f"patch {patch} is smaller than 2 pixels")
    if patch[0] > image_shape[0] or patch[1] > image_shape[1]:
        raise ValueError(f"patch {patch} is larger than the image {tuple(image_shape)}")
    if step is not None and overlap is not None:
        raise ValueError("give step or overlap, not both")
    if overlap is not None:
        if isinstance(overlap, bool) or not isinstance(overlap, (int, float, np.floating)):
            raise TypeError(f"overlap must be a number, got {overlap!r}")
        if not 0 <= overlap < 1:
            raise ValueError(f"overlap must be in [0, 1), got {overlap}")
        step = tuple(max(1, round(n * (1 - overlap))) for n in patch)
    step = patch if step is None else _pair(step, "step")
    if min(step) < 1:
        raise ValueError(f"step must be at least 1, got {step}")
    rows = np.arange(0, image_shape[0] - patch[0] + 1, step[0])
    cols = np.arange(0, image_shape[1] - patch[1] + 1, step[1])
    return rows, cols, patch, step


def edge_map(image, *, sigma=1.0, band_rows=256, threads=None):
    """Canny edges (scikit-image, its default thresholds on the [0, 1] float image).

    The borders are replicated, as MATLAB's ``edge`` does (and scikit-image then skips the
    two extra smoothing passes of its default zero padding).

    The image is processed in bands of ``band_rows`` rows with a margin of ``8 sigma + 8``
    rows on each side, scored in parallel threads (scipy's filters release the GIL), so
    memory stays flat and every core works. The bands depend on the image's shape only, so
    the edges do not depend on the thread count; only hysteresis chains that would cross
    more than a margin can differ from a single pass.

    Parameters
    ----------
    image : ndarray, 2-D float
    sigma : float, optional
        Gaussian smoothing of the detector.
    band_rows : int, optional
        Rows per band (at least ``8`` margins).
    threads : int, optional
        Default the BLAS thread count.

    Examples
    --------
    >>> img = np.zeros((20, 20)); img[:, 10:] = 1.0
    >>> bool(edge_map(img)[:, 9:11].any()), bool(edge_map(img)[:, :5].any())
    (True, False)
    """
    image = image.astype(np.float32)  # twice as fast; edges are a yes/no per pixel anyway
    margin = int(np.ceil(8 * sigma)) + 8
    band_rows = max(int(band_rows), 8 * margin)
    if image.shape[0] <= band_rows + 2 * margin:
        return feature.canny(image, sigma=sigma, mode="nearest")
    edges = np.empty(image.shape, dtype=bool)

    def one_band(top):
        bottom = min(top + band_rows, image.shape[0])
        lo, hi = max(0, top - margin), min(image.shape[0], bottom + margin)
        band = feature.canny(image[lo:hi], sigma=sigma, mode="nearest")
        edges[top:bottom] = band[top - lo:bottom - lo]

    with ThreadPoolExecutor(max_workers=threads or blas_threads()) as pool:
        list(pool.map(one_band, range(0, image.shape[0], band_rows)))
    return edges


def count_in_patches(mask, rows, cols, patch):
    """Number of True pixels of ``mask`` in each patch of the grid.

    A summed-area table, kept only at the rows and columns where patches start or end: one
    pass over the mask.

    Examples
    --------
    >>> count_in_patches(np.ones((4, 6), bool), np.array([0, 2]), np.array([0, 3]), (2, 3))
    array([[6, 6],
           [6, 6]])
    """
    row_edges = np.union1d(rows, rows + patch[0])
    col_edges = np.union1d(cols, cols + patch[1])
    table = _prefix_sums_at(_prefix_sums_at(mask, row_edges, 0), col_edges, 1)
    r0, r1 = np.searchsorted(row_edges, rows), np.searchsorted(row_edges, rows + patch[0])
    c0, c1 = np.searchsorted(col_edges, cols), np.searchsorted(col_edges, cols + patch[1])
    r0, r1 = r0[:, None], r1[:, None]
    return table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]


def _prefix_sums_at(values, edges, axis):
    """Sums of ``values`` over ``[0, e)`` along ``axis``, for each of the sorted ``edges``."""
    starts = np.union1d([0], edges)
    starts = starts[starts < values.shape[axis]]
    strips = np.add.reduceat(values, starts, axis=axis, dtype=np.int64)
    sums = np.cumsum(strips, axis=axis)  # sums over [0, end of strip i)
    ends = np.append(starts[1:], values.shape[axis])
    zero = np.zeros_like(np.take(sums, [0], axis=axis))
    sums = np.concatenate([zero, sums], axis=axis)  # index 0: the empty sum
    where = np.where(edges == 0, 0, np.searchsorted(ends, edges) + 1)
    return np.take(sums, where, axis=axis)


def default_min_edges(patch):
    """Default edge-pixel count below which a patch is 'not estimated': 2 % of its pixels."""
    return max(1, (patch[0] * patch[1]) // 50)


def _log_alpha_grid(alpha_range, per_decade):
    lo, hi = (float(a) for a in alpha_range)
    if not (0 < lo < hi and np.isfinite(hi)):
        raise ValueError(f"alpha_range must be 0 < low < high, got {alpha_range}")
    if per_decade < 1:
        raise ValueError(f"alpha_per_decade must be at least 1, got {per_decade}")
    count = int(np.ceil(np.log10(hi / lo) * per_decade)) + 1
    return np.linspace(np.log(lo), np.log(hi), count)


# -- the job --------------------------------------------------------------------------------

def identify(image, bank, *, patch, step=None, overlap=None, texture="canny", method="exact",
             channel_axis=None, min_edges=None, canny_sigma=1.0,
             alpha_range=DEFAULT_ALPHA_RANGE, alpha_per_decade=DEFAULT_ALPHA_PER_DECADE,
             refine_alpha=True, mode_tol=1e-7, score_rejected=False, dtype="float64",
             projection="auto",
             n_jobs=None, cache=True, chunk_size=4096, progress=False):
    """Identify, on each patch, the PSF of ``bank`` that best explains the image.

    On each patch ``y`` the label ``k`` and the SNR parameter ``alpha`` jointly minimise the
    generalized likelihood of eq. (3)-(4), the sharp patch being integrated out under a
    Gaussian prior on its gradients and the noise level fitted.

    Parameters
    ----------
    image : ndarray
        2-D grey image (integers are scaled to [0, 1]); colour with ``channel_axis``.
    bank : PSFBank or str
        The candidate PSFs, or a bank spec for :meth:`PSFBank.from_spec`.
    patch : int or (int, int)
        Patch shape (rows, cols); 1 x n and n x 1 patches are allowed.
    step : int or (int, int), optional
        Grid step; default the patch (no overlap).
    overlap : float in [0, 1), optional
        Overlap share between neighbouring patches, instead of ``step``.
    texture : {"canny", None}, optional
        "canny": patches with fewer than ``min_edges`` Canny edge pixels are not estimated
        (label -1), as in the paper. None: every patch is estimated.
    method : {"exact", "fourier"}, optional
        "exact": valid convolution, no boundary assumption. "fourier": the same criterion
        under a periodic model of the patch (the paper's comparison).
    channel_axis : int, optional
        Axis of the colour channels; the image is converted to luminance.
    min_edges : int, optional
        Default :func:`default_min_edges` (2 % of the patch's pixels, at least 1).
    canny_sigma : float, optional
        Gaussian smoothing of the Canny detector.
    alpha_range : (float, float), optional
        Range searched for alpha; default 1e-12 .. 1e4, wide enough for noise levels from
        1e-4 to 1e-1 on [0, 1] images. Optima on its ends are flagged in ``alpha_at_edge``.
    alpha_per_decade : int, optional
        Points per decade of the alpha grid before refinement.
    refine_alpha : bool, optional
        Refine the grid minimum by Newton steps in ``log alpha`` on a Chebyshev expansion of
        log GL (exact to about 1e-9), safeguarded by bisection.
    mode_tol : float, optional
        Modes whose ``g_i`` is at most ``mode_tol * alpha_range[0]`` are not projected: over
        the searched range their weight is 1 to within ``mode_tol``, and log GL changes by
        at most ``mode_tol`` (their share of ``S`` comes from the patch's energy). Smooth
        PSFs (Gaussians, large disks) have many such modes; narrowing ``alpha_range`` to the
        noise levels of the data drops more. 0 projects every mode.
    score_rejected : bool, optional
        Also score the patches that fail the texture test (their ``cost`` is NaN by default:
        they are never projected). Patches whose pixels are all equal are never scored.
    dtype : {"float64", "float32"}, optional
        Type of the projections ``z = U^T y`` (the cost of the method); the alpha search
        stays in float64. float32 is about twice as fast, with labels that can differ on a
        few ambiguous patches.
    projection : {"auto", "gemm", "fft"}, optional
        How the projections are computed: matrix products on copied patches, or FFT
        correlation of the image with the basis (dense grids, step 1, only). "auto" uses
        GEMM, except on a dense grid where it times both on the first chunk.
    n_jobs : int, optional
        Threads sharing the PSFs of each chunk, and the BLAS threads among them (no
        oversubscription). Default: as many as the BLAS threads for patches of 256 pixels
        or more, where the projections dominate and threads keep every core busy during the
        alpha search; 1 for smaller patches.
    cache : bool, path or DecompositionCache, optional
        Reuse per-PSF decompositions from disk (``$BLURMAP_CACHE`` or the user cache dir);
        False computes them in memory only.
    chunk_size : int, optional
        Patches scored at once; memory stays flat in the image size.
    progress : bool, optional
        Show a tqdm progress bar.

    Returns
    -------
    BlurMap

    Raises
    ------
    ValueError
        Bad image (NaN, constant, empty), patch larger than the image or under 2 pixels,
        step < 1, overlap outside [0, 1), unknown method or texture test.
    TypeError
        Image or bank of the wrong type.

    Notes
    -----
    With ``z = U_k^T y`` and ``w_i = alpha / (alpha + g_i)`` from the decomposition of PSF k,
    ``log GL = log(sum w_i z_i^2) - mean log w_i`` (eq. 3 and 7); all patches are scored by
    matrix products, chunk by chunk. Cost per PSF: about ``P N^2`` multiply-adds for P patches
    of N pixels.

    References
    ----------
    .. [1] Lelégard, Delaunay, Champagnat, Le Besnerais, Trouvé-Peloux, "Single image local
       blur identification", ICIP 2012.

    Examples
    --------
    >>> from skimage import data
    >>> from blurmap.simulation import simulate
    >>> bank = PSFBank.motion(range(1, 6))
    >>> scene = data.camera()[::4, ::4] / 255.0
    >>> blurred, truth = simulate(scene, bank, layout="uniform:2", noise=0.005, seed=0)
    >>> bmap = identify(blurred, bank, patch=(1, 45), cache=False)
    >>> bool(np.mean(bmap.label[bmap.estimated] == 2) > 0.5)
    True
    """
    started = time.perf_counter()
    image = as_float_image(image, channel_axis=channel_axis)
    if isinstance(bank, str):
        bank = PSFBank.from_spec(bank)
    if not isinstance(bank, PSFBank):
        raise TypeError(f"bank must be a PSFBank or a spec string, got {type(bank).__name__}")
    if method not in engine.METHODS:
        raise ValueError(f"method must be one of {engine.METHODS}, got {method!r}")
    if texture not in ("canny", None):
        raise ValueError(f"texture must be 'canny' or None, got {texture!r}")
    if not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive int, got {chunk_size!r}")
    rows, cols, patch, step = patch_grid(image.shape, patch, step=step, overlap=overlap)
    log_alpha_grid = _log_alpha_grid(alpha_range, alpha_per_decade)
    cache = resolve_cache(cache)

    t0 = time.perf_counter()
    textured = np.ones((len(rows), len(cols)), dtype=bool)
    if texture == "canny":
        edges = edge_map(image, sigma=canny_sigma)
        needed = default_min_edges(patch) if min_edges is None else int(min_edges)
        textured = count_in_patches(edges, rows, cols, patch) >= needed
    t_texture = time.perf_counter() - t0

    t0 = time.perf_counter()
    decompositions = cache.get_many(bank.psfs, patch, method)
    t_decompose = time.perf_counter() - t0

    t0 = time.perf_counter()
    if not (np.isfinite(mode_tol) and 0 <= mode_tol < 1):
        raise ValueError(f"mode_tol must be in [0, 1), got {mode_tol!r}")
    scorers = [cache.scorer(psf, patch, method, log_alpha_grid, mode_tol=mode_tol)
               for psf in bank]
    selected = np.ones_like(textured) if score_rejected else textured
    scores, route = score_grid(
        image, rows, cols, patch, step, decompositions, scorers, selected,
        refine=refine_alpha, dtype=dtype, projection=projection, chunk_size=chunk_size,
        n_jobs=n_jobs, progress=progress)
    t_score = time.perf_counter() - t0
    estimated = textured & selected & ~scores.flat
    cost, log_alpha, residual, at_edge = (scores.cost, scores.log_alpha, scores.residual,
                                          scores.at_edge)

    best = np.argmin(np.where(np.isnan(cost), np.inf, cost), axis=0)
    pick = (best[None],)
    chosen_cost = np.take_along_axis(cost, best[None], axis=0)[0]
    dof = patch[0] * patch[1] - 1
    with np.errstate(invalid="ignore"):
        confidence = 1.0 / np.exp(-0.5 * dof * (cost - chosen_cost[None])).sum(axis=0)
    label = np.where(estimated, best, -1)
    nan = np.full(label.shape, np.nan)
    alpha = np.exp(np.take_along_axis(log_alpha, *pick, axis=0)[0])
    noise = np.sqrt(np.take_along_axis(residual, *pick, axis=0)[0] / (patch[0] * patch[1]))
    return BlurMap(
        label=label,
        value=np.where(estimated, bank.values[best], nan),
        alpha=np.where(estimated, alpha, nan),
        noise_sigma=np.where(estimated, noise, nan),
        cost=cost,
        confidence=np.where(estimated, confidence, nan),
        rows=rows, cols=cols, patch=patch, step=step, bank=bank,
        textured=textured,
        alpha_at_edge=estimated & np.take_along_axis(at_edge, *pick, axis=0)[0],
        image_shape=image.shape, method=method,
        timings={"texture_s": t_texture, "decompose_s": t_decompose, "score_s": t_score,
                 **scores.stage_seconds(), "projection": route,
                 "modes_projected": int(sum(len(s.g) for s in scorers)),
                 "modes_total": int(sum(len(d.g) for d in decompositions)),
                 "total_s": time.perf_counter() - started,
                 "cache_hits": cache.hits, "cache_misses": cache.misses},
    )
