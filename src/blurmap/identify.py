"""Local blur identification over an image: the whole job, in five steps.

image -> checks -> mask of the patches to estimate (the texture test by default) -> scores of
every PSF (:mod:`blurmap.scoring`) -> one label per patch (:mod:`blurmap.selection`) -> the
:class:`BlurMap`.
"""

import dataclasses
import functools
import numbers
import time
import warnings

import numpy as np

from .aperture import aperture_evidence
from .aperture import applies as aperture_applies
from .bank import PSFBank
from .cache import DecompositionCache, resolve_cache
from .channels import channel_banks, channel_mode, score_joint
from .checks import as_float_channels, as_float_image, check_choice
from .eight_bit import (
    check_dither,
    default_dither,
    default_scales,
    dithered,
    floor_on_coarse_scales,
)
from .engine import (
    METHODS,
    SMOOTHNESS_PRICE,
    LocalSmoothness,
    SceneSpectrum,
    check_price,
    check_prior,
)
from .execution import Execution
from .grid import PatchGrid
from .multiscale import check_factors, identify_scales, scale_factors
from .prior import check_sharpest, fit_scene_blur, scene_spectrum
from .scale_out import (
    checks_once,
    dithered_lazily,
    identify_dask,
    is_dask_array,
    lazy_edge_mask,
    lazy_float_channels,
    lazy_float_grey,
)
from .scoring import (
    DEFAULT_ALPHA_PER_DECADE,
    DEFAULT_ALPHA_RANGE,
    AlphaSearch,
    check_patch_mask,
    check_route,
    score_checked,
)
from .selection import select
from .texture import check_texture_options, edge_mask

SCENE_PRIOR_FITS = ("auto", "sharpest")
"""The scene priors ``identify`` fits to the image: a scene blur, or a whole spectrum."""
_UNSET = object()  # the deprecated arguments: told apart from an explicit None


def identify(image, bank, *, patch, step=None, overlap=None, mask=None, score_all=False,
             method="exact", scene_blur=0.0, local_smoothness=False, scales=None,
             channel_axis=None, channels=None, aperture="auto", dither=None,
             alpha_range=DEFAULT_ALPHA_RANGE, alpha_per_decade=DEFAULT_ALPHA_PER_DECADE,
             refine_alpha=True, mode_tol=1e-7, dtype="float64", projection="auto",
             workers=None, cache=True, chunk_size=4096,
             progress=False, texture=_UNSET, min_edges=_UNSET, canny_sigma=_UNSET,
             score_rejected=_UNSET, n_jobs=_UNSET):
    """Identify, on each patch, the PSF of ``bank`` that best explains the image.

    On each patch ``y`` the label ``k`` and the SNR parameter ``alpha`` jointly minimise the
    generalized likelihood of eq. (3)-(4), the sharp patch being integrated out under a
    Gaussian prior on its gradients and the noise level fitted.

    Parameters
    ----------
    image : array_like or dask.array.Array
        2-D grey image, of any integer or float type (integers are scaled to [0, 1], floats
        kept with their precision); colour with ``channel_axis``. A dask array is read tile
        by tile, never whole, and gives the same map as the array in memory, the defaults
        for 8-bit images (several scales, the noise floor), the fitted scene priors
        (``"auto"``, ``"sharpest"``: their few hundred windows read from it) and joint
        colour channels included (:mod:`blurmap.scale_out`).
    bank : PSFBank or str
        The candidate PSFs, or a bank spec for :meth:`PSFBank.from_spec`.
    patch : int or (int, int)
        Patch shape (rows, cols); 1 x n and n x 1 patches are allowed.
    step : int or (int, int), optional
        Grid step; default the patch (no overlap).
    overlap : float in [0, 1), optional
        Overlap share between neighbouring patches, instead of ``step``.
    mask : ndarray of bool, optional
        Which patches to estimate: a boolean per patch (the grid's shape) or per pixel (the
        image's shape: the patches whose every pixel is True). Default: the paper's texture
        test, :func:`blurmap.texture_mask` with its defaults (patches with fewer Canny edge
        pixels than 2 % of their pixels carry no information on the PSF).
        ``np.ones(image.shape, bool)`` estimates every patch.
    score_all : bool, optional
        Also score the patches outside the mask (their ``cost`` is NaN otherwise: they are
        never projected); they still get no label. Patches whose pixels are all equal are
        never scored.
    method : {"exact", "fourier"}, optional
        "exact": valid convolution, no boundary assumption. "fourier": the same criterion
        under a periodic model of the patch (the paper's comparison).
    scene_blur : float, "auto", "sharpest", SceneSpectrum or LocalSmoothness, optional
        The blur (px, a Gaussian's sigma) of the sharp scene under the prior: 0, the
        default, is the paper's prior (white first-order differences); ``"auto"`` fits it to
        the image by maximum likelihood (:func:`blurmap.prior.fit_scene_blur`), for
        photographs, whose sharpest parts are never sharp to the pixel. Blur values are
        then relative to that sharpest level: with Gaussian PSFs the scene blur and the
        defocus are the same thing, and on an image blurred everywhere the fit takes part
        of the blur as the scene's own (see the README). ``"sharpest"``, for banks with a
        no-blur PSF: the whole spectrum of the scene, measured on the patches of a pilot map
        under ``"auto"`` that read as sharp (:func:`blurmap.prior.scene_spectrum`; the
        pilot doubles the time), for motion scenes whose static regions are smoother or
        more oriented than the paper's prior; use it with
        ``regularize(..., label_prior=0.5)``; with ``channels="joint"`` the pilot is
        joint and the spectrum is measured on every channel of its sharp patches. A
        :class:`blurmap.engine.SceneSpectrum`: that spectrum. Recorded in
        ``bmap.scene_blur``; ``bmap.timings["sharp_patches"]``: how many patches the
        spectrum was measured on (with fewer than :data:`blurmap.prior.MIN_SHARP_PATCHES`,
        the pilot's scene blur stays). A :class:`blurmap.engine.LocalSmoothness`: that family.
    local_smoothness : bool or float, optional
        True: each patch may take a scene smoother than the prior along its rows or its
        columns, at a price (:class:`blurmap.engine.LocalSmoothness` of the prior above, the
        pilot's excepted, at :data:`blurmap.engine.SMOOTHNESS_PRICE` nats per pixel
        difference, 45 on a 25 x 25 patch); a number: that price (1 is one nat per pixel
        difference, not True). For static textures smoother along one axis
        than the image's sharpest regions (fur, grain), which read as short motions along
        it: with ``scene_blur="sharpest"`` and
        :func:`blurmap.appearance.refine_with_appearance`, ``benchmarks/results/prior.md``
        (e). One scoring per member (five on 2-D patches; with ``"sharpest"`` about three
        times the time); with several scales each coarse scale's prior takes the same
        members and price (:func:`blurmap.multiscale.coarse_scene_blur`); with
        ``channels="joint"`` the channels of a patch share
        its member as they share its PSF, the price added to their mean cost as to one
        channel's (:func:`blurmap.channels.score_joint`); recorded in ``bmap.scene_blur``,
        the member of each patch in ``bmap.prior_member``.
    scales : None, 1, "auto" or sequence of int, optional
        1: the image at full resolution only. ``"auto"``: also on images of 2 x 2, 4 x 4, ...
        block means, as many as the bank's widest PSF needs
        (:func:`blurmap.multiscale.scale_factors`); a sequence gives the factors (1 first).
        Blurs much wider than the patch, and JPEG's blocks, are then read where they fit;
        see :mod:`blurmap.multiscale`. ``bmap.scale`` tells which scale decided each patch.
        ``mask`` (default the texture test) chooses the patches at full resolution; no
        ``score_all``. None (the default): ``"auto"`` for an 8-bit image (dtype uint8, as
        JPEG and most PNG files are read) with a bank of Gaussian or disk PSFs, 1 otherwise
        (:func:`blurmap.eight_bit.default_scales`), and 1 where several scales cannot be
        used (``score_all``, ``channels="joint"``).
    channel_axis : int, optional
        Axis of the colour channels.
    channels : {"luminance", "joint"}, optional
        With ``channel_axis``: "luminance" scores the luminance; "joint" scores every
        channel with a shared PSF, or with its own where the bank is chromatic
        (:meth:`PSFBank.chromatic`), and adds their evidence (:mod:`blurmap.channels`;
        three times the scoring). Default: "joint" for a chromatic bank, else
        "luminance". The texture test reads the luminance either way. No effect on a grey
        image, which a chromatic bank reads through its luminance PSFs (``bank.psfs``).
    aperture : {"auto", True, False}, optional
        The aperture problem (:mod:`blurmap.aperture`): a patch with one dominant
        orientation cannot tell apart the PSFs whose projections across it are alike (a
        motion along its edges and no motion), and eq. (3) on the whole patch reads its
        lack of variation along the edges as blur along them. Such patches of the mask are
        scored on their profile across the orientation instead (``bmap.ambiguous``), where
        those PSFs tie (in the posterior, each PSF scores as the best of those up to
        :data:`blurmap.aperture.EDGE_SOFTNESS` px wider: a static edge may be soft).
        ``"auto"`` (the default): where it applies, 2-D patches of at least 3 x 3 (at full
        resolution, with ``scales``) and a bank with two PSFs of the same
        projection onto some direction (motion; not Gaussian, disk or coded-aperture
        defocus, :func:`blurmap.aperture.applies`); True: the same, an error on 1-D
        patches; False: never.
    dither : float or None, optional
        Standard deviation of white Gaussian noise added to the image after the texture
        test and before scoring (seeded: the same image gives the same map); 0: none.
        Compressed files are not white-noise images: JPEG rounds away the small
        high-frequency coefficients, noise and detail alike, and the model reads the void
        as blur (small disks as wide ones); a known white floor above the rounding error
        restores the model's noise. None (the default): 0.015 for an 8-bit image (dtype
        uint8) with a bank of disks, 0.006 with a bank of Gaussians, 0 otherwise
        (:func:`blurmap.eight_bit.default_dither`; measured in
        ``benchmarks/results/multiscale.md`` and ``real_options.md``). The noise of a
        pixel depends on its place only (:func:`blurmap.eight_bit.white_noise`), so that a
        dask array gets the noise of the array in memory.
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
        at most ``mode_tol`` (their share of ``S`` comes from the patch's energy). 0
        projects every mode.
    dtype : {"float64", "float32"}, optional
        Type of the projections ``z = U^T y`` (the cost of the method); the alpha search
        stays in float64. float32 is faster, with costs that change by a few 1e-6 and labels
        that can differ on a few ambiguous patches.
    projection : {"auto", "gemm", "fft"}, optional
        Matrix products on copied patches, or FFT correlation of the image with the basis
        (dense grids, step 1, only). "auto" decides from the shapes with a cost model
        (:func:`blurmap.scoring.projection_costs`): the same call always takes the same
        route.
    workers : int, optional
        Threads sharing the PSFs of each chunk, the BLAS threads shared among them. Default:
        as many as the BLAS threads for patches of 256 pixels or more, 1 for smaller ones.
        While they run, BLAS is limited process-wide (see :data:`blurmap.execution.blas_limit`).
    cache : bool, path or DecompositionCache, optional
        Reuse per-PSF decompositions from disk (``$BLURMAP_CACHE`` or the user cache dir);
        False computes them in memory only.
    chunk_size : int, optional
        Patches scored at once; memory stays flat in the image size.
    progress : bool, optional
        Show a tqdm progress bar.
    texture, min_edges, canny_sigma, score_rejected, n_jobs
        Deprecated: ``texture=None`` is ``mask=np.ones(image.shape, bool)``; ``min_edges``
        and ``canny_sigma`` are the options of :func:`blurmap.texture_mask` (pass its result
        as ``mask``); ``score_rejected`` is ``score_all``; ``n_jobs`` is ``workers``.

    Returns
    -------
    BlurMap
        Its ``settings`` record whether the image had 8 bits (``regularize`` then applies
        its defaults for photographs), the scales and the dither used.

    Raises
    ------
    ValueError
        Bad image (NaN, constant, empty), patch larger than the image or under 2 pixels,
        step < 1, overlap outside [0, 1), a mask of another shape, an unknown method,
        dtype or projection, an option out of its range. Every argument is checked before
        any work.
    TypeError
        Image, bank, mask or an option of the wrong type.

    Notes
    -----
    With ``z = U_k^T y`` and ``w_i = alpha / (alpha + g_i)`` from the decomposition of PSF k,
    ``log GL = log(sum w_i z_i^2) - mean log w_i`` (eq. 3 and 7); all patches are scored by
    matrix products, chunk by chunk. Cost per PSF: about ``P N^2`` multiply-adds for P patches
    of N pixels. The labels are invariant to ``image -> a * image + b`` (``a > 0``), and so
    is the texture test.

    References
    ----------
    .. [1] P. Trouvé, F. Champagnat, G. Le Besnerais, J. Idier, "Single image local blur
       identification", IEEE ICIP 2011.

    Examples
    --------
    >>> from skimage import data
    >>> from blurmap.simulation import simulate
    >>> bank = PSFBank.motion(range(1, 6))
    >>> scene = data.camera()[::4, ::4] / 255.0
    >>> blurred, truth = simulate(scene, bank, layout="uniform:2", noise=0.005, seed=0)
    >>> bmap = identify(blurred, bank, patch=(1, 45), cache=False)
    >>> bool(np.mean(bmap.label[bmap.estimated] == 2) > 0.65)
    True
    """
    started = time.perf_counter()
    legacy = _deprecated_options(mask, texture, min_edges, canny_sigma, score_rejected, n_jobs)
    score_all = legacy.pop("score_all", score_all)
    workers = legacy.pop("workers", workers)
    bank = _as_bank(bank)
    channels = channel_mode(channels, bank, channel_axis)
    per_scale = {"method": method, "alpha_range": alpha_range,
                 "alpha_per_decade": alpha_per_decade, "refine_alpha": refine_alpha,
                 "mode_tol": mode_tol, "dtype": dtype, "projection": projection,
                 "workers": workers, "chunk_size": chunk_size, "progress": progress,
                 "aperture": aperture}  # what every scale's identify takes, with the prior
    if is_dask_array(image):
        with checks_once():  # the image and what is derived from it, checked once each
            return _identify_dask(
                image, bank, patch=patch, step=step, overlap=overlap, mask=mask,
                score_all=score_all, method=method, scene_blur=scene_blur,
                local_smoothness=local_smoothness, scales=scales, channel_axis=channel_axis,
                channels=channels, aperture=aperture, dither=dither,
                search=AlphaSearch(alpha_range, alpha_per_decade, refine_alpha, mode_tol),
                execution=Execution(workers=workers, dtype=dtype, projection=projection,
                                    chunk_size=chunk_size, progress=False),
                cache=cache, legacy=legacy, per_scale=per_scale, started=started)
    colour = (as_float_channels(image, channel_axis=channel_axis)
              if channels == "joint" and channel_axis is not None else None)
    if colour is not None:
        channel_banks(bank, len(colour))  # a chromatic bank of as many channels
    eight_bit = getattr(image, "dtype", None) == np.uint8
    image = as_float_image(image, channel_axis=channel_axis)
    smoothness_price = _smoothness_price(local_smoothness, scene_blur)
    check_choice(method, "method", METHODS)
    scene_blur = _checked_scene_prior(scene_blur, bank, patch)
    grid = PatchGrid.for_image(image.shape, patch, step=step, overlap=overlap)
    search = AlphaSearch(alpha_range, alpha_per_decade, refine_alpha, mode_tol)
    execution = Execution(workers=workers, dtype=dtype, projection=projection,
                          chunk_size=chunk_size, progress=progress)
    check_route(projection, grid)
    if not isinstance(score_all, (bool, np.bool_)):
        raise TypeError(f"score_all must be a bool, got {score_all!r}")
    min_edges, sigma = check_texture_options(legacy.get("min_edges"), legacy.get("sigma", 1.0))
    if mask is not None:
        mask = check_patch_mask(mask, grid)
    cache = resolve_cache(cache)
    _check_aperture(aperture, grid)
    factors, dither, floor_first = _scales_and_floor(
        bank, grid, scales=scales, dither=dither, eight_bit=eight_bit, score_all=score_all,
        joint=colour is not None)
    if dither:
        if mask is None:  # the texture test reads the file's own pixels
            mask = _default_mask(image, grid, legacy, min_edges=min_edges, sigma=sigma)
        if floor_first:
            image = dithered(image, dither)
        if colour is not None:  # a list of channels, each its own noise
            colour = list(dithered(np.stack(colour), dither))
    settings = {"eight_bit": bool(eight_bit), "scales": [int(f) for f in factors],
                "dither": dither}
    if len(factors) > 1:
        bmap = _identify_over_scales(image, bank, grid, factors=factors, mask=mask,
                                     per_scale=per_scale, scene_blur=scene_blur, cache=cache,
                                     price=smoothness_price,
                                     fine_dither=0.0 if floor_first else dither)
        bmap.timings["total_s"] = time.perf_counter() - started
        bmap.settings = settings
        return bmap

    t0 = time.perf_counter()
    if mask is None:
        mask = _default_mask(image, grid, legacy, min_edges=min_edges, sigma=sigma)
    texture_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    sharpest = scene_blur == "sharpest"
    if scene_blur in SCENE_PRIOR_FITS:
        scene_blur = fit_scene_blur(image, bank, patch=grid.patch, method=method,
                                    cache=cache).scene_blur
    fit_s = time.perf_counter() - t0
    scored = np.ones(grid.shape, dtype=bool) if score_all else mask

    def labelled(scene_blur, cache):
        t0 = time.perf_counter()
        options = {"method": method, "search": search, "execution": execution, "cache": cache,
                   "scene_blur": scene_blur}
        scores = (score_checked(image, bank, grid, scored, **options) if colour is None
                  else score_joint(colour, bank, grid, scored, **options))
        score_s = time.perf_counter() - t0 - scores.timings["decompose_s"]
        timings = {"texture_s": texture_s, "scene_blur_fit_s": fit_s, "score_s": score_s,
                   **scores.timings, "cache_hits": cache.hits, "cache_misses": cache.misses}
        t0 = time.perf_counter()
        evidence = None
        if aperture and aperture_applies(bank, grid):
            score = functools.partial(
                score_checked, method=method, search=search, cache=cache,
                scene_blur=scene_blur,
                execution=dataclasses.replace(execution, projection="auto", progress=False))
            evidence = aperture_evidence(image, bank, grid, mask & scores.scored, score=score,
                                         scene_blur=scene_blur)
        timings["aperture_s"] = time.perf_counter() - t0
        return select(scores, bank, mask=mask, timings=timings, aperture=evidence)

    bmap = (_sharpest_map(labelled, image, scene_blur, channels=colour, price=smoothness_price,
                          cache=cache) if sharpest
            else labelled(_with_price(scene_blur, smoothness_price), cache))
    bmap.timings["total_s"] = time.perf_counter() - started
    bmap.settings = settings
    return bmap


def _identify_dask(image, bank, *, patch, step, overlap, mask, score_all, method, scene_blur,
                   local_smoothness, scales, channel_axis, channels, aperture, dither, search,
                   execution, cache, legacy, per_scale, started):
    """The checks of :func:`identify` for a dask array, then :func:`identify_dask`, over
    the scales, with the floor and under the prior that the array in memory would get."""
    bank = _as_bank(bank)
    check_choice(method, "method", METHODS)
    joint = channels == "joint" and channel_axis is not None
    price = _smoothness_price(local_smoothness, scene_blur)
    scene_blur = _checked_scene_prior(scene_blur, bank, patch)
    shape = image.shape if channel_axis is None else tuple(
        n for axis, n in enumerate(image.shape) if axis != channel_axis % image.ndim)
    if len(shape) != 2 or min(shape) == 0:
        raise ValueError(f"image must be 2-D and not empty, got shape {image.shape}")
    grid = PatchGrid.for_image(shape, patch, step=step, overlap=overlap)
    _check_aperture(aperture, grid)
    check_route(execution.projection, grid)
    if not isinstance(score_all, (bool, np.bool_)):
        raise TypeError(f"score_all must be a bool, got {score_all!r}")
    min_edges, sigma = check_texture_options(legacy.get("min_edges"), legacy.get("sigma", 1.0))
    if mask is not None:
        mask = check_patch_mask(mask, grid)
    elif legacy.get("every_patch"):
        mask = np.ones(grid.shape, dtype=bool)
    cache = resolve_cache(cache)
    eight_bit = image.dtype == np.uint8
    factors, dither, floor_first = _scales_and_floor(
        bank, grid, scales=scales, dither=dither, eight_bit=eight_bit, score_all=score_all,
        joint=joint)
    colour = lazy_float_channels(image, channel_axis) if joint else None
    if colour is not None:
        channel_banks(bank, colour.shape[0])  # a chromatic bank of as many channels
    texture_s = None
    if len(factors) > 1 or dither or joint:  # read as the float grey image in memory is
        image, channel_axis = lazy_float_grey(image, channel_axis), None
        if dither and mask is None:  # the texture test reads the file's own pixels
            t0 = time.perf_counter()
            mask = lazy_edge_mask(image, grid, min_edges=min_edges, sigma=sigma)
            texture_s = time.perf_counter() - t0
        if dither and floor_first:
            image = dithered_lazily(image, dither)
        if dither and joint:  # each channel its own noise, as the stacked channels in memory
            colour = dithered_lazily(colour, dither)
    if len(factors) > 1:
        bmap = _identify_over_scales(image, bank, grid, factors=factors, mask=mask,
                                     per_scale=per_scale, scene_blur=scene_blur, cache=cache,
                                     price=price, fine_dither=0.0 if floor_first else dither)
    else:
        bmap = _identify_dask_under(
            image, bank, scene_blur=scene_blur, price=price, grid=grid, mask=mask,
            colour=colour, channel_axis=channel_axis, cache=cache, method=method,
            search=search, execution=execution, score_all=bool(score_all),
            min_edges=min_edges, sigma=sigma, aperture=aperture)
    if texture_s is not None:
        bmap.timings["texture_s"] = texture_s
    bmap.timings["total_s"] = time.perf_counter() - started
    bmap.settings = {"eight_bit": bool(eight_bit), "scales": [int(f) for f in factors],
                     "dither": dither}
    return bmap


def _identify_dask_under(image, bank, *, scene_blur, price, grid, mask, colour, channel_axis,
                         cache, method, min_edges, sigma, **options):
    """:func:`identify_dask` under the prior as in memory: ``"auto"`` fitted first,
    ``"sharpest"`` measured on a pilot (:func:`_sharpest_map`), each with the family of
    ``price`` (None: none)."""
    options = {"grid": grid, "colour": colour, "method": method, "min_edges": min_edges,
               "sigma": sigma, **options}
    if not isinstance(scene_blur, str):
        return identify_dask(image, bank, mask=mask, channel_axis=channel_axis, cache=cache,
                             scene_blur=_with_price(scene_blur, price), **options)
    image = lazy_float_grey(image, channel_axis)  # the fits read windows of it
    if mask is None:  # once, for the pilot and the map
        mask = lazy_edge_mask(image, grid, min_edges=min_edges, sigma=sigma)
    fitted_blur = fit_scene_blur(image, bank, patch=grid.patch, method=method,
                                 cache=cache).scene_blur

    def map_under(prior, cache):
        return identify_dask(image, bank, mask=mask, channel_axis=None, cache=cache,
                             scene_blur=prior, **options)

    if scene_blur == "auto":
        return map_under(_with_price(fitted_blur, price), cache)
    return _sharpest_map(map_under, image, fitted_blur, channels=colour, price=price,
                         cache=cache)


def _sharpest_map(map_under, image, fitted_blur, *, channels, price, cache):
    """``scene_blur="sharpest"``: a pilot map under the fitted scene blur, the spectrum of
    its sharp patches (of the ``channels`` scored jointly, if given), and the map under it
    (with the family of ``price``), or the pilot where too few patches read as sharp and no
    family is asked; ``map_under(prior, cache)`` makes a map. The final map's
    ``scene_blur_fit_s`` counts the pilot and the spectrum."""
    started = time.perf_counter()
    bmap = map_under(fitted_blur, cache)
    fitted = scene_spectrum(image, bmap, channels=channels)
    pilot_s = time.perf_counter() - started
    measured = isinstance(fitted.scene_blur, SceneSpectrum)
    if measured or price is not None:
        # this image's own prior: its decompositions serve no other image, so they stay in
        # memory instead of filling the disk cache
        bmap = map_under(_with_price(fitted.scene_blur, price),
                         DecompositionCache(disk=False) if measured and cache.disk else cache)
        bmap.timings["scene_blur_fit_s"] = bmap.timings.get("scene_blur_fit_s", 0.0) + pilot_s
    bmap.timings["sharp_patches"] = fitted.patches
    return bmap


def _identify_over_scales(image, bank, grid, *, factors, mask, per_scale, scene_blur, cache,
                          price, fine_dither):
    """:func:`blurmap.multiscale.identify_scales` with the options of every scale."""
    options = {**per_scale, "scene_blur": scene_blur, "cache": cache,
               "local_smoothness": False if price is None else price}
    return identify_scales(image, bank, patch=grid.patch, step=grid.step, factors=factors,
                           mask=mask, identify_options=options, fine_dither=fine_dither)


def _with_price(prior, price):
    """The prior, or the family of local smoothness around it at ``price`` (None: none)."""
    return prior if price is None else LocalSmoothness(prior, price=price)


def _scales_and_floor(bank, grid, *, scales, dither, eight_bit, score_all, joint):
    """The scale factors, the floor (``dither``, checked or by default) and whether it goes
    to the image before the scales (else to the full-resolution reading only)."""
    if scales is None:
        scales = 1 if score_all or joint else default_scales(bank, eight_bit=eight_bit)
    factors = (1,) if isinstance(scales, numbers.Integral) and scales == 1 else (
        scale_factors(bank, grid.patch) if isinstance(scales, str) and scales == "auto"
        else check_factors(np.atleast_1d(scales)))
    if len(factors) > 1 and (score_all or joint):
        raise ValueError("score_all and channels='joint' need scales=1 (a chromatic bank "
                         "reads a colour image jointly unless channels='luminance')")
    dither = default_dither(bank, eight_bit=eight_bit) if dither is None \
        else check_dither(dither)
    return factors, dither, len(factors) == 1 or floor_on_coarse_scales(bank)


def _checked_scene_prior(scene_blur, bank, patch):
    """A scene blur or spectrum checked, or one of :data:`SCENE_PRIOR_FITS` (for
    ``"sharpest"``, with a bank and patches it can be measured with)."""
    if not isinstance(scene_blur, str):
        return check_prior(scene_blur)
    if scene_blur not in SCENE_PRIOR_FITS:
        raise ValueError("scene_blur must be a number of px, 'auto' or 'sharpest', got "
                         f"{scene_blur!r}")
    if scene_blur == "sharpest":
        check_sharpest(bank, patch)
    return scene_blur


def _smoothness_price(local_smoothness, scene_blur):
    """The price of ``local_smoothness`` (None: not asked), checked."""
    if isinstance(local_smoothness, (bool, np.bool_)):
        price = SMOOTHNESS_PRICE if local_smoothness else None
    elif isinstance(local_smoothness, numbers.Real):
        price = check_price(local_smoothness)
    else:
        raise TypeError(f"local_smoothness must be a bool or a price in nats per pixel, got "
                        f"{local_smoothness!r:.60}")
    if price is not None and isinstance(scene_blur, LocalSmoothness):
        raise ValueError("local_smoothness with a LocalSmoothness scene_blur: give it once")
    return price


def _default_mask(image, grid, legacy, *, min_edges, sigma):
    """The patches to estimate when no mask is given: the texture test's (every patch with
    the deprecated ``texture=None``)."""
    if legacy.get("every_patch"):
        return np.ones(grid.shape, dtype=bool)
    return edge_mask(image, grid, min_edges=min_edges, sigma=sigma)


def _check_aperture(aperture, grid):
    if not (isinstance(aperture, (bool, np.bool_)) or aperture == "auto"):
        raise ValueError(f"aperture must be 'auto', True or False, got {aperture!r}")
    if aperture is True and min(grid.patch) < 3:
        raise ValueError("aperture=True needs 2-D patches of at least 3 x 3")


def _as_bank(bank):
    if isinstance(bank, str):
        bank = PSFBank.from_spec(bank)
    if not isinstance(bank, PSFBank):
        raise TypeError(f"bank must be a PSFBank or a spec string, got {type(bank).__name__}")
    return bank


def _deprecated_options(mask, texture, min_edges, canny_sigma, score_rejected, n_jobs):
    """The old arguments, translated, each with a DeprecationWarning naming its new form."""
    given = {name: value for name, value in (
        ("texture", texture), ("min_edges", min_edges), ("canny_sigma", canny_sigma),
        ("score_rejected", score_rejected), ("n_jobs", n_jobs)) if value is not _UNSET}
    if mask is not None and {"texture", "min_edges", "canny_sigma"} & given.keys():
        raise ValueError("give mask, or the deprecated texture, min_edges and canny_sigma, "
                         "not both")
    legacy = {}
    if "texture" in given:
        if given["texture"] not in ("canny", None):
            raise ValueError(f"texture must be 'canny' or None, got {given['texture']!r}")
        legacy["every_patch"] = given["texture"] is None
        _warn("texture=None is deprecated: pass mask=np.ones(image.shape, dtype=bool)"
              if given["texture"] is None else
              "texture='canny' is deprecated: it is the default (mask=None)")
    if "min_edges" in given or "canny_sigma" in given:
        if given.get("min_edges") is not None:
            legacy["min_edges"] = given["min_edges"]
        legacy["sigma"] = given.get("canny_sigma", 1.0)
        _warn("min_edges and canny_sigma are deprecated: pass mask=texture_mask(image, grid, "
              "min_edges=..., sigma=...) with grid=PatchGrid.for_image(image.shape, patch, "
              "step=step)")
    if "score_rejected" in given:
        legacy["score_all"] = given["score_rejected"]
        _warn("score_rejected is deprecated: use score_all")
    if "n_jobs" in given:
        legacy["workers"] = given["n_jobs"]
        _warn("n_jobs is deprecated: use workers")
    return legacy


def _warn(message):
    warnings.warn(message, DeprecationWarning, stacklevel=4)
