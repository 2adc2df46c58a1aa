"""Scoring: eq. (3) minimised over alpha for every patch of a grid and every PSF of a bank.

The result, :class:`GridScores`, holds per PSF and patch the cost, log alpha, residual ``S``
and alpha-edge flag, with its grid: what selecting a label, regularising a map or deblurring
needs. Nothing is chosen here.

The projections ``z = y @ U_k`` are the whole cost of the method. They are computed chunk by
chunk (memory stays flat in the image size), only for the patches of the mask, by one of two
routes:

- ``"gemm"``: the patches of a chunk are copied into a (P, N) block and multiplied by each
  basis, one matrix product per PSF;
- ``"fft"``: for a dense grid (step 1), every patch position of a band of the image is
  projected at once by FFT correlation with the N - 1 basis vectors.

``"auto"`` picks the route from the shapes with the cost model of :func:`projection_costs`,
so the same call always takes the same route.
"""

import collections
import functools
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy import fft, ndimage
from tqdm.auto import tqdm

from . import engine
from .bank import PSFBank
from .cache import resolve_cache
from .checks import as_float_image, check_choice, check_count, check_real
from .execution import Execution, blas_limit, blas_threads
from .grid import PatchGrid

DEFAULT_ALPHA_RANGE = (1e-12, 1e4)
DEFAULT_ALPHA_PER_DECADE = 2
# Patches projected and squared per pass: their z (PASS_ROWS x N floats) stays in the CPU's
# cache while the alpha search reads it, instead of going through memory several times.
PASS_ROWS = 1024
# Time of one flop of the FFT route (an inverse real FFT per basis vector and tile, with the
# product of spectra) in flops of the GEMM route: 18 to 44 on an Intel Xeon with OpenBLAS
# over dense grids of patches 15 x 15 to 55 x 55 on a 170 x 170 image, 36 from 35 x 35 up,
# where the choice matters; the FFT route then wins from patches of about 55 x 55.
FFT_FLOP_COST = 36.0


@dataclass(frozen=True)
class AlphaSearch:
    """How alpha is searched, checked when made.

    Parameters
    ----------
    alpha_range : (float, float), optional
        Range searched; default 1e-12 .. 1e4, wide enough for noise levels from 1e-4 to
        1e-1 on [0, 1] images. Optima on its ends are flagged.
    per_decade : int, optional
        Points per decade of the grid before refinement.
    refine : bool, optional
        Refine the grid minimum on Chebyshev expansions of log GL (exact to about 1e-9).
    mode_tol : float, optional
        Modes whose ``g_i`` is at most ``mode_tol * alpha_range[0]`` are not projected:
        log GL changes by at most ``mode_tol``. 0 projects every mode.

    Examples
    --------
    >>> AlphaSearch().log_grid.shape
    (33,)
    """

    alpha_range: tuple = DEFAULT_ALPHA_RANGE
    per_decade: int = DEFAULT_ALPHA_PER_DECADE
    refine: bool = True
    mode_tol: float = 1e-7

    def __post_init__(self):
        try:
            low, high = (float(a) for a in self.alpha_range)
        except (TypeError, ValueError):
            raise TypeError(f"alpha_range must be a pair of numbers, got "
                            f"{self.alpha_range!r}") from None
        if not (0 < low < high and np.isfinite(high)):
            raise ValueError(f"alpha_range must be 0 < low < high, got {self.alpha_range}")
        object.__setattr__(self, "alpha_range", (low, high))
        check_count(self.per_decade, "alpha_per_decade", minimum=1)
        check_real(self.mode_tol, "mode_tol", low=0.0, high=1.0, high_open=True)
        if not isinstance(self.refine, (bool, np.bool_)):
            raise TypeError(f"refine_alpha must be a bool, got {self.refine!r}")

    @property
    def log_grid(self):
        """Natural logs of the grid of alpha, increasing."""
        low, high = self.alpha_range
        count = int(np.ceil(np.log10(high / low) * self.per_decade)) + 1
        return np.linspace(np.log(low), np.log(high), count)


@dataclass(eq=False)
class GridScores:
    """Per PSF and patch of a grid: the minimum over alpha of eq. (3) and where it is.

    Attributes
    ----------
    grid : PatchGrid
    cost : ndarray, shape (K, rows, cols)
        ``min over alpha of log GL``; NaN where the patch was not scored.
    log_alpha : ndarray, shape (K, rows, cols)
        Natural log of the minimising alpha; NaN where not scored.
    residual : ndarray, shape (K, rows, cols)
        ``S(alpha) = y^T (I - B) y`` at the minimiser; NaN where not scored.
    at_edge : ndarray of bool, shape (K, rows, cols)
        The minimum sat on an end of the alpha range (False where not scored).
    scored : ndarray of bool, shape (rows, cols)
        Patches with scores: those of the mask whose pixels are not all equal (a flat patch
        has ``S = 0`` for every PSF: no likelihood at all).
    method : str
        "exact" or "fourier".
    scene_blur : float, SceneSpectrum or LocalSmoothness
        The prior's scene blur in px (0: the paper's prior), or its spectrum (see
        :mod:`blurmap.engine.decomposition`), or a family of them (``cost`` then includes
        the chosen member's price, :func:`cheapest_member`).
    log_alpha_grid : ndarray
        The grid of the search.
    timings : dict
        ``decompose_s``, ``projection_s`` and ``search_s`` (the last two summed over
        threads), ``projection`` (the route), ``modes_projected``, ``modes_total``.
    member : ndarray of int, shape (K, rows, cols), or None
        Under a family of priors, the member each PSF took on each patch (an index into
        ``scene_blur.members``; -1 where not scored); None under one prior.
    """

    grid: PatchGrid
    cost: np.ndarray
    log_alpha: np.ndarray
    residual: np.ndarray
    at_edge: np.ndarray
    scored: np.ndarray
    method: str = "exact"
    scene_blur: "float | engine.SceneSpectrum | engine.LocalSmoothness" = 0.0
    log_alpha_grid: np.ndarray = field(default_factory=lambda: AlphaSearch().log_grid)
    timings: dict = field(default_factory=dict)
    member: np.ndarray | None = None

    @classmethod
    def empty(cls, grid, n_psfs, **kwargs):
        """Scores with nothing scored yet (with ``member`` all -1 under a family of priors)."""
        shape = (n_psfs, *grid.shape)
        member = (np.full(shape, -1, dtype=np.int64)
                  if isinstance(kwargs.get("scene_blur"), engine.LocalSmoothness) else None)
        return cls(grid=grid, cost=np.full(shape, np.nan), log_alpha=np.full(shape, np.nan),
                   residual=np.full(shape, np.nan), at_edge=np.zeros(shape, dtype=bool),
                   scored=np.zeros(grid.shape, dtype=bool), member=member, **kwargs)

    def _store(self, k, rows, selected, scores):
        """Scores of PSF k for the ``selected`` patches of grid rows ``rows``."""
        for name in ("cost", "log_alpha", "residual"):
            getattr(self, name)[k, rows][selected] = getattr(scores, name)
        self.at_edge[k, rows][selected] = scores.at_edge
        self.scored[rows][selected] = True


def score_grid(image, bank, grid, *, mask=None, method="exact", scene_blur=0.0, search=None,
               execution=None, cache=True):
    """Eq. (3) minimised over alpha, for every patch of ``grid`` in ``mask`` and every PSF.

    Parameters
    ----------
    image : array_like, 2-D
        See :func:`blurmap.checks.as_float_image`.
    bank : PSFBank
    grid : PatchGrid
    mask : ndarray of bool, grid shape, optional
        Patches to score; default all.
    method : {"exact", "fourier"}, optional
    scene_blur : float, SceneSpectrum or LocalSmoothness, optional
        The prior's scene blur in px, or its spectrum; 0 (the default) is the paper's prior.
        Under a :class:`blurmap.engine.LocalSmoothness` each PSF takes on each patch the
        member of least cost plus price (:func:`cheapest_member`).
    search : AlphaSearch, optional
    execution : Execution, optional
    cache : bool, path or DecompositionCache, optional

    Returns
    -------
    GridScores

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> image = np.random.default_rng(0).random((8, 40))
    >>> scores = score_grid(image, PSFBank.motion([1, 2, 3]),
    ...                     PatchGrid.for_image(image.shape, (1, 20)), cache=False)
    >>> scores.cost.shape, bool(scores.scored.all())
    ((3, 8, 2), True)
    """
    image = as_float_image(image)
    if not isinstance(bank, PSFBank):
        raise TypeError(f"bank must be a PSFBank, got {type(bank).__name__}")
    if not isinstance(grid, PatchGrid) or grid.image_shape != image.shape:
        raise ValueError("grid must be a PatchGrid of the image's shape")
    check_choice(method, "method", engine.METHODS)
    mask = check_patch_mask(mask, grid)
    scene_blur = engine.check_prior(scene_blur)
    execution = execution or Execution()
    check_route(execution.projection, grid)
    return score_checked(image, bank, grid, mask, method=method, search=search or AlphaSearch(),
                         execution=execution, cache=resolve_cache(cache),
                         scene_blur=scene_blur)


def check_patch_mask(mask, grid):
    """A boolean grid of patches from a patch or pixel mask (None: every patch).

    A pixel mask (image shape) selects the patches whose every pixel is True.
    """
    if mask is None:
        return np.ones(grid.shape, dtype=bool)
    mask = np.asarray(mask)
    if mask.dtype != bool:
        raise TypeError(f"mask must be boolean, got dtype {mask.dtype}")
    if mask.shape == grid.shape:
        return mask
    if mask.shape == grid.image_shape:
        return grid.patches_inside(mask)
    raise ValueError(f"mask of shape {mask.shape} is neither the grid {grid.shape} nor the "
                     f"image {grid.image_shape}")


def check_route(projection, grid):
    if projection == "fft" and not grid.dense:
        raise ValueError("projection='fft' needs a dense grid (step 1)")


def score_checked(image, bank, grid, mask, *, method, search, execution, cache,
                  scene_blur=0.0, flat_scale=None):
    """:func:`score_grid` on checked inputs (a float image, a patch mask, resolved cache).

    ``flat_scale``: the largest absolute pixel of the image the patches come from (default
    ``image``'s own), a tile's or a few windows' scored as the whole image's: a patch whose
    pixels spread over no more than its rounding is flat and left out."""
    if isinstance(scene_blur, engine.LocalSmoothness):
        scored = scene_blur.scored_on(engine.prior_axes(grid.patch))
        return cheapest_member(
            [score_checked(image, bank, grid, mask, method=method, search=search,
                           execution=execution, cache=cache, scene_blur=scene_blur.members[i],
                           flat_scale=flat_scale)
             for i in scored], scene_blur, members=scored)
    started = time.perf_counter()
    decompositions = cache.get_many(bank.psfs, grid.patch, method, scene_blur)
    scorers = [cache.scorer(psf, grid.patch, method, search.log_grid, mode_tol=search.mode_tol,
                            scene_blur=scene_blur) for psf in bank]
    decompose_s = time.perf_counter() - started
    out = GridScores.empty(grid, len(bank), method=method, scene_blur=scene_blur,
                           log_alpha_grid=search.log_grid)
    context = _Context(image, grid, decompositions, scorers, mask, search.refine,
                       execution.dtype, flat_scale)
    tiles = [t for t in grid.tiles(max(1, execution.chunk_size // len(grid.cols)))
             if mask[t.grid].any()]
    route = execution.projection
    if route == "auto":
        route = choose_route(grid, int(mask.sum()), context.modes(), len(tiles))
    bar = tqdm(total=len(tiles), disable=None if execution.progress else True, unit="chunk",
               desc="blurmap")
    if route == "fft":
        _fft_route(context, tiles, out, bar)
    elif execution.workers_for(grid.patch) == 1:
        for tile in tiles:
            for task in context.gemm_work(tile, out):
                task()
            bar.update(1)
    else:
        _gemm_in_threads(context, tiles, out, execution.workers_for(grid.patch), bar)
    bar.close()
    out.timings.update(
        decompose_s=decompose_s, **context.stage_seconds(), projection=route,
        modes_projected=int(sum(len(s.g) for s in scorers)),
        modes_total=int(sum(len(d.g) for d in decompositions)))
    return out


def scored_priors(scene_blur, patch_shape):
    """The priors that patches of ``patch_shape`` are scored under: the members of a family
    scored there (:meth:`blurmap.engine.LocalSmoothness.scored_on`), or ``scene_blur``
    itself; their decompositions are those to make beforehand.

    Examples
    --------
    >>> len(scored_priors(engine.LocalSmoothness(0.0), (15, 15))), scored_priors(0.5, (1, 9))
    (5, [0.5])
    """
    if isinstance(scene_blur, engine.LocalSmoothness):
        return [scene_blur.members[i]
                for i in scene_blur.scored_on(engine.prior_axes(patch_shape))]
    return [scene_blur]


def cheapest_member(scores, family, *, members=None):
    """The scores of each PSF and patch under the member of ``family`` (a
    :class:`blurmap.engine.LocalSmoothness`) of least ``cost + price``, from ``scores`` (one
    :class:`GridScores` per member of ``members``, indices into ``family.members``, default
    all, the base first); the cost includes the price, ``member`` says which member, the
    timings are summed over the members (``projection``: the base's route)."""
    first = scores[0]
    members = range(len(family.members)) if members is None else members
    prices = family.prices()[list(members)]
    cost = np.stack([s.cost + price for s, price in zip(scores, prices, strict=True)])
    chosen = np.argmin(np.where(np.isnan(cost), np.inf, cost), axis=0)[None]
    member = np.where(np.isnan(cost).all(axis=0), -1, np.asarray(members)[chosen[0]])

    def pick(values):
        return np.take_along_axis(values, chosen, axis=0)[0]

    timings = collections.Counter()  # the work of every member; the rest is the base's
    for s in scores:
        timings.update({k: v for k, v in s.timings.items()
                        if k.endswith("_s") or k.startswith("modes_")})
    return GridScores(
        grid=first.grid, cost=pick(cost), log_alpha=pick(np.stack([s.log_alpha for s in scores])),
        residual=pick(np.stack([s.residual for s in scores])),
        at_edge=pick(np.stack([s.at_edge for s in scores])), scored=first.scored,
        method=first.method, scene_blur=family, log_alpha_grid=first.log_alpha_grid,
        timings={**first.timings, **dict(timings)},
        member=member.astype(np.int64))


# -- the choice of route --------------------------------------------------------------------

def projection_costs(grid, n_selected, n_modes, n_tiles):
    """Modelled cost of the projections of one PSF by each route, in GEMM flops.

    GEMM: ``2 P N n`` for P selected patches of N pixels and n modes. FFT (dense grids
    only): per tile, one inverse real FFT per mode on the tile's FFT grid of F pixels,
    ``2.5 F log2 F`` flops each, weighted by :data:`FFT_FLOP_COST`; it computes every
    position, selected or not.

    Returns
    -------
    gemm, fft : float
        ``fft`` is infinite on a grid that is not dense.

    Examples
    --------
    >>> grid = PatchGrid.for_image((225, 210), 25, step=1)
    >>> gemm, fft = projection_costs(grid, grid.size, 624, 10)
    >>> bool(gemm < fft)
    True
    """
    gemm = 2.0 * n_selected * grid.n_pixels * n_modes
    if not grid.dense or n_tiles == 0:
        return gemm, np.inf
    rows_per_tile = int(np.ceil(len(grid.rows) / n_tiles))
    f1, f2 = fft_grid_shape(grid, rows_per_tile)
    per_transform = 2.5 * f1 * f2 * np.log2(f1 * f2)
    return gemm, FFT_FLOP_COST * n_tiles * n_modes * per_transform


def choose_route(grid, n_selected, n_modes, n_tiles):
    """"fft" where :func:`projection_costs` says it is cheaper, else "gemm"."""
    gemm, fft_cost = projection_costs(grid, n_selected, n_modes, n_tiles)
    return "fft" if fft_cost < gemm else "gemm"


def fft_grid_shape(grid, rows_per_tile):
    """FFT grid of a tile of ``rows_per_tile`` grid rows over the whole width."""
    tallest = rows_per_tile + grid.patch[0] - 1
    width = len(grid.cols) + grid.patch[1] - 1
    return tuple(fft.next_fast_len(s, real=True) for s in (tallest, width))


# -- the routes -----------------------------------------------------------------------------

def _fft_route(context, tiles, out, bar):
    workers = blas_threads()
    shape = fft_grid_shape(context.grid, max(t.grid[0].stop - t.grid[0].start for t in tiles))
    inputs = [context.fft_inputs(tile) for tile in tiles]  # (mask, energy): once per tile
    for k in range(len(context.bases)):  # one PSF's spectra at a time: memory stays bounded
        spectra = engine.basis_spectra(context.bases[k], context.grid.patch, shape)
        for tile, (mask, energy) in zip(tiles, inputs, strict=True):
            if mask.any():
                context.fft_tile(k, spectra, tile, mask, energy, out, workers=workers)
        bar.update(len(tiles) / len(context.bases))


def _gemm_in_threads(context, tiles, out, workers, bar):
    """The PSFs of each tile in ``workers`` threads, the BLAS threads shared among them.

    The next tile's patches are copied while the threads score the current one, and its
    tasks queue behind them, so no thread waits at the end of a tile; at most two tiles
    are in memory.
    """
    per_worker = max(1, blas_threads() // workers)
    in_flight = collections.deque()
    with blas_limit(per_worker), ThreadPoolExecutor(max_workers=workers) as pool:
        for tile in tiles:
            in_flight.append([pool.submit(task) for task in context.gemm_work(tile, out)])
            if len(in_flight) == 2:
                _wait(in_flight.popleft(), bar)
        while in_flight:
            _wait(in_flight.popleft(), bar)


def _wait(futures, bar):
    for future in futures:
        future.result()  # raises what the task raised
    bar.update(1)


def _window_extremes(region, patch, extreme_filter):
    """The maximum (or minimum) of every ``patch`` window of ``region`` (separable, exact)."""
    n1, n2 = patch
    out1, out2 = region.shape[0] - n1 + 1, region.shape[1] - n2 + 1
    filtered = extreme_filter(region, size=patch, mode="nearest")
    return filtered[n1 // 2:n1 // 2 + out1, n2 // 2:n2 // 2 + out2]


def _window_energy(region, patch):
    """``||y - mean(y)||^2`` of every ``patch`` window of ``region`` (summed-area tables)."""
    region = region.astype(np.float64)
    n = patch[0] * patch[1]

    def window_sums(values):
        table = np.zeros((values.shape[0] + 1, values.shape[1] + 1))
        table[1:, 1:] = values.cumsum(axis=0).cumsum(axis=1)
        n1, n2 = patch
        return table[n1:, n2:] - table[:-n1, n2:] - table[n1:, :-n2] + table[:-n1, :-n2]

    total = window_sums(region)
    return np.maximum(window_sums(region * region) - total * total / n, 0.0)


class _Context:
    """What every tile needs; one method per projection route."""

    def __init__(self, image, grid, decompositions, scorers, selected, refine, dtype,
                 flat_scale=None):
        self.image, self.grid = image, grid
        self.bases = [np.ascontiguousarray(d.basis[:, s.dropped:], dtype=dtype)
                      for d, s in zip(decompositions, scorers, strict=True)]
        self.scorers, self.selected, self.refine, self.dtype = scorers, selected, refine, dtype
        self.windows = grid.windows(image)
        # a patch whose pixels spread over no more than rounding is flat: S = 0 for every
        # PSF, no likelihood at all; it is left out before the search
        scale = float(np.abs(image).max()) if flat_scale is None else flat_scale
        self.flat_spread = 100 * np.finfo(dtype).eps * scale
        self.seconds = {"projection": [], "search": []}  # per call; lists are thread-safe

    def modes(self):
        """Modes projected per PSF, the largest over the bank."""
        return max(b.shape[1] for b in self.bases)

    def stage_seconds(self):
        """Seconds spent in the projections and in the alpha search (summed over threads)."""
        return {f"{stage}_s": float(sum(times)) for stage, times in self.seconds.items()}

    def _first_pass(self, k, z, energy):
        """The alpha search's pass over one block of projections (timed)."""
        started = time.perf_counter()
        grid_pass = self.scorers[k].first_pass(np.square(z, dtype=np.float64),
                                               refine=self.refine, energy=energy)
        self.seconds["search"].append(time.perf_counter() - started)
        return grid_pass

    def _finish(self, k, passes, tile, mask, out):
        """End the alpha search of one tile for PSF k and store its scores (timed)."""
        started = time.perf_counter()
        scores = self.scorers[k].finish(passes, refine=self.refine)
        out._store(k, tile.grid[0], mask, scores)
        self.seconds["search"].append(time.perf_counter() - started)

    def gemm_work(self, tile, out):
        """The tasks scoring one tile, one per PSF, on the tile's patches copied once."""
        mask = self.selected[tile.grid].copy()
        block = self.windows[tile.grid][mask].reshape(-1, self.grid.n_pixels)
        block = block.astype(self.dtype, copy=False)
        textured = np.ptp(block, axis=1) > self.flat_spread
        if not textured.all():
            mask[mask] = textured
            block = block[textured]
        if not len(block):
            return []
        centred = block - block.mean(axis=1, keepdims=True, dtype=np.float64)
        energy = np.einsum("ij,ij->i", centred, centred, dtype=np.float64)
        return [functools.partial(self._gemm_psf, k, tile, block, mask, energy, out)
                for k in range(len(self.bases))]

    def _gemm_psf(self, k, tile, block, mask, energy, out):
        passes = []
        for lo in range(0, len(block), PASS_ROWS):
            started = time.perf_counter()
            z = block[lo:lo + PASS_ROWS] @ self.bases[k]
            self.seconds["projection"].append(time.perf_counter() - started)
            passes.append(self._first_pass(k, z, energy[lo:lo + PASS_ROWS]))
        self._finish(k, passes, tile, mask, out)

    def fft_inputs(self, tile):
        """The tile's patches to score (the selected ones that are not flat) and their
        ``||y - mean||^2``."""
        region = self.image[tile.image]
        spread = _window_extremes(region, self.grid.patch, ndimage.maximum_filter) - \
            _window_extremes(region, self.grid.patch, ndimage.minimum_filter)
        mask = self.selected[tile.grid] & (spread > self.flat_spread)
        return mask, _window_energy(region, self.grid.patch)[mask]

    def fft_tile(self, k, spectra, tile, mask, energy, out, workers=None):
        region = self.image[tile.image].astype(self.dtype)
        started = time.perf_counter()
        z = engine.project_windows(region, spectra, self.grid.patch, workers=workers)
        z = z.reshape(*mask.shape, -1)[mask]
        self.seconds["projection"].append(time.perf_counter() - started)
        self._finish(k, [self._first_pass(k, z, energy)], tile, mask, out)
