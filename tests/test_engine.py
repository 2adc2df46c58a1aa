"""The engine against a direct dense evaluation of the paper's eq. (3)."""

import numpy as np
import pytest
import skimage.data
from scipy import fft, optimize, signal

from blurmap.engine import (
    Scorer,
    curvature_bounds,
    decompose,
    decompose_layers,
    log_gl_grid,
    noise_sigma,
    prior_axes,
    score_patches,
)
from blurmap.simulation import blur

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
    return dense_log_gl_of(y, h, grid, prior_axes(patch_shape), log_alpha, periodic)


def dense_log_gl_of(y, h, grid, axes, log_alpha, periodic=False):
    """:func:`dense_log_gl` for an explicit matrix ``h`` of the scene ``grid``."""
    d = difference_operator(grid, axes, periodic)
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


FINE = np.linspace(LOG_ALPHA[0], LOG_ALPHA[-1], 3201)  # 100 points per grid cell


def fine_scan_minimum(z2, g, log_alpha=FINE, basins=3):
    """min over alpha of eq. (3) per row, independently of the search: the fine scan, then a
    bounded 1-D refinement around each of the lowest ``basins`` local minima of the scan."""
    scan, _ = log_gl_grid(z2, g, log_alpha)
    out = scan.min(axis=1)
    step = log_alpha[1] - log_alpha[0]
    for row, values in enumerate(scan):
        inner = (values[1:-1] <= values[:-2]) & (values[1:-1] <= values[2:])
        minima = np.r_[0, np.flatnonzero(inner) + 1, len(values) - 1]
        for j in minima[np.argsort(values[minima])][:basins]:
            lo = max(log_alpha[j] - step, log_alpha[0])
            hi = min(log_alpha[j] + step, log_alpha[-1])
            res = optimize.minimize_scalar(
                lambda t, r=row: log_gl_grid(z2[r:r + 1], g, np.array([t]))[0][0, 0],
                bounds=(lo, hi), method="bounded", options={"xatol": 1e-10})
            out[row] = min(out[row], res.fun)
    return out


def random_patch(rng, psf, patch_shape, noise, *, relative=False):
    """A random texture, blurred (valid) and noised (relative: noise in units of its std)."""
    grid = (patch_shape[0] + psf.shape[0] - 1, patch_shape[1] + psf.shape[1] - 1)
    scene = 0.5 + 0.15 * rng.normal(size=grid)
    y = signal.convolve2d(scene, psf, mode="valid")
    sigma = noise * y.std() if relative else noise
    return (y + sigma * rng.normal(size=y.shape)).ravel()


def prior_scenes(rng, count, grid_shape, axes, sigma_x):
    """Scenes drawn from the prior itself: white first-order differences of std ``sigma_x``
    along ``axes`` (the Laplacian's DCT-II eigenbasis), and a mean of 0.5."""
    eig = np.zeros(grid_shape)
    for axis in axes:
        k = np.arange(grid_shape[axis])
        shape = [1, 1]
        shape[axis] = -1
        eig = eig + (2 - 2 * np.cos(np.pi * k / grid_shape[axis])).reshape(shape)
    eig[0, 0] = np.inf  # the free mean
    coef = sigma_x * rng.normal(size=(count,) + grid_shape) / np.sqrt(eig)
    return 0.5 + fft.idctn(coef, axes=(1, 2), norm="ortho")


def model_patches(rng, count, psf, patch_shape, sigma_x, sigma):
    """Patches that follow the model exactly: prior scene, valid blur, white noise."""
    grid = (patch_shape[0] + psf.shape[0] - 1, patch_shape[1] + psf.shape[1] - 1)
    scenes = prior_scenes(rng, count, grid, prior_axes(patch_shape), sigma_x)
    blurred = signal.fftconvolve(scenes, psf[None], mode="valid", axes=(1, 2))
    return blurred.reshape(count, -1) + sigma * rng.normal(size=(count, blurred[0].size))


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


LAYER_CASES = [
    ((1, 1), (4, 1), "rows"),  # no blur above a vertical motion
    ((1, 1), (1, 4), "diagonal"),
    ((3, 1), (1, 5), "cols"),  # two motions, neither frame holding the other
    ((2, 2), (3, 3), "rows"),
]


def layered_matrix(psfs, layers, grid):
    """H column by column: each scene unit vector blurred by each PSF as
    :func:`blurmap.simulation.blur` centres it, each pixel of the patch from its layer."""
    (n1, n2), frame = layers.shape, (grid[0] - layers.shape[0] + 1, grid[1] - layers.shape[1] + 1)
    top, left = (frame[0] - 1) // 2, (frame[1] - 1) // 2
    columns = []
    for j in range(grid[0] * grid[1]):
        unit = np.zeros(grid)
        unit.flat[j] = 1.0
        blurred = np.stack([blur(unit, psf)[top:top + n1, left:left + n2] for psf in psfs])
        columns.append(np.take_along_axis(blurred, layers[None], axis=0)[0].ravel())
    return np.array(columns).T


@pytest.mark.parametrize(("shape_a", "shape_b", "split"), LAYER_CASES)
def test_layered_log_gl_matches_dense_formula(shape_a, shape_b, split):
    rng = np.random.default_rng(sum(shape_a) + 10 * sum(shape_b))
    psfs = [rng.random(shape) for shape in (shape_a, shape_b)]
    psfs = [psf / psf.sum() for psf in psfs]
    patch_shape = (6, 5)
    rows, cols = np.indices(patch_shape)
    layers = {"rows": rows >= 3, "cols": cols >= 2, "diagonal": rows + cols >= 5}[split]
    layers = layers.astype(int)
    grid = tuple(n + max(a, b) - 1 for n, a, b in zip(patch_shape, shape_a, shape_b,
                                                        strict=True))
    h = layered_matrix(psfs, layers, grid)
    y = h @ rng.random(h.shape[1]) + 0.02 * rng.normal(size=h.shape[0])
    dec, = decompose_layers(psfs, layers)
    t = np.log(np.array([1e-4, 1e-2, 1.0]))
    ours, _ = log_gl_grid(((y @ dec.basis) ** 2)[None], dec.g, t)
    np.testing.assert_allclose(ours[0], dense_log_gl_of(y, h, grid, (0, 1), t), atol=1e-8)


def test_one_layer_is_the_psf_in_its_own_frame():
    psf = np.ones((1, 4)) / 4
    one, = decompose_layers([np.ones((1, 1)), psf], np.ones((5, 6), int))
    own = decompose(psf, (5, 6))
    np.testing.assert_allclose(one.g, own.g, atol=1e-10)


def test_bad_layers_are_refused():
    psfs = [np.ones((1, 1)), np.ones((1, 2)) / 2]
    with pytest.raises(ValueError, match="layers must be in 0..1"):
        decompose_layers(psfs, np.full((3, 3), 2))
    with pytest.raises(ValueError, match="2-D or 3-D array of integers"):
        decompose_layers(psfs, np.zeros(9, int))
    with pytest.raises(ValueError, match="2-D or 3-D array of integers"):
        decompose_layers(psfs, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="one or more 2-D"):
        decompose_layers([np.ones(3) / 3], np.zeros((3, 3), int))


def test_refined_minimum_is_the_fine_scan_minimum_and_below_the_grid():
    rng = np.random.default_rng(3)
    psf = np.ones((1, 4)) / 4
    dec = decompose(psf, (1, 30))
    z2 = (model_patches(rng, 50, psf, (1, 30), 0.05, 0.01) @ dec.basis) ** 2
    refined = score_patches(z2, dec.g, LOG_ALPHA).cost
    grid_only = score_patches(z2, dec.g, LOG_ALPHA, refine=False).cost
    np.testing.assert_allclose(refined, fine_scan_minimum(z2, dec.g), rtol=0, atol=1e-8)
    assert np.mean(refined < grid_only - 1e-4) > 0.5  # the refinement is not idle


def test_basis_is_orthonormal_and_orthogonal_to_constant():
    psf = np.exp(-np.add.outer(np.arange(-3, 4) ** 2, np.arange(-3, 4) ** 2) / 4.0)
    dec = decompose(psf / psf.sum(), (6, 6))
    np.testing.assert_allclose(dec.basis.T @ dec.basis, np.eye(35), atol=1e-10)
    np.testing.assert_allclose(dec.basis.sum(axis=0), 0, atol=1e-10)
    assert np.all(dec.g >= 0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_sigma_is_the_profile_likelihood_estimate(seed):
    # In the N - 1 dimensions the patch lives in, E[S] = (N - 1) sigma^2 at the true alpha,
    # and S(alpha_hat) keeps that mean (simulated: 43.9 to 44.0 +- 0.08 at N = 45). Dividing
    # by N instead would be 1.1 % low in sigma: the tolerance is well inside that.
    rng = np.random.default_rng(seed)
    psf = np.ones((1, 5)) / 5
    sigma, n_pixels = 0.01, 45
    patches = model_patches(rng, 20000, psf, (1, n_pixels), 0.05, sigma)
    dec = decompose(psf, (1, n_pixels))
    scores = score_patches((patches @ dec.basis) ** 2, dec.g, LOG_ALPHA)
    assert scores.at_edge.mean() < 0.01
    rms = np.sqrt(np.mean(noise_sigma(scores.residual, n_pixels) ** 2))
    assert abs(rms / sigma - 1) < 0.005
    with_n = np.sqrt(np.mean(scores.residual / n_pixels))
    assert with_n / sigma - 1 < -0.006  # the wrong divisor fails the same check


def test_noise_level_is_recovered_from_residual_on_2d_patches():
    rng = np.random.default_rng(11)
    psf = np.ones((3, 3)) / 9
    sigma, patch = 0.02, (15, 15)
    patches = model_patches(rng, 400, psf, patch, 0.05, sigma)
    dec = decompose(psf, patch)
    scores = score_patches((patches @ dec.basis) ** 2, dec.g, LOG_ALPHA)
    rms = np.sqrt(np.mean(noise_sigma(scores.residual, patch[0] * patch[1]) ** 2))
    assert abs(rms / sigma - 1) < 0.01  # 4 standard errors


def test_noise_sigma_needs_two_pixels():
    with pytest.raises(ValueError, match="at least 2 pixels"):
        noise_sigma(1.0, 1)


def test_true_psf_has_lowest_cost_among_lengths():
    rng = np.random.default_rng(5)
    patch = (1, 45)
    truth = np.ones((1, 5)) / 5
    scenes = 0.5 + np.cumsum(0.05 * rng.normal(size=(300, 49)), axis=1)  # the prior's own model
    patches = np.array([np.convolve(x, truth[0], mode="valid") for x in scenes])
    patches += 0.005 * rng.normal(size=patches.shape)
    costs = []
    for length in range(1, 11):
        dec = decompose(np.ones((1, length)) / length, patch)
        costs.append(score_patches((patches @ dec.basis) ** 2, dec.g, LOG_ALPHA).cost)
    picked = np.argmin(np.array(costs), axis=0) + 1
    # over seeds 0..29: 73 % exact (std 2.4 %, least 69 %), 87 % within one length (std 1.8 %,
    # least 83 %); the paper reports 65 % exact at noise 0.01
    assert np.mean(picked == 5) > 0.63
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
    args = (grid_pass.coef, tables.den_series[:, :, best], tables.fine_scale[best])
    x, value, s = engine._minimise_chebyshev(*args)
    series = np.concatenate([engine._series_with_derivatives(args[0]), args[1]])
    start, lower, upper = engine._fine_start(
        args[0] @ engine._chebyshev_at_fine_points(args[0].shape[1]), args[2])
    x_safe, s_safe, den_safe = engine._safeguarded_search(series, start, lower, upper,
                                                          newton_stop=1e-4)
    np.testing.assert_allclose(value, np.log(s_safe) - den_safe, atol=1e-12)
    np.testing.assert_allclose(x, x_safe, atol=1e-6)
    # and the minimum is a minimum: no fine point of the bracket is lower
    fine = np.linspace(-1, 1, 201)
    basis = np.polynomial.chebyshev.chebvander(fine, args[0].shape[1] - 1)
    objective = np.log(args[0] @ basis.T) - args[1][0].T @ basis.T
    assert np.all(value <= objective.min(axis=1) + 1e-12)


# Two hand-made patches (eigenvalues g, squared projections z2) whose log GL has two basins
# about two grid cells apart, the lower one away from the best grid point (found by a random
# search over few-mode patches, then rounded). The search of the best grid point's bracket
# alone stops 3.5e-3 and 2.6e-3 above the minimum.
TWO_BASINS = {
    # another grid local minimum, three points from the best one, holds the minimum
    "other grid minimum": ([1e-4, 4e-3, 5e-3, 30.0], [1.6e-3, 0.04, 6e-4, 15.0]),
    # the grid falls steadily to its best point: no grid local minimum shows the basin
    # between the two points before its bracket
    "no grid minimum": ([1e-4, 1.6e-4, 0.04, 0.8, 60.0], [0.016, 0.02, 2e-3, 0.1, 0.3]),
}


@pytest.mark.parametrize("case", TWO_BASINS)
def test_search_reaches_the_lower_of_two_basins(case):
    g, z2 = np.array(TWO_BASINS[case][0]), np.array(TWO_BASINS[case][1])[None]
    grid_values, _ = log_gl_grid(z2, g, LOG_ALPHA)
    best = int(np.argmin(grid_values[0]))
    scan, _ = log_gl_grid(z2, g, FINE)
    in_bracket = (FINE >= LOG_ALPHA[best - 1]) & (FINE <= LOG_ALPHA[best + 1])
    minimum = fine_scan_minimum(z2, g)[0]
    assert scan[0, in_bracket].min() - minimum > 2e-3  # what refining that bracket gives
    cells_away = abs(FINE[np.argmin(scan[0])] - LOG_ALPHA[best]) / (LOG_ALPHA[1] - LOG_ALPHA[0])
    assert 1.5 < cells_away < 3
    if case == "no grid minimum":
        inner = grid_values[0, 1:-1]
        assert np.sum((inner <= grid_values[0, :-2]) & (inner <= grid_values[0, 2:])) == 1

    scores = score_patches(z2, g, LOG_ALPHA)
    assert abs(scores.cost[0] - minimum) < 1e-8
    at_alpha, residual = log_gl_grid(z2, g, scores.log_alpha)
    np.testing.assert_allclose(scores.cost, at_alpha[0], atol=1e-9)
    np.testing.assert_allclose(scores.residual, residual[0], rtol=1e-8)
    assert not scores.at_edge[0]


def natural_and_random_patches():
    """(g, z2) sets: rows of the camera image blurred by a 3-px box, noised, and scored
    against box lengths 6 to 10; and heavy-tailed random z2 on random few-mode g, where
    log GL often has several basins. Refining the best grid point's bracket alone leaves 6
    of the 4950 natural pairs and 5 of the 4000 random ones 1e-4 to 2e-2 above the scan."""
    rng = np.random.default_rng(0)
    rows = skimage.data.camera()[360:450] / 255.0
    blurred = signal.convolve2d(rows, np.ones((1, 3)) / 3, mode="valid")
    patches = blurred[:, : 45 * (blurred.shape[1] // 45)].reshape(-1, 45)
    patches = patches + 0.01 * rng.normal(size=patches.shape)
    for length in range(6, 11):
        dec = decompose(np.ones((1, length)) / length, (1, 45))
        yield dec.g, (patches @ dec.basis) ** 2
    for n_modes in (6, 12):
        yield (np.sort(10.0 ** rng.uniform(-5, 3, n_modes)),
               10.0 ** rng.uniform(-5, 2, (2000, n_modes)))


def test_no_fine_scan_point_is_below_the_returned_cost():
    for g, z2 in natural_and_random_patches():
        cost = score_patches(z2, g, LOG_ALPHA).cost
        scan, _ = log_gl_grid(z2, g, FINE)
        assert np.max(cost - scan.min(axis=1)) < 1e-9


def test_few_rows_get_other_brackets():
    # the search stays cheap: of camera rows blurred by a 3-px box against 10 box lengths
    # (7040 pairs), 8 % are looked at again in finish and 1.8 % get other brackets refined
    rng = np.random.default_rng(0)
    rows = skimage.data.camera()[::8] / 255.0
    blurred = signal.convolve2d(rows, np.ones((1, 3)) / 3, mode="valid")
    patches = blurred[:, : 45 * (blurred.shape[1] // 45)].reshape(-1, 45)
    patches = patches + 0.01 * rng.normal(size=patches.shape)
    marked = refined = 0
    for length in range(1, 11):
        dec = decompose(np.ones((1, length)) / length, (1, 45))
        scorer = Scorer(dec.g, LOG_ALPHA)
        grid_pass = scorer.first_pass((patches @ dec.basis) ** 2)
        if grid_pass.suspects is not None:
            marked += len(grid_pass.suspects.rows)
            others = scorer._others_to_refine(grid_pass.suspects, grid_pass.best)
            refined += 0 if others is None else len(np.unique(others[0]))
    pairs = 10 * len(patches)
    assert 0.005 * pairs < refined <= marked < 0.2 * pairs
    assert refined < 0.05 * pairs


def second_derivative(z2, g, t, step=1e-3):
    values = [log_gl_grid(z2, g, t + d)[0] for d in (-step, 0.0, step)]
    return (values[0] - 2 * values[1] + values[2]) / step**2


def test_curvature_bounds_hold_and_are_reached():
    rng = np.random.default_rng(6)
    g = np.sort(10.0 ** rng.uniform(-5, 3, 8))
    t = np.linspace(-25.0, 10.0, 141)
    upper, lower = curvature_bounds(g, t)
    z2 = 10.0 ** rng.uniform(-5, 2, (300, len(g)))
    curvature = second_derivative(z2, g, t)
    assert np.all(curvature <= upper + 1e-6) and np.all(curvature >= lower - 1e-6)
    # reached: the upper bound by two modes, the least and the largest g, in the right mix;
    # the lower one by the single mode of largest w u
    t0 = np.log(np.sqrt(g[0] * g[-1]))
    u = 1 / (1 + np.exp(t0) / g)
    w = 1 - u
    a, b = u[0], u[-1]
    share = (np.clip(a + b - 0.5, a, b) - a) / (b - a)  # of the largest-g mode in p
    extreme = np.zeros((2, len(g)))
    extreme[0, 0], extreme[0, -1] = (1 - share) / w[0], share / w[-1]
    extreme[1, np.argmax(w * u)] = 1.0
    reached = second_derivative(extreme, g, np.array([t0]))[:, 0]
    bounds = curvature_bounds(g, np.array([t0]))
    np.testing.assert_allclose(reached, [bounds[0][0], bounds[1][0]], atol=1e-6)


def test_probe_columns_are_the_slopes_they_name():
    # The columns after the Chebyshev coefficients in the best bracket's product: S times the
    # slope of log GL away from the bracket's centre (central differences) at grid points on
    # both sides, 0 where the grid point does not exist; with a dropped mode (g = 0) that
    # the patch has energy on.
    from blurmap.engine.alpha_search import _PROBE_COLUMNS

    rng = np.random.default_rng(13)
    g = np.r_[0.0, np.sort(10.0 ** rng.uniform(-4, 3, 10))]
    z2 = 10.0 ** rng.uniform(-3, 1, (4, len(g)))
    scorer = Scorer(g, LOG_ALPHA, mode_tol=1e-3)
    assert scorer.dropped == 1
    _, residual = log_gl_grid(z2, g, LOG_ALPHA)
    step = 1e-6
    for j in (0, 1, 2, 3, 16, 29, 30, 31, 32):
        probes = scorer._bracket_coefficients(z2[:, 1:], np.full(len(z2), j), z2[:, 0],
                                              probes=True)[:, -len(_PROBE_COLUMNS):]
        expected = np.zeros_like(probes)
        for column, (_, side, d) in enumerate(_PROBE_COLUMNS):
            k = j + side * d
            if 0 <= k <= 32:
                ends, _ = log_gl_grid(z2, g, LOG_ALPHA[k] + np.array([-step, step]))
                expected[:, column] = side * residual[:, k] * (ends[:, 1] - ends[:, 0]) / (
                    2 * step)
        np.testing.assert_allclose(probes, expected, rtol=1e-5, atol=1e-12)


def test_basin_margins_bound_the_curvature_over_each_cell():
    # the Scorer's tables (from Chebyshev series and a few samples per cell) against
    # curvature_bounds on a fine scan: never below it, and close
    rng = np.random.default_rng(14)
    g = np.sort(10.0 ** rng.uniform(-6, 3, 30))
    basins = Scorer(g, LOG_ALPHA)._basin_tables()
    steps = np.diff(LOG_ALPHA)
    t = LOG_ALPHA[:-1, None] + steps[:, None] * np.linspace(0, 1, 201)
    upper, lower = (b.reshape(t.shape) for b in curvature_bounds(g, t.ravel()))
    dip = np.maximum(upper.max(axis=1), 0) * steps**2 / 8
    dip = np.maximum(np.r_[dip[0], dip], np.r_[dip, dip[-1]])  # over the cells of each point
    margin = -np.log(basins.floor)
    assert np.all(margin >= dip) and np.all(margin <= 1.02 * dip + 1e-12)
    steepening = np.maximum(-lower.min(axis=1), 0)
    assert np.all(basins.steepening >= steepening) and np.all(
        basins.steepening <= steepening + 0.03)


def test_scoring_in_passes_keeps_the_other_brackets():
    g, two_basins = (np.array(v) for v in TWO_BASINS["other grid minimum"])
    rng = np.random.default_rng(12)
    z2 = 10.0 ** rng.uniform(-5, 2, (20, len(g)))
    z2[[3, 9, 10, 19]] = two_basins * [[1.0], [2.0], [0.5], [3.0]]
    scorer = Scorer(g, LOG_ALPHA)
    whole = scorer.score(z2)
    passes = [scorer.first_pass(z2[lo:lo + 4]) for lo in range(0, len(z2), 4)]
    assert sum(p.suspects is not None for p in passes) >= 3
    joined = scorer.finish(passes)
    for field in ("cost", "log_alpha", "residual", "at_edge"):
        np.testing.assert_allclose(getattr(joined, field), getattr(whole, field), rtol=1e-12)
    one_by_one = [scorer.score(z2[i:i + 1]).cost[0] for i in range(len(z2))]
    np.testing.assert_allclose(whole.cost, one_by_one, rtol=0, atol=1e-12)
    np.testing.assert_allclose(whole.cost[[3, 9, 10, 19]], fine_scan_minimum(
        z2[[3, 9, 10, 19]], g), atol=1e-8)


def test_plateaus_add_no_brackets():
    # Nearly noise-free patches: log GL flattens toward alpha = 0 until rounding leaves
    # spurious grid minima on a range reaching 1e-30, none of which may cost a bracket.
    rng = np.random.default_rng(2)
    psf = np.ones((1, 3)) / 3
    dec = decompose(psf, (8, 8))
    scenes = 0.5 + np.cumsum(np.cumsum(0.05 * rng.normal(size=(200, 8, 10)), 1), 2)
    patches = np.array([signal.convolve2d(x, psf, mode="valid").ravel() for x in scenes])
    z2 = (patches @ dec.basis) ** 2
    grid = np.log(np.logspace(-30, 4, 69))
    values, _ = log_gl_grid(z2, dec.g, grid)
    inner = values[:, 1:-1]
    spurious = np.sum((inner < values[:, :-2]) & (inner < values[:, 2:]), axis=1)
    assert np.mean(spurious >= 2) > 0.5
    scorer = Scorer(dec.g, grid)
    grid_pass = scorer.first_pass(z2)
    assert scorer._others_to_refine(grid_pass.suspects, grid_pass.best) is None


def test_dropping_modes_needs_the_energy():
    scorer = Scorer(np.array([1e-20, 1.0, 2.0]), LOG_ALPHA, mode_tol=1e-6)
    assert scorer.dropped == 1
    with pytest.raises(ValueError, match="energy is needed"):
        scorer.first_pass(np.ones((2, 2)))


def test_no_mode_is_dropped_without_a_tolerance_even_where_g_is_zero():
    dec = decompose(np.ones((1, 5)) / 5, (1, 45), method="fourier")
    assert dec.g.min() == 0.0
    assert Scorer(dec.g, LOG_ALPHA).dropped == 0
    z2 = (np.random.default_rng(0).normal(size=(6, 45)) @ dec.basis) ** 2
    assert np.all(np.isfinite(score_patches(z2, dec.g, LOG_ALPHA).cost))
