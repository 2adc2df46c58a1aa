"""The alpha search: the minimum over alpha of eq. (3) for one PSF and a batch of patches.

A grid search over log alpha (one matrix product per batch), then a refinement on Chebyshev
expansions of ``S`` and ``mean log w``: between the neighbours of the best grid point, and
between those of the few other grid points whose bracket could hold a lower minimum (log GL
can have several basins a grid cell or two apart).
"""

import itertools
from dataclasses import dataclass

import numpy as np
from scipy import special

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
        The grid point whose bracket holds the minimum (the best grid point without
        refinement) is the first or last one.
    """

    cost: np.ndarray
    log_alpha: np.ndarray
    residual: np.ndarray
    at_edge: np.ndarray

# w_i(t) is analytic up to pi away from the real axis: on a bracket of two grid steps of half
# a decade, Chebyshev series converge like 5.6^-degree, so 12 terms give ~1e-9 relative on S
CHEBYSHEV_DEGREE = 12
# Another bracket is refined only where it could hold a log GL more than this below the best
# grid point's: what is left out costs at most this, well inside the search's 1e-6
BASIN_TOL = 1e-7
# Points per grid cell at which the patch-independent bounds are sampled
CELL_SAMPLES = 9
# Up to this many other brackets in a chunk, their coefficients come from one gathered product
FEW_BRACKETS = 64


def _chebyshev_nodes_and_transform(degree):
    """Nodes on [-1, 1] and the matrix taking values there to Chebyshev coefficients."""
    m = np.arange(degree)
    nodes = np.cos(np.pi * (m + 0.5) / degree)
    transform = (2.0 / degree) * np.cos(np.pi * np.outer(m + 0.5, m) / degree)
    transform[:, 0] *= 0.5
    return nodes, transform


def curvature_bounds(g, log_alpha, *, null_modes=False):
    """Bounds, over every patch, on the second derivative of log GL in ``t = log alpha``.

    With ``u_i = 1 - w_i`` and ``p_i = w_i z_i^2 / S`` (a distribution over the modes),
    ``d log S / dt = E_p[u]`` and ``d mean log w / dt = mean(u)``, so

        (log GL)'' = Var_p(u) - E_p[w u] + mean(w u) = E_p[2 u^2 - u] - E_p[u]^2 + mean(w u).

    Over all ``p``, the points ``(E_p[u], E_p[2 u^2 - u])`` fill the convex hull of the
    ``(u_i, 2 u_i^2 - u_i)``, which lie on a convex parabola: the hull's upper side is the
    chord between the least and the largest ``u``, and the supremum is the maximum of that
    chord minus ``x^2``. The expression is concave in ``p``, so its infimum is at a single
    mode: ``min_i (u_i^2 - u_i) = -max_i u_i w_i``. Both bounds are reached.

    Parameters
    ----------
    g : ndarray, shape (n,)
        Eigenvalues of the modes (all of them: the bounds hold for any patch).
    log_alpha : ndarray, shape (T,)
    null_modes : bool, optional
        Some modes have ``w = 1`` exactly (``u = 0``), like the modes a :class:`Scorer`
        drops.

    Returns
    -------
    upper, lower : ndarray, shape (T,)
        ``lower <= (log GL)''(t) <= upper`` for every patch; ``upper <= 1/2``.

    Examples
    --------
    >>> g = np.array([1e-3, 1.0, 1e3])
    >>> upper, lower = curvature_bounds(g, np.log([1e-6, 1.0, 1e6]))
    >>> bool(np.all(upper <= 0.5)), bool(np.all(lower <= upper))
    (True, True)
    """
    with np.errstate(divide="ignore"):  # g = 0: u = 0
        log_g = np.log(g)
    u = special.expit(np.subtract.outer(log_g, np.asarray(log_alpha))).T  # (T, n)
    wu = u * (1.0 - u)
    least = np.zeros(len(u)) if null_modes else u.min(axis=1)
    mean_wu = wu.mean(axis=1)
    return _chord_bound(least, u.max(axis=1)) + mean_wu, mean_wu - wu.max(axis=1)


def _chord_bound(a, b):
    """``max over x in [a, b]`` of the chord of ``2 u^2 - u`` from ``a`` to ``b``, less
    ``x^2``: the supremum of ``E_p[2 u^2 - u] - E_p[u]^2`` over ``u`` in ``[a, b]``."""
    x = np.clip(a + b - 0.5, a, b)  # where the chord minus x^2 is highest
    return 2.0 * a * a - a + (x - a) * (2.0 * (a + b) - 1.0) - x * x


def _sampled_curvature_bounds(g, t, mean_wu, *, null_modes):
    """:func:`curvature_bounds` at ``t`` (T,) given ``mean(w u)`` there, in O(T log n): the
    largest ``w u`` is at one of the two modes nearest to ``t`` in ``log g``, the least and
    the largest ``u`` at the ends of ``g`` (ascending). Returns the upper bound and the
    largest ``w u``."""
    with np.errstate(divide="ignore"):  # g = 0: u = 0
        log_g = np.log(g)
    near = np.searchsorted(log_g, t)
    u_near = special.expit(log_g[np.clip([near - 1, near], 0, len(g) - 1)] - t)  # (2, T)
    least = np.zeros_like(t) if null_modes else special.expit(log_g[0] - t)
    upper = _chord_bound(least, special.expit(log_g[-1] - t)) + mean_wu
    return upper, (u_near * (1.0 - u_near)).max(axis=0)


class Scorer:
    """Minimum over alpha of eq. (3) for one decomposition and a fixed alpha grid.

    The grid search is one matrix product per batch, ``GL = z2 @ W``. The refinement works
    on Chebyshev expansions in ``log alpha`` of ``S`` and of ``mean log w`` on the bracket
    ``[j - 1, j + 1]`` of a grid point ``j``, exact to about 1e-9: their coefficients for a
    batch are one more small product, ``z2 @ C_j``, so the 1-D search never touches the
    N - 1 modes again.

    Log GL can have several basins a grid cell or two apart, and the lowest one need not be
    around the best grid point. Other brackets are refined, for the few patches that have
    them (1.1 % of the (patch, PSF) pairs of natural images, 1 x 45 patches, 10 box blurs):

    - those of the other grid local minima that could hold a value below the best grid
      point's: between two grid points ``h`` apart, log GL dips at most ``K h^2 / 8`` below
      its chord, ``K`` bounding its curvature over every patch (:func:`curvature_bounds`;
      ``K <= 1/2``, and ``K`` is about 0 where every mode is far from alpha, as on the
      plateaus at the ends of the range whose grid minima are rounding);
    - those out from the best, up to :data:`PROBE_REACH` grid points, where the exact slopes
      of log GL at those grid points show a basin between them that no grid local minimum
      shows: log GL falls away from the best point there, or falls toward it while the grid
      falls away (a minimum in between). Out there log GL cannot fall faster than its slope
      and the lower curvature bound allow.

    :meth:`first_pass` only marks the rows that may have such brackets (cheap tests on the
    grid and on 6 more columns of the bracket product, :meth:`_probe_weights`);
    :meth:`finish` sorts them out once per chunk. On 2.3 million (patch, PSF) pairs of
    natural images no minimum was missed by more than 2e-9.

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
        # mode_tol = 0 drops nothing, not even the modes with g = 0 (periodic model)
        self.dropped = (int(np.searchsorted(g, mode_tol * np.exp(self.grid[0]), side="right"))
                        if mode_tol > 0 else 0)
        self.g = g[self.dropped:]
        self.mean_log_w = log_weights(g, self.grid).mean(axis=0)  # (A,), every mode
        self.grid_scale = np.exp(-self.mean_log_w)  # log GL = log(S * grid_scale)
        self._all_g = g
        self.weights = np.exp(log_weights(self.g, self.grid))  # (kept, A): S on the grid
        # GL on the grid with the grid points as rows: the search's elementwise steps then
        # run along contiguous rows of patches
        self._gl_weights_t = np.ascontiguousarray((self.weights * self.grid_scale).T)
        last = len(self.grid) - 1
        index = np.arange(len(self.grid))
        lower = self.grid[np.maximum(index - 1, 0)]
        upper = self.grid[np.minimum(index + 1, last)]
        self.centre, self.half = (upper + lower) / 2, (upper - lower) / 2
        self._reversed_index = (last - index)[:, None].astype(
            np.uint8 if last < 256 else np.uint16)
        self._den_slope = -np.expm1(log_weights(g, self.grid)).mean(axis=0)  # mean(u)
        self._tables = self._basins = None

    def _chebyshev_tables(self):
        """The refinement's tables per bracket (:class:`_BracketTables`), made once."""
        if self._tables is None:
            nodes, transform = _chebyshev_nodes_and_transform(CHEBYSHEV_DEGREE)
            t = self.centre[:, None] + self.half[:, None] * nodes[None, :]  # (A, D)
            weights = np.exp(log_weights(self.g, t))  # (kept, A, D)
            den = log_weights(self._all_g, t).mean(axis=0) @ transform  # (A, D)
            probes, probe_shift = self._probe_weights()
            self._tables = _BracketTables(
                s=np.concatenate([(weights @ transform).transpose(1, 0, 2), probes], axis=2),
                probe_shift=probe_shift,
                den_series=_series_with_derivatives(den),
                fine_scale=np.exp(-den @ _FINE_BASIS))
        return self._tables

    def _basin_tables(self):
        """What looking for other basins needs of the grid (:class:`_BasinTables`), made
        once."""
        if self._basins is None:
            self._basins = _BasinTables.make(self, null_modes=self.dropped > 0)
        return self._basins

    def _probe_weights(self):
        """What :meth:`_beyond_edges` reads of each patch, as columns of the bracket product.

        For the bracket of grid point ``j`` and ``slope(k) = S d log GL / dt`` at grid point
        ``k`` (``sum_i z_i^2 w_i (u_i - mean(u))``): the slopes going away from ``j`` at the
        :data:`PROBE_REACH` grid points on each side (:func:`_probe_layout`), zero where the
        grid point does not exist. A negative one shows a basin beyond the best bracket
        (rarely: log GL rises away from its minimum).

        Returns
        -------
        probes : ndarray, shape (A, kept, C)
            ``z2`` to the columns.
        shift : ndarray, shape (A, C)
            What a dropped mode (``w = 1``, ``u = 0``) of unit energy adds to them.
        """
        log_w = log_weights(self.g, self.grid)
        slope = np.vstack([np.exp(log_w) * (-np.expm1(log_w) - self._den_slope),
                           -self._den_slope])  # the last row: a dropped mode
        j = np.arange(len(self.grid))
        out = np.zeros((len(self.grid), len(self.g) + 1, len(_PROBE_COLUMNS)))
        for column, (_, side, d) in enumerate(_PROBE_COLUMNS):
            k = j[(j + side * d >= 0) & (j + side * d < len(self.grid))]
            out[k, :, column] = side * slope[:, k + side * d].T
        return np.ascontiguousarray(out[:, :-1]), out[:, -1]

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
        gl = self._gl_weights_t @ z2.T  # GL on the grid, (A, P)
        if dropped_energy is not None:
            gl += np.multiply.outer(self.grid_scale, dropped_energy)
        best_value = gl.min(axis=0)
        best = self._first_index(gl == best_value)
        residual = best_value / self.grid_scale[best]
        last = len(self.grid) - 1
        coef = suspects = None
        if refine and len(self.grid) > 2 and len(best):
            series = self._bracket_coefficients(z2, best, dropped_energy, probes=True)
            coef, probes = series[:, :CHEBYSHEV_DEGREE], series[:, CHEBYSHEV_DEGREE:]
            rows = np.flatnonzero(self._basin_suspects(gl, best) | _edge_suspects(probes))
            if len(rows):
                suspects = Suspects(
                    rows=rows, grid_values=gl[:, rows].T, probes=probes[rows], z2=z2[rows],
                    dropped_energy=None if dropped_energy is None else dropped_energy[rows])
        return GridPass(cost=log_gl(residual, self.mean_log_w[best]),
                        log_alpha=self.grid[best], residual=residual,
                        at_edge=(best == 0) | (best == last), best=best, coef=coef,
                        suspects=suspects)

    def _first_index(self, mask):
        """Per column of ``mask`` (A, P), the first row where it is True: ``argmin`` along the
        grid without numpy's slow reduction across rows."""
        last = len(self.grid) - 1
        return last - (mask.view(np.uint8) * self._reversed_index).max(axis=0).astype(np.intp)

    def finish(self, passes, *, refine=True):
        """:class:`PatchScores` from the :meth:`first_pass` results of consecutive passes."""
        joined = GridPass.concatenate(passes)
        cost, log_alpha, residual = joined.cost, joined.log_alpha, joined.residual
        chosen = joined.best
        if refine and joined.coef is not None:
            coef, centre = joined.coef, chosen
            others = self._others_to_refine(joined.suspects, chosen)
            if others is not None:  # one refinement for all brackets
                rows, other_centre, other_coef = others
                coef = np.concatenate([coef, other_coef])
                centre = np.concatenate([chosen, other_centre])
            x, value, s0 = self._refine(coef, centre)
            log_alpha_at = self.centre[centre] + self.half[centre] * x
            n = len(chosen)
            better = value[:n] < cost
            cost = np.where(better, value[:n], cost)
            log_alpha = np.where(better, log_alpha_at[:n], log_alpha)
            residual = np.where(better, s0[:n], residual)
            if others is not None:  # the lowest other bracket of a row, where lower
                rows, keep = _lowest_per_row(rows, value[n:])
                keep += n
                lower = value[keep] < cost[rows]
                rows, keep = rows[lower], keep[lower]
                chosen = chosen.copy()
                cost[rows], residual[rows] = value[keep], s0[keep]
                log_alpha[rows], chosen[rows] = log_alpha_at[keep], centre[keep]
        last = len(self.grid) - 1
        return PatchScores(cost=cost, log_alpha=log_alpha, residual=residual,
                           at_edge=(chosen == 0) | (chosen == last))

    def _others_to_refine(self, suspects, best):
        """Rows, centres and Chebyshev coefficients of the other brackets that could hold a
        log GL more than :data:`BASIN_TOL` below the best grid point's (:meth:`_other_basins`
        and :meth:`_beyond_edges`), or None."""
        if suspects is None:
            return None
        best = best[suspects.rows]
        best_value = suspects.grid_values[np.arange(len(best)), best]
        index, centre = np.divmod(np.concatenate([  # a repeat would only be refined twice
            self._other_basins(suspects.grid_values, best, best_value),
            self._beyond_edges(suspects.grid_values, suspects.probes, best, best_value)]),
            len(self.grid))
        if not len(index):
            return None
        tables = self._chebyshev_tables().s
        if len(index) <= FEW_BRACKETS:  # one gathered product rather than one per bracket
            coef = np.einsum("ij,ijd->id", suspects.z2[index],
                             tables[centre, :, :CHEBYSHEV_DEGREE])
        else:
            coef = _grouped_product(suspects.z2[index], centre, tables[:, :, :CHEBYSHEV_DEGREE])
        if suspects.dropped_energy is not None:
            coef[:, 0] += suspects.dropped_energy[index]
        return suspects.rows[index], centre, coef

    def _refine(self, coef, centre):
        """Minimiser (bracket coordinate), minimum and ``S`` on the brackets of ``centre``."""
        tables = self._chebyshev_tables()
        return _minimise_chebyshev(coef, np.take(tables.den_series, centre, axis=2),
                                   tables.fine_scale[centre])

    def _bracket_coefficients(self, z2, best, dropped_energy, *, probes=False):
        """Chebyshev coefficients (P, D) of ``S`` on each patch's bracket around ``best``;
        with ``probes``, (P, D + C), then also the C columns of :meth:`_probe_weights`."""
        tables = self._chebyshev_tables()
        coef = _grouped_product(z2, best,
                                tables.s if probes else tables.s[:, :, :CHEBYSHEV_DEGREE])
        if dropped_energy is not None:
            coef[:, 0] += dropped_energy  # w = 1 on the dropped modes: a constant series
            if probes:
                coef[:, CHEBYSHEV_DEGREE:] += dropped_energy[:, None] * tables.probe_shift[best]
        return coef

    def _basin_suspects(self, gl, best):
        """Whether each row has a grid local minimum other than ``best`` where a bracket may
        dip more than :data:`BASIN_TOL` (:attr:`_BasinTables.columns`); ``gl`` is (A, P)."""
        lo, hi = self._basin_tables().columns
        if lo >= hi:
            return np.zeros(len(best), dtype=bool)
        minima = _local_minima(gl, lo, hi)  # (hi - lo, P)
        count = minima.view(np.uint8).sum(axis=0, dtype=np.uint8)
        return count > self._basins.inside[best]  # more than best's own

    def _other_basins(self, grid_values, best, best_value):
        """``row * A + j`` for the grid local minima ``j`` other than ``best`` whose bracket
        could hold a log GL more than :data:`BASIN_TOL` below ``best_value`` (GL in the
        bracket of a grid local minimum is at least ``floor[j]`` times its grid value).

        ``grid_values`` (R, A) is GL on the grid of R rows.
        """
        basins = self._basin_tables()
        lo, hi = basins.columns
        if lo >= hi:
            return np.empty(0, dtype=np.intp)
        values = grid_values[:, lo:hi]
        found = _local_minima(grid_values.T, lo, hi).T & (values > best_value[:, None])
        found &= values * basins.floor[lo:hi] < (best_value * basins.tol_factor)[:, None]
        rows, j = np.nonzero(found)
        return rows * len(self.grid) + lo + j

    def _beyond_edges(self, grid_values, probes, best, best_value):
        """``row * A + j`` for the brackets out from ``best`` where the ``probes``
        (:meth:`_probe_weights`) show a basin, one that could reach more than
        :data:`BASIN_TOL` below ``best_value`` (:func:`_probe_layout`); ``grid_values`` is
        (R, A)."""
        last = len(self.grid) - 1
        rows = np.arange(len(best))[:, None]
        far = np.clip(best[:, None] + _STEPS[:, 0] * _STEPS[:, 1], 0, last)
        near = np.clip(best[:, None] + _STEPS[:, 0] * (_STEPS[:, 1] - 1), 0, last)
        steps = grid_values[rows, far] - grid_values[rows, near]  # the "step" columns
        negative = np.concatenate([probes < 0, steps < 0], axis=1)
        positive = probes > 0
        neg, pos, slope, point, cell, centre, needs = _TESTS.T
        hits = negative[:, neg] & np.where(pos >= 0, positive[:, pos], True)
        hits &= (best[:, None] + needs >= 0) & (best[:, None] + needs <= last)
        rows, test = np.nonzero(hits)
        if not len(rows):
            return np.empty(0, dtype=np.intp)
        b = best[rows]
        falls = self._may_fall_below(grid_values, best_value, probes[rows, slope[test]], rows,
                                     b + point[test], b + cell[test])
        return rows[falls] * len(self.grid) + b[falls] + centre[test[falls]]

    def _may_fall_below(self, grid_values, best_value, slope_s, rows, point, cell):
        """Whether log GL, from grid ``point`` with slope ``slope_s / S`` there, may fall
        across ``cell`` more than :data:`BASIN_TOL` below ``best_value``, per row."""
        basins = self._basin_tables()
        start = grid_values[rows, point]
        step = basins.step[cell]
        with np.errstate(divide="ignore", invalid="ignore"):  # GL = 0: a zero patch
            slope = np.abs(slope_s) * self.grid_scale[point] / start  # S = GL / grid_scale
            drop = slope * step + 0.5 * basins.steepening[cell] * step**2
            return start * np.exp(-drop) < best_value[rows] * basins.tol_factor


def _over_brackets(per_cell):
    """(..., A - 1) per cell -> (..., A): the least over the cells of each grid point's
    bracket (its two cells, one at an end of the grid)."""
    return np.minimum(np.concatenate([per_cell[..., :1], per_cell], axis=-1),
                      np.concatenate([per_cell, per_cell[..., -1:]], axis=-1))


def _grouped_product(z2, centre, tables):
    """``z2[i] @ tables[centre[i]]`` per row, (P, C): one product per bracket."""
    counts = np.bincount(centre, minlength=len(tables))
    if counts[centre[0]] == len(centre):
        return z2 @ tables[centre[0]]
    order = np.argsort(centre, kind="stable")
    out = np.empty((len(centre), tables.shape[2]))
    start = 0
    for j, count in enumerate(counts.tolist()):
        if count:  # the bracket's rows copied just before their product, while in cache
            rows = order[start:start + count]
            out[rows] = z2[rows] @ tables[j]
            start += count
    return out


def _local_minima(gl, lo, hi):
    """(hi - lo, P) bool: grid point ``lo + k`` is a local minimum of ``gl`` (A, P) along the
    grid; GL falls into the first point and rises out of the last."""
    rises = np.empty((len(gl) + 1, gl.shape[1]), dtype=bool)  # rises[j]: GL[j] > GL[j - 1]
    rises[0], rises[-1] = False, True
    np.greater(gl[1:], gl[:-1], out=rises[1:-1])
    return np.greater(rises[lo + 1:hi + 1], rises[lo:hi])  # rises out of j, not into it


def _edge_suspects(probes):
    """Whether each row's probes (Scorer._probe_weights) may pass a test of
    Scorer._beyond_edges: whether one is negative (a negative step of GL on the grid makes
    another grid local minimum, which Scorer._basin_suspects finds)."""
    negative = probes < 0  # (P, C)
    found = negative[:, 0].copy()
    for column in range(1, negative.shape[1]):
        found |= negative[:, column]
    return found


def _lowest_per_row(rows, value):
    """The distinct ``rows`` and, for each, the index of its lowest ``value``."""
    order = np.lexsort((value, rows))
    first = np.flatnonzero(np.r_[True, rows[order][1:] != rows[order][:-1]])
    return rows[order][first], order[first]


@dataclass(frozen=True)
class _BasinTables:
    """What looking for other basins needs of the grid, patch-independent.

    Attributes
    ----------
    columns : (int, int)
        The grid points ``lo .. hi - 1`` whose bracket may dip more than :data:`BASIN_TOL`
        below them; no other can be a further candidate.
    inside : ndarray of uint8, shape (A,)
        1 for the grid points of ``columns``.
    floor : ndarray, shape (A,)
        ``exp(-K h^2 / 8)`` over the bracket of each grid point: GL in the bracket of a grid
        local minimum ``j`` is at least ``floor[j]`` times its grid value.
    tol_factor : float
        ``exp(-BASIN_TOL)``.
    steepening : ndarray, shape (A - 1,)
        How negative the curvature of log GL can be in each cell (``>= 0``): a slope
        ``s`` at one end of the cell steepens by at most ``steepening * h`` across it.
    step : ndarray, shape (A - 1,)
        Width of each cell.
    """

    columns: tuple
    inside: np.ndarray
    floor: np.ndarray
    tol_factor: float
    steepening: np.ndarray
    step: np.ndarray

    @classmethod
    def make(cls, scorer, *, null_modes):
        """The tables of a :class:`Scorer`'s grid; ``mean(w u) = -d^2 mean log w / dt^2``
        comes from the Chebyshev series of ``mean log w`` on the brackets (to ~1e-6)."""
        grid = scorer.grid
        step = np.diff(grid)
        tol_factor = np.exp(-BASIN_TOL)
        if len(grid) < 3:
            return cls((0, 0), np.zeros(len(grid), dtype=np.uint8), np.ones(len(grid)),
                       tol_factor, np.zeros(len(step)), step)
        cells = np.arange(len(grid) - 1)  # cell c, in the bracket of grid point c
        t = grid[:-1, None] + step[:, None] * np.linspace(0.0, 1.0, CELL_SAMPLES)  # (A - 1, M)
        x = (t - scorer.centre[cells, None]) / scorer.half[cells, None]
        second = scorer._chebyshev_tables().den_series[2][:, cells].T  # (A - 1, D), d^2/dx^2
        basis = np.polynomial.chebyshev.chebvander(x, CHEBYSHEV_DEGREE - 1)  # (A - 1, M, D)
        mean_wu = -np.einsum("cmd,cd->cm", basis, second) / scorer.half[cells, None] ** 2
        upper, max_wu = (v.reshape(t.shape) for v in _sampled_curvature_bounds(
            scorer._all_g, t.ravel(), mean_wu.ravel(), null_modes=null_modes))
        upper = 1.01 * upper.max(axis=1)  # 1 %: what the samples may miss of a smooth bound
        # the lower bound, mean(w u) - max w u, from each part's extreme over the cell: w u of
        # one mode is largest (1/4) at its g and monotone elsewhere
        with np.errstate(divide="ignore"):
            log_g = np.log(scorer._all_g)
        holds_a_mode = np.searchsorted(log_g, grid[1:]) > np.searchsorted(log_g, grid[:-1])
        max_wu = np.where(holds_a_mode, 0.25, np.maximum(max_wu[:, 0], max_wu[:, -1]))
        lower = 0.99 * mean_wu.min(axis=1) - max_wu
        dip = np.maximum(upper, 0.0) * step**2 / 8  # below the chord, per cell
        dip = -_over_brackets(-dip)  # the deeper of the two cells of j
        deep = np.flatnonzero(dip > BASIN_TOL)
        lo, hi = (int(deep[0]), int(deep[-1]) + 1) if len(deep) else (0, 0)
        index = np.arange(len(grid))
        inside = ((index >= lo) & (index < hi)).astype(np.uint8)
        return cls((lo, hi), inside, np.exp(-dip), tol_factor, np.maximum(-lower, 0.0), step)


# How far out from the best grid point Scorer._beyond_edges looks for basins, in grid points
PROBE_REACH = 3


def _probe_layout(reach):
    """What Scorer._beyond_edges looks at, and its tests.

    Columns ``("out", s, d)``, the probes of :meth:`Scorer._probe_weights`, are
    ``s slope(j + s d)``: the slope of log GL times ``S`` going away from ``j`` at the
    ``d``-th grid point on side ``s``. Columns ``("step", s, d)``, taken from the grid, are
    ``GL(j + s d) - GL(j + s (d - 1))``. Both are negative where a basin may be out there.
    A test is (column that must be negative, column that must be positive or -1, column of
    the slope, grid point where it is taken, the cell it crosses (its lower point), the
    bracket to refine (its centre), the farthest grid point it needs), offsets from ``j``.
    """
    columns = [("out", side, d) for d in range(1, reach + 1) for side in (-1, 1)]
    columns += [("step", side, d) for d in range(2, reach + 1) for side in (-1, 1)]
    where = {c: k for k, c in enumerate(columns)}
    tests = []
    for (kind, side, d), k in where.items():
        out = where["out", side, d]
        if kind == "out":  # falls away at the d-th point: a basin in the next cell
            tests.append((k, -1, k, side * d, side * d + min(side, 0), side * max(d, 2),
                          side * (d + 1)))
        else:  # falls toward j there, though the grid falls away: a minimum in between
            tests.append((k, out, out, side * d, side * (d - 1) + min(side, 0), side * d,
                          side * d))
    return columns, np.array(tests)


_COLUMNS, _TESTS = _probe_layout(PROBE_REACH)
_PROBE_COLUMNS = [c for c in _COLUMNS if c[0] == "out"]  # first: Scorer._probe_weights
_STEPS = np.array([(side, d) for kind, side, d in _COLUMNS if kind == "step"])


@dataclass(frozen=True)
class Suspects:
    """Rows of a :class:`GridPass` whose grid may hide a basin other than the best grid
    point's, with what :meth:`Scorer.finish` needs to look further (``z2`` is gone by then).

    Attributes
    ----------
    rows : ndarray of int, shape (R,)
        The rows, in their pass.
    grid_values : ndarray, shape (R, A)
        GL on the grid.
    probes : ndarray, shape (R, C)
        See :meth:`Scorer._probe_weights`.
    z2 : ndarray, shape (R, kept)
        Their squared projections.
    dropped_energy : ndarray, shape (R,), or None
        Their energy on the dropped modes, where modes are dropped.
    """

    rows: np.ndarray
    grid_values: np.ndarray
    probes: np.ndarray
    z2: np.ndarray
    dropped_energy: np.ndarray | None

    @classmethod
    def concatenate(cls, parts, offsets):
        """One :class:`Suspects` for consecutive blocks (None where a block has none) whose
        first rows are at ``offsets``."""
        kept = [(p, o) for p, o in zip(parts, offsets, strict=True) if p is not None]
        if not kept:
            return None
        if len(kept) == 1 and kept[0][1] == 0:
            return kept[0][0]
        fields = {name: np.concatenate([getattr(p, name) for p, _ in kept])
                  for name in ("grid_values", "probes", "z2")}
        dropped = (None if kept[0][0].dropped_energy is None
                   else np.concatenate([p.dropped_energy for p, _ in kept]))
        return cls(rows=np.concatenate([p.rows + o for p, o in kept]), **fields,
                   dropped_energy=dropped)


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
    suspects : Suspects or None
        The rows whose grid may hide a lower basin than the best grid point's.
    """

    cost: np.ndarray
    log_alpha: np.ndarray
    residual: np.ndarray
    at_edge: np.ndarray
    best: np.ndarray
    coef: np.ndarray | None
    suspects: Suspects | None = None

    @classmethod
    def concatenate(cls, passes):
        """One :class:`GridPass` for consecutive blocks."""
        if len(passes) == 1:
            return passes[0]
        fields = {name: np.concatenate([getattr(p, name) for p in passes])
                  for name in ("cost", "log_alpha", "residual", "at_edge", "best")}
        coef = (None if passes[0].coef is None
                else np.concatenate([p.coef for p in passes]))
        offsets = list(itertools.accumulate([len(p.best) for p in passes[:-1]], initial=0))
        suspects = Suspects.concatenate([p.suspects for p in passes], offsets)
        return cls(**fields, coef=coef, suspects=suspects)


@dataclass(frozen=True)
class _BracketTables:
    """Per bracket: ``s`` (A, n, D + C) takes z2 to the coefficients of ``S`` and to the
    probe columns of :meth:`Scorer._probe_weights` (``probe_shift`` (A, C): what a dropped
    mode adds to these); ``den_series`` (3, D, A) holds the coefficients of ``mean log w``
    and of its two derivatives; ``fine_scale`` (A, FINE_POINTS) is ``exp(-mean log w)`` at
    the fine points."""

    s: np.ndarray
    probe_shift: np.ndarray
    den_series: np.ndarray
    fine_scale: np.ndarray


def _chebyshev_basis(x, degree):
    """``T_k(x)`` for k < degree, shape (P, degree), by the three-term recurrence (run along
    contiguous rows, one per degree)."""
    basis = np.empty((degree, len(x)))
    basis[0] = 1.0
    if degree > 1:
        basis[1] = x
    for k in range(2, degree):
        np.multiply(x, basis[k - 1], out=basis[k])
        basis[k] *= 2.0
        basis[k] -= basis[k - 2]
    return basis.T


def _derivative_matrices(degree):
    """``[I, D, D^2]`` (degree, 3 degree): coefficients -> series, derivative, second."""
    first = np.polynomial.chebyshev.chebder(np.eye(degree), axis=0)
    first = np.vstack([first, np.zeros((1, degree))])  # (degree, degree): row k -> d/dx
    return np.hstack([np.eye(degree), first.T, (first @ first).T])


_DERIVATIVES = _derivative_matrices(CHEBYSHEV_DEGREE)



def _series_with_derivatives(coef, out=None):
    """Chebyshev series (P, D) and their first two derivative series, as (3, D, P): the
    patches along the last axis, so that evaluating them runs along contiguous rows."""
    degree = coef.shape[1]
    if out is None:
        out = np.empty((3 * degree, len(coef)))
    np.matmul(_DERIVATIVES[:degree, :3 * degree].T, coef.T, out=out)
    return out.reshape(3, degree, len(coef))


# Start of the Newton search: the best of this many equispaced points of the bracket, from
# which two or three Newton steps reach the minimum to rounding
FINE_POINTS = 17
_FINE_X = np.linspace(-1.0, 1.0, FINE_POINTS)
_FINE_BASIS = np.ascontiguousarray(_chebyshev_basis(_FINE_X, CHEBYSHEV_DEGREE).T)
_FINE_BASIS.flags.writeable = False


def _chebyshev_at_fine_points(degree):
    """``T_k`` at the fine points, (degree, FINE_POINTS): a series' values are ``c @ T``."""
    if degree == CHEBYSHEV_DEGREE:
        return _FINE_BASIS
    return _chebyshev_basis(_FINE_X, degree).T


def _fine_start(s_fine, fine_scale):
    """Start and bracket of the Newton search from ``S`` at the fine points (P, M, which it
    overwrites).

    The best fine point (``S exp(-den)`` is least there) and its two neighbours bracket a
    minimum; the vertex of the parabola through their objective values starts the search
    within about 1e-2 of it.
    """
    values = np.multiply(s_fine, fine_scale, out=s_fine)
    values[~(values > 0)] = np.inf  # a negative S is rounding around 0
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
    """``S, S', S'', den, den', den''`` (6, P) at ``x`` (P,) from their series (6, D, P)."""
    return np.einsum("kdp,dp->kp", series, _chebyshev_basis(x, series.shape[1]).T)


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
    den_series : ndarray, shape (3, D, P)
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
    evaluated gives ``S`` and ``den`` to about its cube (1e-12). Where the best fine point
    is an end of the bracket and the objective still falls out of it, the minimum is that
    end (the optimum on the edge of the grid, mostly). The other rows (a concave start, a
    step out of the bracket) go to :func:`_safeguarded_search`.
    """
    degree = s_coef.shape[1]
    series = np.empty((6, degree, len(s_coef)))
    _series_with_derivatives(s_coef, out=series[:3].reshape(3 * degree, -1))
    series[3:] = den_series
    x0, lo, hi = _fine_start(s_coef @ _chebyshev_at_fine_points(degree), fine_scale)
    x1, slope, curvature = _newton(_evaluate(series, x0), x0)
    at_end = ((x0 == -1.0) & (slope >= 0)) | ((x0 == 1.0) & (slope <= 0))
    fast = (curvature > 0) & (x1 > lo) & (x1 < hi)
    x1 = np.where(fast, x1, x0)
    values = _evaluate(series, x1)
    x2, _, curvature = _newton(values, x1)
    fast &= (curvature > 0) & (np.abs(x2 - x1) <= newton_stop)
    delta = np.where(fast, x2 - x1, 0.0)
    s, den = _taylor(values, delta)
    x = x1 + delta  # x0 at the ends found above: x1 = x0 and delta = 0 there
    slow = np.flatnonzero(~(fast | at_end))
    if len(slow):
        x[slow], s[slow], den[slow] = _safeguarded_search(series[:, :, slow], x0[slow], lo[slow],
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
            rows, series, nxt, lo, hi = (rows[keep], series[:, :, keep], nxt[keep], lo[keep],
                                         hi[keep])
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
