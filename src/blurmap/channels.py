"""Colour: the channels of an image as joint evidence for one PSF per patch.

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

    def joint(prior):
        return joint_scores([score_checked(channel, bank, grid, mask, method=method,
                                           search=search, execution=execution, cache=cache,
                                           scene_blur=prior, flat_scale=scale)
                             for channel, scale in zip(channels, scales, strict=True)])

    if isinstance(scene_blur, engine.LocalSmoothness):
        members = scene_blur.scored_on(engine.prior_axes(grid.patch))
        return cheapest_member([joint(scene_blur.members[i]) for i in members], scene_blur,
                               members=members)
    return joint(scene_blur)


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
