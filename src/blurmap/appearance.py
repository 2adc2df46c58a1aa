"""A label prior that follows the image's look: the patches of one label look alike.

Where the blur's evidence is weak (a smooth part of a moving object, or one striped along
its motion), the regularised map follows the label prior there, and the object loses that
part (``benchmarks/prior.py`` (e)). The parts of one object usually look alike, and unlike
the background: brightness, contrast and gradient energy. Chakrabarti, Zickler and Freeman
(CVPR 2010, "Analyzing spatially-varying blur") segment blur with local blur likelihoods
and a colour model per region in one random field; :func:`appearance_prior` does so on the
map's scores, as GrabCut does for colour: it regularises the map, fits a Gaussian to the
features of each label's patches, and weighs the label prior of every patch by each
label's density at its features, round after round until the labels stop changing.
Each label's density also holds where its regions lie: a Gaussian over the patch
positions of each of its connected regions (:func:`region_log_densities`), so that a patch
inside a region's extent leans to its label and an arm reaching out of it does not.
:func:`refine_with_appearance` fits it to the regions of
:func:`blurmap.outlines.refine_outlines` instead, whose outlines are closer, and refines
them again under it, the outlines' patches included; last, :func:`prune_regions` removes
the blurred regions whose removal lowers the energy of the map under the look of its own
regions.
"""

import time
from typing import NamedTuple

import numpy as np
from scipy import ndimage

from . import outlines
from .checks import as_float_channels, as_float_image, check_count, check_real
from .defocus import DefocusEvidence, defocus_evidence
from .maps import BlurMap
from .posterior import check_probability
from .regularize import (
    Solution,
    _check_image,
    _check_label_prior,
    _softmax_of_negative,
    energy,
    energy_problem,
    label_prior_record,
    regularize,
)

FEATURES = ("mean", "log contrast", "log gradient energy")
"""The features of a patch, over its window: the mean brightness (of each channel, for a
colour image), the log of the standard deviation and the log of the mean square gradient
(of the luminance)."""
DEFAULT_WEIGHT = 0.5
"""The power of the appearance densities in the prior. On ``benchmarks/prior.py`` (e) 0.7
to 1.5 lost one seed's lower object where it has the background's texture (grass over
grass), 0.5 kept it (scratch, 2026-12-15)."""
DEFAULT_ROUNDS = 10
"""The most rounds of regularising and fitting: on the 24 scenes of ``benchmarks/prior.py``
(e) the labels settled after 3 to 8 rounds on all but one (scratch, 2026-12-15)."""
DEFAULT_REFINEMENTS = 2
"""Rounds of fitting and refining in :func:`refine_with_appearance`. On
``benchmarks/prior.py`` (e) a second raised chelsea's background from 63 to 65 % and
gravel's upper object from 0.80 to 0.85; a third changed the IoUs by 0.02 at most
(scratch, 2026-12-15)."""
REGION_WEIGHT = 1.0
"""The power of each label's region density (:func:`region_log_densities`) beside its look's.
A look alone cannot keep a part of an object that looks like the background (the smooth fur
of ``benchmarks/prior.py`` (e)'s upper object over astronaut's smooth background: the look
of the true regions alone left it at an IoU of 0.49 in ``benchmarks/prior_limits.py``, with
where they lie 0.84), and lets an arm of false evidence that joins an
object hold itself (coffee's rim). On the Fig. 4 scenes of ``benchmarks/prior.py`` (e),
three noise draws, on the recipe's raw maps: astronaut's upper object's IoU rose from 0.44
/ 0.44 / 0.43 to 0.60 / 0.59 / 0.70 (its background from 90 / 87 / 90 % to 75 / 72 / 89 %),
coffee's from 0.72 / 0.72 / 0.64 to 0.75 / 0.75 / 0.64, the other eight backgrounds' IoUs
moved by -0.05 to +0.05 (grass's lower object 0.89 -> 0.84 and chelsea's 0.80 -> 0.79 on
one draw each); 1.5 and 2 gave the same within 0.03 but astronaut's background down to 67
%. On the oriented textures of ``benchmarks/aperture.py`` (not chosen on) the recipe's
objects rose from 75.9 to 80.5 % (with local smoothness 74.5 to 80.2 %), its backgrounds
fell from 77.5 to 77.2 % (84.6 to 84.1 %). With the aperture profiles' soft edges as well
(:data:`blurmap.aperture.EDGE_SOFTNESS`, ``benchmarks/results/prior_limits.md``) coffee's
became 0.84 / 0.84 / 0.83 and astronaut's 0.63 / 0.61 / 0.73. One Gaussian over each
label's positions instead (no regions) lost chelsea's lower object (0.77 to 0.80): a
label's regions may lie apart (scratch, 2026-12-23)."""
SHRINKAGE = 10.0
"""Pseudo-count of patches that pulls each label's covariance toward the pooled one, so
that a label of a few patches gets a model close to the whole image's."""
_FLOOR = 1e-6  # under the log of the features: a flat patch has no contrast
_RIDGE = 1e-6  # times (mean variance + 1): a flat image has singular features


class AppearancePrior(NamedTuple):
    """What :func:`appearance_prior` found."""

    prior: np.ndarray
    """(K, rows, cols): the label prior of every patch, summing to 1 over the labels."""
    labels: np.ndarray
    """(rows, cols): the regularised labels of the last round, whose models gave ``prior``."""
    rounds: int
    """Rounds run."""
    settled: bool
    """Whether the labels stopped changing within ``rounds``."""


class PrunedRegions(NamedTuple):
    """What :func:`prune_regions` found."""

    labels: np.ndarray
    """(rows, cols): the labels with the regions removed."""
    removed: list
    """The patches of each region removed, in the order of their removal."""
    energy: float
    """The energy of ``labels`` (see :func:`prune_regions`)."""
    unary: np.ndarray
    """(K, rows, cols): its unary, the raw evidence under the label prior weighed by the
    look and regions of ``labels`` (and, with ``defocus``, the static patches' evidence
    of the defocus their regions were given)."""
    defocus: list | None = None
    """With ``defocus=``: per region removed, the value of the defocus PSF it was given,
    None where it was given the no-blur PSF; None without."""


def appearance_prior(bmap, image, *, channel_axis=None, labels=None, weight=DEFAULT_WEIGHT,
                     region_weight=REGION_WEIGHT, rounds=DEFAULT_ROUNDS, label_prior=None,
                     **regularize_options):
    """A label prior per patch from the look of each label's regions.

    Each round labels the map (the first: ``labels``, or ``bmap`` regularised under
    ``label_prior``; the next: regularised under the current prior), fits a Gaussian to
    the :data:`FEATURES` of each label's patches, and weighs ``label_prior`` on every
    patch by each label's density at its features. It stops when the labels repeat the
    previous round's.

    Parameters
    ----------
    bmap : BlurMap
        A map from :func:`blurmap.identify` (or a regularised one: its raw map is used).
    image : array_like
        The image ``bmap`` was identified on (``bmap.image_shape``), grey or colour, whose
        patches give the features; its luminance gives the contrast weights of
        :func:`blurmap.regularize`.
    channel_axis : int, optional
        The axis of the colour channels: each channel's mean is a feature (the colour
        model of GrabCut). Default: a grey image.
    labels : array_like (rows, cols) of int, optional
        The labels of the first round, e.g. those of
        :func:`blurmap.outlines.refine_outlines`, whose regions are closer to the
        objects' than ``regularize``'s: with ``rounds=1`` the prior is fitted to them alone
        (the recipe of ``benchmarks/prior.py`` (e)).
    weight : float, optional
        The power of the densities, at least 0 (0 gives ``label_prior`` back).
    region_weight : float, optional
        The power of the region densities within them, at least 0 (default
        :data:`REGION_WEIGHT`; 0: the look alone).
    rounds : int, optional
        The most rounds (at least 1).
    label_prior : float or array_like, optional
        As in :func:`blurmap.regularize`: the prior the densities weigh (default uniform),
        e.g. from :func:`blurmap.posterior.fitted_label_prior`.
    **regularize_options
        Passed to :func:`blurmap.regularize` every round (``smoothness``, ``pairwise``,
        ``solver``, ``connectivity``, ``iterations``); ``image`` is this function's.

    Returns
    -------
    AppearancePrior
        ``prior`` to pass as ``label_prior`` to :func:`blurmap.regularize` or
        :func:`blurmap.outlines.refine_outlines` with the same options, and how it settled.

    Raises
    ------
    ValueError, TypeError
        On an image of another shape or with NaN, a bad weight, count of rounds, label
        prior or option.

    Notes
    -----
    With ``f_p`` the features of patch ``p`` and ``mu_k, C_k`` the mean and covariance of
    those of the patches labelled ``k``::

        prior_p(k) ∝ label_prior_p(k) * (N(f_p; mu_k, C_k) * R_k(x_p) ** region_weight) ** weight

    with ``R_k`` the density of :func:`region_log_densities` at the patch's position
    ``x_p``.

    ``C_k`` is shrunk toward the pooled covariance by :data:`SHRINKAGE` patches; a label
    without patches gets the pooled Gaussian. Textureless patches are part of the fit:
    fitting on the estimated patches only lowered the upper object's IoU on rocket and
    moon in ``benchmarks/prior.py`` (e) by 0.08 and 0.11 (scratch, 2026-12-15).

    References
    ----------
    .. [1] C. Rother, V. Kolmogorov and A. Blake, "GrabCut: interactive foreground
       extraction using iterated graph cuts", ACM SIGGRAPH 2004.
    .. [2] A. Chakrabarti, T. Zickler and W. T. Freeman, "Analyzing spatially-varying
       blur", IEEE CVPR 2010.

    Examples
    --------
    >>> from blurmap import PSFBank, identify, regularize
    >>> image = np.random.default_rng(0).random((40, 40))
    >>> bmap = identify(image, PSFBank.motion([1, 3]), patch=9, step=4, cache=False)
    >>> found = appearance_prior(bmap, image, label_prior=0.7)
    >>> found.prior.shape
    (2, 8, 8)
    >>> smooth = regularize(bmap, image=image, label_prior=found.prior)
    """
    grey, means = _checked_images(image, channel_axis, bmap.grid)
    weight = check_real(weight, "weight", low=0.0)
    region_weight = check_real(region_weight, "region_weight", low=0.0)
    rounds = check_count(rounds, "rounds", minimum=1)
    base = _check_label_prior(label_prior, bmap.bank, bmap.grid.shape)
    if base is None:
        base = np.full(len(bmap.bank), 1.0 / len(bmap.bank))
    cost_of_base = _cost_of(base)
    features = patch_features(grey, bmap.grid, means=means)

    def relabelled(prior):
        return regularize(bmap, image=grey, label_prior=prior, **regularize_options).label

    current = relabelled(base) if labels is None else _checked_labels(labels, bmap)
    for done in range(1, rounds + 1):
        prior = _weighed_prior(cost_of_base, features, current, weight, region_weight)
        if done == rounds:
            return AppearancePrior(prior, current, rounds, False)
        found = relabelled(prior)
        if np.array_equal(found, current):
            return AppearancePrior(prior, current, done + 1, True)
        current = found


def refine_with_appearance(bmap, image, *, channel_axis=None, label_prior=None,
                           weight=DEFAULT_WEIGHT, region_weight=REGION_WEIGHT,
                           refinements=DEFAULT_REFINEMENTS,
                           band_no_blur=None, patch=None, reach=outlines.DEFAULT_REACH,
                           rounds=outlines.DEFAULT_ROUNDS, prune=True, defocus=None,
                           place=True, cache=True, **regularize_options):
    """A regularised map with its outlines refined, then refined again under the look of
    the regions found.

    :func:`blurmap.outlines.refine_outlines` under ``label_prior`` gives the first
    regions; each refinement fits :func:`appearance_prior` to the last map's regions
    (``labels=``, one round) and refines the outlines again under it, by default with the
    patches near the outlines under it too. It stops after ``refinements`` or when the
    labels repeat. Then :func:`prune_regions` removes the blurred regions whose removal
    lowers the energy of the map under the look of its own regions, and last
    :func:`blurmap.outlines.place_outlines` moves the outlines by up to one grid step where
    the smaller windows read as split by a straight outline.

    Parameters
    ----------
    bmap : BlurMap
        A map of one scale from :func:`blurmap.identify`, with a bank that holds a no-blur
        PSF (as :func:`blurmap.outlines.refine_outlines` needs).
    image : array_like
        The image ``bmap`` was identified on, grey or colour (``channel_axis``): its
        luminance places the outlines and weighs the smoothness, its channels give the
        features.
    channel_axis : int, optional
        The axis of the colour channels; default a grey image.
    label_prior : float or array_like, optional
        As in :func:`blurmap.regularize`, e.g. :func:`blurmap.posterior.fitted_label_prior`:
        the prior of the first regions, which the look then weighs.
    weight, region_weight : float, optional
        The powers of the appearance densities and of their regions' (:func:`appearance_prior`).
    refinements : int, optional
        The most rounds of fitting and refining (at least 1).
    band_no_blur : float or None, optional
        The refinements' prior of no blur near the outlines (see
        :func:`blurmap.outlines.refine_outlines`); default None: the appearance prior's.
        The first refinement keeps ``refine_outlines``' default.
    patch, reach, rounds, cache : optional
        Those of every :func:`blurmap.outlines.refine_outlines` (``rounds``: its rounds of
        rescoring, within each refinement); the smaller windows are scored once.
    prune : bool, optional
        Whether to remove, last, the regions that :func:`prune_regions` removes (default
        True).
    defocus : BlurMap or DefocusEvidence, optional
        As in :func:`prune_regions`: the static regions may be out of focus by one of its
        PSFs (needs ``prune``).
    place : bool, optional
        Whether to place the outlines last (:func:`blurmap.outlines.place_outlines`, under
        its default prior; default True). After the pruning, so that it cannot change
        which regions the pruning removes.
    **regularize_options
        Passed to every refinement: :func:`blurmap.regularize`'s ``smoothness``,
        ``pairwise``, ``solver``, ``connectivity``, ``iterations``.

    Returns
    -------
    BlurMap
        The last refinement's map, with ``regularization["appearance"]``: ``weight``,
        ``region_weight``,
        ``colour``, ``label_prior`` (the one the look weighs, as ``regularize`` records
        it), ``refinements`` (those run), ``settled`` (whether the last one gave the
        labels back) and ``pruned`` (the patches of each region removed; None without
        ``prune``), ``defocus`` (the value of the defocus PSF each removed region was
        given, None for sharp; None without ``defocus``) and ``placed`` (patches whose label
        the placing changed; None without ``place``); ``timings["appearance_s"]``: the
        seconds after the first
        refinement. Where a region was removed or an outline moved,
        ``regularization["energy"]`` is :func:`prune_regions`' (of the labels placed, the
        static regions' defocus included) and each patch's posterior is that given its
        neighbours' labels under its unary (:func:`blurmap.regularize`'s
        ``conditional_posterior``).

    Raises
    ------
    ValueError, TypeError
        As :func:`appearance_prior` and :func:`blurmap.outlines.refine_outlines` do.

    Notes
    -----
    The first refinement places the outlines with the prior
    :data:`blurmap.outlines.BAND_NO_BLUR_PRIOR` near them, as a patch there is sharp less
    often than the image is; once the look of each side is in the prior, the prior decides
    there too. On ``benchmarks/prior.py`` (e) that raised chelsea's background from 30 to
    65 % and coins' from 67 to 81 % against ``band_no_blur=0.5, refinements=1`` (scratch,
    2026-12-15), and lowered astronaut's upper object from 0.51 to 0.39; on the oriented
    textures of ``benchmarks/aperture.py`` it moved the backgrounds from 71.2 to 77.5 %
    and the objects from 81.2 to 75.9 %.

    The refinements stop at labels their own rounds repeat, not at the least energy of
    the model they refine; :func:`prune_regions` searches that energy over whole regions,
    which no round of outlines moves. On the Fig. 4 scenes of ``benchmarks/prior.py`` (e),
    three noise draws of fourteen backgrounds (the recipe's raw maps; scratch,
    2026-12-24), it removed the flag's out-of-focus star field on astronaut's first draw
    (121 patches: upper object 0.63 -> 0.81, background 78 -> 100 %) and 1 to 18 patches
    on 11 other draws (chelsea's third draw: lower object 0.79 -> 0.81), and lowered no
    IoU nor background share. With ``defocus`` (eight Gaussians of sigma 0.5 to 4 px,
    ``benchmarks/prior.py`` ``DEFOCUS``) it also removed the star field on astronaut's
    second draw (125 patches, given sigma 1 px: upper object 0.61 -> 0.80, background 77
    -> 100 %) and the band along its object on the third (45 patches, 0.75 px: 0.73 ->
    0.81, 92 -> 100 %) and, on three draws, 10 to 18 patches of the lower object's horizontal
    motion on the upper object's edge (immunohistochemistry's lower object 0.87 -> 0.89
    and 0.86 -> 0.89, moon's 0.87 -> 0.91), again lowering no IoU nor background share
    (same maps; scratch, 2026-12-24).

    Examples
    --------
    A dim texture moving 4 px on the right of a bright static one:

    >>> from blurmap import PSFBank, identify, simulate
    >>> texture = np.random.default_rng(1).random((48, 72))
    >>> moving = np.arange(72) >= 36
    >>> scene = np.where(moving, 0.2 + 0.3 * texture, 0.5 + 0.5 * texture)
    >>> bank = PSFBank.motion([1, 4])
    >>> image, _ = simulate(scene, bank, labels=np.broadcast_to(moving, (48, 72)).astype(int),
    ...                     noise=0.01, seed=0)
    >>> bmap = identify(image, bank, patch=13, step=4, cache=False)
    >>> complete = refine_with_appearance(bmap, image, label_prior=0.7, cache=False)
    >>> complete.regularization["outlines"]["band_no_blur"]
    'label prior'
    >>> right = bmap.grid.centres()[1] > 36
    >>> bool((complete.label[:, right] == 1).mean() > 0.9)
    True
    """
    if not isinstance(bmap, BlurMap):
        raise TypeError(f"bmap must be a BlurMap, got {type(bmap).__name__}")
    if band_no_blur is not None:
        check_probability(band_no_blur, "band_no_blur")
    grey, means = _checked_images(image, channel_axis, bmap.grid)
    weight = check_real(weight, "weight", low=0.0)
    region_weight = check_real(region_weight, "region_weight", low=0.0)
    refinements = check_count(refinements, "refinements", minimum=1)
    if defocus is not None and not prune:
        raise ValueError("defocus is weighed by the pruning: it needs prune=True")
    evidence_of_defocus = _defocus_of(bmap, defocus)
    base = _check_label_prior(label_prior, bmap.bank, bmap.grid.shape)
    cost_of_base = _cost_of(base if base is not None
                            else np.full(len(bmap.bank), 1.0 / len(bmap.bank)))
    features = patch_features(grey, bmap.grid, means=means)  # once, for every refinement
    windows = {}  # the smaller windows' posterior: scored once, for every refinement

    def refined(prior, band):
        return outlines._refine_outlines(bmap, grey, patch=patch, reach=reach, rounds=rounds,
                                band_no_blur=band, cache=cache, windows=windows,
                                label_prior=prior, **regularize_options)

    current = refined(label_prior, outlines.BAND_NO_BLUR_PRIOR)
    started = time.perf_counter()
    settled, done = False, 0
    while done < refinements and not settled:  # appearance_prior(labels=, rounds=1)
        prior = _weighed_prior(cost_of_base, features, current.label, weight, region_weight)
        found = refined(prior, band_no_blur)
        settled = bool(np.array_equal(found.label, current.label))
        current, done = found, done + 1
    removed = defocused = placed = None
    problem = energy_problem(bmap, image=grey, **regularize_options) if prune or place else None
    final, static = PrunedRegions(current.label, [], np.nan, None), None
    if prune:
        final, static = _pruned_and_static(problem, cost_of_base, features, current.label,
                                           weight, region_weight, evidence_of_defocus)
        removed, defocused = final.removed, final.defocus
    if place:
        evidence = outlines.SplitEvidence(problem.bmap, grey,
                                          outlines._small_patch(bmap.grid.patch, patch),
                                          list(bmap.bank.no_blur()))
        labels = outlines.placed_labels(problem, evidence, final.labels)[0]
        placed = int(np.count_nonzero(labels != final.labels))
        if placed:
            least, unary = _energy_of(problem, cost_of_base, features, weight, region_weight,
                                      labels, static)
            final = final._replace(labels=labels, energy=float(least), unary=unary)
    if removed or placed:
        current = _pruned_map(problem, final, current)
    current.regularization["appearance"] = {
        "weight": weight, "region_weight": region_weight, "colour": channel_axis is not None,
        "label_prior": label_prior_record(base), "refinements": done, "settled": settled,
        "pruned": removed, "defocus": defocused, "placed": placed}
    current.timings["appearance_s"] = time.perf_counter() - started
    return current


def prune_regions(bmap, image, labels, *, channel_axis=None, label_prior=None,
                  weight=DEFAULT_WEIGHT, region_weight=REGION_WEIGHT, defocus=None,
                  **regularize_options):
    """The labels with the blurred regions whose removal lowers the map's energy removed.

    A region is a connected set of patches (4-connected on the grid) whose labels are
    blurs of one family of the bank. The energy of labels ``L`` is that which
    :func:`blurmap.regularize` minimises, under ``label_prior`` weighed by the look and
    regions of ``L`` itself (:func:`appearance_prior` with ``labels=L``, one round). Each
    round removes the region whose removal (its patches given the no-blur label of their
    family) lowers that energy most, refitting the look to what is left, until none does.

    A region whose blur only its own look and position hold (a static out-of-focus texture
    read as a motion, set apart from the objects) goes; one whose evidence holds it stays.

    Parameters
    ----------
    bmap : BlurMap
        A map from :func:`blurmap.identify` (or a regularised one: its raw map is used), with
        a bank that holds a no-blur PSF.
    image : array_like
        The image ``bmap`` was identified on, grey or colour (``channel_axis``), as for
        :func:`appearance_prior`.
    labels : array_like (rows, cols) of int
        The labels to prune, e.g. those of :func:`refine_with_appearance` with
        ``prune=False``.
    channel_axis : int, optional
        The axis of the colour channels; default a grey image.
    label_prior : float or array_like, optional
        As in :func:`blurmap.regularize`: the prior the look weighs.
    weight, region_weight : float, optional
        The powers of :func:`appearance_prior`.
    defocus : BlurMap or DefocusEvidence, optional
        A map of defocus PSFs on the same patches (:func:`blurmap.defocus.defocus_map`), or
        its evidence (:func:`blurmap.defocus.defocus_evidence`, for another region prior):
        a region removed is then static and either sharp or out of focus by one of its
        PSFs, whichever costs less over the region. Default: static means sharp.
    **regularize_options
        :func:`blurmap.regularize`'s ``smoothness``, ``pairwise``, ``connectivity``: the
        pairwise part of the energy.

    Returns
    -------
    PrunedRegions
        The labels, the patches of each region removed, their energy and its unary, and
        with ``defocus`` the defocus each removed region was given.

    Raises
    ------
    ValueError, TypeError
        A bank without a no-blur PSF, labels of another shape or out of the bank, and as
        :func:`appearance_prior`.

    Notes
    -----
    With ``U_p(k; L)`` the unary of :func:`blurmap.regularize` under the prior weighed by
    the look and regions of ``L`` (``-log`` of the raw posterior times that prior) and
    ``V`` the pairwise costs, the energy is::

        E(L) = sum_p U_p(L_p; L) + sum_(p,q) w_pq V(L_p, L_q)

    The rounds only lower it; each costs one evaluation of ``E`` per region.

    With ``defocus``, a region ``R`` removed is given the static blur ``s`` (the no-blur
    PSF, or the defocus PSF ``g``) of least ``sum_(p in R) c_p(s) + pi(s)``, with
    ``c_p(g) = -log(p_g / p_0)`` the patch's evidence against ``g`` relative to no blur
    (``c_p(0) = 0``) and ``pi(g) = -log(rho / G)`` the prior of one region out of focus
    by ``g`` (``rho``: :data:`blurmap.defocus.REGION_PRIOR`, ``pi(0) = 0``): the energy
    adds ``c_p(s)`` to the no-blur unary of its patches and ``pi(s)`` once. A whole region
    decides, so that the smooth parts of a moving object, which defocus explains as well as
    motion, stay with the textured parts that defocus does not.

    Examples
    --------
    A sharp random image, and labels that call a 3 x 3 block of its patches a motion of
    3 px, which nothing in the image holds:

    >>> from blurmap import PSFBank, identify
    >>> image = np.random.default_rng(2).random((48, 48))
    >>> bmap = identify(image, PSFBank.motion([1, 3]), patch=9, step=4, cache=False)
    >>> labels = np.zeros(bmap.grid.shape, int)
    >>> labels[4:7, 4:7] = 1
    >>> pruned = prune_regions(bmap, image, labels, label_prior=0.7)
    >>> pruned.removed, int(pruned.labels.max())
    ([9], 0)
    """
    if not isinstance(bmap, BlurMap):
        raise TypeError(f"bmap must be a BlurMap, got {type(bmap).__name__}")
    outlines._sharp_labels(bmap)
    evidence = _defocus_of(bmap, defocus)
    problem, cost_of_base, features, weight, region_weight = _energy_model(
        bmap, image, channel_axis, label_prior, weight, region_weight, regularize_options)
    return _pruned(problem, cost_of_base, features, _checked_labels(labels, bmap), weight,
                   region_weight, evidence)


def labels_energy(bmap, image, labels, *, channel_axis=None, label_prior=None,
                  weight=DEFAULT_WEIGHT, region_weight=REGION_WEIGHT, **regularize_options):
    """The energy :func:`prune_regions` lowers, of ``labels``: that which
    :func:`blurmap.regularize` minimises under ``label_prior`` weighed by the look and
    regions of ``labels`` themselves (:func:`appearance_prior` with ``labels=``, one round).

    Parameters are those of :func:`prune_regions`; the bank need not hold a no-blur PSF.

    Returns
    -------
    float

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> image = np.random.default_rng(2).random((48, 48))
    >>> bmap = identify(image, PSFBank.motion([1, 3]), patch=9, step=4, cache=False)
    >>> still = np.zeros(bmap.grid.shape, int)
    >>> moving = still.copy()
    >>> moving[4:7, 4:7] = 1
    >>> bool(labels_energy(bmap, image, still, label_prior=0.7)
    ...      < labels_energy(bmap, image, moving, label_prior=0.7))
    True
    """
    if not isinstance(bmap, BlurMap):
        raise TypeError(f"bmap must be a BlurMap, got {type(bmap).__name__}")
    model = _energy_model(bmap, image, channel_axis, label_prior, weight, region_weight,
                          regularize_options)
    return _energy_of(*model, _checked_labels(labels, bmap))[0]


def _energy_model(bmap, image, channel_axis, label_prior, weight, region_weight,
                  regularize_options):
    """The checked terms of :func:`labels_energy` that do not depend on the labels: the
    energy problem without a label prior, the cost of the base prior, the features, the
    powers."""
    grey, means = _checked_images(image, channel_axis, bmap.grid)
    weight = check_real(weight, "weight", low=0.0)
    region_weight = check_real(region_weight, "region_weight", low=0.0)
    base = _check_label_prior(label_prior, bmap.bank, bmap.grid.shape)
    cost_of_base = _cost_of(base if base is not None
                            else np.full(len(bmap.bank), 1.0 / len(bmap.bank)))
    problem = energy_problem(bmap, image=grey, **regularize_options)
    return (problem, cost_of_base, patch_features(grey, bmap.grid, means=means), weight,
            region_weight)


def _energy_of(problem, cost_of_base, features, weight, region_weight, labels, static=None):
    """The energy of ``labels`` under the prior weighed by their own look, and its unary;
    with ``static`` (a :class:`_StaticBlur`), its regions out of focus too."""
    prior = _weighed_prior(cost_of_base, features, labels, weight, region_weight)
    unary = problem.unary - np.log(prior)
    penalty = 0.0
    if static is not None and static.penalty:  # some region was given a defocus
        unary[list(problem.bmap.bank.no_blur())] += static.cost
        penalty = static.penalty
    return energy(labels, unary, problem.pairwise, problem.weights) + penalty, unary


def _pruned(problem, cost_of_base, features, labels, weight, region_weight, defocus=None):
    """:func:`prune_regions` on an energy problem without a label prior; ``defocus``: a
    :class:`blurmap.defocus.DefocusEvidence` or None."""
    return _pruned_and_static(problem, cost_of_base, features, labels, weight, region_weight,
                              defocus)[0]


def _pruned_and_static(problem, cost_of_base, features, labels, weight, region_weight,
                       defocus):
    """:func:`_pruned` and the :class:`_StaticBlur` of the regions it removed."""
    bank = problem.bmap.bank
    sharp = list(bank.no_blur())
    no_blur_of = outlines._sharp_of(bank, sharp)
    family = bank.family_ranks()[0]
    blurred = ~np.isin(np.arange(len(bank)), sharp)
    static = _StaticBlur(np.zeros(problem.bmap.grid.shape), 0.0, [])

    def scored(candidate, static):
        return _energy_of(problem, cost_of_base, features, weight, region_weight, candidate,
                          static)

    current = np.asarray(labels)
    least, unary = scored(current, static)
    removed = []
    while True:
        trials = []
        for kind in np.unique(family[blurred]):
            regions, count = ndimage.label(blurred[current] & (family[current] == kind))
            for region in range(1, count + 1):
                inside = regions == region
                candidate = np.where(inside, no_blur_of[current], current)
                given = _static_blur(static, inside, defocus)
                trials.append((*scored(candidate, given), candidate, int(inside.sum()), given))
        if not trials:
            break
        found, found_unary, candidate, size, given = min(trials, key=lambda trial: trial[0])
        if found >= least:
            break
        least, unary, current, static = found, found_unary, candidate, given
        removed.append(size)
    return PrunedRegions(current, removed, float(least), unary,
                         None if defocus is None else static.values), static


class _StaticBlur(NamedTuple):
    """The pruning's static regions out of focus: the cost their defocus adds to the no-blur
    unary per patch, the prior's penalty summed over them, the value given to each region
    removed (None: sharp)."""

    cost: np.ndarray
    penalty: float
    values: list


def _static_blur(static, inside, defocus):
    """``static`` with the region ``inside`` made static: sharp, or out of focus by the
    defocus PSF of least cost over the region with its penalty, whichever costs less."""
    if defocus is None:
        return static
    region_costs = defocus.cost[:, inside].sum(axis=1) + defocus.penalty
    best = int(np.argmin(region_costs))
    if region_costs[best] >= 0.0:
        return static._replace(values=[*static.values, None])
    cost = static.cost.copy()
    cost[inside] = defocus.cost[best][inside]
    return _StaticBlur(cost, static.penalty + defocus.penalty,
                       [*static.values, defocus.values[best].item()])


def _pruned_map(problem, pruned, refined):
    """The BlurMap of the pruned labels, with ``refined``'s records and timings."""
    solution = Solution(pruned.labels, None, pruned.energy, 0)
    out = problem.labelled_map(solution, unary=pruned.unary, started=time.perf_counter(),
                               label_prior="per patch",
                               outlines=refined.regularization.get("outlines"))
    out.timings.clear()
    out.timings.update(refined.timings)
    return out


def patch_features(image, grid, *, means=None):
    """The :data:`FEATURES` of every patch of a grid.

    Parameters
    ----------
    image : ndarray, 2-D
        The grey image (``grid.image_shape``): its contrast and gradient energy.
    grid : PatchGrid
    means : list of ndarray, 2-D, optional
        Images whose patch means replace the grey image's (the colour channels).

    Returns
    -------
    ndarray (rows, cols, F)
        F = 3, or 2 + ``len(means)``: the patch means, the log of the standard deviation
        and the log of the mean square gradient (along the image's axes of more than one
        pixel), over each patch's window.

    Examples
    --------
    >>> from blurmap.grid import PatchGrid
    >>> image = np.random.default_rng(0).random((20, 20))
    >>> patch_features(image, PatchGrid.for_image(image.shape, 10, step=5)).shape
    (3, 3, 3)
    """
    windows = grid.windows(image)
    energy = np.zeros_like(image)
    for axis in (0, 1):
        if image.shape[axis] > 1:
            energy += np.gradient(image, axis=axis) ** 2
    gradient = grid.windows(energy).mean(axis=(2, 3))
    brightness = [grid.windows(m).mean(axis=(2, 3)) for m in (means or [image])]
    return np.stack([*brightness, np.log(windows.std(axis=(2, 3)) + _FLOOR),
                     np.log(gradient + _FLOOR)], axis=-1)


def label_log_densities(features, labels, n_labels, *, shrinkage=SHRINKAGE):
    """The log density of every patch's features under each label's Gaussian.

    Parameters
    ----------
    features : ndarray (rows, cols, F)
    labels : ndarray (rows, cols) of int
        Labels ``0 <= k < n_labels``; the Gaussian of label ``k`` is fitted to its patches.
    n_labels : int
    shrinkage : float, optional
        Pseudo-count of patches that pulls a label's covariance toward the pooled one.

    Returns
    -------
    ndarray (n_labels, rows, cols)
        A label with no patch gets the pooled Gaussian.

    Raises
    ------
    ValueError
        On labels out of range or shapes that do not agree.

    Examples
    --------
    >>> features = np.random.default_rng(0).normal(size=(4, 5, 3))
    >>> labels = np.zeros((4, 5), int)
    >>> label_log_densities(features, labels, 2).shape
    (2, 4, 5)
    """
    labels = np.asarray(labels)
    if features.shape[:2] != labels.shape or labels.size == 0:
        raise ValueError(f"features {features.shape} and labels {labels.shape} must share "
                         "the grid's shape")
    if labels.min() < 0 or labels.max() >= n_labels:
        raise ValueError(f"labels must lie in 0..{n_labels - 1}")
    points = features.reshape(-1, features.shape[-1])
    flat = labels.ravel()
    pooled_mean, pooled_cov = _gaussian(points)
    out = np.empty((n_labels, len(points)))
    for k in range(n_labels):
        mine = points[flat == k]
        if len(mine) == 0:
            out[k] = _log_gaussian(points, pooled_mean, pooled_cov)
            continue
        out[k] = _log_gaussian(points, *_shrunk_gaussian(mine, pooled_cov, shrinkage))
    return out.reshape(n_labels, *labels.shape)


def region_log_densities(labels, n_labels, *, shrinkage=SHRINKAGE):
    """The log density of every patch's position under each label's regions.

    Each connected region of a label (4-connected on the grid) gets a Gaussian over the
    grid positions of its patches, its covariance shrunk toward that of the whole grid by
    ``shrinkage`` patches; a label's density is their mixture, each region weighed by its
    share of the label's patches. A patch inside a region's extent, in a gap of it or a
    step past its outline, gets its label's density high; an arm of the region reaching
    far out of the rest, or a patch far from all of the label's regions, gets it low.

    Parameters
    ----------
    labels : ndarray (rows, cols) of int
        Labels ``0 <= k < n_labels``.
    n_labels : int
    shrinkage : float, optional
        Pseudo-count of patches that pulls a region's covariance toward the grid's.

    Returns
    -------
    ndarray (n_labels, rows, cols)
        A label with no patch gets the Gaussian of the whole grid.

    Raises
    ------
    ValueError
        On labels out of range or an empty grid.

    Examples
    --------
    Label 1 on two blocks apart: the patch between them leans less to it than theirs.

    >>> labels = np.zeros((9, 15), int)
    >>> labels[3:6, 1:4] = labels[3:6, 11:14] = 1
    >>> density = region_log_densities(labels, 2)[1]
    >>> bool(density[4, 2] > density[4, 7] and density[4, 12] > density[4, 7])
    True
    """
    labels = np.asarray(labels)
    if labels.ndim != 2 or labels.size == 0:
        raise ValueError(f"labels must be a non-empty grid, got shape {labels.shape}")
    if labels.min() < 0 or labels.max() >= n_labels:
        raise ValueError(f"labels must lie in 0..{n_labels - 1}")
    positions = np.indices(labels.shape).reshape(2, -1).T.astype(np.float64)
    pooled_mean, pooled_cov = _gaussian(positions)
    out = np.empty((n_labels, len(positions)))
    for k in range(n_labels):
        regions, count = ndimage.label(labels == k)
        if count == 0:
            out[k] = _log_gaussian(positions, pooled_mean, pooled_cov)
            continue
        flat = regions.ravel()
        total = np.count_nonzero(flat)
        parts = []
        for region in range(1, count + 1):
            mine = positions[flat == region]
            parts.append(np.log(len(mine) / total) + _log_gaussian(
                positions, *_shrunk_gaussian(mine, pooled_cov, shrinkage)))
        out[k] = np.logaddexp.reduce(parts, axis=0)
    return out.reshape(n_labels, *labels.shape)


def _defocus_of(bmap, defocus):
    """The :class:`DefocusEvidence` of ``defocus`` (a BlurMap, the evidence, or None)."""
    if defocus is None or isinstance(defocus, DefocusEvidence):
        if defocus is not None and defocus.cost.shape[1:] != bmap.grid.shape:
            raise ValueError(f"defocus evidence of a grid {defocus.cost.shape[1:]}, "
                             f"bmap's is {bmap.grid.shape}")
        return defocus
    if isinstance(defocus, BlurMap):
        return defocus_evidence(bmap, defocus)
    raise TypeError(f"defocus must be a BlurMap or DefocusEvidence, got "
                    f"{type(defocus).__name__}")


def _checked_labels(labels, bmap):
    if isinstance(labels, (str, bytes)):
        raise TypeError(f"labels must be an array of ints, got {type(labels).__name__}")
    labels = np.asarray(labels)
    if labels.dtype.kind not in "iu":
        raise TypeError(f"labels must be an array of ints, got dtype {labels.dtype}")
    if labels.shape != bmap.grid.shape:
        raise ValueError(f"labels of shape {labels.shape} for a grid of {bmap.grid.shape}")
    if labels.min() < 0 or labels.max() >= len(bmap.bank):
        raise ValueError(f"labels must lie in 0..{len(bmap.bank) - 1} (every patch labelled)")
    return labels


def _cost_of(base):
    """``-log`` of a checked label prior, (K,) or (K, rows, cols), broadcast per patch."""
    return -np.log(base if base.ndim == 3 else base[:, None, None])


def _weighed_prior(cost_of_base, features, labels, weight, region_weight):
    """One round's prior: the label prior weighed by each label's density at every patch's
    features and, to the power ``region_weight``, at its position, all to the power
    ``weight``."""
    densities = label_log_densities(features, labels, len(cost_of_base))
    if region_weight:
        densities = densities + region_weight * region_log_densities(labels,
                                                                      len(cost_of_base))
    return _positive(_softmax_of_negative(cost_of_base - weight * densities))


def _checked_images(image, channel_axis, grid):
    """The grey image, and the colour channels (None for a grey image), checked."""
    if channel_axis is None:
        return _check_image(as_float_image(image), grid), None
    grey = _check_image(as_float_image(image, channel_axis=channel_axis), grid)
    return grey, [np.asarray(c, dtype=np.float64)
                  for c in as_float_channels(image, channel_axis=channel_axis)]


def _gaussian(points):
    mean = points.mean(axis=0)
    centred = points - mean
    cov = centred.T @ centred / len(points)
    return mean, cov + _RIDGE * (np.trace(cov) / len(cov) + 1.0) * np.eye(len(cov))


def _shrunk_gaussian(points, pooled_cov, shrinkage):
    """The mean and covariance of ``points``, the covariance pulled toward ``pooled_cov`` by
    ``shrinkage`` pseudo-points."""
    mean, cov = _gaussian(points)
    share = len(points) / (len(points) + shrinkage)
    return mean, share * cov + (1 - share) * pooled_cov


def _log_gaussian(points, mean, cov):
    centred = points - mean
    _, logdet = np.linalg.slogdet(2 * np.pi * cov)
    return -0.5 * np.einsum("ij,ij->i", centred @ np.linalg.inv(cov), centred) - 0.5 * logdet


def _positive(prior):
    """The prior with a floor of 1e-12 (``regularize`` takes positive weights only): no
    appearance moves a label by more than about 27.6 nats."""
    prior = np.maximum(prior, 1e-12)
    return prior / prior.sum(axis=0)
