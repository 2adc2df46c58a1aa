"""The alpha search: the minimum over alpha of eq. (3) for one PSF and a batch of patches.

A grid search over log alpha (one matrix product per batch), then a refinement between the
neighbours of the best grid point on Chebyshev expansions of ``S`` and ``mean log w``.
"""

from dataclasses import dataclass

import numpy as np

from .criterion import log_gl, log_weights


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

# w_i(t) is analytic up to pi away from the real axis: on a bracket of two grid steps of half
# a decade, Chebyshev series converge like 5.6^-degree, so 12 terms give ~1e-9 relative on S
CHEBYSHEV_DEGREE = 12


def _chebyshev_nodes_and_transform(degree):
    """Nodes on [-1, 1] and the matrix taking values there to Chebyshev coefficients."""
    m = np.arange(degree)
    nodes = np.cos(np.pi * (m + 0.5) / degree)
    transform = (2.0 / degree) * np.cos(np.pi * np.outer(m + 0.5, m) / degree)
    transform[:, 0] *= 0.5
    return nodes, transform


class Scorer:
    """Minimum over alpha of eq. (3) for one decomposition and a fixed alpha grid.

    The grid search is one matrix product per batch, ``S = z2 @ W``. The refinement between
    the neighbours of the best grid point works on Chebyshev expansions in ``log alpha`` of
    ``S`` and of ``mean log w``, exact to about 1e-9 on each bracket: their coefficients for
    a batch are one more small product, ``z2 @ C_j``, so the 1-D search never touches the
    N - 1 modes again.

    Modes with ``g_i <= mode_tol * alpha_min`` (the first ``dropped`` ones, ``g`` being
    ascending) need no projection: over the searched range ``w_i = 1 - g_i / alpha + ...`` is
    1 to within ``mode_tol``, so their share of ``S`` is ``||y - mean(y)||^2`` minus the
    energy of the kept modes, and the relative error on ``S``, hence the absolute error on
    log GL, is at most ``mode_tol``. The determinant term keeps every mode, exactly.

    Parameters
    ----------
    g : ndarray, shape (N - 1,)
        Ascending.
    log_alpha_grid : ndarray, shape (A,)
        Increasing natural logs of alpha.
    mode_tol : float, optional
        Bound on the error of log GL allowed to skip modes; 0 keeps them all.
    """

    def __init__(self, g, log_alpha_grid, *, mode_tol=0.0):
        g = np.asarray(g, dtype=np.float64)
        self.grid = np.asarray(log_alpha_grid, dtype=np.float64)
        self.dropped = int(np.searchsorted(g, mode_tol * np.exp(self.grid[0]), side="right"))
        self.g = g[self.dropped:]
        self.mean_log_w = log_weights(g, self.grid).mean(axis=0)  # (A,), every mode
        self.grid_scale = np.exp(-self.mean_log_w)  # log GL = log(S * grid_scale)
        self._all_g = g
        self.weights = np.exp(log_weights(self.g, self.grid))  # (kept, A)
        last = len(self.grid) - 1
        index = np.arange(len(self.grid))
        lower = self.grid[np.maximum(index - 1, 0)]
        upper = self.grid[np.minimum(index + 1, last)]
        self.centre, self.half = (upper + lower) / 2, (upper - lower) / 2
        self._tables = None

    def _chebyshev_tables(self):
        """The refinement's tables per bracket (:class:`_BracketTables`), made once."""
        if self._tables is None:
            nodes, transform = _chebyshev_nodes_and_transform(CHEBYSHEV_DEGREE)
            t = self.centre[:, None] + self.half[:, None] * nodes[None, :]  # (A, D)
            weights = np.exp(log_weights(self.g, t))  # (kept, A, D)
            den = log_weights(self._all_g, t).mean(axis=0) @ transform  # (A, D)
            self._tables = _BracketTables(
                s=np.ascontiguousarray((weights @ transform).transpose(1, 0, 2)),
                den_series=_series_with_derivatives(den),
                fine_scale=np.exp(-den @ _chebyshev_at_fine_points(CHEBYSHEV_DEGREE)))
        return self._tables

    def score(self, z2, *, refine=True, energy=None):
        """:class:`PatchScores` of a batch of squared projections on the kept modes.

        Parameters
        ----------
        z2 : ndarray, shape (P, N - 1 - dropped)
            Squared projections on ``basis[:, dropped:]``.
        refine : bool, optional
        energy : ndarray, shape (P,), optional
            ``||y - mean(y)||^2`` of each patch; needed when modes are dropped.
        """
        return self.finish([self.first_pass(z2, refine=refine, energy=energy)], refine=refine)

    def first_pass(self, z2, *, refine=True, energy=None):
        """Everything that reads ``z2``: the grid search and the refinement's coefficients.

        Callers that project patches in passes small enough to stay in the CPU's cache call
        this on each pass, then :meth:`finish` once on the list (same arguments as
        :meth:`score`); ``z2`` is not needed after this returns.

        Returns
        -------
        GridPass
        """
        dropped_energy = None
        if self.dropped:
            if energy is None:
                raise ValueError("energy is needed when modes are dropped")
            dropped_energy = np.maximum(energy - z2.sum(axis=1), 0.0)
        residual = z2 @ self.weights  # S on the grid, (P, A)
        if dropped_energy is not None:
            residual += dropped_energy[:, None]
        best = np.argmin(residual * self.grid_scale, axis=1)  # log GL is monotone in this
        residual = residual[np.arange(len(best)), best]
        last = len(self.grid) - 1
        coef = None
        if refine and len(self.grid) > 2 and len(best):
            coef = self._bracket_coefficients(z2, best, dropped_energy)
        return GridPass(cost=log_gl(residual, self.mean_log_w[best]),
                        log_alpha=self.grid[best], residual=residual,
                        at_edge=(best == 0) | (best == last), best=best, coef=coef)

    def finish(self, passes, *, refine=True):
        """:class:`PatchScores` from the :meth:`first_pass` results of consecutive passes."""
        joined = GridPass.concatenate(passes)
        cost, log_alpha, residual = joined.cost, joined.log_alpha, joined.residual
        if refine and joined.coef is not None:
            best = joined.best
            tables = self._chebyshev_tables()
            x, value, s0 = _minimise_chebyshev(joined.coef, tables.den_series[best],
                                               tables.fine_scale[best])
            better = value < cost
            cost = np.where(better, value, cost)
            log_alpha = np.where(better, self.centre[best] + self.half[best] * x, log_alpha)
            residual = np.where(better, s0, residual)
        return PatchScores(cost=cost, log_alpha=log_alpha, residual=residual,
                           at_edge=joined.at_edge)

    def _bracket_coefficients(self, z2, best, dropped_energy):
        """Chebyshev coefficients (P, D) of ``S`` on each patch's bracket around ``best``."""
        tables = self._chebyshev_tables().s
        order = np.argsort(best, kind="stable")
        groups, starts = np.unique(best[order], return_index=True)
        ends = np.append(starts[1:], len(best))
        if len(groups) == 1:
            coef = z2 @ tables[groups[0]]
        else:  # each bracket's rows copied just before their product, while in cache
            coef = np.empty((len(best), CHEBYSHEV_DEGREE))
            for j, lo, hi in zip(groups, starts, ends, strict=True):
                rows = order[lo:hi]
                coef[rows] = z2[rows] @ tables[j]
        if dropped_energy is not None:
            coef[:, 0] += dropped_energy  # w = 1 on the dropped modes: a constant series
        return coef


@dataclass(frozen=True)
class GridPass:
    """The grid search's result on one block of patches, and what its refinement needs.

    Attributes
    ----------
    cost, log_alpha, residual : ndarray, shape (P,)
        log GL, log alpha and ``S`` at the best grid point.
    at_edge : ndarray of bool, shape (P,)
        The best grid point is an end of the grid.
    best : ndarray of int, shape (P,)
        Index of the best grid point.
    coef : ndarray, shape (P, CHEBYSHEV_DEGREE), or None
        Chebyshev coefficients of ``S`` on the bracket around ``best``; None without
        refinement.
    """

    cost: np.ndarray
    log_alpha: np.ndarray
    residual: np.ndarray
    at_edge: np.ndarray
    best: np.ndarray
    coef: np.ndarray | None

    @classmethod
    def concatenate(cls, passes):
        """One :class:`GridPass` for consecutive blocks."""
        if len(passes) == 1:
            return passes[0]
        fields = {name: np.concatenate([getattr(p, name) for p in passes])
                  for name in ("cost", "log_alpha", "residual", "at_edge", "best")}
        coef = (None if passes[0].coef is None
                else np.concatenate([p.coef for p in passes]))
        return cls(**fields, coef=coef)


@dataclass(frozen=True)
class _BracketTables:
    """Per bracket: ``s`` (A, n, D) takes z2 to the coefficients of ``S``; ``den_series``
    (A, 3, D) holds those of ``mean log w`` and its two derivatives; ``fine_scale``
    (A, FINE_POINTS) is ``exp(-mean log w)`` at the fine points."""

    s: np.ndarray
    den_series: np.ndarray
    fine_scale: np.ndarray


def _chebyshev_basis(x, degree):
    """``T_k(x)`` for k < degree, shape (P, degree), by the three-term recurrence."""
    basis = np.empty((len(x), degree))
    basis[:, 0] = 1.0
    if degree > 1:
        basis[:, 1] = x
    for k in range(2, degree):
        basis[:, k] = 2.0 * x * basis[:, k - 1] - basis[:, k - 2]
    return basis


def _derivative_matrices(degree):
    """``[I, D, D^2]`` (degree, 3 degree): coefficients -> series, derivative, second."""
    first = np.polynomial.chebyshev.chebder(np.eye(degree), axis=0)
    first = np.vstack([first, np.zeros((1, degree))])  # (degree, degree): row k -> d/dx
    return np.hstack([np.eye(degree), first.T, (first @ first).T])


_DERIVATIVES = _derivative_matrices(CHEBYSHEV_DEGREE)


def _series_with_derivatives(coef):
    """A Chebyshev series (P, D) and its first two derivative series, as (P, 3, D)."""
    return (coef @ _DERIVATIVES[: coef.shape[1], : 3 * coef.shape[1]]).reshape(
        len(coef), 3, coef.shape[1])


# Start of the Newton search: the best of this many equispaced points of the bracket, from
# which two or three Newton steps reach the minimum to rounding
FINE_POINTS = 17
_FINE_X = np.linspace(-1.0, 1.0, FINE_POINTS)


def _chebyshev_at_fine_points(degree):
    """``T_k`` at the fine points, (degree, FINE_POINTS): a series' values are ``c @ T``."""
    return _chebyshev_basis(_FINE_X, degree).T


def _fine_start(s_fine, fine_scale):
    """Start and bracket of the Newton search from ``S`` at the fine points (P, M).

    The best fine point (``S exp(-den)`` is least there) and its two neighbours bracket a
    minimum; the vertex of the parabola through their objective values starts the search
    within about 1e-2 of it.
    """
    values = np.where(s_fine > 0, s_fine * fine_scale, np.inf)
    best = np.argmin(values, axis=1)
    inner = np.clip(best, 1, FINE_POINTS - 2)
    rows = np.arange(len(best))
    with np.errstate(divide="ignore", invalid="ignore"):
        left, mid, right = (np.log(values[rows, inner + i]) for i in (-1, 0, 1))
        bend = left - 2.0 * mid + right
        offset = np.where((bend > 0) & (best == inner), 0.5 * (left - right) / bend, 0.0)
    spacing = _FINE_X[1] - _FINE_X[0]
    start = _FINE_X[best] + spacing * np.clip(offset, -1.0, 1.0)
    lower = _FINE_X[np.maximum(best - 1, 0)]
    upper = _FINE_X[np.minimum(best + 1, FINE_POINTS - 1)]
    return start, lower, upper


def _evaluate(series, x):
    """``S, S', S'', den, den', den''`` (6, P) at ``x`` (P,) from their series (P, 6, D)."""
    return np.einsum("pkd,pd->kp", series, _chebyshev_basis(x, series.shape[2]))


def _newton(values, x):
    """Newton's point for ``log S - den`` from :func:`_evaluate`'s values at ``x``, its
    slope and its curvature there."""
    s, s1, s2, _, e1, e2 = values
    slope = s1 / s - e1
    curvature = s2 / s - (s1 / s) ** 2 - e2
    with np.errstate(divide="ignore", invalid="ignore"):
        return x - slope / curvature, slope, curvature


def _taylor(values, delta):
    """``S`` and ``den`` a step ``delta`` away, to second order."""
    s, s1, s2, e, e1, e2 = values
    return s + delta * (s1 + 0.5 * delta * s2), e + delta * (e1 + 0.5 * delta * e2)


def _minimise_chebyshev(s_coef, den_series, fine_scale, *, newton_stop=1e-4):
    """Minimise ``log S(x) - den(x)`` on [-1, 1], per row.

    Parameters
    ----------
    s_coef : ndarray, shape (P, D)
        Chebyshev coefficients of ``S``.
    den_series : ndarray, shape (P, 3, D)
        Those of ``den`` and of its first two derivatives.
    fine_scale : ndarray, shape (P, FINE_POINTS)
        ``exp(-den)`` at the fine points.

    Returns
    -------
    x, value, s : ndarray, shape (P,)
        The minimiser, the minimum and ``S`` there.

    Notes
    -----
    From :func:`_fine_start`, within about 1e-2 of the minimum, two Newton steps end almost
    every row: once a step is shorter than ``newton_stop`` the minimum is within about its
    square of the step's end, where a second-order Taylor expansion from the point just
    evaluated gives ``S`` and ``den`` to about its cube (1e-12). The other rows (a
    concave start, a step out of the bracket) go to :func:`_safeguarded_search`.
    """
    series = np.concatenate([_series_with_derivatives(s_coef), den_series], axis=1)  # (P,6,D)
    x0, lo, hi = _fine_start(s_coef @ _chebyshev_at_fine_points(s_coef.shape[1]), fine_scale)
    x1, _, curvature = _newton(_evaluate(series, x0), x0)
    fast = (curvature > 0) & (x1 > lo) & (x1 < hi)
    x1 = np.where(fast, x1, x0)
    values = _evaluate(series, x1)
    x2, _, curvature = _newton(values, x1)
    fast &= (curvature > 0) & (np.abs(x2 - x1) <= newton_stop)
    delta = np.where(fast, x2 - x1, 0.0)
    s, den = _taylor(values, delta)
    x = x1 + delta
    slow = np.flatnonzero(~fast)
    if len(slow):
        x[slow], s[slow], den[slow] = _safeguarded_search(series[slow], x0[slow], lo[slow],
                                                          hi[slow], newton_stop=newton_stop)
    return x, log_gl(s, den), s


def _safeguarded_search(series, xa, lo, hi, *, newton_stop, xtol=1e-9, max_iter=40):
    """Newton inside a bisection bracket ``[lo, hi]``, the unconverged rows kept compact.

    Returns the minimiser, ``S`` and ``den`` there, as :func:`_minimise_chebyshev`.
    """
    out_x, out_s, out_den = np.empty_like(xa), np.empty_like(xa), np.empty_like(xa)
    rows = np.arange(len(xa))
    for iteration in range(max_iter):
        values = _evaluate(series, xa)
        newton, slope, curvature = _newton(values, xa)
        lo = np.where(slope < 0, xa, lo)
        hi = np.where(slope > 0, xa, hi)
        ok = (curvature > 0) & (newton > lo) & (newton < hi)
        nxt = np.where(ok, newton, 0.5 * (lo + hi))
        delta = np.where(ok, nxt - xa, 0.0)
        done = ((ok & (np.abs(delta) <= newton_stop)) | (np.abs(nxt - xa) <= xtol)
                | (hi - lo <= xtol) | (iteration == max_iter - 1))
        if done.any():
            finished = rows[done]
            out_x[finished] = xa[done] + delta[done]
            out_s[finished], out_den[finished] = _taylor(values[:, done], delta[done])
            keep = ~done
            rows, series, nxt, lo, hi = rows[keep], series[keep], nxt[keep], lo[keep], hi[keep]
        if not len(rows):
            break
        xa = nxt
    return out_x, out_s, out_den


def score_patches(z2, g, log_alpha_grid, *, refine=True):
    """Minimum over alpha of eq. (3) for one PSF and a batch of patches (eq. 4 for fixed k).

    A grid search over ``log_alpha_grid``, refined between the neighbours of the best grid
    point by a safeguarded Newton search in ``log alpha`` (see :class:`Scorer`, which also
    keeps its tables between batches).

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
    >>> from blurmap.engine import decompose
    >>> rng = np.random.default_rng(0)
    >>> d = decompose(np.ones((1, 3)) / 3, (1, 20))
    >>> z2 = (rng.normal(size=(4, 20)) @ d.basis) ** 2
    >>> s = score_patches(z2, d.g, np.log(np.logspace(-6, 4, 41)))
    >>> s.cost.shape, bool(np.all(np.isfinite(s.cost)))
    ((4,), True)
    """
    return Scorer(g, log_alpha_grid).score(z2, refine=refine)
