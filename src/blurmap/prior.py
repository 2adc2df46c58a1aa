"""The scene prior of eq. (3), fitted to the image: its scene blur, by maximum likelihood.

The paper's prior takes the sharp scene's first-order differences as white: a spectrum
``1 / lambda`` that natural photographs do not reach at pixel scale, where their own optics,
sensor and demosaicing have already smoothed them. The likelihood then explains the missing
fine detail by a blur, and a static region of a photograph reads as slightly moved or
defocused. The prior family of :mod:`blurmap.engine.decomposition` adds a scene blur ``s``
(the spectrum ``exp(-s^2 omega^2) / lambda``, the same eigenbasis, exact); here it is fitted
once per image: the ``s`` of a fixed grid of candidates that maximises the profile
likelihood of the image's textured patches, each at its best PSF and alpha.

Where the bank holds a no-blur PSF (a motion bank from 1 px), :func:`scene_spectrum`
goes further: it measures the whole spectrum of the scene (a
:class:`blurmap.engine.SceneSpectrum`) on the patches that read as sharp, so that a static
texture smoother or more oriented than the paper's prior is the "no blur" of its own image.
"""

from collections import namedtuple

import numpy as np
from scipy import fft, ndimage

from . import engine
from .bank import PSFBank
from .cache import resolve_cache
from .checks import _native_float, as_float_image, check_count
from .engine import SceneSpectrum, check_scene_blur
from .execution import Execution
from .grid import PatchGrid, as_pair
from .posterior import check_probability
from .posterior import no_blur_prior as label_prior_of_no_blur
from .scale_out import (
    float_dtype,
    gathered_windows,
    is_dask_array,
    largest_magnitude,
    lazy_edge_mask,
    lazy_float_grey,
)
from .scoring import AlphaSearch, check_patch_mask, score_checked
from .texture import edge_mask

SCENE_BLURS = tuple(round(0.1 * i, 1) for i in range(21))
"""The candidates of the fit, px: a fixed grid, so that the decompositions of each are
computed once and cached for every image."""
FIT_PATCHES = 400
"""Textured patches the fit uses at most, evenly spread over the image."""
FIT_MAX_PIXELS = 256
"""Larger patches are fitted on 15 x 15 ones: a decomposition costs ``N^3``, and the scene
blur is a property of the image, not of the patch size."""

MAX_SPECTRUM_PATCHES = 2000
"""Sharp patches the spectrum is measured on at most, evenly spread: its memory stays flat
in the image size."""
MIN_SHARP_PATCHES = 20
"""Sharp patches :func:`scene_spectrum` needs to measure a spectrum; with fewer it keeps
the scene blur of its pilot."""
NO_BLUR_PRIOR = 0.5
"""The prior probability of the no-blur PSF with which a pilot map tells the sharp patches."""
_SPECTRUM_FLOOR = 1e-3
"""The least spectrum kept, as a share of the noise's: where the sharp patches hold no more
than noise, the scene is taken to have next to nothing."""

SceneSpectrumFit = namedtuple("SceneSpectrumFit", "scene_blur pilot patches")
SceneSpectrumFit.__doc__ = """The prior to identify with (a SceneSpectrum, or the pilot's
prior where too few patches read as sharp), the pilot's prior and the count of sharp
patches the spectrum was measured on."""

SceneBlurFit = namedtuple("SceneBlurFit", "scene_blur candidates log_likelihood patches")
SceneBlurFit.__doc__ = """The fitted scene blur (px), the candidates evaluated (ascending),
the profile log-likelihood of each (nats, summed over the fit's patches) and the count of
patches."""


def fit_scene_blur(image, bank, *, patch, mask=None, candidates=SCENE_BLURS,
                   max_patches=FIT_PATCHES, method="exact", cache=True):
    """The prior's scene blur that makes the image most likely under the bank.

    Parameters
    ----------
    image : array_like or dask.array.Array, 2-D
        See :func:`blurmap.checks.as_float_image`; of a dask array only the windows of the
        chosen patches are read (after the texture test, band by band).
    bank : PSFBank
    patch : int or (int, int)
        The patch shape of the identification; 2-D patches of more than
        :data:`FIT_MAX_PIXELS` pixels are fitted on 15 x 15 ones.
    mask : ndarray of bool, image shape, optional
        Pixels the fit may use (patches wholly inside); default: the texture test's patches.
    candidates : sequence of float, optional
        Scene blurs tried, px (default :data:`SCENE_BLURS`, 0 to 2 px by 0.1).
    max_patches : int, optional
        Patches used at most, evenly spread over those of the mask.
    method : {"exact", "fourier"}, optional
    cache : bool, path or DecompositionCache, optional

    Returns
    -------
    SceneBlurFit

    Raises
    ------
    ValueError
        No textured patch to fit on, a bad candidate, a mask of another shape.

    Notes
    -----
    The profile likelihood of a patch is ``GL^(-(N-1)/2)`` at its best PSF and alpha
    (eq. 3); the sum of its log over the patches is maximised over the candidates by a
    coarse-to-fine search (every fourth, then the neighbours of the best at 2 and 1 steps),
    which evaluates about 10 of the 21 default candidates. Each candidate is a proper prior
    (the same data, the variance of the scene absorbed in alpha), so the likelihoods compare.

    Examples
    --------
    >>> from blurmap.simulation import blur
    >>> from blurmap.bank import gaussian_psf
    >>> rng = np.random.default_rng(0)
    >>> scene = blur(np.cumsum(np.cumsum(rng.normal(size=(140, 140)), 0), 1),
    ...              gaussian_psf(0.8))
    >>> fit = fit_scene_blur(scene, PSFBank.motion([1, 3, 5]), patch=(1, 31), cache=False)
    >>> 0.5 <= fit.scene_blur <= 1.1
    True
    """
    image = _float_image(image)
    if not isinstance(bank, PSFBank):
        raise TypeError(f"bank must be a PSFBank, got {type(bank).__name__}")
    candidates = _checked_candidates(candidates)
    check_count(max_patches, "max_patches", minimum=1)
    grid = PatchGrid.for_image(image.shape, fit_patch_shape(patch))
    chosen = _spread(_fit_mask(image, grid, mask), max_patches)
    if not chosen.any():
        raise ValueError("no textured patch to fit the scene blur on")
    cache = resolve_cache(cache)
    search, execution = AlphaSearch(), Execution()
    strip, strip_grid = _side_by_side(_windows_of(image, grid, chosen))
    scale = largest_magnitude(image)  # of the image, as where its windows lie

    def log_likelihood(scene_blur):
        scores = score_checked(strip, bank, strip_grid, np.ones(strip_grid.shape, dtype=bool),
                               method=method, search=search, execution=execution,
                               cache=cache, scene_blur=scene_blur, flat_scale=scale)
        best = np.nanmin(scores.cost[:, scores.scored], axis=0)
        return float(-0.5 * (grid.n_pixels - 1) * best.sum())

    found = _coarse_to_fine(log_likelihood, len(candidates), candidates)
    order = sorted(found)
    best = max(order, key=lambda i: found[i])
    return SceneBlurFit(scene_blur=candidates[best],
                        candidates=np.array([candidates[i] for i in order]),
                        log_likelihood=np.array([found[i] for i in order]),
                        patches=int(chosen.sum()))


def scene_spectrum(image, pilot, *, no_blur_prior=NO_BLUR_PRIOR, channels=None):
    """The scene's spectrum, measured on the patches of the image that read as sharp.

    The patches of a pilot map whose most probable PSF is the bank's no-blur one, under a
    prior ``no_blur_prior`` for it (the other PSFs sharing the rest), are the image's
    sharpest regions. Their mean DCT power, less the noise the pilot found there, over the
    paper's ``1 / lambda`` is the :class:`blurmap.engine.SceneSpectrum` returned.
    ``identify(..., scene_blur="sharpest")`` measures it on a pilot under the fitted scene
    blur (:func:`fit_scene_blur`) and identifies again under it.

    Parameters
    ----------
    image : array_like or dask.array.Array, 2-D
        The image of the pilot map (see :func:`blurmap.checks.as_float_image`); of a dask
        array only the sharp patches' windows are read.
    pilot : BlurMap
        A raw map of ``image`` on 2-D patches, with a bank that has a no-blur PSF
        (:meth:`blurmap.PSFBank.no_blur`).
    no_blur_prior : float, optional
        In (0, 1): the prior of the no-blur PSF (0.5: as likely sharp as blurred).
    channels : list of array_like (or a channel-first dask array), 2-D each, optional
        The colour channels of a pilot identified on them jointly
        (``identify(..., channels="joint")``): the spectrum is measured on the sharp patches
        of every channel instead of ``image``'s (their noise is the pilot's, the channels'
        root mean square), as the channels' scores share the prior. Default: on
        ``image``.

    Returns
    -------
    SceneSpectrumFit
        ``scene_blur``: the SceneSpectrum, or the pilot's own prior where fewer than
        :data:`MIN_SHARP_PATCHES` patches read as sharp.

    Raises
    ------
    ValueError
        A bank without a no-blur PSF, 1-D patches, an image or a channel of another shape, a
        bad prior.

    Notes
    -----
    In the DCT-II basis of a patch the paper's prior, and any scene prior of this family,
    is diagonal: the mean square of a DCT coefficient over the sharp patches, less the
    noise variance, estimates the scene's spectrum at that mode. Its ratio to
    ``1 / lambda``, smoothed over 3 x 3 neighbouring modes, is the table of the
    SceneSpectrum, read at other grids' frequencies by interpolation. On motion scenes whose
    static background is smoother or more oriented than the paper's prior, more of the
    background reads as static (``benchmarks/results/prior.md``).

    Examples
    --------
    >>> from blurmap import identify
    >>> from blurmap.simulation import blur
    >>> from blurmap.bank import gaussian_psf
    >>> rng = np.random.default_rng(0)
    >>> scene = blur(np.cumsum(np.cumsum(rng.normal(size=(120, 120)), 0), 1),
    ...              gaussian_psf(0.8))
    >>> pilot = identify(scene, PSFBank.motion([1, 3, 5]), patch=(15, 15), step=7,
    ...                  scene_blur="auto", cache=False)
    >>> fit = scene_spectrum(scene, pilot)
    >>> fit.patches >= 20, type(fit.scene_blur).__name__
    (True, 'SceneSpectrum')
    """
    grid = pilot.grid
    image = _float_image(image)
    measured_on = [image] if channels is None else [_float_channel(c) for c in channels]
    if not measured_on:
        raise ValueError("channels must hold at least one channel")
    for c in [image, *measured_on]:
        if c.shape != grid.image_shape:
            raise ValueError(f"image of shape {c.shape} for a map of {grid.image_shape}")
    none = pilot.bank.no_blur()
    if not none:
        raise ValueError("a scene spectrum is measured on the patches the bank's no-blur PSF "
                         "explains best: this bank has none (a unit impulse)")
    if min(grid.patch) < 2:
        raise ValueError(f"a scene spectrum needs 2-D patches, got {grid.patch}")
    pilot = pilot.raw()  # the patches' own evidence, not a regularised map's marginals
    if len(none) < len(pilot.bank):
        weight = label_prior_of_no_blur(pilot.bank, no_blur_prior)
    else:  # no blur alone: every patch it scored is sharp
        check_probability(no_blur_prior)
        weight = np.ones(len(pilot.bank))
    prob = np.nan_to_num(pilot.posterior, nan=-1.0) * weight[:, None, None]
    residual = pilot.scores.residual[none[0]]  # identical PSFs, identical scores
    sharp = pilot.estimated & np.isin(np.argmax(prob, axis=0), none) & np.isfinite(residual)
    sharp = _spread(sharp, MAX_SPECTRUM_PATCHES)
    if sharp.sum() < MIN_SHARP_PATCHES:
        return SceneSpectrumFit(scene_blur=pilot.scene_blur, pilot=pilot.scene_blur,
                                patches=int(sharp.sum()))
    noise = engine.noise_sigma(residual[sharp], grid.n_pixels)
    spectrum = measured_spectrum(np.concatenate([_windows_of(c, grid, sharp)
                                                 for c in measured_on]),
                                 noise_variance=float(np.median(noise)) ** 2)
    return SceneSpectrumFit(scene_blur=spectrum, pilot=pilot.scene_blur,
                            patches=int(sharp.sum()))


def measured_spectrum(windows, *, noise_variance=0.0):
    """The SceneSpectrum of a set of sharp patches: their mean DCT power, less the noise's,
    over ``1 / lambda``, smoothed over 3 x 3 neighbouring modes.

    Parameters
    ----------
    windows : ndarray, (n, p1, p2)
        The patches, ``p1, p2 >= 2``.
    noise_variance : float, optional
        The variance of their white noise (>= 0); the spectrum keeps at least a thousandth
        of it.

    Returns
    -------
    SceneSpectrum

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> walks = np.cumsum(np.cumsum(rng.normal(size=(400, 9, 9)), 1), 2)  # ~ 1 / omega^4
    >>> ratio = measured_spectrum(walks).ratio
    >>> bool(ratio[1, 1] > ratio[8, 8])
    True
    """
    windows = np.asarray(windows, dtype=np.float64)
    if windows.ndim != 3 or min(windows.shape[1:]) < 2 or len(windows) < 1:
        raise ValueError(f"windows must be (n, p1, p2) patches of at least 2 x 2, got shape "
                         f"{windows.shape}")
    if not (np.isfinite(noise_variance) and noise_variance >= 0):
        raise ValueError(f"noise_variance must be finite and >= 0, got {noise_variance!r}")
    centred = windows - windows.mean(axis=(1, 2), keepdims=True)
    power = np.mean(fft.dctn(centred, type=2, norm="ortho", axes=(1, 2)) ** 2, axis=0)
    floor = _SPECTRUM_FLOOR * max(noise_variance, 1e-12)
    eigenvalues = engine.laplacian_eigenvalues(power.shape)
    ratio = np.maximum(power - noise_variance, floor) * eigenvalues
    ratio[0, 0] = 0.5 * (ratio[0, 1] + ratio[1, 0])  # the constant: no prior at all
    return SceneSpectrum(np.maximum(ndimage.uniform_filter(ratio, size=3, mode="nearest"),
                                    floor * eigenvalues.max()))


def check_sharpest(bank, patch):
    """Whether ``identify(..., scene_blur="sharpest")`` can run, before any work.

    Parameters
    ----------
    bank : PSFBank
        It needs a no-blur PSF (:meth:`blurmap.PSFBank.no_blur`).
    patch : int or (int, int)
        2-D patches: the spectrum is measured on them.

    Raises
    ------
    ValueError
        Saying which need is not met.

    Examples
    --------
    >>> check_sharpest(PSFBank.motion([1, 3]), 15) is None
    True
    """
    if not bank.no_blur():
        raise ValueError("scene_blur='sharpest' needs a bank with a no-blur PSF (a unit "
                         "impulse, e.g. a motion of 1 px)")
    if min(as_pair(patch, "patch")) < 2:
        raise ValueError("scene_blur='sharpest' needs 2-D patches: a spectrum is measured on "
                         "them")


def fit_patch_shape(patch):
    """The patch shape of the fit for an identification with ``patch``."""
    shape = as_pair(patch, "patch")
    if min(shape) > 1 and shape[0] * shape[1] > FIT_MAX_PIXELS:
        return (15, 15)
    return shape


def _checked_candidates(candidates):
    values = [check_scene_blur(c) for c in np.atleast_1d(np.asarray(candidates, dtype=object))]
    if not values:
        raise ValueError("candidates must hold at least one scene blur")
    return sorted(set(values))


def _float_image(image):
    """The checked float image, lazily for a dask array (whose windows are read where
    needed, :func:`_windows_of`)."""
    return lazy_float_grey(image, None) if is_dask_array(image) else as_float_image(image)


def _float_channel(channel):
    """A colour channel as floats, lazily for a dask array: a constant one is kept (its
    windows measure no spectrum, as its patches carry no likelihood)."""
    if is_dask_array(channel):
        return channel.map_blocks(_native_float, dtype=float_dtype(channel.dtype))
    channel = _native_float(np.asarray(channel))
    if not np.isfinite(channel).all():
        raise ValueError("image has NaN or infinite pixels")
    return channel


def _windows_of(image, grid, where):
    """The windows of the patches ``where``, (n, p1, p2) in raster order."""
    return gathered_windows(image, grid, where) if is_dask_array(image) else \
        grid.windows(image)[where]


def _side_by_side(windows):
    """Windows side by side in one image, with the grid of their patches: each scored
    on its own pixels, as in the image they came from."""
    count, n1, n2 = windows.shape
    strip = np.ascontiguousarray(windows.transpose(1, 0, 2).reshape(n1, count * n2))
    return strip, PatchGrid.for_image(strip.shape, (n1, n2), step=(n1, n2))


def _fit_mask(image, grid, mask):
    if mask is None and is_dask_array(image):
        return lazy_edge_mask(image, grid)
    if mask is None:
        return edge_mask(image, grid, min_edges=None, sigma=1.0)
    mask = np.asarray(mask)
    if mask.shape != grid.image_shape:
        raise ValueError(f"mask of shape {mask.shape} is not a pixel mask of the image "
                         f"{grid.image_shape}")
    return check_patch_mask(mask, grid)


def _spread(mask, count):
    """At most ``count`` of the True patches of ``mask``, evenly spread in raster order."""
    where = np.flatnonzero(mask)
    if len(where) > count:
        where = where[np.unique(np.linspace(0, len(where) - 1, count).round().astype(int))]
    out = np.zeros(mask.shape, dtype=bool)
    out.flat[where] = True
    return out


def _coarse_to_fine(evaluate, size, candidates):
    """``{index: evaluate(candidates[index])}`` over every fourth index, then the neighbours
    of the best at distances 2 and 1."""
    found = {}

    def visit(index):
        if 0 <= index < size and index not in found:
            found[index] = evaluate(candidates[index])

    for index in range(0, size, 4):
        visit(index)
    visit(size - 1)
    for distance in (2, 1):
        best = max(found, key=found.get)
        visit(best - distance)
        visit(best + distance)
    return found
