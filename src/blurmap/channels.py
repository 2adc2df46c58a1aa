"""Colour: the channels of an image as joint evidence for one PSF per patch.

Given the PSF, the channels of a patch are modelled as independent (each with its own scene,
alpha and noise level), so their log-likelihoods add: the PSF of least total cost is the
joint choice. The channels of a photograph share most of their structure, so they are not
three times the evidence of one: the joint cost kept is the *mean* of the channels' costs,
on the scale of one channel's, which the calibrated posterior of
:mod:`blurmap.posterior` reads as one channel's evidence (a conservative choice; the
argmin is the same as the sum's).
"""

import dataclasses

import numpy as np

CHANNEL_MODES = ("luminance", "joint")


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
