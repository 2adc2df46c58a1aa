"""The aperture problem: patches with one dominant orientation, scored on what they can tell.

A patch that varies along one direction ``u`` only (straight edges, stripes) is a profile
``f(u . x)``; blurred by a PSF ``h`` it is the profile blurred by the projection of ``h`` onto
``u``. PSFs with the same projection explain it equally well: a motion along the edges and no
motion; at 45 degrees, a horizontal and a vertical motion of one length. Eq. (3) on the whole
patch is not neutral between them: its prior, white differences along both axes, expects the
scene to vary along the edges too, and reads that it does not as blur along them, so that a
static striped patch is confidently labelled "moving along its stripes", and a striped patch
moving across its stripes is labelled moving along them.

The patches concerned are *ambiguous*: one dominant orientation (the coherence of the
structure tensor summed over the patch, :func:`orientation`, at least
:data:`COHERENCE_THRESHOLD`) in a direction along which the bank holds PSFs that their
projections cannot tell apart (:func:`confusable`). :func:`aperture_evidence` scores them on
their profile across the orientation (the mean of the pixels at each distance along ``u``)
with the PSFs' projections: the same criterion on the evidence the patch holds. PSFs with one
projection tie there, and :func:`blurmap.regularize` lets the neighbours choose among them.
A static edge need not be sharp (out of focus, a soft shadow): in the posterior each PSF
scores as the best of those up to :data:`EDGE_SOFTNESS` px wider (:func:`softened_costs`),
so that a soft edge ties no motion with the short motions across it.
"""

import functools
from dataclasses import dataclass

import numpy as np
from skimage.feature import structure_tensor

from . import posterior as posterior_module
from .bank import PSFBank
from .engine import profile_prior
from .grid import PatchGrid

ANGLES = 36
"""Directions of the profiles over [0, pi): a patch takes the nearest (at most 2.5 degrees
off, which moves an edge by under 1.1 px across a 25 px patch)."""
COHERENCE_THRESHOLD = 0.8
"""``((l1 - l2) / (l1 + l2))^2`` of the patch's structure tensor from which it has one
dominant orientation (the minor eigenvalue under 11 % of the major one). Textures moving by
8 px reach 0.5 to 0.8; striped patches 0.85 to 1 under noise 0.01 (0.87 to 0.95 for boards
15 px wide), so a higher threshold misses noisy stripes. The price, measured: the demo's
natural scene loses raw accuracy (69.3 -> 67.2 %; 68.5 % at 0.9, unchanged at 0.95), its
patches of moderate orientation losing the evidence along their edges; the oriented-texture
scenes of ``benchmarks/aperture.py`` gain most at 0.8 (objects after ``regularize`` 85.9 ->
87.6 %, 87.0 % at 0.9, 86.5 % at 0.95)."""
CONFUSION_RATIO = 1 / 3
"""Two PSFs are confusable along a direction where the distance between their projections
onto it is at most this share of its largest over the directions: a motion of length L and
no motion within about 19 degrees of the direction of the edges."""
ALIKE_RATIO = 0.05
"""The aperture problem exists in a bank where two PSFs have (nearly) the same projection
onto some direction, at most this share of their largest distance: a motion and no motion,
or two lengths, across the motion. Otherwise the profiles tell every pair apart and the
whole-patch criterion stands: measured coded-aperture kernels (Levin et al.) come no closer
than 0.18 to 0.29 of their largest distance along any direction, yet within
:data:`CONFUSION_RATIO`, and treating them as confusable moved a planar chart's raw labels
off its dominant depth (80 -> 67 % of the patches, ``real_levin.md``)."""
PROFILE_TEMPERING = {"C": 1.588, "GAMMA": 0.8071, "SHAPE": 6.260}
"""``n_eff = C (L - 1)^GAMMA`` and the Gamma shape of the posterior of a profile of L
samples. A profile is a 1-D signal of line means, not a row of pixels, and no calibration
study has measured its posterior; these are the 1-D constants fitted on the whole posterior's
likelihood (blurmap.posterior's before its constants were fitted on the confidence), under
which the aperture benchmark was built. The profile posterior feeds ``regularize`` (the raw
label is the whole-patch cost's), so the whole posterior is what counts: with the
confidence-fitted 1-D constants (shape 2.3, heavier tails) the neighbours overrode the
profile evidence (``benchmarks/aperture.py``, gravel / boards / boards: the objects' right
direction after regularize 98.9 -> 84.5 %, against 98.9 % with these)."""
MIN_BIN_SHARE = 0.5
"""A profile keeps the bins holding at least this share of the fullest bin's pixels (the
lines across the whole patch, not its corners)."""
EDGE_SOFTNESS = 1.0
"""Px by which a static scene's edges may be softer than sharp: on a profile, each PSF
scores as the best of the PSFs whose projection is up to this much wider than its own
(:func:`softened_costs`). A profile holds one edge's blur, and a real scene's edges are
not all sharp (an out-of-focus rim, a soft shadow), so that, scored as sharp, a soft edge
reads as a short motion across it; with the softness it reads as any PSF as narrow as the
edge, and the neighbours choose (``benchmarks/results/prior_limits.md``: coffee's upper
object 0.75 / 0.75 / 0.64 -> 0.84 / 0.84 / 0.83 over three draws). 0.5 px left coffee at
0.77; wider margins changed nothing. The price: on brick's first draw the upper object
loses its smooth part in the outline rounds (0.86 -> 0.51; 0.86 and 0.83 on the other two);
on the oriented textures of ``benchmarks/aperture.py`` a short motion across stripes ties
with no motion, and the objects lose 1 to 4 points after regularisation."""
_QUANTILES = 128  # of each projection, for the distances between them


@dataclass(eq=False)
class ApertureEvidence:
    """The orientation of each patch and the profile scores of the ambiguous ones.

    Attributes
    ----------
    coherence : ndarray of float, (rows, cols)
        ``((l1 - l2) / (l1 + l2))^2`` of the structure tensor summed over the patch; 0 on a
        flat patch.
    angle : ndarray of float, (rows, cols)
        Direction of the dominant gradient, radians in [0, pi) from the row axis towards the
        column axis (0: the patch varies along its rows, its edges are horizontal).
    ambiguous : ndarray of bool, (rows, cols)
        The patches scored on their profile.
    cost, log_alpha : ndarray of float, (K, rows, cols)
        The profile's ``min over alpha of log GL`` and its minimiser for each PSF's
        projection; NaN where not ambiguous.
    length : ndarray of int, (rows, cols)
        Samples of the profile; 0 where not ambiguous.
    """

    coherence: np.ndarray
    angle: np.ndarray
    ambiguous: np.ndarray
    cost: np.ndarray
    log_alpha: np.ndarray
    length: np.ndarray

    def posterior(self, bank, *, softness=EDGE_SOFTNESS):
        """The posterior of the profile scores (K, rows, cols) of ``bank``'s PSFs, each
        scored as the best of those up to ``softness`` px wider (:func:`softened_costs`),
        tempered by :data:`PROFILE_TEMPERING` for a profile of its length; NaN where not
        ambiguous."""
        cost = softened_costs(self.cost, self.angle, self.ambiguous, bank, softness=softness)
        out = np.full(self.cost.shape, np.nan)
        for length in np.unique(self.length[self.ambiguous]):
            where = self.ambiguous & (self.length == length)
            n_eff = PROFILE_TEMPERING["C"] * (int(length) - 1) ** PROFILE_TEMPERING["GAMMA"]
            out[:, where] = posterior_module.posterior(
                cost[:, where], (1, int(length)), n_eff=n_eff,
                shape=PROFILE_TEMPERING["SHAPE"])
        return out

    def labels(self, cost, bank):
        """A label for each ambiguous patch (-1 elsewhere): of the PSF of least profile
        cost and those confusable with it along the patch's direction (which the profile
        cannot tell from it, :func:`confusable`), the one of least whole-patch ``cost``
        (K, rows, cols)."""
        profile = np.where(self.ambiguous, self.cost, np.inf)
        best = np.argmin(profile, axis=0)
        table = confusable(bank)[nearest_direction(self.angle), best]  # rows, cols, K
        candidates = np.moveaxis(table, -1, 0) | (np.arange(len(bank))[:, None, None] == best)
        whole = np.where(candidates & ~np.isnan(cost), cost, np.inf)
        best = np.where(np.isinf(whole).all(axis=0), best, np.argmin(whole, axis=0))
        return np.where(self.ambiguous, best, -1)

    def arrays(self):
        """Its fields by name, for a file."""
        return {name: getattr(self, name) for name in
                ("coherence", "angle", "ambiguous", "cost", "log_alpha", "length")}


def orientation(image, grid, *, sigma=1.0):
    """Coherence and direction of the dominant gradient of each patch (structure tensor).

    Parameters
    ----------
    image : ndarray, 2-D float
    grid : PatchGrid
    sigma : float, optional
        Of the Gaussian window of :func:`skimage.feature.structure_tensor`; the tensor is
        then summed over each patch.

    Returns
    -------
    coherence, angle : ndarray of float, grid shape
        See :class:`ApertureEvidence`.

    Examples
    --------
    >>> stripes = np.tile(np.sin(np.arange(20.0))[:, None], (1, 20))  # horizontal edges
    >>> coherence, angle = orientation(stripes, PatchGrid.for_image((20, 20), 10))
    >>> bool(coherence.min() > 0.99), bool(np.allclose(angle, 0, atol=1e-6))
    (True, True)
    """
    return orientation_of_sums(*(grid.sum_in_patches(t) for t in structure_tensor(
        image, sigma=sigma, mode="nearest", order="rc")))


TENSOR_REACH = 6
"""Pixels beyond which the structure tensor (sigma 1) does not see: a tile read with this
margin gives the tensor of the whole image on the tile."""


def orientation_of_sums(a_rr, a_rc, a_cc):
    """Coherence and direction from the structure tensor's components summed per patch."""
    trace = a_rr + a_cc
    spread = (a_rr - a_cc) ** 2 + 4 * a_rc ** 2
    coherence = np.where(trace > 0, spread / np.where(trace > 0, trace, 1.0) ** 2, 0.0)
    angle = np.mod(0.5 * np.arctan2(2 * a_rc, a_rr - a_cc), np.pi)
    return np.clip(coherence, 0.0, 1.0), angle


def direction_angles():
    """The :data:`ANGLES` directions of the profiles, radians in [0, pi)."""
    return np.arange(ANGLES) * np.pi / ANGLES


def nearest_direction(angle):
    """Index in :func:`direction_angles` of the direction nearest each angle."""
    return np.rint(np.mod(angle, np.pi) / (np.pi / ANGLES)).astype(np.int64) % ANGLES


def projection(psf, angle):
    """The projection of a PSF onto a direction: a 1-D PSF.

    Each pixel ``(i, j)`` goes to the bin of ``(i cos(angle) + j sin(angle)) / w`` rounded,
    ``w = max(|cos|, |sin|)`` (1 px along the axes, 1 / sqrt(2) px along the diagonals), as
    the pixels of a patch do in its profile (:func:`profile_operator`): along the axes the
    projection is exactly the PSF's row or column sums, along the diagonals its sums over
    the anti-diagonals or diagonals; in between, a pixel lies within ``w / 2`` of its bin.

    Examples
    --------
    >>> from blurmap.bank import motion_psf
    >>> projection(motion_psf(3), np.pi / 2).tolist(), projection(motion_psf(3), 0).tolist()
    ([0.3333333333333333, 0.3333333333333333, 0.3333333333333333], [1.0])
    """
    psf = np.asarray(psf, dtype=np.float64)
    bins = _bins(psf.shape, angle)
    return np.bincount(bins.ravel(), weights=psf.ravel())


def confusable(bank):
    """Which PSFs of the bank their projections cannot tell apart, per direction.

    Parameters
    ----------
    bank : PSFBank

    Returns
    -------
    ndarray of bool, (ANGLES, K, K)
        ``[d, i, j]``: PSFs ``i != j`` whose projections onto direction ``d`` (of
        :func:`direction_angles`) are at a distance of at most :data:`CONFUSION_RATIO`
        times their largest over the directions. The distance is the Wasserstein distance
        between the projections centred on their means (a shift of a PSF only shifts the
        scene). PSFs equal along every direction are never confusable.

    Examples
    --------
    >>> bank = PSFBank.motion([1, 4]) + PSFBank.motion([4], angle=90)
    >>> table = confusable(bank)
    >>> bool(table[0, 0, 1]), bool(table[ANGLES // 2, 0, 1]), bool(table[ANGLES // 4, 1, 2])
    (True, False, True)
    """
    table = _distance_ratios(_as_key(bank)) <= CONFUSION_RATIO
    table.flags.writeable = False
    return table


def _as_key(bank):
    return tuple((psf.shape, psf.tobytes()) for psf in
                 (np.asarray(p, dtype=np.float64) for p in bank))


@functools.lru_cache(maxsize=16)
def _bank_quantiles(psfs):
    """The centred quantile functions of the projections of every PSF (given as shape and
    bytes) onto every direction, (K, ANGLES, Q): once per bank (read-only)."""
    angles = direction_angles()
    quantiles = np.stack([_centred_quantiles(np.frombuffer(data).reshape(shape), angles)
                          for shape, data in psfs])
    quantiles.flags.writeable = False
    return quantiles


@functools.lru_cache(maxsize=16)
def _distance_ratios(psfs):
    """The distance between the centred projections of every two PSFs (given as shape and
    bytes) per direction over its largest, (ANGLES, K, K); infinite for PSFs equal along
    every direction. Once per bank, however many maps, blocks and labellings ask for it
    (read-only)."""
    quantiles = _bank_quantiles(psfs)  # K, A, Q
    k = len(quantiles)
    distance = np.empty((ANGLES, k, k))
    for i in range(k):
        distance[:, i] = np.abs(quantiles[i][None] - quantiles).mean(axis=-1).T
    largest = distance.max(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(largest > 1e-9, distance / largest, np.inf)
    ratio.flags.writeable = False
    return ratio


def spreads(bank):
    """The width of each PSF's projection onto each direction: the mean distance of its
    mass from the projection's centre, px, (ANGLES, K) (read-only).

    Examples
    --------
    >>> widths = spreads(PSFBank.motion([1, 4]))
    >>> widths[0].round(3).tolist(), widths[ANGLES // 2].round(3).tolist()
    ([0.0, 0.0], [0.0, 1.0])
    """
    return _spreads(_as_key(bank))


@functools.lru_cache(maxsize=16)
def _spreads(psfs):
    widths = np.abs(_bank_quantiles(psfs)).mean(axis=-1).T
    widths.flags.writeable = False
    return widths


@functools.lru_cache(maxsize=64)
def _softer(psfs, softness):
    """``[d, k, j]``: PSF ``j``'s projection onto direction ``d`` is as wide as ``k``'s or
    up to ``softness`` px wider, (ANGLES, K, K) (read-only)."""
    widths = _spreads(psfs)
    wider = widths[:, None, :] - widths[:, :, None]
    table = (wider >= -1e-9) & (wider <= softness + 1e-9)
    table.flags.writeable = False
    return table


def softened_costs(cost, angle, where, bank, *, softness):
    """Profile costs under soft edges: on each patch of ``where``, each PSF takes the least
    ``cost`` among the PSFs whose projection onto the patch's direction is as wide as its
    own or up to ``softness`` px wider (:func:`spreads`): an edge softer than the scene's
    sharpest is explained by any PSF narrower than it.

    Parameters
    ----------
    cost : ndarray of float, (K, rows, cols)
        Profile costs (NaN where not scored).
    angle : ndarray of float, (rows, cols)
    where : ndarray of bool, (rows, cols)
    bank : PSFBank
    softness : float
        Px (>= 0); 0 returns ``cost``.

    Raises
    ------
    ValueError
        A negative (or NaN) softness.

    Returns
    -------
    ndarray of float, (K, rows, cols)

    Examples
    --------
    >>> bank = PSFBank.motion([1, 2, 10])
    >>> cost = np.array([3.0, 1.0, 2.0])[:, None, None]
    >>> softened_costs(cost, np.full((1, 1), np.pi / 2), np.ones((1, 1), bool), bank,
    ...                softness=1.0).ravel().tolist()
    [1.0, 1.0, 2.0]
    """
    if not softness >= 0:
        raise ValueError(f"softness must be >= 0 px, got {softness!r}")
    if softness == 0 or not where.any():
        return cost
    softer = _softer(_as_key(bank), float(softness))
    direction = nearest_direction(angle)
    out = cost.copy()
    for d in np.unique(direction[where]):
        rows, cols = np.nonzero(where & (direction == d))
        here = cost[:, rows, cols]
        for k, allowed in enumerate(softer[d]):
            out[k, rows, cols] = here[allowed].min(axis=0)
    return out


def profile_operator(patch, angle):
    """The matrix that maps a flattened patch to its profile across ``angle``.

    Returns
    -------
    ndarray, (patch pixels, L)
        Column ``b`` averages the pixels of bin ``b`` (see :func:`projection`), over the
        contiguous bins that hold at least :data:`MIN_BIN_SHARE` of the fullest's pixels.
    """
    bins = _bins(patch, angle).ravel()
    counts = np.bincount(bins)
    full = np.flatnonzero(counts >= MIN_BIN_SHARE * counts.max())
    kept = np.arange(full[0], full[-1] + 1)
    operator = (bins[:, None] == kept[None, :]).astype(np.float64)
    return operator / operator.sum(axis=0)


def ambiguous_patches(coherence, angle, bank, where):
    """The patches of ``where`` with one dominant orientation in a direction along which
    ``bank`` holds confusable PSFs."""
    directions_with_pairs = confusable(bank).any(axis=(1, 2))
    return (where & (coherence >= COHERENCE_THRESHOLD)
            & directions_with_pairs[nearest_direction(angle)])


def aperture_evidence(image, bank, grid, where, *, score, scene_blur=0.0, orientations=None):
    """Orientation of every patch and profile scores of the ambiguous patches of ``where``.

    Parameters
    ----------
    image : ndarray, 2-D float (checked)
    bank : PSFBank
    grid : PatchGrid
        Of 2-D patches (at least 3 x 3): 1-D patches have no orientation to speak of.
    where : ndarray of bool, grid shape
        The patches that may be ambiguous (those to estimate).
    score : callable
        ``score(image, bank, grid, mask, scene_blur=...) -> GridScores``: the scoring of the
        map (its method, alpha search, cache), applied to the profiles under the prior
        ``scene_blur`` of each direction's profiles.
    scene_blur : float, SceneSpectrum or LocalSmoothness, optional
        The prior of the map's patches; a spectrum (or each member of a family) is read
        along each direction's profiles (:func:`blurmap.engine.profile_prior`).
    orientations : (coherence, angle), optional
        Of every patch, if known (a tile of a larger image); default :func:`orientation`.

    Returns
    -------
    ApertureEvidence
    """
    coherence, angle = orientation(image, grid) if orientations is None else orientations
    ambiguous = ambiguous_patches(coherence, angle, bank, where)
    cost = np.full((len(bank), *grid.shape), np.nan)
    log_alpha = np.full(cost.shape, np.nan)
    length = np.zeros(grid.shape, dtype=np.int64)
    windows = grid.windows(image)
    direction = nearest_direction(angle)
    for d, theta in enumerate(direction_angles()):
        here = ambiguous & (direction == d)
        if not here.any():
            continue
        operator = profile_operator(grid.patch, theta)
        profiles = windows[here].reshape(int(here.sum()), -1) @ operator
        n = operator.shape[1]
        projected = PSFBank([projection(psf, theta)[None] for psf in bank], bank.values)
        if max(p.shape[1] for p in projected) >= n:
            ambiguous &= ~here  # a profile too short for the projections: not rescored
            continue
        scores = score(profiles, projected, PatchGrid.for_image(profiles.shape, (1, n)),
                       np.ones((len(profiles), 1), dtype=bool),
                       scene_blur=profile_prior(scene_blur, theta))
        scored = scores.scored[:, 0]
        rows, cols = np.nonzero(here)
        ambiguous[rows[~scored], cols[~scored]] = False
        rows, cols = rows[scored], cols[scored]
        cost[:, rows, cols] = scores.cost[:, scored, 0]
        log_alpha[:, rows, cols] = scores.log_alpha[:, scored, 0]
        length[rows, cols] = n
    return ApertureEvidence(coherence=coherence, angle=angle, ambiguous=ambiguous, cost=cost,
                            log_alpha=log_alpha, length=length)


def applies(bank, grid):
    """Whether aperture evidence is computed: 2-D patches (3 x 3 or more) and a bank with
    two PSFs of (nearly) the same projection onto some direction (:data:`ALIKE_RATIO`)."""
    return min(grid.patch) >= 3 and bool(
        (_distance_ratios(_as_key(bank)) <= ALIKE_RATIO).any())


def _bins(shape, angle):
    """Bin of each pixel: ``i cos + j sin`` in units of ``max(|cos|, |sin|)``, rounded, so
    that each line of pixels along the axis nearer the direction puts one pixel in each bin
    (along the axes and the diagonals, the bins are exactly the lines of pixels across)."""
    rows, cols = np.indices(shape)
    cos, sin = np.cos(angle), np.sin(angle)
    offset = np.floor((rows * cos + cols * sin) / max(abs(cos), abs(sin)) + 0.5 + 1e-9)
    return (offset - offset.min()).astype(np.int64)


def _centred_quantiles(psf, angles):
    """The quantile function of the projection of ``psf`` (pixel masses at their exact
    distances along each direction, centred), at ``_QUANTILES`` levels: (angles, Q)."""
    weights = psf.ravel() / psf.sum()
    rows, cols = np.indices(psf.shape)
    levels = (np.arange(_QUANTILES) + 0.5) / _QUANTILES
    out = np.empty((len(angles), _QUANTILES))
    for a, theta in enumerate(angles):
        t = (rows * np.cos(theta) + cols * np.sin(theta)).ravel()
        order = np.argsort(t, kind="stable")
        t, w = t[order], weights[order]
        t = t - np.dot(t, w)
        cumulative = np.cumsum(w)
        out[a] = t[np.minimum(np.searchsorted(cumulative, levels), len(t) - 1)]
    return out
