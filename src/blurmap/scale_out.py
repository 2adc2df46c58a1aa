"""Scale-out: images larger than memory as dask arrays, read tile by tile; batches on a cluster.

The method is local: once the decompositions exist, each patch is scored from its own pixels.
:func:`identify_dask` runs :func:`blurmap.identify`'s pipeline on a ``dask.array.Array``
without ever loading it whole:

1. the input checks (numeric type, no NaN, not constant) in one lazy pass;
2. the texture test band by band, the same bands of rows as :func:`blurmap.texture.edge_map`
   (so the edges are the same), each band counted into the patches it crosses;
3. the scores block by block of the patch grid: a task per block reads the pixels of its
   patches (whatever the chunks of the array, aligned with the step or not) and scores them
   with the decompositions, computed once beforehand and shared by every task (one node of
   the graph: one copy per worker);
4. the selection of the labels, as in memory.

The maps come back as numpy arrays in a :class:`BlurMap` (their size is the grid's, K times
for the scores), equal to those of the in-memory ``identify`` on the same image: labels
equal, costs to rounding (tested on chunkings not aligned with the step). The tasks run on
dask's current scheduler: threads by default, a ``distributed.Client``'s workers when one
is active. A family of priors (``local_smoothness``) has its members' decompositions made
beforehand, like the prior's. An 8-bit array gets the defaults for photographs as in
memory (:mod:`blurmap.eight_bit`): the noise floor block by block (:func:`dithered_lazily`,
each pixel's noise fixed by its place), the coarse scales on lazy block means
(:func:`block_means`) scored as dask arrays themselves. The fitted scene priors
(``scene_blur="auto"``, ``"sharpest"``) read the windows they are fitted on, a few hundred
to a few thousand, from the array (:func:`gathered_windows`), a pilot map first for
``"sharpest"``. Joint colour channels (``channels="joint"``) go to each task with the
luminance (:func:`lazy_float_channels`). Every option of :func:`blurmap.identify` gives the
in-memory map on a dask array.

:func:`run_batch` runs one task per image of a batch (``blurmap batch``) on threads, a local
cluster of processes or a remote ``distributed`` cluster, with the decompositions computed
once and scattered to the workers.
"""

import contextlib
import contextvars
import dataclasses
import os
import time
from collections import namedtuple
from pathlib import Path

import numpy as np
from skimage.feature import structure_tensor

from . import io
from .aperture import (
    TENSOR_REACH,
    ApertureEvidence,
    aperture_evidence,
    orientation_of_sums,
)
from .aperture import applies as aperture_applies
from .channels import score_joint, scored_psfs
from .checks import _native_float, _to_luminance
from .eight_bit import white_noise
from .execution import blas_limit
from .grid import PatchGrid
from .scoring import GridScores, score_checked, scored_priors
from .selection import select
from .texture import band_edges, default_min_edges, dynamic_range, edge_bands


def is_dask_array(image):
    """Whether ``image`` is a ``dask.array.Array`` (without importing dask otherwise)."""
    return type(image).__module__.split(".")[0] == "dask" and hasattr(image, "chunks")


def identify_dask(image, bank, *, grid, mask, channel_axis, method, scene_blur, search,
                  execution, cache, score_all, min_edges, sigma, aperture="auto",
                  colour=None):
    """:func:`blurmap.identify` on a dask array, with its checked options.

    Parameters
    ----------
    image : dask.array.Array
        2-D, or colour with ``channel_axis`` (luminance per block).
    bank, grid, mask, method, scene_blur, search, execution, cache, score_all
        As checked by :func:`blurmap.identify` (``grid`` of the image's shape, ``mask``
        per patch or None, ``cache`` resolved).
    min_edges, sigma
        The texture test's options.
    aperture : {"auto", True, False}, optional
        As in :func:`blurmap.identify`: each task reads its block with a margin of
        :data:`blurmap.aperture.TENSOR_REACH` pixels, so that the structure tensor, and so
        the ambiguous patches and their profile scores, are those of the whole image.
    colour : dask.array.Array, optional
        The float colour channels, channel first (:func:`lazy_float_channels`), scored
        jointly (``channels="joint"``, :func:`blurmap.channels.score_joint`); ``image``
        then gives the texture test and the aperture evidence, as in memory.

    Returns
    -------
    BlurMap
        ``timings`` has ``texture_s``, ``decompose_s`` and ``score_s`` (wall seconds),
        ``blocks``, the count of scoring tasks, and with ``colour`` ``channels``, their
        count.
    """
    import dask

    started = time.perf_counter()
    image = lazy_float_grey(image, channel_axis)
    scales = (largest_magnitude(image),  # of the whole image, for each block's flat test
              None if colour is None else
              [float(v) for v in dask.compute(abs(colour).max(axis=(1, 2)))[0]])
    t0 = time.perf_counter()
    if mask is None:
        mask = lazy_edge_mask(image, grid, min_edges=min_edges, sigma=sigma)
    texture_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    psfs = scored_psfs(bank, joint=colour is not None)
    for prior in scored_priors(scene_blur, grid.patch):  # every task finds them made
        cache.get_many(psfs, grid.patch, method, prior)
    decompose_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    wanted = np.ones(grid.shape, dtype=bool) if score_all else mask
    shared = dask.delayed(cache, pure=True)
    with_aperture = bool(aperture) and aperture_applies(bank, grid)
    blocks = [block for block in grid_blocks(grid, image.chunksize) if wanted[block].any()]
    tasks = []
    for block in blocks:
        outer, inner = _pixels(grid, block, image.shape,
                               reach=TENSOR_REACH if with_aperture else 0)
        tasks.append(dask.delayed(_score_block, pure=True)(
            image[outer], inner, bank, grid.patch, grid.step, wanted[block], mask[block],
            method, search, execution, shared, scene_blur, with_aperture, scales,
            None if colour is None else colour[(slice(None), *outer)]))
    scores = GridScores.empty(grid, len(bank), method=method, scene_blur=scene_blur,
                              log_alpha_grid=search.log_grid)
    evidence = _empty_evidence(grid, len(bank)) if with_aperture else None
    for block, (part, part_evidence) in zip(blocks, dask.compute(*tasks), strict=True):
        for name in ("cost", "log_alpha", "residual", "at_edge"):
            getattr(scores, name)[(slice(None), *block)] = getattr(part, name)
        scores.scored[block] = part.scored
        if scores.member is not None:
            scores.member[(slice(None), *block)] = part.member
        if evidence is not None:
            for name, values in part_evidence.arrays().items():
                getattr(evidence, name)[(Ellipsis, *block)] = values
    score_s = time.perf_counter() - t0
    timings = {"texture_s": texture_s, "decompose_s": decompose_s, "score_s": score_s,
               "blocks": len(blocks),
               **({} if colour is None else {"channels": int(colour.shape[0])})}
    bmap = select(scores, bank, mask=mask, timings=timings, aperture=evidence)
    bmap.timings["total_s"] = time.perf_counter() - started
    return bmap


def texture_counts(image, grid, *, sigma=1.0):
    """Canny edge pixels per patch of a dask image, band by band (:func:`edge_bands`).

    Examples
    --------
    >>> import dask.array as da
    >>> from blurmap.texture import edge_map
    >>> picture = np.random.default_rng(0).random((40, 30))
    >>> grid = PatchGrid.for_image(picture.shape, 10)
    >>> lazy = texture_counts(da.from_array(picture, chunks=7), grid)
    >>> bool(np.array_equal(lazy, grid.count_in_patches(edge_map(picture))))
    True
    """
    import dask

    low, high = dynamic_range(_Rows(image))
    bands = edge_bands(image.shape[0], sigma=sigma)
    tasks = [dask.delayed(_band_edges, pure=True)(image[lo:hi], (top, bottom, lo, hi), low,
                                                  high, sigma)
             for top, bottom, lo, hi in bands]
    counts = np.zeros(grid.shape, dtype=np.int64)
    for (top, bottom, _, _), edges in zip(bands, dask.compute(*tasks), strict=True):
        counts += _counts_in_rows(grid, edges, top, bottom)
    return counts


BLOCK_PATCHES = 4096
"""Patches per scoring task, at least (one chunk of the in-memory scoring): fewer tasks
cost more in their setup than they gain in parallel."""
BLOCK_PIXELS = 1 << 24
"""Pixels per scoring task, at most, unless one chunk holds more (float64: 128 MiB; with the
aperture evidence's structure tensor about 8 times that). On a 20000 x 20000 image, 4 Mpx
blocks took 30 % less memory (729 against 1046 MiB) and 1.5 to 2 times the time."""


def grid_blocks(grid, chunks):
    """Blocks of the patch grid (``np.s_`` pairs of slices): whole image chunks, grown to
    about :data:`BLOCK_PATCHES` patches within :data:`BLOCK_PIXELS` pixels."""
    per_block = [max(1, int(round(c / s))) for c, s in zip(chunks, grid.step, strict=True)]
    while (per_block[0] * per_block[1] < BLOCK_PATCHES
           and (per_block[0] < len(grid.rows) or per_block[1] < len(grid.cols))):
        grown = [min(2 * n, size) for n, size in zip(per_block, grid.shape, strict=True)]
        if np.prod([n * s for n, s in zip(grown, grid.step, strict=True)]) > BLOCK_PIXELS:
            break
        per_block = grown
    return [(slice(i, min(i + per_block[0], len(grid.rows))),
             slice(j, min(j + per_block[1], len(grid.cols))))
            for i in range(0, len(grid.rows), per_block[0])
            for j in range(0, len(grid.cols), per_block[1])]


def _pixels(grid, block, shape, *, reach=0):
    """The pixels of the patches of a block of the grid with ``reach`` more on each side
    (within the image), and where the block's own lie in them."""
    rows, cols = grid.rows[block[0]], grid.cols[block[1]]
    inner = [(int(rows[0]), int(rows[-1]) + grid.patch[0]),
             (int(cols[0]), int(cols[-1]) + grid.patch[1])]
    outer = [(max(0, a - reach), min(n, b + reach)) for (a, b), n in zip(inner, shape,
                                                                          strict=True)]
    return (tuple(slice(a, b) for a, b in outer),
            tuple(slice(a - o, b - o) for (a, b), (o, _) in zip(inner, outer, strict=True)))


def _score_block(pixels, inner, bank, patch, step, wanted, mask, method, search, execution,
                 cache, scene_blur, with_aperture, scales, colour=None):
    """The scores of a block's patches (of its colour channels jointly, if given) and, if
    asked, their aperture evidence."""
    outer = _native_float(np.asarray(pixels))
    image = outer[inner]
    grid = PatchGrid.for_image(image.shape, patch, step=step)
    if execution.workers is None:  # the tasks are the parallelism: one thread each
        execution = dataclasses.replace(execution, workers=1)

    def score(image, bank, grid, mask, scene_blur=scene_blur):
        return score_checked(image, bank, grid, mask, method=method, search=search,
                             execution=execution, cache=cache, scene_blur=scene_blur)

    with blas_limit(1):
        if colour is None:
            scores = score_checked(image, bank, grid, wanted, method=method, search=search,
                                   execution=execution, cache=cache, scene_blur=scene_blur,
                                   flat_scale=scales[0])
        else:
            channels = [c[inner] for c in _native_float(np.asarray(colour))]
            scores = score_joint(channels, bank, grid, wanted, method=method, search=search,
                                 execution=execution, cache=cache, scene_blur=scene_blur,
                                 flat_scales=scales[1])
        if not with_aperture:
            return scores, None
        tensor = [t[inner] for t in structure_tensor(outer, sigma=1.0, mode="nearest",
                                                      order="rc")]
        orientations = orientation_of_sums(*(grid.sum_in_patches(t) for t in tensor))
        return scores, aperture_evidence(image, bank, grid, mask & scores.scored,
                                         score=score, scene_blur=scene_blur,
                                         orientations=orientations)


def _empty_evidence(grid, n_psfs):
    shape = (n_psfs, *grid.shape)
    return ApertureEvidence(coherence=np.zeros(grid.shape), angle=np.zeros(grid.shape),
                            ambiguous=np.zeros(grid.shape, dtype=bool),
                            cost=np.full(shape, np.nan), log_alpha=np.full(shape, np.nan),
                            length=np.zeros(grid.shape, dtype=np.int64))


def _band_edges(pixels, band, low, high, sigma):
    return band_edges(_native_float(np.asarray(pixels)), band, low, high, sigma=sigma)


def _counts_in_rows(grid, edges, top, bottom):
    """Edge pixels of the rows ``top:bottom`` (``edges``) in each patch of the grid."""
    table = np.zeros((edges.shape[0] + 1, edges.shape[1] + 1), dtype=np.int64)
    table[1:, 1:] = np.cumsum(np.cumsum(edges, axis=0), axis=1)
    start = np.clip(grid.rows, top, bottom) - top
    stop = np.clip(grid.rows + grid.patch[0], top, bottom) - top
    left, right = grid.cols, grid.cols + grid.patch[1]
    start, stop = start[:, None], stop[:, None]
    return table[stop, right] - table[start, right] - table[stop, left] + table[start, left]


def lazy_float_grey(image, channel_axis):
    """The checked float grey image of a dask array, lazily: what
    :func:`blurmap.checks.as_float_image` gives in memory (integers scaled to [0, 1],
    colour to its luminance), block by block.

    Raises
    ------
    TypeError, ValueError
        As :func:`blurmap.identify` on the array in memory (read in one lazy pass).

    Examples
    --------
    >>> import dask.array as da
    >>> from blurmap.checks import as_float_image
    >>> rgb = np.random.default_rng(0).integers(0, 256, (6, 8, 3), dtype=np.uint8)
    >>> lazy = lazy_float_grey(da.from_array(rgb, chunks=(3, 4, 3)), -1).compute()
    >>> bool(np.allclose(lazy, as_float_image(rgb, channel_axis=-1), atol=1e-15))
    True
    """
    grey = _lazy_grey(image, channel_axis)
    if grey.dtype != float_dtype(grey.dtype):  # a float grey image already: itself, so
        grey = grey.map_blocks(_native_float, dtype=float_dtype(grey.dtype))  # checked once
    checked_range(grey)
    return grey


def lazy_float_channels(image, channel_axis):
    """The float colour channels of a dask array, channel first, lazily: what
    :func:`blurmap.checks.as_float_channels` gives in memory (alpha dropped).

    Examples
    --------
    >>> import dask.array as da
    >>> from blurmap.checks import as_float_channels
    >>> rgba = np.random.default_rng(0).integers(0, 256, (6, 8, 4), dtype=np.uint8)
    >>> lazy = lazy_float_channels(da.from_array(rgba, chunks=(3, 4, 1)), -1).compute()
    >>> bool(np.array_equal(lazy, np.stack(as_float_channels(rgba, channel_axis=-1))))
    True
    """
    import dask.array as da

    channels = da.moveaxis(image, channel_axis, 0)
    channels = channels[:3] if channels.shape[0] == 4 else channels
    return channels.map_blocks(_native_float,
                               dtype=float_dtype(image.dtype))


def dithered_lazily(image, dither):
    """A dask image plus ``dither`` times :func:`blurmap.eight_bit.white_noise`, block by
    block: the pixels of :func:`blurmap.eight_bit.dithered` on the image in memory.

    Examples
    --------
    >>> import dask.array as da
    >>> from blurmap.eight_bit import dithered
    >>> picture = np.random.default_rng(0).random((9, 7))
    >>> lazy = dithered_lazily(da.from_array(picture, chunks=(4, 3)), 0.01).compute()
    >>> bool(np.array_equal(lazy, dithered(picture, 0.01)))
    True
    """
    return image.map_blocks(_dithered_block, dither=float(dither), shape=image.shape,
                            dtype=image.dtype, meta=np.empty((0,) * image.ndim,
                                                             dtype=image.dtype))


def _dithered_block(block, *, dither, shape, block_info=None):
    """A block plus its noise; channels first (``(C, H, W)``) take the noise of the
    stacked channels in memory, channel ``c``'s rows after the ``c`` channels before it."""
    location = [start for start, _ in block_info[0]["array-location"]]
    *channel, first_row, first_col = location
    height, width = shape[-2:]
    planes = block.reshape(-1, *block.shape[-2:])
    first_plane = channel[0] if channel else 0
    noise = np.stack([white_noise(plane.shape, origin=((first_plane + k) * height + first_row,
                                                       first_col), width=width)
                      for k, plane in enumerate(planes)]).reshape(block.shape)
    return block + dither * noise.astype(block.dtype, copy=False)


def block_means(image, factor):
    """Block means of a dask image, cropped to whole blocks, lazily (``factor`` by
    ``factor``): :func:`skimage.transform.downscale_local_mean` of the cropped image.

    Examples
    --------
    >>> import dask.array as da
    >>> from skimage.transform import downscale_local_mean
    >>> picture = np.random.default_rng(0).random((11, 9))
    >>> lazy = block_means(da.from_array(picture, chunks=5), 2).compute()
    >>> bool(np.allclose(lazy, downscale_local_mean(picture[:10, :8], (2, 2)), atol=1e-15))
    True
    """
    import dask.array as da

    rows, cols = (n // factor * factor for n in image.shape)
    cropped = image[:rows, :cols]
    chunks = tuple(max(factor, c // factor * factor) for c in cropped.chunksize)
    return da.coarsen(np.mean, cropped.rechunk(chunks), {0: factor, 1: factor})


def gathered_windows(image, grid, where):
    """The windows of the patches ``where`` of a dask image, read in one pass: ``(n, p1,
    p2)`` floats in raster order, ``grid.windows(image)[where]`` in memory. For the few
    patches a prior is fitted on (at most a few thousand), never the whole image.

    Examples
    --------
    >>> import dask.array as da
    >>> picture = np.random.default_rng(0).random((20, 30))
    >>> grid = PatchGrid.for_image(picture.shape, 5, step=3)
    >>> where = np.random.default_rng(1).random(grid.shape) < 0.3
    >>> lazy = gathered_windows(da.from_array(picture, chunks=7), grid, where)
    >>> bool(np.array_equal(lazy, grid.windows(picture)[where]))
    True
    """
    import dask

    (n1, n2), (rows, cols) = grid.patch, np.nonzero(where)
    pieces = [image[grid.rows[r]:grid.rows[r] + n1, grid.cols[c]:grid.cols[c] + n2]
              for r, c in zip(rows, cols, strict=True)]
    read = dask.compute(*pieces)
    dtype = float_dtype(image.dtype)
    return np.stack([_native_float(np.asarray(w)) for w in read]) if read else np.empty(
        (0, n1, n2), dtype=dtype)


def lazy_edge_mask(image, grid, *, min_edges=None, sigma=1.0):
    """The texture test's patches of a dask image (:func:`texture_counts` against
    ``min_edges``, default :func:`blurmap.texture.default_min_edges`):
    :func:`blurmap.texture.edge_mask` in memory, on checked options.

    Examples
    --------
    >>> import dask.array as da
    >>> from blurmap.texture import edge_mask
    >>> picture = np.random.default_rng(0).random((40, 30))
    >>> grid = PatchGrid.for_image(picture.shape, 10, step=5)
    >>> lazy = lazy_edge_mask(da.from_array(picture, chunks=9), grid, min_edges=20)
    >>> bool(np.array_equal(lazy, edge_mask(picture, grid, min_edges=20, sigma=1.0)))
    True
    """
    needed = default_min_edges(grid.patch) if min_edges is None else min_edges
    return texture_counts(image, grid, sigma=sigma) >= needed


def _lazy_grey(image, channel_axis):
    if image.dtype.kind not in "uif" or image.dtype == bool:
        raise TypeError(f"image must have an integer or float dtype, got {image.dtype}")
    if channel_axis is not None:
        import dask.array as da

        if image.ndim != 3:
            raise ValueError(f"channel_axis given but the image has shape {image.shape}")
        image = da.moveaxis(image, channel_axis, -1).rechunk({2: -1})
        single = image.dtype.kind == "f" and image.dtype.itemsize <= 4  # kept single
        image = image.map_blocks(_to_luminance, -1, drop_axis=2,
                                 dtype=np.float32 if single else np.float64)
    if image.ndim != 2:
        raise ValueError(f"image must be 2-D, got shape {image.shape}")
    return image


_CHECKED = contextvars.ContextVar("blurmap_checked_arrays", default=None)
"""The ranges of the dask arrays that passed :func:`checked_range` within one
:func:`checks_once`, by name (a dask array's name is the token of its graph)."""


@contextlib.contextmanager
def checks_once():
    """Within it, each dask array is checked once (one identification reads its image, its
    float conversion and its fits' windows without a check each); nested, the outer one's
    record holds."""
    token = _CHECKED.set({}) if _CHECKED.get() is None else None
    try:
        yield
    finally:
        if token is not None:
            _CHECKED.reset(token)


def checked_range(image):
    """``(low, high)`` of a dask array, checked (no NaN, no infinity, not constant): one
    lazy pass, none for an array that passed within the current :func:`checks_once`.

    Examples
    --------
    >>> import dask.array as da
    >>> checked_range(da.from_array(np.arange(6.0).reshape(2, 3), chunks=2))
    (0.0, 5.0)
    """
    import dask

    passed = _CHECKED.get()
    if passed is not None and image.name in passed:
        return passed[image.name]
    low, high = (float(v) for v in dask.compute(image.min(), image.max()))
    if not (np.isfinite(low) and np.isfinite(high)):
        raise ValueError("image has NaN or infinite pixels")
    if low == high:
        raise ValueError("image is constant: there is no texture to identify a blur from")
    if passed is not None:
        passed[image.name] = (low, high)
    return low, high


def largest_magnitude(image):
    """The largest absolute pixel of a checked image, of a dask array from its checks
    (:func:`checked_range`): the scale of the flat-patch test of the image in memory
    (``score_checked``'s ``flat_scale``)."""
    if is_dask_array(image):
        return max(abs(v) for v in checked_range(image))
    return float(np.abs(image).max())


def float_dtype(dtype):
    """The dtype :func:`blurmap.checks._native_float` gives an array of ``dtype``."""
    return _native_float(np.zeros(0, dtype)).dtype


class _Rows:
    """The float image of a dask array, read only where it is sliced (for
    :func:`dynamic_range`, which reads a regular lattice of it)."""

    def __init__(self, image):
        self.image, self.shape, self.size = image, image.shape, image.size

    def __getitem__(self, index):
        return _native_float(np.asarray(self.image[index]))

    def min(self):
        return float(self.image.min().compute())

    def max(self):
        return float(self.image.max().compute())


BatchReport = namedtuple("BatchReport", "done skipped failed text")
BatchReport.__doc__ = """What a batch did: the images done, skipped (done before) and failed
(``{name: reason}``), and a summary to print."""


def run_batch(paths, job, options, *, out, cache, scheduler="threads", address=None,
              workers=None, force=False, progress=True):
    """``job(path, options, out / path.stem, cache)`` for each image, one dask task each.

    Parameters
    ----------
    paths : sequence of Path
        The images; their stems name their result directories (so they must differ).
    job : callable
        Writes one image's results, ``summary.json`` last; importable by the workers.
    options
        Passed to ``job`` (picklable).
    out : path-like
        The batch's directory.
    cache : DecompositionCache
        Warmed with the decompositions the images need: scattered to every worker once.
    scheduler : {"threads", "processes", "distributed"}, optional
        Threads of this process, a local cluster of ``workers`` processes (one thread each),
        or the cluster whose scheduler is at ``address``.
    workers : int, optional
        Threads or processes of the local cluster; default the cores.
    force : bool, optional
        Redo the images whose ``summary.json`` is there (default: skip them).
    progress : bool, optional
        A tqdm bar over the images.

    Returns
    -------
    BatchReport
        Also written to ``out/batch.json``. An image that fails (unreadable, constant, too
        small) is reported with its reason; the others go on.
    """
    from distributed import Client, LocalCluster, as_completed
    from tqdm import tqdm

    out = Path(out)
    stems = [Path(p).stem for p in paths]
    repeated = sorted({s for s in stems if stems.count(s) > 1})
    if repeated:
        raise ValueError(f"images share a name, so would share a result directory: "
                         f"{', '.join(repeated)}")
    todo = [Path(p) for p in paths if force or not (out / Path(p).stem / "summary.json")
            .is_file()]
    skipped = [Path(p).name for p in paths if Path(p) not in todo]
    done, failed = [], {}
    if todo:
        with _client(Client, LocalCluster, scheduler, address, workers) as client:
            shared = client.scatter(cache, broadcast=True)
            futures = {client.submit(_guarded, job, path, options, out / path.stem, shared,
                                     pure=False): path for path in todo}
            for future in tqdm(as_completed(futures), total=len(futures), unit="image",
                               desc="blurmap batch", disable=None if progress else True):
                path = futures[future]
                reason = future.result()
                if reason is None:
                    done.append(path.name)
                else:
                    failed[path.name] = reason
    lines = [f"{len(paths)} images: {len(done)} done, {len(skipped)} skipped (done before), "
             f"{len(failed)} failed; results in {out}"]
    lines += [f"  failed: {name}: {reason}" for name, reason in sorted(failed.items())]
    out.mkdir(parents=True, exist_ok=True)
    io.write_json(out / "batch.json", {"done": done, "skipped": skipped, "failed": failed,
                                       "scheduler": scheduler})
    return BatchReport(done, skipped, failed, "\n".join(lines))


QUIET_CLUSTER = {"dashboard_address": ":0", "scheduler_kwargs": {"dashboard": False}}
"""Options of a ``distributed.LocalCluster``: no dashboard, and the scheduler's HTTP server
on a free port, so that two clusters on one machine (two batches) do not both ask for 8787
(``dashboard_address=None`` still serves it there)."""


def _client(client_class, cluster_class, scheduler, address, workers):
    if scheduler == "distributed":
        return client_class(address)
    count = workers or os.cpu_count() or 1
    if scheduler == "processes":
        cluster = cluster_class(n_workers=count, processes=True, threads_per_worker=1,
                                **QUIET_CLUSTER)
    elif scheduler == "threads":
        cluster = cluster_class(n_workers=1, processes=False, threads_per_worker=count,
                                **QUIET_CLUSTER)
    else:
        raise ValueError(f"scheduler must be threads, processes or distributed, got "
                         f"{scheduler!r}")
    return _ClusterClient(client_class(cluster), cluster)


class _ClusterClient:
    """A client and the local cluster it owns, closed together."""

    def __init__(self, client, cluster):
        self.client, self.cluster = client, cluster

    def __enter__(self):
        return self.client

    def __exit__(self, *exc):
        self.client.close()
        self.cluster.close()


def _guarded(job, path, options, out, cache):
    """None, or the one-line reason the job failed on this image."""
    try:
        job(path, options, out, cache)
    except Exception as err:  # noqa: BLE001 - one image's failure must not stop the batch
        message = str(err).splitlines()[0] if str(err) else ""
        return f"{type(err).__name__}: {message}" if message else type(err).__name__
    return None
