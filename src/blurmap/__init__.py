"""blurmap: which blur affects each part of a photograph.

Per-patch choice of the best PSF of a candidate bank by the generalized likelihood of
Lelégard et al., "Single image local blur identification" (ICIP 2012), computed exactly with
no periodic boundary assumption.

Examples
--------
>>> import numpy as np
>>> from blurmap import PSFBank, identify
>>> bank = PSFBank.motion([1, 2, 3])
>>> image = np.random.default_rng(0).random((32, 64))
>>> identify(image, bank, patch=(1, 32), texture=None, cache=False).label.shape
(32, 2)
"""

__version__ = "0.1.0"

from .bank import PSFBank, thin_lens_blur_diameter
from .cache import DecompositionCache
from .identify import BlurMap, identify
from .simulation import simulate

__all__ = ["BlurMap", "DecompositionCache", "PSFBank", "identify", "simulate",
           "thin_lens_blur_diameter", "__version__"]
