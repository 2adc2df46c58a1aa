"""An edge-based defocus estimator, the peer of issue 10 (a baseline, not part of blurmap).

After Zhuo and Sim (Pattern Recognition 2011, re-blur gradient ratios at edges) with the
multi-scale edges of Karaali and Jung (IEEE TIP 2018, "Edge-based defocus blur estimation
with adaptive scale selection"), written here from the papers' equations:

1. Edges by Canny at several scales ``s`` (``EDGE_SCALES``).
2. At an edge of contrast A blurred by a Gaussian of ``sigma``, the gradient magnitude
   measured with a Gaussian derivative of scale ``s`` is ``A / sqrt(2 pi (sigma^2 + s^2))``;
   after re-blurring by ``s_a`` it is ``A / sqrt(2 pi (sigma^2 + s^2 + s_a^2))``. Their ratio
   ``R`` gives ``sigma^2 = s_a^2 / (R^2 - 1) - s^2``.
3. Scale selection: each edge pixel takes the estimate of the finest scale at which it is an
   edge (the most precise where the edge is sharp enough to be seen there), estimates outside
   ``[0, MAX_SIGMA]`` dropped.
4. Propagation to every pixel: a guided filter (He, Sun and Tang 2013) of the sparse map and
   of its mask, guided by the image, divided (edge-aware normalised filtering).

Simplifications against Karaali and Jung: their scale selection compares the estimates of
the scales at each edge, ours keeps the finest; their propagation solves a matting Laplacian,
ours filters. The figures of this baseline are therefore not theirs (0.61 on these photographs
with the authors' MATLAB, as measured for the issue).
"""

import numpy as np
from scipy import ndimage
from skimage import feature

EDGE_SCALES = (1.0, 2.0, 3.0)
REBLUR = 1.0
MAX_SIGMA = 10.0
GUIDE_RADIUS = 15
GUIDE_EPS = 1e-3


def gradient_magnitude(image, scale):
    return ndimage.gaussian_gradient_magnitude(image, scale, mode="nearest")


def sparse_blur(grey):
    """Blur sigma (px) at edge pixels, NaN elsewhere."""
    sparse = np.full(grey.shape, np.nan)
    reblurred = ndimage.gaussian_filter(grey, REBLUR, mode="nearest")
    for scale in EDGE_SCALES:
        edges = feature.canny(grey, sigma=scale) & np.isnan(sparse)
        ratio = gradient_magnitude(grey, scale) / np.maximum(
            gradient_magnitude(reblurred, scale), 1e-12)
        with np.errstate(divide="ignore", invalid="ignore"):
            squared = REBLUR ** 2 / (ratio ** 2 - 1) - scale ** 2
        sigma = np.sqrt(np.maximum(squared, 0.0))
        good = edges & (ratio > 1) & np.isfinite(sigma) & (sigma <= MAX_SIGMA)
        sparse[good] = sigma[good]
    return sparse


def guided_filter(guide, source, radius=GUIDE_RADIUS, eps=GUIDE_EPS):
    """He et al.'s guided filter with box windows of side ``2 radius + 1``."""
    size = 2 * radius + 1

    def box(a):
        return ndimage.uniform_filter(a, size, mode="reflect")

    mean_i, mean_p = box(guide), box(source)
    cov = box(guide * source) - mean_i * mean_p
    var = box(guide * guide) - mean_i ** 2
    a = cov / (var + eps)
    b = mean_p - a * mean_i
    return box(a) * guide + box(b)


def edge_blur_map(grey):
    """A dense blur map (px) of a grey image in [0, 1]."""
    sparse = sparse_blur(grey)
    known = np.isfinite(sparse)
    numerator = guided_filter(grey, np.where(known, sparse, 0.0))
    denominator = guided_filter(grey, known.astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        dense = numerator / denominator
    fallback = np.nanmedian(sparse) if known.any() else 0.0
    return np.where(np.isfinite(dense) & (denominator > 1e-3), dense, fallback)
