"""Blurs wider than the patch: identification on a pyramid of block means, coarsest first.

A PSF much wider than the patch leaves the patch little to tell it by: a 21 x 21 patch holds
a few edges of a Gaussian blur of 6 px, and its neighbours in the bank explain them almost as
well (the raw map of such images is biased and spread). On the image of ``f x f`` block means
the same blur is ``f`` times narrower and the patch ``f`` times wider in scene terms; the
8 x 8 blocks of JPEG, whose quantisation the model reads as sharp detail, shrink too.

Every PSF has a range of scales where it is identified best: at scale ``f`` (the image of
``f x f`` block means; 1, 2, 4, ...) the PSFs whose spread (the larger standard deviation of
their marginals) lies between half of and once ``f * SPREAD_OF_PATCH * side`` px, the side
being the patch's shorter one; the coarsest scale also takes every wider PSF, the finest every
narrower one. :func:`identify_scales` reads the patches that pass the full-resolution texture
test coarsest scale first, with the whole bank downscaled by area (the values keep their
full-resolution meaning): a patch takes the label of the coarsest scale whose reading (at the
coarse patch centred nearest) is a PSF of that scale's range and whose calibrated posterior
puts more than half its mass on that range; the others are read at full resolution. Each
decision compares the likelihoods of one image for every PSF of the bank, and the costs a
map keeps are those of the scale that decided. A coarse scale reads its image under the prior
of block means (:func:`block_mean_scene_blur`: the paper's prior seen through the box of
the block means, a scene blur of 0.25 to 0.31 px of the scale), so that wide blurs are not
read one step too wide. The scales change how a patch is read, not
which patches are: flat regions read as wide blurs at every coarse scale, so only the patches
textured at full resolution are estimated.
"""

import functools

import numpy as np
from skimage.transform import downscale_local_mean

from .bank import PSFBank, _overlap_matrix
from .engine import LocalSmoothness, SceneSpectrum
from .grid import PatchGrid, as_pair
from .scale_out import block_means, is_dask_array, lazy_edge_mask
from .scoring import GridScores
from .selection import select
from .texture import edge_mask

SPREAD_OF_PATCH = 0.1
"""The widest spread (px of the scale) a scale is trusted with, per pixel of the patch's
shorter side (its length for a 1-row or 1-column patch): 2.1 px for 21 x 21 patches, where a
Gaussian's 4-sigma support is the patch."""
LADDER = 2
"""Ratio of two successive scales."""
_FIT_FREQUENCIES = 64  # per axis, over (0, pi): the grid of the scene blur's fit


@functools.cache
def block_mean_scene_blur(factor):
    """The prior's scene blur (px of the scale) that stands for ``factor x factor`` block
    means of a scene under the paper's prior.

    A coarse scale's scene is the block means of the full-resolution one. If that follows
    the paper's prior (white first-order differences, the spectrum ``1 / lambda``), the
    block means' spectrum is it seen through the ``f x f`` box and aliased onto the coarse
    grid: it falls below ``1 / lambda`` towards the coarse Nyquist frequency, to about a
    third (``1 / lambda - 1 / 6`` along one axis as ``f`` grows). Read with the paper's prior
    the missing detail is taken for blur, and wide Gaussians read one bank step too wide.
    This is the scene blur ``s`` whose spectrum ``exp(-s^2 omega^2) / lambda`` is nearest
    that one: least squares on the log of their ratio over the coarse frequencies (0.25 px
    for ``f = 2``, 0.30 for 4, 0.31 for 8; 0 for 1). Derived, not fitted to images.

    Examples
    --------
    >>> block_mean_scene_blur(1), round(block_mean_scene_blur(2), 2), round(
    ...     block_mean_scene_blur(4), 2)
    (0.0, 0.25, 0.3)
    """
    if factor == 1:
        return 0.0
    omega = (np.arange(_FIT_FREQUENCIES) + 0.5) * np.pi / _FIT_FREQUENCIES
    rows, cols = np.meshgrid(omega, omega, indexing="ij")
    spectrum = np.zeros(rows.shape)
    for a in range(factor):  # the aliases of each coarse frequency on the fine grid
        for b in range(factor):
            fine_rows, fine_cols = (rows + 2 * np.pi * a) / factor, (cols + 2 * np.pi * b) / factor
            spectrum += _box_response(fine_rows, factor) * _box_response(fine_cols, factor) / (
                _lambda(fine_rows) + _lambda(fine_cols))
    log_ratio = np.log(spectrum * (_lambda(rows) + _lambda(cols)))
    log_ratio -= log_ratio[0, 0]
    squared = rows ** 2 + cols ** 2
    return float(np.sqrt(max(-np.sum(log_ratio * squared) / np.sum(squared ** 2), 0.0)))


def _lambda(omega):
    return 2.0 - 2.0 * np.cos(omega)


def _box_response(omega, width):
    """``|mean of exp(-i j omega) over j < width|^2``: the power response of a box."""
    return np.abs(np.exp(-1j * np.outer(np.arange(width), omega.ravel())).mean(axis=0)
                  ).reshape(omega.shape) ** 2


def coarse_scene_blur(scene_blur, factor):
    """The scene blur of the scale ``factor`` for the identification's ``scene_blur``: the
    full-resolution one in the scale's pixels, with :func:`block_mean_scene_blur` in
    quadrature; ``"auto"`` is fitted on each scale's image; a scene spectrum (given, or
    ``"sharpest"``) holds at full resolution only, the coarse scales reading their block
    means under :func:`block_mean_scene_blur`.

    A family of priors (:class:`blurmap.engine.LocalSmoothness`) keeps its members' law,
    knee and price around its base's coarse scene blur, in the scale's own pixels (a
    coarse patch has the pixels of a full-resolution one, so it pays the same price).

    Examples
    --------
    >>> coarse_scene_blur(0.0, 1), coarse_scene_blur("auto", 4)
    (0.0, 'auto')
    >>> family = LocalSmoothness(0.0, exponents=(2.0,), price=0.3, knee=0.2)
    >>> coarse_scene_blur(family, 2) == LocalSmoothness(block_mean_scene_blur(2),
    ...                                                 exponents=(2.0,), price=0.3, knee=0.2)
    True
    """
    if isinstance(scene_blur, LocalSmoothness):
        return scene_blur if factor == 1 else LocalSmoothness(
            coarse_scene_blur(scene_blur.base, factor), exponents=scene_blur.exponents,
            price=scene_blur.price, knee=scene_blur.knee)
    if scene_blur == "sharpest" or isinstance(scene_blur, SceneSpectrum):
        # a spectrum of full-resolution patches: block means have their own
        return scene_blur if factor == 1 else block_mean_scene_blur(factor)
    if isinstance(scene_blur, str):
        return scene_blur
    return float(np.hypot(scene_blur / factor, block_mean_scene_blur(factor)))


def psf_spread(psf):
    """The larger standard deviation (px) of a PSF's row and column marginals.

    Examples
    --------
    >>> float(psf_spread(np.ones((1, 4)) / 4)) == float(np.std(np.arange(4)))
    True
    """
    psf = np.asarray(psf, dtype=np.float64)
    psf = psf / psf.sum()
    spreads = []
    for axis in (0, 1):
        marginal = psf.sum(axis=1 - axis)
        position = np.arange(len(marginal))
        mean = marginal @ position
        spreads.append(np.sqrt(marginal @ (position - mean) ** 2))
    return float(max(spreads))


def downscale_psf(psf, factor):
    """``psf`` integrated over pixels ``factor`` times larger, centre on centre.

    Examples
    --------
    >>> downscale_psf(np.ones((1, 4)) / 4, 2).round(3).tolist()
    [[0.5, 0.5]]
    """
    psf = np.asarray(psf, dtype=np.float64)
    if factor == 1:
        return psf / psf.sum()
    axes = []
    for n in psf.shape:
        width = int(np.ceil(n / factor - 1e-9))
        size = max(width, 1)
        edges = (np.arange(n + 1) - n / 2) / factor
        axes.append(_overlap_matrix(size, (size - 1) / 2, edges))
    small = axes[0] @ psf @ axes[1].T
    return small / small.sum()


def downscale_bank(bank, factor):
    """The bank with every PSF downscaled by ``factor`` (each channel's too); values, units
    and families kept."""
    channels = None if bank.channel_psfs is None else [
        [downscale_psf(p, factor) for p in psfs] for psfs in bank.channel_psfs]
    return PSFBank([downscale_psf(p, factor) for p in bank], bank.values, unit=bank.unit,
                   name=bank.name, descriptions=bank.descriptions, families=bank.families,
                   channel_psfs=channels)


def widest_trusted(patch):
    """:data:`SPREAD_OF_PATCH` times the patch's shorter side (its length if 1-D), px."""
    rows, cols = as_pair(patch, "patch")
    side = max(rows, cols) if min(rows, cols) == 1 else min(rows, cols)
    return SPREAD_OF_PATCH * side


def scale_factors(bank, patch):
    """The scales ``1, 2, 4, ...`` the bank needs: up to the first whose trusted range holds
    its widest PSF.

    Examples
    --------
    >>> scale_factors(PSFBank.gaussian([1, 2, 4, 8]), 21)
    (1, 2, 4)
    """
    widest = max(psf_spread(p) for p in bank)
    factors = [1]
    while widest > factors[-1] * widest_trusted(patch):
        factors.append(factors[-1] * LADDER)
    return tuple(factors)


def check_factors(factors):
    """Scales as increasing distinct ints >= 1 starting at 1, or a ValueError."""
    try:
        values = sorted({int(f) for f in factors})
        exact = all(float(f) == int(f) for f in factors)
    except (TypeError, ValueError):
        raise ValueError(f"scales must be 'auto' or integers, got {factors!r:.60}") from None
    if not exact or not values or values[0] != 1:
        raise ValueError(f"scales must be integers starting at 1, got {factors!r:.60}")
    return tuple(values)


def identify_scales(image, bank, *, patch, step, factors, mask, identify_options,
                    fine_dither=0.0):
    """:func:`blurmap.identify` over the scales ``factors``, merged coarsest first.

    Parameters
    ----------
    image : ndarray or dask.array.Array, 2-D float (checked)
        A dask array's coarse scales are lazy block means (:func:`blurmap.scale_out.
        block_means`), each identified as a dask array.
    bank : PSFBank
    patch, step : (int, int)
        Of every scale, in its own pixels: a coarse scale's patches and steps are its factor
        times larger in the image.
    factors : tuple of int
        Checked scales, 1 first.
    mask : ndarray of bool (grid shape) or None
        The full-resolution patches to estimate (checked); default the texture test.
    identify_options : dict
        The other options of :func:`blurmap.identify`, for every scale.
    fine_dither : float, optional
        A white floor for the full-resolution reading only (``dither`` of its
        :func:`blurmap.identify`; :func:`blurmap.eight_bit.floor_on_coarse_scales`).

    Returns
    -------
    BlurMap
        On the full-resolution grid; ``scale`` gives the factor whose reading each patch
        took (0 where it was not estimated). ``alpha``, ``noise_sigma`` and the costs are
        those of that scale (``noise_sigma`` times the factor: the block mean of white noise
        divides it by the factor). The aperture evidence (``identify_options["aperture"]``)
        is that of the full-resolution patches.
    """
    from .identify import identify  # identify delegates here

    grid = PatchGrid.for_image(image.shape, patch, step=step)
    spread = np.array([psf_spread(p) for p in bank])
    trusted = widest_trusted(patch)
    textured = _full_resolution_mask(image, grid, mask)
    merged = GridScores.empty(grid, len(bank))
    scale = np.zeros(grid.shape, dtype=np.int64)
    timings = {}
    for factor in sorted(factors, reverse=True)[:-1]:
        small = _downscaled(image, factor)
        if min(s - p for s, p in zip(small.shape, patch, strict=True)) < 0:
            continue
        coarse_grid = PatchGrid.for_image(small.shape, patch, step=step)
        index = _nearest_patches(coarse_grid, grid, factor)
        options = {**identify_options, "aperture": False, "scene_blur": coarse_scene_blur(
            identify_options["scene_blur"], factor)}
        coarse = identify(small, downscale_bank(bank, factor), patch=patch, step=step,
                          mask=_needed(coarse_grid, index, textured & (scale == 0)), **options)
        timings[f"scale_{factor}_s"] = coarse.timings["total_s"]
        # the PSFs this scale is trusted with: wider than the next finer scale's range, and
        # within its own unless it is the coarsest
        own = spread > factor / LADDER * trusted
        if factor != max(factors):
            own &= spread <= factor * trusted
        label = coarse.label[index]
        likely = np.nansum(coarse.posterior[own], axis=0)[index] > 0.5
        claim = (scale == 0) & textured & (label >= 0) & own[np.maximum(label, 0)] & likely
        _copy_scores(merged, coarse.scores, index, claim, factor)
        scale[claim] = factor
    fine = identify(image, bank, patch=patch, step=step, mask=textured & (scale == 0),
                    dither=fine_dither, **identify_options)
    timings["scale_1_s"] = fine.timings["total_s"]
    claim = fine.estimated
    _copy_scores(merged, fine.scores, np.ix_(np.arange(len(grid.rows)),
                                             np.arange(len(grid.cols))), claim, 1)
    scale[claim] = 1
    timings["total_s"] = sum(timings.values())
    if "sharp_patches" in fine.timings:  # the full-resolution reading's measured spectrum
        timings["sharp_patches"] = fine.timings["sharp_patches"]
    # the aperture evidence of the full-resolution patches: the merged scores are theirs
    bmap = select(merged, bank, mask=scale > 0, timings=timings, aperture=fine.aperture)
    bmap.scale = scale
    return bmap


def _downscaled(image, factor):
    """Block means of the image, cropped to whole blocks (lazily for a dask array)."""
    if is_dask_array(image):
        return block_means(image, factor)
    rows, cols = (n // factor * factor for n in image.shape)
    return downscale_local_mean(image[:rows, :cols], (factor, factor))


def _needed(coarse_grid, index, wanted):
    """The coarse patches nearest to the ``wanted`` full-resolution ones."""
    needed = np.zeros(coarse_grid.shape, dtype=bool)
    rows, cols = np.broadcast_arrays(*index)
    needed[rows[wanted], cols[wanted]] = True
    return needed


def _nearest_patches(coarse_grid, grid, factor):
    """Index (rows, cols; ``np.ix_`` form) of the coarse patch centred nearest each
    full-resolution patch centre."""
    index = []
    for here, there in zip(grid.centres(), coarse_grid.centres(), strict=True):
        in_coarse = (here - (factor - 1) / 2) / factor  # in coarse pixels
        index.append(np.argmin(np.abs(in_coarse[:, None] - there[None, :]), axis=1))
    return np.ix_(*index)


def _copy_scores(merged, scores, index, claim, factor):
    for name in ("cost", "log_alpha", "at_edge"):
        getattr(merged, name)[:, claim] = getattr(scores, name)[(slice(None), *index)][:, claim]
    # S is the squared residual: the noise of a block mean is the factor times smaller
    merged.residual[:, claim] = scores.residual[(slice(None), *index)][:, claim] * factor ** 2
    if scores.member is not None:  # a family's member at each scale (the same law)
        if merged.member is None:
            merged.member = np.full(merged.cost.shape, -1, dtype=np.int64)
        merged.member[:, claim] = scores.member[(slice(None), *index)][:, claim]
    merged.scored[claim] = True
    merged.method = scores.method
    merged.scene_blur = scores.scene_blur
    merged.log_alpha_grid = scores.log_alpha_grid


def _full_resolution_mask(image, grid, mask):
    """The texture test's patches, or ``mask``."""
    if mask is None and is_dask_array(image):
        return lazy_edge_mask(image, grid)
    return edge_mask(image, grid, min_edges=None, sigma=1.0) if mask is None else mask
