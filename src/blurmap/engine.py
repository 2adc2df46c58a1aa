"""The paper's criterion: one decomposition per PSF, then scoring of a batch of patches.

This module holds eq. (3) of Lelégard et al. in the eigen form of the project's METHOD notes,
and nothing else: arrays in, arrays out, no I/O, no state.

For a patch ``y`` of N pixels, a PSF with "valid" convolution matrix ``H`` (N x M) and the
Laplacian ``R = D^T D`` of the first-order differences on the scene grid, let ``Q`` be an
orthonormal basis of the complement of the constant vector and
``G = Q^T H R^+ H^T Q = V diag(g) V^T``. With ``U = Q V``, ``z = U^T y`` and
``w_i(alpha) = alpha / (alpha + g_i)``, the generalized likelihood of eq. (3) is

    log GL(alpha) = log(sum_i w_i z_i^2) - mean_i log w_i,        i = 1 .. N - 1,

where ``sum_i w_i z_i^2 = y^T (I - B) y = S(alpha)`` and the ``w_i`` are the non-zero
eigenvalues of ``I - B(alpha)``. The same ``g`` are the ``c_i^2 / s_i^2`` of the GSVD route
(eq. 5-7), so both give the same numbers.
"""

from dataclasses import dataclass

import numpy as np
from scipy import fft, linalg

METHODS = ("exact", "fourier")


@dataclass(frozen=True)
class Decomposition:
    """What eq. (3) needs of one PSF for one patch shape.

    Attributes
    ----------
    g : ndarray, shape (N - 1,)
        Generalized eigenvalues ``c_i^2 / s_i^2``, ascending, clipped at 0.
    basis : ndarray, shape (N, N - 1)
        Orthonormal ``U``, orthogonal to the constant patch; ``z = y @ basis``.
    """

    g: np.ndarray
    basis: np.ndarray


@dataclass(frozen=True)
class PatchScores:
    """Minimum over alpha of log GL for one PSF and a batch of patches.

    Attributes
    ----------
    cost : ndarray, shape (P,)
        ``min_alpha log GL(alpha)``.
    log_alpha : ndarray, shape (P,)
        Natural log of the minimising alpha.
    residual : ndarray, shape (P,)
        ``S(alpha) = y^T (I - B) y`` at the minimiser.
    at_edge : ndarray of bool, shape (P,)
        The minimum over the grid sat on its first or last point.
    """

    cost: np.ndarray
    log_alpha: np.ndarray
    residual: np.ndarray
    at_edge: np.ndarray


def prior_axes(patch_shape):
    """Axes along which the prior penalises first-order differences.

    Both axes for a 2-D patch; along the patch only for a 1-row or 1-column patch.

    Examples
    --------
    >>> prior_axes((25, 25)), prior_axes((1, 45)), prior_axes((45, 1))
    ((0, 1), (1,), (0,))
    """
    n1, n2 = patch_shape
    if n1 == 1:
        return (1,)
    if n2 == 1:
        return (0,)
    return (0, 1)


def valid_convolution_matrix(psf, patch_shape):
    """Matrix ``H`` (N x M) of the "valid" convolution of the scene grid by ``psf``.

    The scene grid is ``(n1 + p1 - 1) x (n2 + p2 - 1)``; rows and columns are in
    lexicographic (C) order, so ``H @ x.ravel()`` equals
    ``scipy.signal.convolve2d(x, psf, mode="valid").ravel()``.

    Examples
    --------
    >>> valid_convolution_matrix(np.array([[0.25, 0.75]]), (1, 2))
    array([[0.75, 0.25, 0.  ],
           [0.  , 0.75, 0.25]])
    """
    n1, n2 = patch_shape
    p1, p2 = psf.shape
    m2 = n2 + p2 - 1
    flipped = psf[::-1, ::-1]
    rows = np.arange(n1 * n2)
    row_of, col_of = np.divmod(rows, n2)
    matrix = np.zeros((n1 * n2, (n1 + p1 - 1) * m2))
    for a in range(p1):
        for b in range(p2):
            matrix[rows, (row_of + a) * m2 + col_of + b] += flipped[a, b]
    return matrix


def _laplacian_eigenvalues(grid_shape, axes, periodic):
    """Eigenvalues of the grid Laplacian in its DCT-II (Neumann) or DFT (periodic) basis."""
    eig = np.zeros(grid_shape)
    for axis in axes:
        m = grid_shape[axis]
        k = np.arange(m)
        step = 2 * np.pi * k / m if periodic else np.pi * k / m
        shape = [1, 1]
        shape[axis] = m
        eig = eig + (2.0 - 2.0 * np.cos(step)).reshape(shape)
    return eig


def _pseudo_inverse(eigenvalues, axes):
    """``1 / lambda`` off the null space (all frequencies 0 along the prior axes), else 0."""
    null = np.ones(eigenvalues.shape, dtype=bool)
    for axis in axes:
        index = np.arange(eigenvalues.shape[axis])
        shape = [1, 1]
        shape[axis] = -1
        null = null & (index.reshape(shape) == 0)
    inverse = np.zeros_like(eigenvalues)
    inverse[~null] = 1.0 / eigenvalues[~null]
    return inverse


def _exact_prior_covariance(psf, patch_shape):
    """``H R^+ H^T`` (N x N) under the valid model: R^+ costs one DCT per unit vector."""
    axes = prior_axes(patch_shape)
    grid_shape = (patch_shape[0] + psf.shape[0] - 1, patch_shape[1] + psf.shape[1] - 1)
    adjoint = valid_convolution_matrix(psf, patch_shape).reshape(-1, *grid_shape)
    spectra = fft.dctn(adjoint, type=2, norm="ortho", axes=[a + 1 for a in axes])
    spectra = spectra.reshape(len(adjoint), -1)
    weights = _pseudo_inverse(_laplacian_eigenvalues(grid_shape, axes, False), axes).ravel()
    return (spectra * weights) @ spectra.T


def _wrap_onto(psf, shape):
    """The PSF summed modulo ``shape``: its circulant action on a periodic patch."""
    wrapped = np.zeros(shape)
    rows, cols = np.indices(psf.shape)
    np.add.at(wrapped, (rows % shape[0], cols % shape[1]), psf)
    return wrapped


def _periodic_prior_covariance(psf, patch_shape):
    """``H R^+ H^T`` (N x N) under the circulant model of the patch (paper's Fourier route)."""
    axes = prior_axes(patch_shape)
    transfer = np.abs(fft.fft2(_wrap_onto(psf, patch_shape))) ** 2
    weights = _pseudo_inverse(_laplacian_eigenvalues(patch_shape, axes, True), axes)
    kernel = fft.ifft2(transfer * weights).real
    rows, cols = np.divmod(np.arange(patch_shape[0] * patch_shape[1]), patch_shape[1])
    return kernel[(rows[None, :] - rows[:, None]) % patch_shape[0],
                  (cols[None, :] - cols[:, None]) % patch_shape[1]]


def _deflate_constant(covariance):
    """``Q^T C Q`` and ``Q`` for a Householder basis ``Q`` of the complement of ``1``.

    The constant direction is removed exactly, never searched for among eigenvectors: for
    smooth PSFs many eigenvalues are close to 0 and their eigenvectors mix with it.
    """
    n = len(covariance)
    u = np.full(n, -1.0 / np.sqrt(n))
    u[0] += 1.0
    reflector = np.eye(n) - np.outer(u, u) * (2.0 / (u @ u))
    complement = reflector[:, 1:]
    return complement.T @ covariance @ complement, complement


def decompose(psf, patch_shape, *, method="exact"):
    """Decompose one PSF for one patch shape: the off-line step of the paper (sec. 2.3).

    Parameters
    ----------
    psf : ndarray, shape (p1, p2)
        The PSF, of any size (it may be larger than the patch).
    patch_shape : tuple of int
        ``(n1, n2)``, with ``n1 * n2 >= 2``.
    method : {"exact", "fourier"}, optional
        "exact": valid convolution, the prior on the whole enlarged scene grid, no
        boundary assumption (the paper's GSVD route). "fourier": the same criterion under a
        periodic (circulant) model of the patch, as the paper's comparison.

    Returns
    -------
    Decomposition
        ``g`` and ``basis`` such that ``z = y @ basis`` and ``w = alpha / (alpha + g)``.

    Examples
    --------
    >>> d = decompose(np.ones((1, 3)) / 3, (1, 8))
    >>> d.basis.shape, bool(np.allclose(d.basis.sum(axis=0), 0))
    ((8, 7), True)
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    psf = np.asarray(psf, dtype=np.float64)
    if method == "exact":
        covariance = _exact_prior_covariance(psf, patch_shape)
    else:
        covariance = _periodic_prior_covariance(psf, patch_shape)
    deflated, complement = _deflate_constant(covariance)
    g, vectors = linalg.eigh(deflated, overwrite_a=True, check_finite=False)
    return Decomposition(g=np.clip(g, 0.0, None), basis=complement @ vectors)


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
    tiny = np.finfo(np.float64).tiny
    return np.log(np.maximum(residual, tiny)) - logw.mean(axis=0), residual


def _gl_slope_curvature(z2, g, log_alpha):
    """First two derivatives of log GL in ``t = log alpha``, one alpha per patch.

    With ``w' = w (1 - w)``: ``f' = S'/S - mean(1 - w)`` and
    ``f'' = S''/S - (S'/S)^2 + mean(w (1 - w))``.
    """
    w = 1.0 / (1.0 + g[None, :] * np.exp(-log_alpha)[:, None])
    dw = w * (1.0 - w)
    s0 = np.einsum("ij,ij->i", z2, w)
    s1 = np.einsum("ij,ij->i", z2, dw) / s0
    s2 = np.einsum("ij,ij->i", z2, dw * (1.0 - 2.0 * w)) / s0
    slope = s1 - (1.0 - w).mean(axis=1)
    curvature = s2 - s1**2 + dw.mean(axis=1)
    return slope, curvature


def _gl_value(z2, g, log_alpha):
    """log GL and ``S(alpha)``, one alpha per patch."""
    logw = -np.log1p(g[None, :] * np.exp(-log_alpha)[:, None])
    residual = np.einsum("ij,ij->i", z2, np.exp(logw))
    return np.log(residual) - logw.mean(axis=1), residual


def _refine(z2, g, lower, upper, start, *, tol=1e-9, max_iter=40):
    """Safeguarded Newton (Newton inside a shrinking bracket, bisection when it fails)."""
    t = start.copy()
    lower, upper = lower.copy(), upper.copy()
    active = np.arange(len(t))
    for _ in range(max_iter):
        slope, curvature = _gl_slope_curvature(z2[active], g, t[active])
        lo, hi, now = lower[active], upper[active], t[active]
        lo = np.where(slope < 0, now, lo)
        hi = np.where(slope > 0, now, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = now - slope / curvature
        ok = (curvature > 0) & (newton > lo) & (newton < hi)
        nxt = np.where(ok, newton, 0.5 * (lo + hi))
        lower[active], upper[active], t[active] = lo, hi, nxt
        moving = (np.abs(nxt - now) > tol) & (hi - lo > tol)
        active = active[moving]
        if active.size == 0:
            break
    return t


def score_patches(z2, g, log_alpha_grid, *, refine=True):
    """Minimum over alpha of eq. (3) for one PSF and a batch of patches (eq. 4 for fixed k).

    A grid search over ``log_alpha_grid``, refined by a safeguarded Newton search in
    ``log alpha`` between the neighbours of the best grid point.

    Parameters
    ----------
    z2 : ndarray, shape (P, N - 1)
        Squared projections of the patches on the decomposition's basis.
    g : ndarray, shape (N - 1,)
    log_alpha_grid : ndarray, shape (A,)
        Increasing natural logs of alpha.
    refine : bool, optional
        Refine between grid points (else the grid minimum is returned).

    Returns
    -------
    PatchScores

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> d = decompose(np.ones((1, 3)) / 3, (1, 20))
    >>> z2 = (rng.normal(size=(4, 20)) @ d.basis) ** 2
    >>> s = score_patches(z2, d.g, np.log(np.logspace(-6, 4, 41)))
    >>> s.cost.shape, bool(np.all(np.isfinite(s.cost)))
    ((4,), True)
    """
    log_gl, residual = log_gl_grid(z2, g, log_alpha_grid)
    best = np.argmin(log_gl, axis=1)
    rows = np.arange(len(best))
    cost = log_gl[rows, best]
    log_alpha = log_alpha_grid[best]
    residual = residual[rows, best]
    at_edge = (best == 0) | (best == len(log_alpha_grid) - 1)
    if refine and len(log_alpha_grid) > 2 and len(best):
        last = len(log_alpha_grid) - 1
        lower = log_alpha_grid[np.maximum(best - 1, 0)]
        upper = log_alpha_grid[np.minimum(best + 1, last)]
        refined = _refine(z2, g, lower, upper, log_alpha)
        value, s0 = _gl_value(z2, g, refined)
        better = value < cost
        cost = np.where(better, value, cost)
        log_alpha = np.where(better, refined, log_alpha)
        residual = np.where(better, s0, residual)
    return PatchScores(cost=cost, log_alpha=log_alpha, residual=residual, at_edge=at_edge)
