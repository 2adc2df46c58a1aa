"""Selection: from the per-PSF scores to one label per patch (eq. 4), and what it means."""

import numpy as np

from . import engine, posterior
from .grid import NOT_ESTIMATED
from .maps import BlurMap


def select(scores, bank, *, mask=None, timings=None, aperture=None):
    """The PSF of least cost on each patch of ``mask``, with its alpha, noise and confidence.

    Parameters
    ----------
    scores : GridScores
        From :func:`blurmap.scoring.score_grid`, for the PSFs of ``bank``.
    bank : PSFBank
    mask : ndarray of bool, grid shape, optional
        Patches to label; default every scored patch. Patches outside it, or not scored,
        get ``NOT_ESTIMATED`` (-1).
    timings : dict, optional
        Kept in the map.
    aperture : ApertureEvidence, optional
        Profile scores of the ambiguous patches (:mod:`blurmap.aperture`): their posterior
        comes from the profile, and their label too, up to the PSFs it cannot tell apart
        (see :meth:`ApertureEvidence.labels`).

    Returns
    -------
    BlurMap

    Notes
    -----
    ``(k, alpha) = argmin log GL(H_k, alpha)`` (eq. 4), the minimum over alpha being the
    scores' ``cost``. ``posterior``: the probability of each PSF under a uniform prior over
    the bank, from the profile likelihood ``GL^(-(N-1)/2)`` tempered to the evidence a
    natural patch really holds (:func:`blurmap.posterior.posterior`, calibrated on simulated
    natural scenes); ``confidence`` is its value at ``k``. ``value_refined``: a value
    between the bank's, from the costs of ``k``'s neighbours in its family.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> from blurmap.grid import PatchGrid
    >>> from blurmap.scoring import score_grid
    >>> image = np.random.default_rng(0).random((8, 40))
    >>> bank = PSFBank.motion([1, 2])
    >>> scores = score_grid(image, bank, PatchGrid.for_image(image.shape, (1, 20)),
    ...                     cache=False)
    >>> select(scores, bank).label.shape
    (8, 2)
    """
    if scores.cost.shape[0] != len(bank):
        raise ValueError(f"scores of {scores.cost.shape[0]} PSFs for a bank of {len(bank)}")
    grid = scores.grid
    mask = np.ones(grid.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if mask.shape != grid.shape:
        raise ValueError(f"mask of shape {mask.shape} is not a map of the grid {grid.shape}")
    estimated = mask & scores.scored
    cost = scores.cost
    best = np.argmin(np.where(np.isnan(cost), np.inf, cost), axis=0)
    if aperture is not None:
        best = np.where(aperture.ambiguous, aperture.labels(cost, bank), best)
    prob = scores_posterior(scores, bank, aperture)
    fields = label_fields(scores, bank, best, labelled=estimated)
    confidence = np.where(estimated, np.take_along_axis(prob, best[None], axis=0)[0], np.nan)
    return BlurMap(scores=scores, bank=bank, mask=mask, **fields, confidence=confidence,
                   timings=dict(timings or {}), posterior=prob, aperture=aperture,
                   value_refined=posterior.refined_value(prob, fields["label"], bank))


def label_fields(scores, bank, best, *, labelled):
    """``label``, ``value``, ``alpha``, ``noise_sigma`` and ``alpha_at_edge`` of the PSF
    ``best`` (rows, cols) of each patch: labels where ``labelled`` (else ``NOT_ESTIMATED``),
    the fitted alpha and noise where the patch is also scored (else NaN, False)."""
    def chosen(per_psf):
        return np.take_along_axis(per_psf, best[None], axis=0)[0]

    fitted = labelled & scores.scored
    nan = np.full(best.shape, np.nan)
    return {
        "label": np.where(labelled, best, NOT_ESTIMATED).astype(np.int64),
        "value": np.where(labelled, bank.values[best], nan),
        "alpha": np.where(fitted, np.exp(chosen(scores.log_alpha)), nan),
        "noise_sigma": np.where(fitted, engine.noise_sigma(chosen(scores.residual),
                                                           scores.grid.n_pixels), nan),
        "alpha_at_edge": fitted & chosen(scores.at_edge),
    }


def scores_posterior(scores, bank, aperture=None):
    """The calibrated probability of each PSF of ``bank`` per patch (K, rows, cols) from the
    scores (:func:`blurmap.posterior.posterior`), from the profile scores on the ambiguous patches
    of ``aperture``; NaN where not scored."""
    cost = np.where(scores.scored, scores.cost, np.nan)
    prob = posterior.posterior(cost, scores.grid, bank=bank, log_alpha=scores.log_alpha)
    if aperture is not None and aperture.ambiguous.any():
        prob = np.where(aperture.ambiguous, aperture.posterior(bank), prob)
    return prob
