"""The outlines of blurred regions over a sharp background, placed by smaller windows.

A patch that straddles the outline of a moving object holds both a blurred and a sharp
part. No blur explains both (a sharp scene may be smooth), while the object's motion cannot
explain the sharp part, so such a patch reads as sharp until the object covers most of its
window, and the regularised object comes out smaller than it is by about a quarter of a
patch on every side (``benchmarks/prior.py`` (e)). :func:`refine_outlines` regularises the
map, then rescores the patches within a few grid steps of its outlines with windows about
half as wide at the same centres, where the same share of a window is half as many pixels,
and lets each choose between the two labels that meet there: no blur, or the label of the
blurred region next to it. The regions then grow or shrink, round after round, until the
outlines stop moving. The smaller windows share the bias, less of it: on an outline they
still read as sharp while a third of them is. :func:`place_outlines` reads each of them as
the window of a straight outline instead (:class:`SplitEvidence`: sharp, blurred, or split
at every offset, each scored exactly by :func:`blurmap.engine.decompose_layers`) and moves
the outlines of a regularised map by up to one grid step.
"""

import time

import numpy as np
from scipy import ndimage

from .cache import DecompositionCache, resolve_cache
from .checks import check_count
from .eight_bit import dithered
from .engine import LocalSmoothness, SceneSpectrum, decompose_layers, score_patches
from .grid import PatchGrid, as_pair
from .identify import identify
from .maps import BlurMap
from .posterior import check_probability, posterior
from .regularize import (
    _MAX_UNARY,
    Solution,
    _check_label_prior,
    energy,
    energy_problem,
)
from .scoring import AlphaSearch

DEFAULT_REACH = 4
"""Grid steps on each side of an outline rescored in each round. Half a 25 x 25 patch at
step 5 (2) is about the band the regularised map gets wrong; 4 also reaches the parts of
an object whose evidence is weak at the full patch: on ``benchmarks/prior.py`` (e) it
raised the upper object's IoU from 0.64 to 0.81 on brick, from 0.37 to 0.51 on astronaut,
and lowered chelsea's background from 41 to 32 % (on the oriented textures of
``aperture.py`` the backgrounds from 75.1 to 72.0 %, the objects unchanged; scratch,
2026-12-15)."""
DEFAULT_ROUNDS = 12
"""The most rounds: on the scenes of ``benchmarks/prior.py`` (e) the rounds settle after 3
to 12 (a few do not within 12; 6 gave the same IoUs within 0.06)."""
GROWTH = 5
"""How far, in bands, the outlines may move from the regularised map's: a region grows or
shrinks by at most ``GROWTH * reach`` grid steps (the patches beyond are held to their
labels). On ``benchmarks/prior.py`` (e), with a reach of 2, 3 lowered the upper object's
IoUs by up to 0.05, no bound raised rocket's by 0.08 (scratch)."""
NEAR_CYCLE = 0.01
"""The rounds close a cycle when their labels come back within this share of the patches of
an earlier round's (not the last one's), not only to the same labels: the bands then swing
between a few states that differ by a handful of patches and never repeat one. On
``benchmarks/prior.py`` (e), three noise draws of thirteen backgrounds (scratch,
2026-12-24), brick's first draw swung so for 12 rounds (upper object's IoU 0.51; 0.87 with
the cycle closed), the other draws moved by 0.06 at most."""
BAND_NO_BLUR_PRIOR = 0.5
"""The prior of no blur on a patch near an outline. The share of sharp patches around the
moving regions of the regularised map, measured on other scenes (backgrounds from camera,
astronaut, moon and coins; a scratch study of 2026-12-15), was 0.43 on the regions' outer
ring, 0.6 and 0.7 one and two steps further out and 0.22 one step inside; a prior that
followed it changed the IoUs of ``benchmarks/prior.py`` (e) by 0.02 at most. The image's
fitted prior instead (0.7 for no blur), in the refinement that
:func:`blurmap.appearance.refine_with_appearance` starts from, left its upper object at
an IoU of 0.54 on gravel and 0.37 on brick, against 0.80 and 0.82 (scratch, 2026-12-15):
a patch near an outline is sharp less often than the image is. ``band_no_blur=None`` uses
the label prior given, for a prior per patch that tells the two sides apart
(:mod:`blurmap.appearance`)."""


SPLIT_ANGLES = 16
"""Orientations of the straight outlines :class:`SplitEvidence` lays across a window."""
SPLIT_SPREAD = 1
"""How far, in steps of ``2 pi / SPLIT_ANGLES``, the normal of a split may turn from that
of the map's outline at the patch."""
SPLIT_SHARE = 0.5
"""The prior that an outline crosses a window near one, uniform over the splits; the rest
is shared by the whole sharp and the whole blurred window."""


def refine_outlines(bmap, image, *, patch=None, reach=DEFAULT_REACH, rounds=DEFAULT_ROUNDS,
                    band_no_blur=BAND_NO_BLUR_PRIOR, cache=True, **regularize_options):
    """A regularised map whose blurred regions' outlines are placed by smaller windows.

    Parameters
    ----------
    bmap : BlurMap
        A map of one scale from :func:`blurmap.identify` (or a regularised one: its raw map
        is used), with a bank that holds a no-blur PSF (:meth:`PSFBank.no_blur`).
    image : array_like, 2-D
        The image ``bmap`` was identified on (grey, as given to :func:`identify`; the
        luminance of a colour image).
    patch : int or (int, int), optional
        The smaller windows: default about half the map's patch, of the same parity (13 for
        25), so that their centres are those of the map's patches.
    reach : int, optional
        Grid steps on each side of an outline whose patches are rescored each round.
    rounds : int, optional
        The most rounds of rescoring and regularising (at least 1); the regions move by at
        most :data:`GROWTH` times ``reach`` grid steps in all.
    band_no_blur : float or None, optional
        The prior of no blur, against the blurred label across the outline, on the patches
        rescored (in (0, 1); default :data:`BAND_NO_BLUR_PRIOR`). None: the label prior
        (``label_prior``) restricted to those two labels on each patch, ``P(no blur) /
        (P(no blur) + P(k))`` with no blur summed over the bank's no-blur PSFs, for a prior
        per patch such as :func:`blurmap.appearance.appearance_prior`'s; without a label
        prior, :data:`BAND_NO_BLUR_PRIOR`. A prior shared by the bank's blurs weighs no
        blur more the more PSFs share it (``label_prior=0.5`` over 18 motions: 0.947).
    cache : bool, path or DecompositionCache, optional
        As in :func:`identify`, for the smaller windows' decompositions (those under a
        spectrum measured on this image, ``scene_blur="sharpest"``, stay in memory).
    **regularize_options
        Passed to :func:`blurmap.regularize` for the first map and for the energy of every
        round (``smoothness``, ``pairwise``, ``solver``, ``connectivity``, ``iterations``,
        ``label_prior``); ``image`` is this function's.

    Returns
    -------
    BlurMap
        As from :func:`blurmap.regularize` (``regularization["energy"]`` is the energy of
        the labels under its unary, so that the two maps compare), with
        ``regularization["outlines"]``: ``patch``, ``reach``, ``band_no_blur`` (the
        number used, or "label prior"), ``rounds`` (those run: 0
        where the map has no outline), ``settled`` (``"converged"``: a round changed
        nothing; ``"cycle"``: the labels came back to those of an earlier round, and one
        more solve, not counted in ``rounds``, rescored the bands of the whole cycle at
        once; ``"rounds"``: neither within ``rounds``; ``"no outline"``: none to begin
        with, or none left), ``changed`` (patches whose label differs from the regularised
        map's), ``rescored`` (patches rescored in any round) and ``band_energy`` (the
        energy the last solve minimised: the band rescored); ``timings["outlines_s"]``,
        the seconds after the first regularisation (``regularize_s`` counts the whole
        call). After a rescoring, each patch's ``posterior`` is that given its neighbours'
        labels (:func:`blurmap.regularize`'s ``conditional_posterior``), from the two labels
        of the band where the last solve rescored it and from :func:`blurmap.regularize`'s
        unary elsewhere, not TRW-S marginals.

    Raises
    ------
    ValueError
        A bank without a no-blur PSF, a map of several scales, an image of another shape,
        windows not smaller than the patch or under 2 pixels, a bad reach or count of
        rounds, a bad option of :func:`blurmap.regularize`.
    TypeError
        A map that is not a BlurMap, or a bad option type.

    Notes
    -----
    Outside the rescored band every patch keeps the unary of :func:`blurmap.regularize`,
    and those beyond :data:`GROWTH` times ``reach`` grid steps from the regularised map's
    outlines keep its labels. Inside the band, a patch on the sharp side of an outline
    chooses between no blur and the label of the nearest blurred patch, one on the blurred
    side between its own label and no blur, with the smaller windows' posterior restricted
    to those two labels (no blur summed over the bank's no-blur PSFs, and the one of the
    blurred label's family chosen) and a prior of ``band_no_blur`` for no blur (or the
    label prior's of the two); every other label is ruled out there. The
    smaller windows are scored on the map's estimated patches by :func:`identify` with the
    map's method, scene prior (``bmap.scene_blur``) and noise floor
    (``bmap.settings["dither"]``), one scale, no profile scores and the default alpha
    search. The band leaves out the patches whose window was not scored (textureless, or
    outside the map's mask) and those the map found ambiguous (one orientation): there the
    label prior keeps deciding. For a map of ``channels="joint"`` the smaller windows score
    the grey image given.

    Examples
    --------
    >>> from blurmap import PSFBank, identify, simulate
    >>> rng = np.random.default_rng(0)
    >>> bank = PSFBank.motion([1, 4])
    >>> labels = np.zeros((60, 60), int)
    >>> labels[:, 30:] = 1
    >>> image, _ = simulate(rng.random((60, 60)), bank, labels=labels, noise=0.01, seed=0)
    >>> bmap = identify(image, bank, patch=15, step=3, cache=False)
    >>> refined = refine_outlines(bmap, image, label_prior=0.5, cache=False)
    >>> refined.regularization["outlines"]["patch"]
    (7, 7)
    """
    return _refine_outlines(bmap, image, patch=patch, reach=reach, rounds=rounds,
                            band_no_blur=band_no_blur, cache=cache, windows={},
                            **regularize_options)


def place_outlines(bmap, image, *, patch=None, band_no_blur=BAND_NO_BLUR_PRIOR,
                   **regularize_options):
    """A regularised map with its outlines moved by up to one grid step, where the smaller
    windows read as split by a straight outline.

    The patches on either side of an outline between sharp and blurred labels choose between
    no blur and the blurred label across, as in :func:`refine_outlines`, but each smaller
    window is read as the window of a straight outline (:class:`SplitEvidence`), which
    does not read a window half covered by a blur as sharp; every other patch keeps its
    label. One solve, the pairwise terms of :func:`blurmap.regularize` with the
    neighbours held.

    Parameters
    ----------
    bmap : BlurMap
        A regularised map of one scale (from :func:`blurmap.regularize`,
        :func:`refine_outlines`, ...), with a bank that holds a no-blur PSF.
    image : array_like, 2-D
        The grey image its raw map was identified on.
    patch : int or (int, int), optional
        The smaller windows, as in :func:`refine_outlines`.
    band_no_blur : float, optional
        The prior of no blur against the label across, on each patch of the outlines.
    **regularize_options
        The pairwise options of :func:`blurmap.regularize` (``smoothness``, ``pairwise``,
        ``solver``, ``connectivity``, ``iterations``); its ``image`` is this function's.

    Returns
    -------
    BlurMap
        With the map's ``regularization`` records and ``regularization["placed"]``:
        ``patch``, ``band_no_blur``, ``changed`` (patches whose label changed);
        ``regularization["energy"]`` is that of :func:`blurmap.regularize`'s unary, each
        patch's posterior that given its neighbours' labels, under the split windows' two
        labels on the outlines.

    Raises
    ------
    ValueError
        A map that is not regularised, or as :func:`refine_outlines`.
    TypeError
        A map that is not a BlurMap.

    Notes
    -----
    On the Fig. 4 scenes of ``benchmarks/prior.py`` (e), three noise draws of thirteen
    backgrounds, after the recipe's :func:`blurmap.appearance.refine_with_appearance`
    (scratch, 2026-12-24): the objects' mean IoU rose from 0.874 to 0.901 (lower) and from
    0.836 to 0.888 (upper), the backgrounds' "no motion" share stayed at 99.6 %; the first
    ring of patches inside the objects, which the windows read as sharp, is where it gains.

    Examples
    --------
    The right half of a texture moves 5 px vertically; the regularised map's outline lies
    a step inside it, and the placing moves it out:

    >>> from blurmap import PSFBank, identify, regularize, simulate
    >>> scene = ndimage.gaussian_filter(np.random.default_rng(0).random((60, 80)), 0.7)
    >>> bank = PSFBank.motion([1, 5], angle=90)
    >>> moving = np.broadcast_to(np.arange(80) >= 40, scene.shape).astype(int)
    >>> image, _ = simulate(scene, bank, labels=moving, noise=0.01, seed=0)
    >>> bmap = identify(image, bank, patch=15, step=3, cache=False)
    >>> regularised = regularize(bmap, image=image, label_prior=0.5)
    >>> placed = place_outlines(regularised, image)
    >>> truth = bmap.grid.centres()[1] > 39.5
    >>> bool((placed.label == truth).mean() > (regularised.label == truth).mean())
    True
    """
    if not isinstance(bmap, BlurMap):
        raise TypeError(f"bmap must be a BlurMap, got {type(bmap).__name__}")
    if bmap.regularization is None:
        raise ValueError("place_outlines needs a regularised map: regularize it first")
    started = time.perf_counter()
    sharp = _sharp_labels(bmap)
    image = _checked_image(image, bmap)
    small = _small_patch(bmap.grid.patch, patch)
    band_no_blur = check_probability(band_no_blur, "band_no_blur")
    problem = energy_problem(bmap, image=image, **regularize_options)
    evidence = SplitEvidence(problem.bmap, image, small, sharp)
    labels, unary = placed_labels(problem, evidence, bmap.label, band_no_blur)
    plain = energy(labels, problem.unary, problem.pairwise, problem.weights)
    record = {"patch": small, "band_no_blur": band_no_blur,
              "changed": int(np.count_nonzero(labels != bmap.label))}
    kept = {key: bmap.regularization[key] for key in ("outlines", "appearance")
            if key in bmap.regularization}
    return problem.labelled_map(Solution(labels, None, plain, 0), unary=unary,
                                started=started, **kept, placed=record)


def placed_labels(problem, evidence, labels, band_no_blur=BAND_NO_BLUR_PRIOR, unary=None):
    """The labels of :func:`place_outlines` on an energy problem, and the unary of its
    solve: ``evidence`` (a :class:`SplitEvidence`) on the patches within one step of an
    outline of ``labels``, ``unary`` (default the problem's) elsewhere, held there."""
    raw = problem.bmap
    unary = problem.unary if unary is None else unary
    sharp = list(raw.bank.no_blur())
    band, other = _band(labels, sharp, 1)
    band &= _rescorable(raw, evidence)
    if not band.any():
        return np.asarray(labels), unary
    normal = _outline_normals(labels, sharp, raw.grid.step)
    unary = _band_unary(unary, band, other, _sharp_of(raw.bank, sharp), evidence,
                        band_no_blur, normal)
    return problem.solve(_frozen(unary, ~band, labels)).labels, unary


def _refine_outlines(bmap, image, *, patch, reach, rounds, band_no_blur, cache, windows,
                     **regularize_options):
    """:func:`refine_outlines`, the smaller windows' posterior kept in ``windows`` (a dict,
    by window shape) for the next call on the same map and image."""
    started = time.perf_counter()
    if not isinstance(bmap, BlurMap):
        raise TypeError(f"bmap must be a BlurMap, got {type(bmap).__name__}")
    sharp = _sharp_labels(bmap)
    image = _checked_image(image, bmap)
    small = _small_patch(bmap.grid.patch, patch)
    reach = check_count(reach, "reach", minimum=1)
    rounds = check_count(rounds, "rounds", minimum=1)
    if band_no_blur is not None:
        band_no_blur = check_probability(band_no_blur, "band_no_blur")
    problem = energy_problem(bmap, image=image, **regularize_options)
    band_prior = _band_prior(band_no_blur, regularize_options.get("label_prior"), bmap, sharp)
    raw = problem.bmap
    solution = problem.solve(problem.unary)
    first = solution.labels
    outlines_started = time.perf_counter()
    sharp_of = _sharp_of(raw.bank, sharp)
    history, bands, settled = [first], [], "no outline"
    sharp_side = movable = None

    def solve(band, other):
        """The labels with ``band`` rescored, the rest held beyond the reach of growth."""
        unary = _band_unary(problem.unary, band, other, sharp_of, sharp_side, band_prior)
        return problem.solve(_frozen(unary, ~movable, first)), unary

    while len(bands) < rounds:
        band, other = _band(solution.labels, sharp, reach)
        if not band.any():
            settled = "no outline"
            break
        if sharp_side is None:  # the smaller windows, once there is an outline to place
            if small not in windows:
                windows[small] = _WindowEvidence(_band_posterior(raw, image, small, sharp,
                                                                 cache=cache))
            sharp_side = windows[small]
            movable = _band(first, sharp, GROWTH * reach)[0]
        bands.append(band & movable & _rescorable(raw, sharp_side))
        solution, unary = solve(bands[-1], other)
        repeated, cycle_band = _repeated(history, bands, solution.labels)
        if repeated is not None:
            settled = repeated
            if cycle_band is not None:  # settle the cycle on all its bands at once
                solution, unary = solve(cycle_band, _band(solution.labels, sharp, reach)[1])
            break
        history.append(solution.labels)
        settled = "rounds"
    rescored = np.logical_or.reduce(bands) if bands else np.zeros(first.shape, dtype=bool)
    record = {"patch": small, "reach": reach, "rounds": len(bands), "settled": settled,
              "band_no_blur": "label prior" if np.ndim(band_prior) else band_prior,
              "changed": int(np.count_nonzero(solution.labels != first)),
              "rescored": int(np.count_nonzero(rescored)),
              "band_energy": solution.energy}
    if bands:  # each patch's posterior given its neighbours, without the holding
        solution = solution._replace(marginals=None)
    # the energy of regularize, so that the two maps compare
    plain = energy(solution.labels, problem.unary, problem.pairwise, problem.weights)
    refined = problem.labelled_map(solution, unary=unary if bands else None, started=started,
                                   energy=plain, outlines=record)
    refined.timings["outlines_s"] = time.perf_counter() - outlines_started
    return refined


def _repeated(history, bands, labels):
    """``("converged", None)`` where ``labels`` are the last of ``history`` (the labels
    each of ``bands`` was drawn from), ``("cycle", band)`` where they are an earlier one's,
    with the union of the bands of the states since; ``(None, None)`` where they are new."""
    seen = next((i for i, old in enumerate(history) if np.array_equal(old, labels)), None)
    if seen is None:  # or within NEAR_CYCLE of an earlier round's (not the last one's)
        near = [i for i, old in enumerate(history[:-1])
                if np.count_nonzero(old != labels) <= NEAR_CYCLE * labels.size]
        if not near:
            return None, None
        seen = near[-1]
    if seen == len(history) - 1:
        return "converged", None
    return "cycle", np.logical_or.reduce(bands[seen:])


def _band(labels, sharp, reach):
    """The patches within ``reach`` steps of an outline between sharp ones (a label of
    ``sharp``) and blurred ones, and for each patch the blurred label across it (its own
    where blurred)."""
    blurred = ~np.isin(labels, sharp)
    if blurred.all() or not blurred.any():
        return np.zeros(labels.shape, dtype=bool), labels
    outside, (rows, cols) = ndimage.distance_transform_edt(~blurred, return_indices=True)
    inside = ndimage.distance_transform_edt(blurred)
    band = np.where(blurred, inside <= reach, outside <= reach)
    return band, np.where(blurred, labels, labels[rows, cols])


def _outline_normals(labels, sharp, step):
    """The angle (radians, of ``(d_row, d_col)`` as :func:`straight_splits` measures it)
    of the way from each patch to the nearest patch across the outline between sharp and
    blurred labels, turned toward the blurred side; 0 where there is no outline."""
    blurred = ~np.isin(labels, sharp)
    if blurred.all() or not blurred.any():
        return np.zeros(labels.shape)
    here = np.indices(labels.shape)
    _, to_blurred = ndimage.distance_transform_edt(~blurred, return_indices=True)
    _, to_sharp = ndimage.distance_transform_edt(blurred, return_indices=True)
    toward = np.where(blurred[None], here - to_sharp, to_blurred - here).astype(float)
    toward *= np.asarray(step, dtype=float).reshape(2, 1, 1)  # in pixels
    return np.arctan2(toward[0], toward[1])


def _band_prior(band_no_blur, label_prior, bmap, sharp):
    """The prior of no blur in the band: a number, or (K, rows, cols) where it is the label
    prior's (that of no blur against each label on each patch)."""
    if band_no_blur is not None:
        return float(band_no_blur)
    prior = _check_label_prior(label_prior, bmap.bank, bmap.grid.shape)
    if prior is None:
        return BAND_NO_BLUR_PRIOR
    prior = np.broadcast_to(prior if prior.ndim == 3 else prior[:, None, None],
                            (len(bmap.bank), *bmap.grid.shape))
    no_blur = prior[list(sharp)].sum(axis=0)
    return no_blur / (no_blur + prior)


def _band_unary(unary, band, other, sharp_of, sharp_side, band_prior=BAND_NO_BLUR_PRIOR,
                normal=None):
    """``unary`` with the band's patches choosing between no blur (``sharp_of[k]``: the
    no-blur label for blurred label ``k``) and ``other``, under ``band_prior`` (the prior
    of no blur: a number, or (K, rows, cols) against each label); ``normal``: the angle of
    the outline's normal at each patch, toward the blurred side, for evidence that reads
    it."""
    changed = unary.copy()
    rows, cols = np.nonzero(band)
    blurred = other[rows, cols]
    sharp = sharp_of[blurred]
    p_sharp = sharp_side.p_sharp(blurred, rows, cols,
                                 None if normal is None else normal[rows, cols])
    prior = (band_prior if np.ndim(band_prior) == 0
             else np.clip(band_prior[blurred, rows, cols], 1e-12, 1 - 1e-12))
    changed[:, rows, cols] = _MAX_UNARY
    changed[sharp, rows, cols] = -np.log(p_sharp * prior)
    changed[blurred, rows, cols] = -np.log((1.0 - p_sharp) * (1.0 - prior))
    return changed


def _frozen(unary, where, labels):
    """``unary`` with the patches ``where`` held to ``labels`` (every other label ruled out)."""
    held = unary.copy()
    rows, cols = np.nonzero(where)
    kept = held[labels[rows, cols], rows, cols]
    held[:, rows, cols] = _MAX_UNARY
    held[labels[rows, cols], rows, cols] = kept
    return held


def _sharp_of(bank, sharp):
    """For each label, the no-blur label of its family (the first one where its family has
    none): the label a blurred patch turns to, at no pairwise cost of a change of family
    beyond the one it pays."""
    family, _ = bank.family_ranks()
    own = {family[k]: k for k in reversed(sharp)}
    return np.array([own.get(f, sharp[0]) for f in family])


class _WindowEvidence:
    """The smaller windows' posterior, each window read as one blur."""

    def __init__(self, p_sharp):
        self.values = p_sharp
        self.scored = np.isfinite(p_sharp).all(axis=0)

    def p_sharp(self, labels, rows, cols, normal=None):
        return self.values[labels, rows, cols]


class SplitEvidence:
    """``P(centre sharp)`` of each smaller window as the window of a straight outline.

    A window near an outline holds a sharp part and a blurred one. Read as one blur it
    reads as sharp until the blurred part covers most of it (the module's notes), so the
    regions it places come out smaller than they are. Here each window is scored, exactly
    (:func:`blurmap.engine.decompose_layers`: eq. (3) with each pixel seen through its own
    PSF, one scene), as all sharp, all blurred by label ``k``, or split by a straight line
    at every pixel offset, the far side blurred by ``k``, the line's normal within
    :data:`SPLIT_SPREAD` of that of the map's outline there (of :data:`SPLIT_ANGLES`
    orientations; all of them where none is given). Each hypothesis's costs are tempered as
    the bank's are (:func:`blurmap.posterior.posterior`), and ``P(centre sharp)`` sums the
    hypotheses whose centre pixel lies on the sharp side, under a prior of
    :data:`SPLIT_SHARE` for a split (uniform over the splits) and the rest shared by the
    two whole windows. Scored under the map's scene prior (the base one of a local
    smoothness), on its estimated patches; a hypothesis is scored on a window when an
    outline first needs it.

    Parameters
    ----------
    raw : BlurMap
        The map of one scale whose outlines are placed.
    image : ndarray, 2-D
        The grey image it was identified on.
    small : (int, int)
        The smaller windows, centred on the map's patches.
    sharp : sequence of int
        The bank's no-blur labels.
    """

    def __init__(self, raw, image, small, sharp):
        grid = raw.grid
        crop = image[_window_crop(grid, small)]
        dither = (raw.settings or {}).get("dither")
        if dither:
            crop = dithered(crop, dither)
        self.scored = raw.estimated.copy()
        windows = PatchGrid.for_image(crop.shape, small, step=grid.step).windows(crop)
        self._windows = windows[self.scored].reshape(int(self.scored.sum()), -1)
        self._index = np.full(grid.shape, -1)
        self._index[self.scored] = np.arange(len(self._windows))
        self._small, self._bank, self._sharp = small, raw.bank, raw.bank[sharp[0]]
        prior = raw.scene_blur
        self._prior = prior.base if isinstance(prior, LocalSmoothness) else prior
        self._log_alpha = AlphaSearch().log_grid
        sides, centre_blurred, self._angles = straight_splits(small)
        whole = np.stack([np.zeros(small, dtype=int), np.ones(small, dtype=int)])
        self._layers = np.concatenate([whole, sides.astype(int)])
        self._centre_sharp = np.r_[True, False, ~centre_blurred]
        self._scores = {}  # label: (costs, log alpha) of every hypothesis on every window
        self._sharp_labels = set(sharp)

    def p_sharp(self, labels, rows, cols, normal=None):
        """``P(centre sharp | no blur or labels[i])`` at ``(rows[i], cols[i])``, the
        outline's normal there at angle ``normal[i]`` (radians; None: any); NaN where the
        patch was not scored, 0.5 for a no-blur label."""
        labels, rows, cols = (np.asarray(a, dtype=int) for a in (labels, rows, cols))
        windows = self._index[rows, cols]
        out = np.where(windows >= 0, 0.5, np.nan)
        near = (np.zeros(len(labels), dtype=int) if normal is None
                else np.rint(np.asarray(normal) / (2 * np.pi / SPLIT_ANGLES)).astype(int)
                % SPLIT_ANGLES)
        for label in np.unique(labels[windows >= 0]):
            if int(label) in self._sharp_labels:
                continue
            groups = []  # (entries, hypotheses kept) per orientation of the outline
            for angle in np.unique(near):
                here = np.flatnonzero((labels == label) & (near == angle) & (windows >= 0))
                if here.size:
                    groups.append((here, self._hypotheses(None if normal is None else angle)))
            costs, log_alpha = self._scored(int(label), [(kept, windows[here])
                                                         for here, kept in groups])
            for here, kept in groups:
                at = windows[here]
                weights = posterior(costs[np.ix_(kept, at)], self._small,
                                    log_alpha=log_alpha[np.ix_(kept, at)])
                weights = weights * self._prior_weights(kept)[:, None]
                sharp = weights[self._centre_sharp[kept]].sum(axis=0)
                out[here] = sharp / weights.sum(axis=0)
        return np.clip(out, 1e-12, 1 - 1e-12)  # NaN stays NaN

    def _hypotheses(self, angle):
        """The two whole windows and the splits whose normal is within the spread of
        ``angle`` (an index of :data:`SPLIT_ANGLES`; None: every split)."""
        if angle is None:
            return np.arange(len(self._layers))
        apart = np.abs((self._angles - angle + SPLIT_ANGLES // 2) % SPLIT_ANGLES
                       - SPLIT_ANGLES // 2)
        return np.r_[0, 1, 2 + np.flatnonzero(apart <= SPLIT_SPREAD)]

    def _prior_weights(self, kept):
        splits = len(kept) - 2
        if not splits:  # no straight outline of that orientation crosses the window
            return np.full(2, 0.5)
        return np.r_[np.full(2, (1.0 - SPLIT_SHARE) / 2), np.full(splits, SPLIT_SHARE / splits)]

    def _scored(self, label, needs):
        """The costs and log alpha of the hypotheses of ``label`` on the windows (indices
        into the estimated patches), each of ``needs`` (hypotheses, windows) scored if not
        yet: only the hypotheses asked for are decomposed."""
        shape = (len(self._layers), len(self._windows))
        costs, log_alpha = self._scores.setdefault(label, (np.full(shape, np.nan),
                                                           np.full(shape, np.nan)))
        missing = {}  # hypothesis: the windows it must score
        for kept, at in needs:
            unscored = np.isnan(costs[np.ix_(kept, at)])
            for row, where in zip(kept, unscored, strict=True):
                if where.any():
                    missing.setdefault(int(row), []).append(at[where])
        if missing:  # the decompositions are not kept: tens of MB per label
            rows = sorted(missing)
            found = decompose_layers([self._sharp, self._bank[label]], self._layers[rows],
                                     scene_blur=self._prior)
            for row, decomposition in zip(rows, found, strict=True):
                at = np.unique(np.concatenate(missing[row]))
                scores = score_patches((self._windows[at] @ decomposition.basis) ** 2,
                                       decomposition.g, self._log_alpha)
                costs[row, at], log_alpha[row, at] = scores.cost, scores.log_alpha
        return costs, log_alpha


def straight_splits(shape):
    """The splits of a window by a straight line: for each of :data:`SPLIT_ANGLES`
    orientations of the line's normal and each offset between pixel centres, the pixels on
    its far side; none empty or whole, each once per orientation.

    Returns
    -------
    sides : ndarray of bool, shape (S, n1, n2)
    centre_on_far_side : ndarray of bool, shape (S,)
        Whether the window's centre lies on the far side.
    angle : ndarray of int, shape (S,)
        The orientation of the normal: index ``j`` is the angle ``2 pi j / SPLIT_ANGLES``
        of ``(d_row, d_col)``, toward the far side.

    Examples
    --------
    A row of five pixels splits four ways with the far side on the right:

    >>> sides, centre, angle = straight_splits((1, 5))
    >>> int((angle == 0).sum()), sides[1].astype(int).tolist(), bool(centre[1])
    (4, [[0, 0, 1, 1, 1]], True)
    """
    rows, cols = np.indices(shape)
    rows = rows - (shape[0] - 1) / 2
    cols = cols - (shape[1] - 1) / 2
    sides, centre, angles = [], [], []
    for index in range(SPLIT_ANGLES):
        angle = 2 * np.pi * index / SPLIT_ANGLES
        along = np.round(rows * np.sin(angle) + cols * np.cos(angle), 9)
        for offset in np.arange(np.floor(along.min()) + 0.5, along.max(), 1.0):
            side = along > offset
            if side.all() or not side.any():
                continue
            sides.append(side)
            centre.append(offset < 0)
            angles.append(index)
    return np.array(sides), np.array(centre), np.array(angles)


def _band_posterior(raw, image, small, sharp, *, cache):
    """``P(no blur | no blur or k)`` (K, rows, cols) of the smaller windows at the patches'
    centres, no blur summed over the bank's no-blur PSFs; NaN where they were not scored."""
    grid = raw.grid
    crop = image[_window_crop(grid, small)]
    cache = resolve_cache(cache)
    prior = raw.scene_blur
    if isinstance(getattr(prior, "base", prior), SceneSpectrum) and cache.disk:
        cache = DecompositionCache(disk=False)  # this image's own prior: as in identify
    windows = identify(crop, raw.bank, patch=small, step=grid.step, mask=raw.estimated,
                       method=raw.method, scene_blur=raw.scene_blur, scales=1,
                       aperture=False, dither=(raw.settings or {}).get("dither"), cache=cache)
    posterior = windows.posterior
    p_sharp = posterior[list(sharp)].sum(axis=0)
    p_sharp = p_sharp / (p_sharp + posterior)  # NaN where not scored
    return np.clip(p_sharp, 1e-12, 1 - 1e-12)


def _rescorable(raw, sharp_side):
    """The patches whose smaller window was scored and whose own patch is not ambiguous
    (one orientation: its evidence is that of a profile, the same for both windows)."""
    return sharp_side.scored & ~raw.ambiguous


def _window_crop(grid, small):
    """The slices of the image whose grid of ``small`` windows, at the grid's step, has the
    grid's shape and centres."""
    offset = [(p - s) // 2 for p, s in zip(grid.patch, small, strict=True)]
    extent = [(n - 1) * st + s for n, st, s in zip(grid.shape, grid.step, small, strict=True)]
    return tuple(slice(o, o + e) for o, e in zip(offset, extent, strict=True))


def _sharp_labels(bmap):
    sharp = bmap.bank.no_blur()
    if not sharp:
        raise ValueError("refine_outlines needs a bank with a no-blur PSF (a unit impulse): "
                         "the outlines it places are those of blurred regions over sharp ones")
    if len(sharp) == len(bmap.bank):
        raise ValueError("refine_outlines needs a bank with blurs besides no blur")
    return sharp


def _checked_image(image, bmap):
    if isinstance(image, (str, bytes)):
        raise TypeError(f"image must be an array, got {type(image).__name__}")
    image = np.asarray(image)
    if image.shape != tuple(bmap.image_shape):
        raise ValueError(f"image of shape {image.shape} for a map of an image of "
                         f"{tuple(bmap.image_shape)}: give the grey image it was identified "
                         "on (the luminance of a colour one)")
    settings = bmap.settings or {}
    if len(settings.get("scales", [1])) > 1 or bmap.scale is not None:
        raise ValueError("refine_outlines needs a map of one scale: identify it with "
                         "scales=1 (on the command line, --scales 1)")
    return image


def _small_patch(patch, small):
    if small is None:  # half the side, rounded to its parity
        small = tuple(1 if p == 1 else p // 2 + (p - p // 2) % 2 for p in patch)
        if small[0] * small[1] < 2:
            raise ValueError(f"the map's patch {patch} is too small to halve: give patch= "
                             "for the smaller windows, or use a larger patch")
    small = as_pair(small, "patch")
    for p, s in zip(patch, small, strict=True):
        if not (s == p == 1 or 1 <= s < p and (p - s) % 2 == 0):
            raise ValueError(f"smaller windows of {small} for the map's patch {patch}: need "
                             "each side smaller and of the same parity (a 1-px side stays "
                             "1)")
    if small[0] * small[1] < 2:
        raise ValueError(f"smaller windows of {small} are under 2 pixels")
    return tuple(small)
