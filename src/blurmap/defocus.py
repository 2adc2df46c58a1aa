"""A static background out of focus: the evidence of isotropic blurs beside a map's no-blur PSF.

A bank of motions explains a static part of the scene that is out of focus (a flag behind a
person, a far wall) by the motion closest to its blur: its no-blur PSF cannot hold the
missing high frequencies, and the region reads as moving (``benchmarks/prior.py`` (e):
astronaut's flag, whose evidence for a vertical motion of 4 px outweighs the label prior).
Putting defocus PSFs in the bank beside the motions does not cure it: the smooth parts of
the moving objects then read as static defocus, patch by patch. :func:`defocus_evidence`
scores a bank of defocus PSFs on the same patches under the same scene prior, as the
alternative a whole region may take: a region is out of focus or not, with one blur for
all its patches, so the decision weighs the whole region's evidence, and the textured
parts of a moving object hold it against defocus.
:func:`blurmap.appearance.prune_regions` takes it (``defocus=``): a blurred region it removes
becomes static, sharp or out of focus by one PSF of the defocus bank, whichever costs less.
"""

from typing import NamedTuple

import numpy as np

from .bank import PSFBank
from .checks import check_real
from .identify import identify
from .maps import BlurMap
from .posterior import EFFECTIVE_PIXELS, calibration_model, effective_pixels, posterior

REGION_PRIOR = 0.5
"""The prior weight of a static region out of focus, its blur one PSF of the defocus bank,
each as likely: such a region costs ``-log(REGION_PRIOR / G)`` once (G PSFs), a sharp one
nothing (the static scene of the map's own model); chosen once, not tuned."""
_MAX_COST = 1e3  # nats: a PSF whose tempered posterior underflows


class DefocusEvidence(NamedTuple):
    """What :func:`defocus_evidence` found: the cost of each defocus PSF against no blur."""

    cost: np.ndarray
    """(G, rows, cols): ``-log(p_g / p_0)`` per patch, the evidence (nats) against defocus
    PSF ``g`` relative to the no-blur PSF of the map (``p``: the tempered posterior over
    both banks); 0 where the map has no estimate."""
    values: np.ndarray
    """(G,): the defocus bank's values (``bank.unit``)."""
    penalty: float
    """``-log(region_prior / G)``: the prior cost, once per region, of its being out of
    focus by one given PSF of the G."""
    bank: PSFBank
    """The defocus bank."""


def defocus_map(bmap, image, bank, **identify_options):
    """The map of a defocus ``bank`` on the patches of ``bmap``, under its scene prior.

    Parameters
    ----------
    bmap : BlurMap
        A map from :func:`blurmap.identify` of one scale.
    image : array_like
        The image ``bmap`` was identified on.
    bank : PSFBank
        The blurs a static part of the scene may carry, e.g. ``PSFBank.gaussian([0.75, 1.5,
        2.25, 3])``.
    **identify_options
        Further options of :func:`blurmap.identify`, those ``bmap`` was identified with
        (``channel_axis``, ``channels``, ``cache``, ...); the grid, the scene prior and the
        mask are ``bmap``'s, and by default its ``method`` and ``dither`` (0 where ``bmap``
        does not record it: a map of a file of version 5 or before).

    Returns
    -------
    BlurMap

    Raises
    ------
    TypeError
        ``bmap`` is not a BlurMap, ``bank`` is not a PSFBank.
    ValueError
        A map of several scales or of 1-row or 1-column patches, and as
        :func:`blurmap.identify`.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> image = np.random.default_rng(0).random((40, 40))
    >>> bmap = identify(image, PSFBank.motion([1, 3]), patch=9, step=4, cache=False)
    >>> still = defocus_map(bmap, image, PSFBank.gaussian([1.0, 2.0]), cache=False)
    >>> still.grid.shape == bmap.grid.shape
    True
    """
    if not isinstance(bmap, BlurMap):
        raise TypeError(f"bmap must be a BlurMap, got {type(bmap).__name__}")
    if not isinstance(bank, PSFBank):
        raise TypeError(f"bank must be a PSFBank, got {type(bank).__name__}")
    _check_one_scale(bmap)
    _check_two_d(bmap.grid)
    for option in ("patch", "step", "overlap", "scene_blur", "mask", "scales"):
        if option in identify_options:
            raise TypeError(f"defocus_map() takes {option} from bmap")
    identify_options.setdefault("method", bmap.method)
    identify_options.setdefault("dither", 0.0 if bmap.settings is None
                                else bmap.settings["dither"])
    return identify(image, bank, patch=bmap.grid.patch, step=bmap.grid.step,
                    scene_blur=bmap.scene_blur, mask=bmap.mask, scales=1, **identify_options)


def defocus_evidence(bmap, defocus, *, region_prior=REGION_PRIOR):
    """The evidence, per patch, of each PSF of a defocus map against ``bmap``'s no blur.

    Parameters
    ----------
    bmap : BlurMap
        A map from :func:`blurmap.identify` (or a regularised one) whose bank holds a
        no-blur PSF.
    defocus : BlurMap
        The map of a bank of defocus PSFs on the same patches under the same scene prior
        (:func:`defocus_map`).
    region_prior : float, optional
        The prior weight of a static region out of focus (in (0, 1); see
        :data:`REGION_PRIOR`).

    Returns
    -------
    DefocusEvidence

    Raises
    ------
    TypeError
        A map that is not a BlurMap.
    ValueError
        Maps of other grids or scene priors, patches scored in one map only, 1-row or
        1-column patches, a bank without a no-blur PSF, a ``region_prior`` outside (0, 1).

    Notes
    -----
    The costs of both banks are tempered together (:func:`blurmap.posterior.posterior`),
    with the effective pixels of ``bmap``'s bank at the alpha of its chosen PSF, so that
    ``-log(p_g / p_0)`` weighs as ``bmap``'s own evidence does in
    :func:`blurmap.regularize`. On the ambiguous patches of the aperture problem, whose
    posterior in ``bmap`` comes from their profiles, the evidence still comes from the
    patches' own costs: an isotropic blur has no direction to be ambiguous about.

    Examples
    --------
    A texture out of focus by a Gaussian of 2 px: every patch holds evidence for both
    defocus PSFs against no blur (a negative cost).

    >>> from scipy import ndimage
    >>> from blurmap import PSFBank, identify
    >>> rng = np.random.default_rng(0)
    >>> sharp = ndimage.gaussian_filter(rng.random((40, 40)), 0.7)
    >>> image = ndimage.gaussian_filter(sharp, 2.0) + 0.002 * rng.standard_normal((40, 40))
    >>> bmap = identify(image, PSFBank.motion([1, 3]), patch=9, step=4, cache=False)
    >>> still = defocus_map(bmap, image, PSFBank.gaussian([1.0, 2.0]), cache=False)
    >>> evidence = defocus_evidence(bmap, still)
    >>> bool((evidence.cost[:, bmap.estimated] < 0).all())
    True
    """
    for name, value in (("bmap", bmap), ("defocus", defocus)):
        if not isinstance(value, BlurMap):
            raise TypeError(f"{name} must be a BlurMap, got {type(value).__name__}")
    region_prior = check_real(region_prior, "region_prior", low=0.0, high=1.0)
    if region_prior in (0.0, 1.0):
        raise ValueError(f"region_prior must lie in (0, 1), got {region_prior}")
    sharp = bmap.bank.no_blur()
    if not len(sharp):
        raise ValueError("bmap's bank holds no no-blur PSF: nothing to weigh defocus against")
    raw = bmap.raw()
    _check_same_patches(raw, defocus)
    _check_two_d(raw.grid)
    cost = np.concatenate([raw.cost, defocus.cost])
    known = raw.estimated
    cost = np.where(known, cost, np.nan)
    chosen = np.take_along_axis(raw.log_alpha, np.maximum(raw.label, 0)[None], axis=0)[0]
    n_eff = effective_pixels(raw.grid, log_alpha=np.where(known, chosen, np.nan),
                             bank=raw.bank)
    shape = EFFECTIVE_PIXELS[calibration_model(raw.grid.patch, raw.bank)]["SHAPE"]
    prob = posterior(cost, raw.grid, n_eff=n_eff, shape=shape)
    with np.errstate(divide="ignore"):
        log_prob = np.log(np.where(known, prob, 1.0))
    no_blur = log_prob[list(sharp)].max(axis=0)  # a bank may hold it twice
    with np.errstate(invalid="ignore"):  # both underflowing: no evidence either way
        against = np.nan_to_num(no_blur - log_prob[len(raw.bank):], nan=0.0)
    against = np.clip(against, -_MAX_COST, _MAX_COST)
    count = len(defocus.bank)
    return DefocusEvidence(np.where(known, against, 0.0), np.asarray(defocus.bank.values),
                           float(-np.log(region_prior / count)), defocus.bank)


def _check_two_d(grid):
    if min(grid.patch) < 2:
        raise ValueError(f"defocus needs 2-D patches, got {grid.patch[0]} x {grid.patch[1]}: "
                         "on one row or column an isotropic blur is a blur along it, which "
                         "the motion along it explains alike")


def _check_one_scale(bmap):
    if bmap.scale is not None and np.any(bmap.scale > 1):
        raise ValueError("bmap was identified over several scales; defocus is weighed on "
                         "one (identify with scales=1)")


def _check_same_patches(bmap, defocus):
    if (bmap.grid.shape != defocus.grid.shape or bmap.grid.patch != defocus.grid.patch
            or bmap.grid.step != defocus.grid.step):
        raise ValueError("defocus was scored on another grid than bmap "
                         "(use defocus_map(bmap, image, bank))")
    _check_one_scale(bmap)
    _check_one_scale(defocus)
    if not np.array_equal(bmap.scores.scored, defocus.scores.scored):
        raise ValueError("defocus was scored on other patches than bmap "
                         "(use defocus_map(bmap, image, bank))")
    if not _same_prior(bmap.scene_blur, defocus.scene_blur):
        raise ValueError("defocus was scored under another scene prior than bmap "
                         "(use defocus_map(bmap, image, bank))")


def _same_prior(a, b):
    same = a == b
    return bool(same) if isinstance(same, (bool, np.bool_)) else False
