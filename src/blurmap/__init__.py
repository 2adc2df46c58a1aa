"""blurmap: which blur affects each part of a photograph.

Per-patch choice of the best PSF of a candidate bank by the generalized likelihood of
Trouvé, Champagnat, Le Besnerais and Idier, "Single image local blur identification" (IEEE
ICIP 2011), computed exactly with no periodic boundary assumption.

The pipeline, one module a step: image -> :class:`PatchGrid` -> :func:`texture_mask` ->
:func:`score_grid` (per-PSF scores) -> :func:`select` -> :class:`BlurMap`; :func:`identify`
runs it all. :func:`regularize` makes a complete map in which neighbouring patches agree;
:func:`deblur` restores the image with the map's PSFs.

Examples
--------
>>> import numpy as np
>>> from blurmap import PSFBank, identify
>>> bank = PSFBank.motion([1, 2, 3])
>>> image = np.random.default_rng(0).random((32, 64))
>>> identify(image, bank, patch=(1, 32), cache=False).label.shape
(32, 2)
"""

__version__ = "0.1.0"

from .bank import PSFBank, thin_lens_blur_diameter
from .cache import DecompositionCache
from .calibrate import calibrate
from .execution import Execution
from .grid import PatchGrid
from .identify import identify
from .maps import BlurMap
from .regularize import regularize
from .restoration import deblur
from .scoring import AlphaSearch, GridScores, score_grid
from .selection import select
from .simulation import simulate
from .texture import texture_mask

__all__ = ["AlphaSearch", "BlurMap", "DecompositionCache", "Execution", "GridScores",
           "PSFBank", "PatchGrid", "calibrate", "deblur", "identify", "regularize",
           "score_grid",
           "select", "simulate", "texture_mask", "thin_lens_blur_diameter", "__version__"]
