"""Eq. (3) of the paper, in the eigen form of the project's METHOD notes: the one place it lives.

With ``z = U^T y`` and ``w_i(alpha) = alpha / (alpha + g_i)`` from a :class:`Decomposition`,

    log GL(alpha) = log(sum_i w_i z_i^2) - mean_i log w_i,        i = 1 .. N - 1,

where ``sum_i w_i z_i^2 = y^T (I - B) y = S(alpha)`` and the ``w_i`` are the non-zero
eigenvalues of ``I - B(alpha)``. The same ``g`` are the ``c_i^2 / s_i^2`` of the GSVD route
(eq. 5-7), so both give the same numbers.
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
