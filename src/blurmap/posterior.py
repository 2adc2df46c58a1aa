"""From the per-PSF costs to probabilities one can trust, and to a value between the PSFs.

The profile likelihood of eq. (3) is ``GL^(-(N-1)/2)``: it counts the ``N - 1`` pixel
differences of a patch as independent evidence under a white Gaussian prior on the gradients
of the sharp scene. Natural scenes do not follow that prior (their gradients are sparse,
heavy-tailed and correlated), so the softmax of ``-(N-1)/2 * cost`` is far too sure of
itself. :func:`posterior` tempers the likelihood with an effective number of independent
pixels, :func:`effective_pixels`, fitted once on simulated natural scenes per family of
PSFs (:func:`calibration_model`);
:func:`expected_calibration_error` and :func:`reliability` measure how far a confidence is
from a probability; :func:`refined_value` reads a continuous value off the posterior of
an ordered family of PSFs.
"""

import numbers
from collections import namedtuple

import numpy as np

from .bank import PSFBank
from .checks import check_count, check_real
from .grid import PatchGrid, as_pair

# Fitted by ``python benchmarks/calibration.py --fit`` on its TRAIN scenes (camera, coffee,
# rocket, brick, grass, moon, page of scikit-image, halved; banks of motion 1..10 px, Gaussian
# 1..3.5 px, disk 1..6 px and the paper's coded aperture; noise 0.003, 0.01, 0.03; patches
# 1 x 15 to 1 x 61 and 15 x 15 to 31 x 31, every cell weighing the same), then hard-coded;
# tested on other scenes (report in benchmarks/results/calibration.md). The objective is the
# log loss of the confidence (the posterior of the chosen PSF against whether it is the true
# one): the proper scoring rule of the probability that the label is right.
# Per model: C, GAMMA, BETA of n_eff = C (N - 1)^GAMMA alpha^BETA and the SHAPE of the Gamma
# law of the per-patch exponent. "1-D": any bank on 1-row or 1-column patches (fitted on
# motion; BETA fitted at about 0 there, set to 0); "gaussian", "disk", "coded aperture": the
# banks of one such family on 2-D patches; "motion 2-D": banks of motions on 2-D patches
# (fitted on horizontal and vertical motion, the bank of Fig. 4); "2-D": any other bank on
# 2-D patches (fitted on the four families pooled).
EFFECTIVE_PIXELS = {
    "1-D": {"C": 1.852, "GAMMA": 0.8693, "BETA": 0.0, "SHAPE": 2.324},
    "2-D": {"C": 17.27, "GAMMA": 0.4287, "BETA": 0.09267, "SHAPE": 2.783},
    "gaussian": {"C": 20.67, "GAMMA": 0.4207, "BETA": 0.1138, "SHAPE": 3.056},
    "disk": {"C": 16.58, "GAMMA": 0.5116, "BETA": 0.1444, "SHAPE": 6.335},
    "coded aperture": {"C": 13.41, "GAMMA": 0.6126, "BETA": 0.1507, "SHAPE": 2.585},
    # the fit's shape diverged (1e13): the plain tempered likelihood
    "motion 2-D": {"C": 22.19, "GAMMA": 0.1862, "BETA": 0.06756, "SHAPE": np.inf},
}
CALIBRATED_FAMILIES = ("gaussian", "disk", "coded aperture")
MOTION_FAMILY = "motion @ "
"""The start of the families of ``PSFBank.motion``: a bank of motions only, in any
directions, takes the ``"motion 2-D"`` constants on 2-D patches."""
# alpha = sigma_b^2 / sigma_x^2 of the patch, in the range the fit saw (beyond it, alpha sits
# at or near the ends of the search); the typical one, used when none is given
LOG_ALPHA_RANGE = (-12.0, 3.0)
LOG_ALPHA_TYPICAL = -6.0

Reliability = namedtuple("Reliability", "edges confidence accuracy count")
Reliability.__doc__ = """Per bin of confidence: its edges (bins + 1), the mean confidence, the
share of correct labels (NaN in an empty bin) and the count of labels."""


def _patch_shape(patch):
    if isinstance(patch, PatchGrid):
        return patch.patch
    shape = as_pair(patch, "patch")
    if min(shape) < 1 or shape[0] * shape[1] < 2:
        raise ValueError(f"patch {shape} is smaller than 2 pixels")
    return shape


def calibration_model(patch, bank=None):
    """Which constants of :data:`EFFECTIVE_PIXELS` hold for a patch shape and a bank.

    Parameters
    ----------
    patch : int, (int, int) or PatchGrid
        The patch shape, or a grid whose patches to use.
    bank : PSFBank, optional
        The bank the costs come from.

    Returns
    -------
    str
        ``"1-D"`` for 1-row or 1-column patches; on 2-D patches the family of the bank
        (``bank.families``) where all its PSFs share one of :data:`CALIBRATED_FAMILIES`
        (the banks of ``PSFBank.gaussian``, ``.disk`` and ``.coded_aperture``),
        ``"motion 2-D"`` for a bank of motions (``PSFBank.motion``, any directions), else
        ``"2-D"``.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> calibration_model(21, PSFBank.disk([1, 2])), calibration_model((1, 45))
    ('disk', '1-D')
    >>> calibration_model(21, PSFBank.disk([1, 2]) + PSFBank.gaussian([1]))
    '2-D'
    >>> calibration_model(25, PSFBank.motion([1, 2]) + PSFBank.motion([2], angle=90))
    'motion 2-D'
    """
    shape = _patch_shape(patch)
    if min(shape) == 1:
        return "1-D"
    if bank is not None and not isinstance(bank, PSFBank):
        raise TypeError(f"bank must be a PSFBank, got {type(bank).__name__}")
    families = set(bank.families) if bank is not None else set()
    if len(families) == 1 and families <= set(CALIBRATED_FAMILIES):
        return families.pop()
    if families and all(f.startswith(MOTION_FAMILY) for f in families):
        return "motion 2-D"
    return "2-D"


def effective_pixels(patch, *, log_alpha=None, bank=None):
    """The effective number of independent pixels of a patch: the tempering of eq. (3).

    Parameters
    ----------
    patch : int, (int, int) or PatchGrid
        The patch shape (rows, cols), or a grid whose patches to use.
    log_alpha : array_like of float, optional
        log of the fitted ``alpha = sigma_b^2 / sigma_x^2`` of each patch (of its chosen
        PSF), clipped to :data:`LOG_ALPHA_RANGE`; :data:`LOG_ALPHA_TYPICAL` where not given
        or NaN.
    bank : PSFBank, optional
        The bank the costs come from: which constants hold (:func:`calibration_model`);
        without it those of any bank (``"1-D"`` or ``"2-D"``).

    Returns
    -------
    float or ndarray (shape of ``log_alpha``)
        ``n_eff = C (N - 1)^GAMMA alpha^BETA`` with ``N`` the pixels of the patch and the
        constants of :data:`EFFECTIVE_PIXELS`: one set for 1-row or 1-column patches, one
        for each calibrated family of PSFs on 2-D patches, one for any other bank.

    Notes
    -----
    ``N - 1`` is the exponent of the profile likelihood ``GL^(-(N-1)/2)`` (eq. 3): the
    count of pixel differences that the white Gaussian prior on the gradients treats as
    independent. The gradients of natural scenes are sparse and dependent, so the evidence
    grows more slowly than ``N`` (``GAMMA < 1``); the noise part of the model is exact, so
    the noisier the patch relative to its scene (the larger ``alpha``), the closer the
    likelihood to the truth (``BETA > 0`` on 2-D patches; on 1-D patches the fit found no
    such dependence). ``n_eff`` is the mean of a Gamma law (:func:`posterior`): on 1-D
    patches it exceeds ``N - 1`` (by 8 to 31 % from 61 to 15 px), with a wide spread
    (shape 2.3): a profile crossing a few strong edges tells the blurs apart better than
    the Gaussian prior says (sparse scenes carry more evidence on blur, not less), one of
    weak texture far worse.

    How much of the evidence lies where the noise model holds depends on the PSFs too: the
    spectral zeros of disks and coded apertures tell them apart at frequencies where only
    noise is left, Gaussians differ by the slope of a smooth spectrum, where the scene's own
    statistics weigh most. One law for every 2-D bank left single noise levels or patch
    sizes at an ECE of 0.05 to 0.08 (``benchmarks/results/calibration.md``), hence the
    constants per family.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> effective_pixels(25) < 24 * 24, effective_pixels(25, bank=PSFBank.disk([1, 2])) < 24 * 24
    (True, True)
    """
    shape = _patch_shape(patch)
    constants = EFFECTIVE_PIXELS[calibration_model(shape, bank)]
    scalar = log_alpha is None or np.ndim(log_alpha) == 0
    log_alpha = np.asarray(LOG_ALPHA_TYPICAL if log_alpha is None else log_alpha,
                           dtype=np.float64)
    log_alpha = np.where(np.isnan(log_alpha), LOG_ALPHA_TYPICAL, log_alpha)
    n_eff = (constants["C"] * (shape[0] * shape[1] - 1) ** constants["GAMMA"]
             * np.exp(constants["BETA"] * np.clip(log_alpha, *LOG_ALPHA_RANGE)))
    return float(n_eff) if scalar else n_eff


def posterior(cost, patch, *, bank=None, log_alpha=None, n_eff=None, shape=None):
    """The probability of each PSF on each patch, from the costs of a tempered likelihood.

    Parameters
    ----------
    cost : array_like, shape (K, ...)
        ``min over alpha of log GL`` of each PSF (``bmap.cost``); NaN on the patches that
        were not scored (all K NaN there).
    patch : int, (int, int) or PatchGrid
        The patch shape, for :func:`effective_pixels`.
    bank : PSFBank, optional
        The bank of the costs, for :func:`effective_pixels` and the default ``shape``
        (:func:`calibration_model`); the calibration assumes it is given.
    log_alpha : array_like, shape of ``cost`` or ``cost.shape[1:]``, optional
        log alpha of every PSF (``bmap.log_alpha``; that of the least-cost PSF is used) or of
        the chosen one, for :func:`effective_pixels`; the calibration assumes it is given.
    n_eff : float or array_like (``cost.shape[1:]``), optional
        The exponent to use instead of ``effective_pixels(patch, log_alpha=...)``.
    shape : float, optional
        The shape of the Gamma law of the exponent; default the fitted one, ``np.inf`` for
        the plain tempered likelihood (with ``n_eff = N - 1``: eq. 3 untempered).
        Default: that of the constants of :func:`effective_pixels`.

    Returns
    -------
    ndarray, shape of ``cost``
        ``p_k`` under a uniform prior over the bank; NaN where not scored, summing to 1
        elsewhere.

    Raises
    ------
    ValueError
        A cost with no PSF axis, a patch scored for some PSFs only, a bad ``n_eff`` or
        ``shape``, a ``log_alpha`` of another shape.
    TypeError
        A ``bank`` that is not a PSFBank.

    Notes
    -----
    With ``d_k = cost_k - min_j cost_j``, the likelihood of PSF ``k`` raised to the power
    ``t / (N - 1)``, ``exp(-t d_k / 2)``, is a tempered (or "power") likelihood: the usual
    repair when a model counts dependent data as independent evidence. How much evidence a
    patch holds varies with its content (a few strong edges, or many weak ones), so ``t`` is
    integrated out under a Gamma law of mean ``n_eff`` and shape ``s``:
    ``p_k ~ (1 + n_eff d_k / (2 s))^(-s)``, a Student-like law that tends to
    ``exp(-n_eff d_k / 2)`` as ``s`` grows. Shifting the costs by their minimum keeps every
    term finite.

    Examples
    --------
    >>> cost = np.array([[0.0, np.nan], [0.1, np.nan]])
    >>> p = posterior(cost, (1, 21), n_eff=20, shape=np.inf)
    >>> p[:, 0].round(3).tolist(), bool(np.isnan(p[:, 1]).all())
    ([0.731, 0.269], True)
    """
    cost = np.asarray(cost, dtype=np.float64)
    if cost.ndim < 1 or cost.shape[0] < 1:
        raise ValueError(f"cost must have a PSF axis first, got shape {cost.shape}")
    patch = _patch_shape(patch)
    if bank is not None and not isinstance(bank, PSFBank):
        raise TypeError(f"bank must be a PSFBank, got {type(bank).__name__}")
    if bank is not None and len(bank) != cost.shape[0]:
        raise ValueError(f"cost of {cost.shape[0]} PSFs for a bank of {len(bank)}")
    missing = np.isnan(cost)
    unscored = missing.all(axis=0)
    if np.any(missing.any(axis=0) & ~unscored):
        raise ValueError("cost is NaN for some PSFs of a patch only")
    if np.any(np.isinf(cost)):
        raise ValueError("cost must be finite or NaN")
    gap = np.where(unscored, 0.0, cost)
    gap = gap - gap.min(axis=0)
    if n_eff is None:
        n_eff = effective_pixels(patch, log_alpha=_chosen_log_alpha(log_alpha, cost, gap),
                                 bank=bank)
    n_eff = _positive(n_eff, "n_eff", cost.shape[1:], ignore=unscored)
    if shape is None:
        shape = EFFECTIVE_PIXELS[calibration_model(patch, bank)]["SHAPE"]
    shape = _positive(shape, "shape", (), ignore=False)
    if np.isinf(shape):
        log_weight = -0.5 * n_eff * gap
    else:
        log_weight = -shape * np.log1p(n_eff * gap / (2 * shape))
    weight = np.exp(log_weight - log_weight.max(axis=0))
    return np.where(unscored, np.nan, weight / weight.sum(axis=0))


def no_blur_prior(bank, probability=0.5):
    """A label prior in which the bank's no-blur PSF has ``probability`` (shared evenly
    where the bank holds it twice), the other PSFs sharing the rest evenly.

    Parameters
    ----------
    bank : PSFBank
        A bank with a unit impulse among its PSFs (:meth:`PSFBank.no_blur`), as the motion
        banks whose shortest length is 1 px.
    probability : float, optional
        In (0, 1); 0.5: a patch is as likely sharp as blurred, whatever the number of
        blurs in the bank.

    Returns
    -------
    ndarray, (K,)
        The prior of each PSF, summing to 1.

    Raises
    ------
    ValueError
        A bank without a no-blur PSF, or of no-blur PSFs only; a probability outside
        (0, 1).
    TypeError
        A probability that is not a number.

    Examples
    --------
    >>> no_blur_prior(PSFBank.motion([1, 2, 3])).tolist()
    [0.5, 0.25, 0.25]
    """
    check_probability(probability)
    sharp = list(bank.no_blur())
    if not sharp:
        raise ValueError("the bank has no no-blur PSF (a unit impulse) to give a prior to")
    if len(sharp) == len(bank):
        raise ValueError("a no-blur prior needs a bank with blurs besides no blur")
    prior = np.full(len(bank), (1.0 - probability) / (len(bank) - len(sharp)))
    prior[sharp] = probability / len(sharp)
    return prior


def fitted_label_prior(posterior, bank, *, no_blur=0.7, where=None, pseudo_count=1e-3,
                       tol=1e-9, max_iter=500):
    """A label prior with a fixed share for no blur and the blurs' shares fitted to a map.

    The no-blur PSF keeps ``no_blur`` (as in :func:`no_blur_prior`); the blurs share the rest
    in the proportions that maximise the likelihood of the patches' posteriors, by EM: a
    scene holds a few motions, so the prior should favour those that the image shows rather
    than spread itself evenly over the bank.

    Parameters
    ----------
    posterior : array_like, (K, ...)
        The raw posterior of each patch under a uniform prior (``bmap.raw().posterior``);
        patches with NaN are left out.
    bank : PSFBank
        A bank with a no-blur PSF and blurs besides it.
    no_blur : float, optional
        The no-blur PSF's prior, in (0, 1) (0.7 by default: ``benchmarks/prior.py`` (e)).
    where : ndarray of bool, optional
        The patches to fit on (``posterior.shape[1:]``), e.g. ``bmap.estimated``.
    pseudo_count : float, optional
        Added to each blur's count of patches, times the count of patches, before
        normalising: the share of a blur the map does not show stays above zero, so that a
        region the fit missed can still be labelled with it.
    tol, max_iter : float, int, optional
        EM stops when no share moves by more than ``tol`` (>= 0), or after ``max_iter``
        rounds (at least 1).

    Returns
    -------
    ndarray, (K,)
        The prior, summing to 1, for :func:`blurmap.regularize` (``label_prior``).

    Raises
    ------
    ValueError
        A bank without a no-blur PSF or of no-blur PSFs only, a posterior of another bank or
        with values that are not probabilities, a ``where`` of another shape, a ``no_blur``
        outside (0, 1), a negative pseudo-count, a bad ``tol`` or ``max_iter``, no patch to
        fit on.
    TypeError
        A posterior that is not numbers, a ``no_blur``, pseudo-count, ``tol`` or
        ``max_iter`` of the wrong type.

    Notes
    -----
    With ``p_ik`` the posterior of PSF ``k`` on patch ``i`` under a uniform prior, the
    likelihood of a prior ``pi`` is ``sum_i log sum_k p_ik pi_k``; EM alternates the
    responsibilities ``r_ik ~ p_ik pi_k`` and the shares of the blurs
    ``pi_k = (1 - no_blur) (sum_i r_ik + c n) / sum_j (sum_i r_ij + c n)`` (``c`` the
    pseudo-count, ``n`` the patches), each step raising the likelihood plus the log of a
    Dirichlet prior of the shares with exponents ``c n`` (the likelihood itself for
    ``c = 0``). A prior fitted
    with the no-blur share free drives it to zero where static textures read as short
    motions, hence the fixed share.

    Examples
    --------
    >>> bank = PSFBank.motion([1, 2, 3])
    >>> post = np.array([[0.2, 0.2], [0.7, 0.7], [0.1, 0.1]])
    >>> prior = fitted_label_prior(post, bank, no_blur=0.5)
    >>> prior.round(2).tolist()
    [0.5, 0.5, 0.0]
    """
    no_blur = check_probability(no_blur)
    prior = no_blur_prior(bank, no_blur)
    blurred = ~np.isin(np.arange(len(bank)), bank.no_blur())
    try:
        posterior = np.asarray(posterior, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError("posterior must be an array of probabilities, got "
                        f"{type(posterior).__name__}") from None
    if posterior.ndim < 1 or posterior.shape[0] != len(bank):
        raise ValueError(f"posterior of shape {posterior.shape} for a bank of {len(bank)} "
                         "PSFs: need the PSFs first")
    check_real(pseudo_count, "pseudo_count", low=0.0)
    check_real(tol, "tol", low=0.0)
    check_count(max_iter, "max_iter", minimum=1)
    patches = posterior.reshape(len(bank), -1)
    keep = ~np.isnan(patches).any(axis=0)
    if where is not None:
        where = np.asarray(where, dtype=bool)
        if where.shape != posterior.shape[1:]:
            raise ValueError(f"where of shape {where.shape} for patches of "
                             f"{posterior.shape[1:]}")
        keep &= where.ravel()
    patches = patches[:, keep]
    if np.any(~np.isfinite(patches)) or np.any(patches < 0):
        raise ValueError("posterior must hold probabilities (finite, >= 0) or NaN")
    if patches.shape[1] == 0:
        raise ValueError("no patch with a posterior to fit the label prior on")
    for _ in range(max_iter):
        joint = patches * prior[:, None]
        responsibility = joint / np.maximum(joint.sum(axis=0), np.finfo(float).tiny)
        share = responsibility[blurred].sum(axis=1) + pseudo_count * patches.shape[1]
        updated = prior.copy()
        updated[blurred] = (1.0 - no_blur) * share / share.sum()
        moved = np.max(np.abs(updated - prior))
        prior = updated
        if moved <= tol:
            break
    return prior


def check_probability(probability, name="the no-blur prior"):
    """``probability`` as a float in (0, 1), or a TypeError / ValueError naming it."""
    if isinstance(probability, (bool, np.bool_)) or not isinstance(probability, numbers.Real):
        raise TypeError(f"{name} must be a number, got {probability!r}")
    if not 0 < probability < 1:
        raise ValueError(f"{name} must lie in (0, 1), got {probability}")
    return float(probability)


def _chosen_log_alpha(log_alpha, cost, gap):
    if log_alpha is None:
        return None
    log_alpha = np.asarray(log_alpha, dtype=np.float64)
    if log_alpha.shape == cost.shape:
        best = np.argmin(gap, axis=0)
        return np.take_along_axis(log_alpha, best[None], axis=0)[0]
    if log_alpha.shape != cost.shape[1:]:
        raise ValueError(f"log_alpha {log_alpha.shape} is neither of the shape of cost "
                         f"{cost.shape} nor of one patch map {cost.shape[1:]}")
    return log_alpha


def _positive(value, name, shape, *, ignore):
    """``value`` as floats, positive (infinite only for ``shape``) where not ``ignore``."""
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    try:
        value = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r:.60}") from None
    if value.ndim and value.shape != tuple(shape):
        raise ValueError(f"{name} of shape {value.shape} is not a map of the patches "
                         f"{tuple(shape)}")
    value = np.where(ignore, 1.0, value)
    if np.any(np.isnan(value) | (value <= 0)) or (np.isinf(value).any() and name != "shape"):
        raise ValueError(f"{name} must be a positive number, got {value!r:.60}")
    return value


def _checked_pairs(confidence, correct):
    confidence = np.asarray(confidence, dtype=np.float64)
    correct = np.asarray(correct)
    if confidence.shape != correct.shape:
        raise ValueError(f"confidence {confidence.shape} and correct {correct.shape} differ "
                         "in shape")
    if correct.dtype != bool and not np.all(np.isin(correct, (0, 1))):
        raise ValueError("correct must be booleans (or 0 and 1)")
    if np.any(~np.isfinite(confidence) | (confidence < 0) | (confidence > 1)):
        raise ValueError("confidence must be finite and in [0, 1]")
    if confidence.size == 0:
        raise ValueError("no confidences to compare")
    return confidence.ravel(), correct.astype(bool).ravel()


def reliability(confidence, correct, *, bins=10):
    """Mean confidence, accuracy and count per bin of confidence: the reliability diagram.

    Parameters
    ----------
    confidence : array_like of float in [0, 1]
        The probability given to each chosen label (``bmap.confidence[used]``).
    correct : array_like of bool, same shape
        Whether each chosen label is the true one.
    bins : int, optional
        Equal-width bins over [0, 1]; the last one holds 1.

    Returns
    -------
    Reliability
        ``edges`` (bins + 1), and per bin ``confidence`` (mean), ``accuracy`` (share of
        correct labels; both NaN in an empty bin) and ``count``.

    Examples
    --------
    >>> r = reliability([0.1, 0.15, 0.9, 0.95], [False, False, True, False], bins=2)
    >>> r.confidence.tolist(), r.accuracy.tolist(), r.count.tolist()
    ([0.125, 0.925], [0.0, 0.5], [2, 2])
    """
    if isinstance(bins, (bool, np.bool_)) or not isinstance(bins, (int, np.integer)) \
            or bins < 1:
        raise ValueError(f"bins must be a positive integer, got {bins!r}")
    confidence, correct = _checked_pairs(confidence, correct)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.minimum((confidence * bins).astype(np.int64), bins - 1)
    count = np.bincount(which, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(which, confidence, minlength=bins) / count
        accuracy = np.bincount(which, correct.astype(np.float64), minlength=bins) / count
    return Reliability(edges, mean, accuracy, count)


def expected_calibration_error(confidence, correct, *, bins=10):
    """Expected calibration error: the count-weighted mean gap of accuracy and confidence.

    Parameters
    ----------
    confidence, correct, bins
        As for :func:`reliability`.

    Returns
    -------
    float
        ``sum_b n_b / n * |accuracy_b - confidence_b|`` over the bins of :func:`reliability`:
        0 for a calibrated confidence, up to 1.

    Examples
    --------
    >>> expected_calibration_error([0.9, 0.9, 0.6, 0.6], [True, False, True, False])
    0.25
    """
    table = reliability(confidence, correct, bins=bins)
    used = table.count > 0
    gaps = np.abs(table.accuracy[used] - table.confidence[used])
    return float(np.sum(table.count[used] * gaps) / table.count.sum())


def refined_value(prob, label, bank):
    """A continuous value between the PSFs of a family: the posterior mean within it.

    Parameters
    ----------
    prob : array_like, shape (K, ...)
        The posterior of each PSF (:func:`posterior`, ``bmap.posterior``).
    label : array_like of int, shape ``prob.shape[1:]``
        The chosen PSF (``bmap.label``); -1 where not estimated.
    bank : PSFBank

    Returns
    -------
    ndarray of float, shape of ``label``
        ``sum_k p_k v_k / sum_k p_k`` over the PSFs ``k`` of the family of the label
        (``bank.families``, values ``v_k = bank.values[k]``): the posterior mean of the value
        given the family. The bank value of the label where its family has fewer than 3
        PSFs (too few to read an order from); NaN where ``label`` is -1.

    Raises
    ------
    ValueError
        Shapes that do not match the bank, a label outside the bank, a posterior that is
        NaN or negative where a label was chosen.

    Notes
    -----
    Under a calibrated posterior this is the least-squares estimate of the value, given the
    family: it follows the posterior's mass across neighbouring PSFs where the label is
    unsure, and stays at the label where it is sure. On simulated scenes it has a lower
    RMSE than the vertex of the parabola through the costs of the label and its two family
    neighbours (``benchmarks/calibration.py``): most of the error of the label is a jump to
    another PSF of the family, which the local parabola cannot see.
    Values of a family all equal (no order) give that value.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> bank = PSFBank.gaussian([1.0, 2.0, 3.0])
    >>> prob = np.array([[0.25, 0.0], [0.75, 0.0], [0.0, 1.0]])
    >>> refined_value(prob, np.array([1, 2]), bank).tolist()
    [1.75, 3.0]
    """
    if not isinstance(bank, PSFBank):
        raise TypeError(f"bank must be a PSFBank, got {type(bank).__name__}")
    prob = np.asarray(prob, dtype=np.float64)
    label = np.asarray(label)
    if label.dtype.kind not in "iu":
        raise TypeError(f"label must be integers, got dtype {label.dtype}")
    if prob.shape != (len(bank), *label.shape):
        raise ValueError(f"posterior {prob.shape} is not one probability per PSF of the bank "
                         f"({len(bank)}) and per label {label.shape}")
    if np.any((label < -1) | (label >= len(bank))):
        raise ValueError(f"label must be -1 or a PSF index in 0..{len(bank) - 1}")
    flat_prob, flat_label = prob.reshape(len(bank), -1), label.ravel()
    estimated = flat_label >= 0
    chosen = flat_prob[:, estimated]
    if np.any(np.isnan(chosen) | (chosen < 0)):
        raise ValueError("posterior must be non-negative where a label was chosen")
    family = bank.family_ranks()[0]
    members = np.bincount(family)
    best = flat_label[estimated]
    weight = np.where(family[:, None] == family[best][None, :], chosen, 0.0)
    total = weight.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (weight * bank.values[:, None]).sum(axis=0) / total
    ordered = (members[family[best]] >= 3) & (total > 0)
    refined = np.full(flat_label.shape, np.nan)
    refined[estimated] = np.where(ordered, mean, bank.values[best])
    return refined.reshape(label.shape)
