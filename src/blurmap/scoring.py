"""Scoring every patch of a grid against every PSF: chunks, projections, threads.

The projections ``z = y @ U_k`` are the whole cost of the method. They are computed chunk by
chunk (memory stays flat in the image size), only for the patches that will be estimated
unless asked otherwise, by one of two routes:

- ``"gemm"``: the patches of a chunk are copied into a (P, N) block and multiplied by each
  basis, one matrix product per PSF;
- ``"fft"``: for a dense grid (step 1), every patch position of a band of the image is
  projected at once by FFT correlation with the N - 1 basis vectors.

``"auto"`` uses GEMM for grids with a step above 1; on a dense grid it times both routes on
the first band and keeps the faster one for the rest.
"""

import collections
import functools
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import fft
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from . import engine
from .threads import blas_threads

PROJECTIONS = ("auto", "gemm", "fft")
DTYPES = ("float64", "float32")
# Patches projected and squared per pass: their z (PASS_ROWS x N floats) stays in the CPU's
# cache while the alpha search reads it, instead of going through memory several times.
PASS_ROWS = 1024
# From this many pixels per patch, the projections (which release the GIL) outweigh the
# alpha search's small numpy operations (which mostly hold it): threads then keep every core
# busy during the search, where BLAS alone leaves all but one idle
THREADS_FROM_PIXELS = 256


class GridScores:
    """Per PSF and patch: cost, log alpha, residual S and the alpha-edge flag (K, rows, cols).

    Patches that were not scored hold NaN (``at_edge`` False); ``flat`` marks the scored
    patches whose pixels are all equal (to rounding), which get NaN too: they carry no
    likelihood at all (``S = 0`` for every PSF).
    """

    def __init__(self, n_psfs, grid_shape):
        shape = (n_psfs, *grid_shape)
        self.cost = np.full(shape, np.nan)
        self.log_alpha = np.full(shape, np.nan)
        self.residual = np.full(shape, np.nan)
        self.at_edge = np.zeros(shape, dtype=bool)
        self.flat = np.zeros(grid_shape, dtype=bool)
        self.seconds = {"projection": [], "search": []}  # per call; lists are thread-safe

    def stage_seconds(self):
        """Seconds spent in the projections and in the alpha search (summed over threads)."""
        return {f"{stage}_s": float(sum(times)) for stage, times in self.seconds.items()}

    def store(self, k, r0, r1, selected, scores, flat):
        for name in ("cost", "log_alpha", "residual", "at_edge"):
            values = getattr(scores, name)
            if name != "at_edge":
                values = np.where(flat, np.nan, values)
            target = getattr(self, name)[k, r0:r1]
            target[selected] = values
        self.flat[r0:r1][selected] = flat


def score_grid(image, rows, cols, patch, step, decompositions, scorers, selected, *,
               refine=True, dtype="float64", projection="auto", chunk_size=4096, n_jobs=None,
               progress=False):
    """Score the ``selected`` patches of the grid against every decomposition.

    Parameters
    ----------
    image : ndarray, 2-D float64
    rows, cols : ndarray of int
        Top-left corners of the grid.
    patch, step : tuple of int
    decompositions : list of engine.Decomposition
    scorers : list of engine.Scorer
        One per decomposition, on the common alpha grid.
    selected : ndarray of bool, shape (rows, cols)
        Patches to score.
    refine : bool
    dtype : {"float64", "float32"}
        Type of the projections; the alpha search is always float64.
    projection : {"auto", "gemm", "fft"}
    chunk_size : int
        Patches per chunk.
    n_jobs : int or None
        Threads sharing the PSFs of each chunk, the BLAS threads shared among them; None:
        :func:`auto_jobs`.
    progress : bool

    Returns
    -------
    GridScores, str
        The scores and the projection route used.
    """
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {DTYPES}, got {dtype!r}")
    if projection not in PROJECTIONS:
        raise ValueError(f"projection must be one of {PROJECTIONS}, got {projection!r}")
    if n_jobs is None:
        n_jobs = auto_jobs(patch)
    if not isinstance(n_jobs, (int, np.integer)) or n_jobs < 1:
        raise ValueError(f"n_jobs must be a positive int, got {n_jobs!r}")
    dense = step == (1, 1)
    if projection == "fft" and not dense:
        raise ValueError("projection='fft' needs a dense grid (step 1)")
    route = "gemm" if projection == "auto" and not dense else projection
    out = GridScores(len(decompositions), (len(rows), len(cols)))
    bases = [np.ascontiguousarray(d.basis[:, s.dropped:], dtype=dtype)
             for d, s in zip(decompositions, scorers, strict=True)]
    rows_per_chunk = max(1, chunk_size // len(cols))
    chunks = [(r0, min(r0 + rows_per_chunk, len(rows)))
              for r0 in range(0, len(rows), rows_per_chunk)]
    chunks = [c for c in chunks if selected[c[0]:c[1]].any()]
    bar = tqdm(total=len(chunks), disable=None if progress else True, unit="chunk",
               desc="blurmap")
    context = _Context(image, rows, cols, patch, step, bases, scorers, selected, refine, dtype)
    if route == "auto":
        route = context.faster_route(chunks) if chunks else "gemm"
    if route == "fft":
        per_job = blas_threads()
        for k in range(len(bases)):  # one PSF's spectra at a time: memory stays bounded
            spectra = context.basis_spectra(k, chunks)
            for chunk in chunks:
                context.fft_chunk(k, spectra, chunk, out, workers=per_job)
            bar.update(len(chunks) / len(bases))
    elif n_jobs == 1:
        for chunk in chunks:
            for task in context.gemm_work(chunk, out):
                task()
            bar.update(1)
    else:
        _gemm_in_threads(context, chunks, out, n_jobs, bar)
    bar.close()
    return out, route


def _gemm_in_threads(context, chunks, out, n_jobs, bar):
    """The PSFs of each chunk in ``n_jobs`` threads, the BLAS threads shared among them.

    The next chunk's patches are copied while the threads score the current one, and its
    tasks queue behind them, so no thread waits at the end of a chunk; at most two chunks
    are in memory.
    """
    per_job = max(1, blas_threads() // n_jobs)
    in_flight = collections.deque()
    with threadpool_limits(limits=per_job, user_api="blas"), \
            ThreadPoolExecutor(max_workers=n_jobs) as pool:
        for chunk in chunks:
            in_flight.append([pool.submit(task) for task in context.gemm_work(chunk, out)])
            if len(in_flight) == 2:
                _wait(in_flight.popleft(), bar)
        while in_flight:
            _wait(in_flight.popleft(), bar)


def _wait(futures, bar):
    for future in futures:
        future.result()  # raises what the task raised
    bar.update(1)


def auto_jobs(patch):
    """Default ``n_jobs``: the BLAS thread count for patches of at least
    ``THREADS_FROM_PIXELS`` pixels, else 1.

    Examples
    --------
    >>> auto_jobs((1, 61))
    1
    """
    return blas_threads() if patch[0] * patch[1] >= THREADS_FROM_PIXELS else 1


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
    """What every chunk needs; one method per projection route."""

    def __init__(self, image, rows, cols, patch, step, bases, scorers, selected, refine,
                 dtype):
        self.image, self.rows, self.cols = image, rows, cols
        self.patch, self.step = patch, step
        self.bases, self.scorers = bases, scorers
        self.selected, self.refine, self.dtype = selected, refine, dtype
        self.windows = sliding_window_view(image, patch)[::step[0], ::step[1]]
        # ||y - mean||^2 = sum z^2 below this is rounding: the patch is flat
        scale = 100 * np.finfo(dtype).eps * np.abs(image).max()
        self.flat_energy = patch[0] * patch[1] * scale**2
        self._spectra = {}

    def _first_pass(self, k, z, energy, out):
        """The alpha search's pass over one block of projections (timed)."""
        started = time.perf_counter()
        stage = self.scorers[k].first_pass(np.square(z, dtype=np.float64), refine=self.refine,
                                           energy=energy)
        out.seconds["search"].append(time.perf_counter() - started)
        return stage

    def _finish(self, k, stages, chunk, mask, out, energy):
        """End the alpha search of one chunk for PSF k and store its scores (timed)."""
        started = time.perf_counter()
        scores = self.scorers[k].finish(stages, refine=self.refine)
        out.store(k, chunk[0], chunk[1], mask, scores, energy <= self.flat_energy)
        out.seconds["search"].append(time.perf_counter() - started)

    def _block(self, chunk):
        r0, r1 = chunk
        mask = self.selected[r0:r1]
        n_pixels = self.patch[0] * self.patch[1]
        block = self.windows[r0:r1][mask].reshape(-1, n_pixels).astype(self.dtype, copy=False)
        return block, mask

    def gemm_work(self, chunk, out):
        """The tasks scoring one chunk, one per PSF, on the chunk's patches copied once."""
        block, mask = self._block(chunk)
        centred = block - block.mean(axis=1, keepdims=True, dtype=np.float64)
        energy = np.einsum("ij,ij->i", centred, centred, dtype=np.float64)
        return [functools.partial(self._gemm_psf, k, chunk, block, mask, energy, out)
                for k in range(len(self.bases))]

    def _gemm_psf(self, k, chunk, block, mask, energy, out):
        stages = []
        for lo in range(0, len(block), PASS_ROWS):
            started = time.perf_counter()
            z = block[lo:lo + PASS_ROWS] @ self.bases[k]
            out.seconds["projection"].append(time.perf_counter() - started)
            stages.append(self._first_pass(k, z, energy[lo:lo + PASS_ROWS], out))
        self._finish(k, stages, chunk, mask, out, energy)

    def _region(self, chunk):
        r0, r1 = chunk
        return self.image[self.rows[r0]:self.rows[r1 - 1] + self.patch[0],
                          self.cols[0]:self.cols[-1] + self.patch[1]].astype(self.dtype)

    def fft_shape(self, chunks):
        tallest = max(r1 - r0 for r0, r1 in chunks) + self.patch[0] - 1
        width = len(self.cols) + self.patch[1] - 1
        return tuple(fft.next_fast_len(s, real=True) for s in (tallest, width))

    def basis_spectra(self, k, chunks):
        return engine.basis_spectra(self.bases[k], self.patch, self.fft_shape(chunks))

    def fft_chunk(self, k, spectra, chunk, out, workers=None):
        r0, r1 = chunk
        mask = self.selected[r0:r1]
        region = self._region(chunk)
        started = time.perf_counter()
        z = engine.project_windows(region, spectra, self.patch, workers=workers)
        z = z.reshape(r1 - r0, len(self.cols), -1)[mask]
        out.seconds["projection"].append(time.perf_counter() - started)
        energy = _window_energy(region, self.patch)[mask]
        self._finish(k, [self._first_pass(k, z, energy, out)], chunk, mask, out, energy)

    def faster_route(self, chunks):
        """Time both projections of PSF 0 on the first chunk; the FFT pays its spectra once."""
        block, _ = self._block(chunks[0])
        started = time.perf_counter()
        _ = block @ self.bases[0]
        gemm = time.perf_counter() - started
        started = time.perf_counter()
        spectra = self.basis_spectra(0, chunks)
        setup = time.perf_counter() - started
        started = time.perf_counter()
        engine.project_windows(self._region(chunks[0]), spectra, self.patch,
                               workers=blas_threads())
        per_chunk = time.perf_counter() - started
        return "fft" if per_chunk + setup / len(chunks) < gemm else "gemm"
