"""The engine against a direct dense evaluation of the paper's eq. (3)."""

import numpy as np
import pytest
from scipy import optimize, signal

from blurmap.engine import Scorer, decompose, log_gl_grid, prior_axes, score_patches

LOG_ALPHA = np.log(np.logspace(-12, 4, 33))  # the default grid of identify


def difference_operator(grid_shape, axes, periodic=False):
    """Stacked first-order differences on a grid, built entry by entry."""
    m1, m2 = grid_shape
    index = np.arange(m1 * m2).reshape(grid_shape)
    rows = []
    for axis in axes:
        for a in range(m1):
            for b in range(m2):
                nxt = [a, b]
                nxt[axis] += 1
                if nxt[axis] == grid_shape[axis]:
                    if not periodic:
                        continue
                    nxt[axis] = 0
                row = np.zeros(m1 * m2)
                row[index[a, b]] -= 1.0
                row[index[tuple(nxt)]] += 1.0
                rows.append(row)
    return np.array(rows)


def convolution_matrix(psf, patch_shape, periodic=False):
    """H column by column: the convolution of each scene unit vector."""
    if periodic:
        grid = patch_shape
    else:
        grid = (patch_shape[0] + psf.shape[0] - 1, patch_shape[1] + psf.shape[1] - 1)
    columns = []
    for j in range(grid[0] * grid[1]):
        unit = np.zeros(grid)
        unit.flat[j] = 1.0
        if periodic:
            tiled = np.pad(unit, ((psf.shape[0], psf.shape[0]), (psf.shape[1], psf.shape[1])),
                           mode="wrap")
            full = signal.convolve2d(tiled, psf, mode="full")
            out = full[psf.shape[0]:psf.shape[0] + grid[0], psf.shape[1]:psf.shape[1] + grid[1]]
        else:
            out = signal.convolve2d(unit, psf, mode="valid")
        columns.append(out.ravel())
    return np.array(columns).T, grid


def dense_log_gl(y, psf, patch_shape, log_alpha, periodic=False):
    """log of eq. (3): y^T (I - B) y / det+(I - B)^(1 / (N - 1)), from explicit matrices."""
    h, grid = convolution_matrix(psf, patch_shape, periodic)
    d = difference_operator(grid, prior_axes(patch_shape), periodic)
    r = d.T @ d
    n = len(y)
    ones = np.ones(n) / np.sqrt(n)
    complement = np.linalg.svd(np.eye(n) - np.outer(ones, ones))[0][:, : n - 1]
    out = []
    for t in np.atleast_1d(log_alpha):
        b = h @ np.linalg.solve(h.T @ h + np.exp(t) * r, h.T)
        i_minus_b = np.eye(n) - b
        assert np.allclose(i_minus_b @ ones, 0, atol=1e-8)  # the null space is the constant
        nonzero = np.linalg.eigvalsh(complement.T @ i_minus_b @ complement)
        out.append(np.log(y @ i_minus_b @ y) - np.log(nonzero).mean())
    return np.array(out)


def dense_min_over_alpha(y, psf, patch_shape, periodic=False):
    grid = LOG_ALPHA  # the same range: an optimum on its edge is compared at the edge
    values = dense_log_gl(y, psf, patch_shape, grid, periodic)
    best = int(np.argmin(values))
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    res = optimize.minimize_scalar(
        lambda t: dense_log_gl(y, psf, patch_shape, t, periodic)[0],
        bounds=(lo, hi), method="bounded", options={"xatol": 1e-10},
    )
    return res.fun


def random_patch(rng, psf, patch_shape, noise, *, relative=False):
    """A random texture, blurred (valid) and noised (relative: noise in units of its std)."""
    grid = (patch_shape[0] + psf.shape[0] - 1, patch_shape[1] + psf.shape[1] - 1)
    scene = 0.5 + 0.15 * rng.normal(size=grid)
    y = signal.convolve2d(scene, psf, mode="valid")
    sigma = noise * y.std() if relative else noise
    return (y + sigma * rng.normal(size=y.shape)).ravel()


CASES = [
    # (psf shape, patch shape)
    ((3, 3), (5, 5)),
    ((4, 4), (5, 6)),  # even PSF, rectangular patch
    ((2, 5), (6, 4)),  # non-square PSF
    ((7, 6), (4, 5)),  # PSF larger than the patch
    ((1, 4), (5, 5)),  # 1-D PSF on a 2-D patch
    ((5, 1), (4, 6)),
    ((1, 5), (1, 24)),  # 1 x n patch
    ((4, 1), (23, 1)),  # n x 1 patch
    ((1, 30), (1, 12)),  # 1-D PSF longer than a 1-D patch
]


@pytest.mark.parametrize(("psf_shape", "patch_shape"), CASES)
def test_log_gl_matches_dense_formula_on_grid(psf_shape, patch_shape):
    rng = np.random.default_rng(sum(psf_shape) * 100 + sum(patch_shape))
    psf = rng.random(psf_shape)
    psf /= psf.sum()
    y = random_patch(rng, psf, patch_shape, 0.02)
    dec = decompose(psf, patch_shape)
    t = np.log(np.array([1e-4, 1e-2, 1.0]))
    ours, _ = log_gl_grid(((y @ dec.basis) ** 2)[None], dec.g, t)
    np.testing.assert_allclose(ours[0], dense_log_gl(y, psf, patch_shape, t), atol=1e-8)


@pytest.mark.parametrize(("psf_shape", "patch_shape"), CASES)
@pytest.mark.parametrize("method", ["exact", "fourier"])
def test_min_over_alpha_matches_dense_formula(psf_shape, patch_shape, method):
    rng = np.random.default_rng(7 + sum(psf_shape) + 31 * sum(patch_shape))
    psf = rng.random(psf_shape)
    psf /= psf.sum()
    patches = [random_patch(rng, psf, patch_shape, s, relative=True) for s in (0.05, 0.15, 0.3)]
    dec = decompose(psf, patch_shape, method=method)
    z2 = (np.array(patches) @ dec.basis) ** 2
    scores = score_patches(z2, dec.g, LOG_ALPHA)
    periodic = method == "fourier"
    interior = np.flatnonzero(~scores.at_edge)
    assert interior.size >= 1
    for i in interior:  # on an edge the dense formula itself is ill-conditioned
        dense = dense_min_over_alpha(patches[i], psf, patch_shape, periodic)
        assert abs(scores.cost[i] - dense) < 1e-6


def test_grid_minimum_is_not_below_refined_minimum():
    rng = np.random.default_rng(3)
    psf = np.ones((1, 4)) / 4
    dec = decompose(psf, (1, 30))
    z2 = (rng.normal(size=(50, 30)) @ dec.basis) ** 2
    refined = score_patches(z2, dec.g, LOG_ALPHA).cost
    grid_only = score_patches(z2, dec.g, LOG_ALPHA, refine=False).cost
    assert np.all(refined <= grid_only + 1e-12)
    assert np.any(refined < grid_only - 1e-6)


def test_basis_is_orthonormal_and_orthogonal_to_constant():
    psf = np.exp(-np.add.outer(np.arange(-3, 4) ** 2, np.arange(-3, 4) ** 2) / 4.0)
    dec = decompose(psf / psf.sum(), (6, 6))
    np.testing.assert_allclose(dec.basis.T @ dec.basis, np.eye(35), atol=1e-10)
    np.testing.assert_allclose(dec.basis.sum(axis=0), 0, atol=1e-10)
    assert np.all(dec.g >= 0)


def test_noise_level_is_recovered_from_residual():
    rng = np.random.default_rng(11)
    psf = np.ones((3, 3)) / 9
    sigma = 0.02
    patches = np.array([random_patch(rng, psf, (15, 15), sigma) for _ in range(40)])
    dec = decompose(psf, (15, 15))
    scores = score_patches((patches @ dec.basis) ** 2, dec.g, LOG_ALPHA)
    estimate = np.sqrt(np.median(scores.residual) / 225)
    assert 0.7 * sigma < estimate < 1.3 * sigma


def test_true_psf_has_lowest_cost_among_lengths():
    rng = np.random.default_rng(5)
    patch = (1, 45)
    truth = np.ones((1, 5)) / 5
    scenes = 0.5 + np.cumsum(0.05 * rng.normal(size=(30, 49)), axis=1)  # the prior's own model
    patches = np.array([np.convolve(x, truth[0], mode="valid") for x in scenes])
    patches += 0.005 * rng.normal(size=patches.shape)
    costs = []
    for length in range(1, 11):
        dec = decompose(np.ones((1, length)) / length, patch)
        costs.append(score_patches((patches @ dec.basis) ** 2, dec.g, LOG_ALPHA).cost)
    picked = np.argmin(np.array(costs), axis=0) + 1
    assert np.mean(picked == 5) > 0.6  # the paper reports 65 % at noise 0.01
    assert np.mean(np.abs(picked - 5) <= 1) > 0.8


def test_unknown_method_is_rejected():
    with pytest.raises(ValueError, match="method must be one of"):
        decompose(np.ones((2, 2)) / 4, (4, 4), method="gsvd")


def test_optimum_on_the_lower_edge_is_the_zero_noise_limit():
    # A box PSF on a 2-D patch has all g_i > 0: log GL has a finite limit as alpha -> 0,
    # and a nearly noise-free patch reaches its infimum there.
    rng = np.random.default_rng(2)
    psf = np.ones((1, 3)) / 3
    dec = decompose(psf, (8, 8))
    assert dec.g.min() > 1e-6
    scenes = 0.5 + np.cumsum(np.cumsum(0.05 * rng.normal(size=(5, 8, 10)), 1), 2)
    patches = np.array([signal.convolve2d(x, psf, mode="valid").ravel() for x in scenes])
    patches += 1e-7 * rng.normal(size=patches.shape)
    z2 = (patches @ dec.basis) ** 2
    scores = score_patches(z2, dec.g, LOG_ALPHA)
    assert scores.at_edge.all()
    limit, _ = log_gl_grid(z2, dec.g, np.log([1e-30]))
    np.testing.assert_allclose(scores.cost, limit[:, 0], atol=1e-6)


def psf_and_patches(seed, psf_shape, patch_shape, noise_range):
    """A random normalised PSF, its decomposition, and 30 patches at growing noise levels."""
    rng = np.random.default_rng(seed)
    psf = rng.random(psf_shape)
    psf /= psf.sum()
    patches = np.array([random_patch(rng, psf, patch_shape, s, relative=True)
                        for s in np.linspace(*noise_range, 30)])
    return decompose(psf, patch_shape), patches


def test_refined_cost_is_the_exact_formula_at_the_refined_alpha():
    dec, patches = psf_and_patches(4, (5, 5), (9, 9), (0.02, 0.5))
    z2 = (patches @ dec.basis) ** 2
    scores = score_patches(z2, dec.g, LOG_ALPHA)
    exact = [log_gl_grid(z2[i:i + 1], dec.g, scores.log_alpha[i:i + 1])[0][0, 0]
             for i in range(len(z2))]
    np.testing.assert_allclose(scores.cost, exact, atol=1e-10)


@pytest.mark.parametrize("mode_tol", [1e-8, 1e-6, 1e-4])
def test_dropped_modes_change_log_gl_by_at_most_the_tolerance(mode_tol):
    rng = np.random.default_rng(8)
    x = np.arange(-6, 7)
    psf = np.exp(-np.add.outer(x**2, x**2) / (2 * 2.5**2))
    psf /= psf.sum()
    dec = decompose(psf, (10, 10))
    patches = np.array([random_patch(rng, psf, (10, 10), s, relative=True)
                        for s in np.linspace(0.05, 0.5, 20)])
    grid = np.log(np.logspace(-2, 4, 13))
    full = Scorer(dec.g, grid).score((patches @ dec.basis) ** 2)
    truncated = Scorer(dec.g, grid, mode_tol=mode_tol)
    assert truncated.dropped > 0
    kept = patches @ dec.basis[:, truncated.dropped:]
    centred = patches - patches.mean(axis=1, keepdims=True)
    fast = truncated.score(kept**2, energy=(centred**2).sum(axis=1))
    assert np.max(np.abs(fast.cost - full.cost)) <= mode_tol


def test_scoring_in_passes_gives_the_scores_of_one_batch():
    dec, patches = psf_and_patches(9, (3, 4), (6, 7), (0.01, 0.5))
    scorer = Scorer(dec.g, np.log(np.logspace(-8, 4, 25)), mode_tol=1e-7)
    z2 = (patches @ dec.basis[:, scorer.dropped:]) ** 2
    energy = ((patches - patches.mean(axis=1, keepdims=True)) ** 2).sum(axis=1)
    whole = scorer.score(z2, energy=energy)
    passes = scorer.finish([scorer.first_pass(z2[lo:lo + 7], energy=energy[lo:lo + 7])
                            for lo in range(0, len(z2), 7)])
    for field in ("cost", "log_alpha", "residual"):  # to rounding: BLAS blocks differ
        np.testing.assert_allclose(getattr(passes, field), getattr(whole, field), rtol=1e-12)
    np.testing.assert_array_equal(passes.at_edge, whole.at_edge)


def test_two_newton_steps_reach_the_safeguarded_search_minimum():
    from blurmap.engine import alpha_search as engine

    dec, patches = psf_and_patches(5, (4, 4), (9, 9), (0.01, 0.5))
    scorer = Scorer(dec.g, LOG_ALPHA)
    z2 = (patches @ dec.basis) ** 2
    grid_pass = scorer.first_pass(z2)
    tables = scorer._chebyshev_tables()
    best = grid_pass.best
    args = (grid_pass.coef, tables.den_series[best], tables.fine_scale[best])
    x, value, s = engine._minimise_chebyshev(*args)
    series = np.concatenate([engine._series_with_derivatives(args[0]), args[1]], axis=1)
    start, lower, upper = engine._fine_start(
        args[0] @ engine._chebyshev_at_fine_points(args[0].shape[1]), args[2])
    x_safe, s_safe, den_safe = engine._safeguarded_search(series, start, lower, upper,
                                                          newton_stop=1e-4)
    np.testing.assert_allclose(value, np.log(s_safe) - den_safe, atol=1e-12)
    np.testing.assert_allclose(x, x_safe, atol=1e-6)
    # and the minimum is a minimum: no fine point of the bracket is lower
    fine = np.linspace(-1, 1, 201)
    basis = np.polynomial.chebyshev.chebvander(fine, args[0].shape[1] - 1)
    objective = np.log(args[0] @ basis.T) - args[1][:, 0] @ basis.T
    assert np.all(value <= objective.min(axis=1) + 1e-12)
