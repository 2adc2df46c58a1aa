"""The paper's method as arrays in, arrays out: no I/O, no state, one module per concern.

- :mod:`.decomposition`: the off-line step, one decomposition ``(g, U)`` per PSF and patch
  shape (the exact valid model, or the periodic one of the paper's comparison);
- :mod:`.criterion`: eq. (3), ``log GL(alpha) = log(sum w_i z_i^2) - mean log w_i`` with
  ``w_i = alpha / (alpha + g_i)`` and ``z = U^T y``, and the noise level it implies;
- :mod:`.alpha_search`: its minimum over alpha for a batch of patches (eq. 4 for a fixed PSF);
- :mod:`.projection`: ``z`` of every patch position by FFT correlation, for dense grids;
- :mod:`.smoothness`: a family of scene priors among which each patch takes its own.
"""

from .alpha_search import (
    CHEBYSHEV_DEGREE,
    GridPass,
    PatchScores,
    Scorer,
    Suspects,
    curvature_bounds,
    score_patches,
)
from .criterion import log_gl, log_gl_grid, log_weights, noise_sigma
from .decomposition import (
    METHODS,
    Decomposition,
    SceneSpectrum,
    check_scene_blur,
    decompose,
    decompose_layers,
    laplacian_eigenvalues,
    prior_axes,
    profile_prior,
    valid_convolution_matrix,
)
from .projection import BasisSpectra, basis_spectra, project_windows
from .smoothness import (
    SMOOTHNESS_EXPONENTS,
    SMOOTHNESS_KNEE,
    SMOOTHNESS_PRICE,
    LocalSmoothness,
    check_price,
    check_prior,
)

__all__ = ["CHEBYSHEV_DEGREE", "METHODS", "SMOOTHNESS_EXPONENTS", "SMOOTHNESS_KNEE",
           "SMOOTHNESS_PRICE", "BasisSpectra", "Decomposition", "GridPass", "LocalSmoothness",
           "PatchScores", "SceneSpectrum", "Scorer", "Suspects", "basis_spectra",
           "check_price", "check_prior", "check_scene_blur", "curvature_bounds", "decompose",
           "decompose_layers", "laplacian_eigenvalues", "log_gl", "log_gl_grid", "log_weights",
           "noise_sigma", "prior_axes", "profile_prior", "project_windows", "score_patches",
           "valid_convolution_matrix"]
