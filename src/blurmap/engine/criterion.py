"""Eq. (3) of the paper, in the eigen form of the project's METHOD notes: the one place it lives.

With ``z = U^T y`` and ``w_i(alpha) = alpha / (alpha + g_i)`` from a :class:`Decomposition`,

    log GL(alpha) = log(sum_i w_i z_i^2) - mean_i log w_i,        i = 1 .. N - 1,

where ``sum_i w_i z_i^2 = y^T (I - B) y = S(alpha)`` and the ``w_i`` are the non-zero
eigenvalues of ``I - B(alpha)``. The same ``g`` are the ``c_i^2 / s_i^2`` of the GSVD route
(eq. 5-7), so both give the same numbers. :func:`noise_sigma` is the noise level that the
minimum implies.
"""

import numpy as np


def log_weights(g, log_alpha):
    """``log w_i(alpha) = -log(1 + g_i / alpha)``, shape ``g.shape + log_alpha.shape``."""
    return -np.log1p(np.multiply.outer(g, np.exp(-np.asarray(log_alpha))))


def log_gl_grid(z2, g, log_alpha):
    """Eq. (3) for a batch of patches on a common grid of alpha.

    Parameters
    ----------
    z2 : ndarray, shape (P, N - 1)
        Squared projections ``(y @ basis) ** 2``.
    g : ndarray, shape (N - 1,)
    log_alpha : ndarray, shape (A,)

    Returns
    -------
    log_gl, residual : ndarray, shape (P, A)
        ``log GL`` and ``S(alpha)``.
    """
    logw = log_weights(g, log_alpha)
    residual = z2 @ np.exp(logw)
    return log_gl(residual, logw.mean(axis=0)), residual


def log_gl(residual, mean_log_w):
    """``log GL = log S - mean log w`` from ``S`` and ``mean log w`` (broadcast)."""
    return np.log(np.maximum(residual, np.finfo(np.float64).tiny)) - mean_log_w


def noise_sigma(residual, n_pixels):
    """Noise standard deviation at the optimum: ``sqrt(S / (N - 1))``.

    The patch is seen only in the ``N - 1`` dimensions orthogonal to the constant (the
    prior leaves the mean free), where ``z = U^T y`` is Gaussian with variances
    ``sigma_b^2 / w_i``. Its log-likelihood, ``-(N - 1) / 2 log sigma_b^2 + 1/2 sum log w_i
    - S / (2 sigma_b^2)``, is highest at ``sigma_b^2 = S / (N - 1)``; putting that back
    leaves ``-(N - 1) / 2 log GL``, which is why eq. (3) takes the ``1 / (N - 1)`` root of
    the determinant. At the true alpha, ``E[S] = (N - 1) sigma_b^2`` exactly.

    Parameters
    ----------
    residual : array_like
        ``S(alpha) = y^T (I - B) y`` at the minimising alpha.
    n_pixels : int
        Pixels ``N`` of the patch (at least 2).

    Returns
    -------
    ndarray or float
        The maximum-likelihood ``sigma_b``, same shape as ``residual``.

    Examples
    --------
    >>> float(noise_sigma(0.0044, 45))
    0.01
    """
    if n_pixels < 2:
        raise ValueError(f"a patch needs at least 2 pixels, got {n_pixels!r}")
    return np.sqrt(np.asarray(residual, dtype=np.float64) / (n_pixels - 1))
