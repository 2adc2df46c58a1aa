"""Colour: the channels of an image as joint evidence for one PSF per patch.

A chromatic bank (:meth:`blurmap.PSFBank.chromatic`) holds a PSF per channel for each
entry; each channel is then scored with its own, and the entry of least joint cost is
chosen, which tells apart entries whose luminance is blurred alike (two depths on either
side of the focus, through a lens whose channels focus at different distances).

Given the PSF, the channels of a patch are modelled as independent (each with its own scene,
alpha and noise level), so their log-likelihoods add: the PSF of least total cost is the
joint choice. The channels of a photograph share most of their structure, so they are not
three times the evidence of one: the joint cost kept is the *mean* of the channels' costs,
on the scale of one channel's, which the calibrated posterior of
:mod:`blurmap.posterior` reads as one channel's evidence (a conservative choice; the
argmin over the PSFs is the same as the sum's).

Under a family of priors (:class:`blurmap.engine.LocalSmoothness`), the channels of a patch
share its member as they share its PSF: one scene, one smoothness. :func:`score_joint` takes,
per PSF and patch, the member of least joint cost plus its price, the price added to the
channels' mean cost as to one channel's (:func:`blurmap.scoring.cheapest_member`): the
family chooses on one channel's worth of evidence, as the posterior reads it (on the scale
of the sum, every channel pays the price).
"""

import dataclasses

import numpy as np

from . import engine
from .checks import check_choice
from .scoring import cheapest_member, score_checked

CHANNEL_MODES = ("luminance", "joint")


def score_joint(channels, bank, grid, mask, *, method, search, execution, cache,
                scene_blur=0.0, flat_scales=None):
    """The joint scores of the channels of one image (:func:`joint_scores`), each scored by
    :func:`blurmap.scoring.score_checked`; under a :class:`blurmap.engine.LocalSmoothness`,
    the member of least joint ``cost + price`` per PSF and patch, shared by the channels.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> from blurmap.cache import DecompositionCache
    >>> from blurmap.engine import LocalSmoothness
    >>> from blurmap.execution import Execution
    >>> from blurmap.grid import PatchGrid
    >>> from blurmap.scoring import AlphaSearch
    >>> rng = np.random.default_rng(0)
    >>> channels = [rng.random((24, 24)) for _ in range(3)]
    >>> grid = PatchGrid.for_image((24, 24), 8, step=8)
    >>> family = LocalSmoothness(0.0)
    >>> scores = score_joint(channels, PSFBank.motion([1, 3]), grid, np.ones(grid.shape, bool),
    ...                      method="exact", search=AlphaSearch(), execution=Execution(),
    ...                      cache=DecompositionCache(disk=False), scene_blur=family)
    >>> scores.cost.shape, scores.scene_blur == family
    ((2, 3, 3), True)
    """
    scales = [None] * len(channels) if flat_scales is None else flat_scales
    banks = channel_banks(bank, len(channels))

    def joint(prior):
        return joint_scores([score_checked(channel, own, grid, mask, method=method,
                                           search=search, execution=execution, cache=cache,
                                           scene_blur=prior, flat_scale=scale)
                             for channel, own, scale in zip(channels, banks, scales,
                                                            strict=True)])

    if isinstance(scene_blur, engine.LocalSmoothness):
        members = scene_blur.scored_on(engine.prior_axes(grid.patch))
        return cheapest_member([joint(scene_blur.members[i]) for i in members], scene_blur,
                               members=members)
    return joint(scene_blur)


def channel_mode(channels, bank, channel_axis):
    """The channel mode of :func:`blurmap.identify`: ``channels`` checked, or for None,
    "joint" for a chromatic bank and a colour image, else "luminance".

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> bank = PSFBank.chromatic([PSFBank.gaussian([1.0]), PSFBank.gaussian([2.0])],
    ...                          values=[1.0])
    >>> channel_mode(None, bank, -1), channel_mode(None, bank, None)
    ('joint', 'luminance')
    """
    if channels is None:
        chromatic = bank.channel_psfs is not None and channel_axis is not None
        return "joint" if chromatic else "luminance"
    check_choice(channels, "channels", CHANNEL_MODES)
    return channels


def channel_banks(bank, count):
    """The bank of each of ``count`` channels: its own PSFs in a chromatic bank
    (:meth:`blurmap.PSFBank.chromatic`), else the bank itself.

    Raises
    ------
    ValueError
        A chromatic bank of another number of channels.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> bank = PSFBank.chromatic([PSFBank.gaussian([1.0]), PSFBank.gaussian([2.0])],
    ...                          values=[1.0])
    >>> [b[0].shape for b in channel_banks(bank, 2)]
    [(9, 9), (17, 17)]
    """
    if bank.channel_psfs is None:
        return [bank] * count
    if len(bank.channel_psfs) != count:
        raise ValueError(f"the bank has PSFs for {len(bank.channel_psfs)} colour channels, "
                         f"the image {count}")
    return [bank.channel_bank(c) for c in range(count)]


def scored_psfs(bank, *, joint):
    """The PSFs whose decompositions scoring with ``bank`` reads, each once: its own, or,
    with the channels scored jointly, each channel's (a chromatic bank's); to warm a cache.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> bank = PSFBank.chromatic([PSFBank.gaussian([1.0]), PSFBank.gaussian([1.0]),
    ...                           PSFBank.gaussian([2.0])], values=[1.0])
    >>> len(scored_psfs(bank, joint=False)), len(scored_psfs(bank, joint=True))
    (1, 2)
    """
    if not joint or bank.channel_psfs is None:
        return list(bank.psfs)
    unique = {}
    for psf in (p for psfs in bank.channel_psfs for p in psfs):
        unique.setdefault((psf.shape, psf.tobytes()), psf)
    return list(unique.values())


def joint_scores(per_channel):
    """One :class:`GridScores` from those of each channel of one image on one grid.

    Per PSF and patch: the mean over the channels that scored the patch of ``cost``,
    ``log_alpha`` and ``residual`` (so ``noise_sigma`` is the root mean square of the
    channels'), ``at_edge`` where any channel's optimum is on an end of the range; a patch
    is scored where any channel scored it (a constant channel scores nothing).

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> from blurmap.grid import PatchGrid
    >>> from blurmap.scoring import score_grid
    >>> rng = np.random.default_rng(0)
    >>> grid = PatchGrid.for_image((8, 40), (1, 20))
    >>> bank = PSFBank.motion([1, 2])
    >>> scores = [score_grid(rng.random((8, 40)), bank, grid, cache=False) for _ in range(3)]
    >>> joint = joint_scores(scores)
    >>> bool(np.allclose(joint.cost, np.mean([s.cost for s in scores], axis=0)))
    True
    """
    if not per_channel:
        raise ValueError("no channel scores to combine")
    if any(s.member is not None for s in per_channel):
        raise ValueError("each channel took its own member of a prior family: combine the "
                         "channels member by member (score_joint)")
    first = per_channel[0]
    if any(s.grid != first.grid or s.cost.shape != first.cost.shape for s in per_channel):
        raise ValueError("the channels' scores are not of one grid and one bank")
    scored = np.stack([np.broadcast_to(s.scored, s.cost.shape) for s in per_channel])

    def mean(name):
        values = np.stack([getattr(s, name) for s in per_channel])
        total = np.where(scored, values, 0.0).sum(axis=0)
        count = scored.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count > 0, total / count, np.nan)

    at_edge = np.any(np.stack([s.at_edge for s in per_channel]) & scored, axis=0)
    timings = {key: sum(s.timings.get(key, 0.0) for s in per_channel)
               for key in ("decompose_s", "projection_s", "search_s")}
    return dataclasses.replace(first, cost=mean("cost"), log_alpha=mean("log_alpha"),
                               residual=mean("residual"), at_edge=at_edge,
                               scored=np.any([s.scored for s in per_channel], axis=0),
                               timings={**first.timings, **timings,
                                        "channels": len(per_channel)})
