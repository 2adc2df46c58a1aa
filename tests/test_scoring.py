"""Scoring: per-PSF scores of a grid, whatever the chunks, threads, route and type."""

import numpy as np
import pytest
from skimage import data

from blurmap import AlphaSearch, Execution, PatchGrid, PSFBank, identify, score_grid, simulate
from blurmap.scoring import choose_route, projection_costs

TEXTURE = np.random.default_rng(0).random((40, 60))
BANK = PSFBank.motion([1, 2, 3])


def scores(patch=(1, 20), step=None, image=TEXTURE, bank=BANK, **execution):
    grid = PatchGrid.for_image(image.shape, patch, step=step)
    return score_grid(image, bank, grid, execution=Execution(**execution), cache=False)


def clear_labels(cost):
    """Patches whose best PSF beats the second by more than rounding."""
    ordered = np.sort(cost, axis=0)
    return ordered[1] - ordered[0] > 1e-9


def test_scores_have_the_grid_and_every_psf():
    out = scores(step=(3, 5))
    assert out.grid.shape == (14, 9) and out.cost.shape == (3, 14, 9)
    assert out.scored.all() and np.isfinite(out.log_alpha).all()
    assert np.all(out.residual > 0)


@pytest.mark.parametrize("settings", [{"chunk_size": 7}, {"chunk_size": 16, "workers": 2},
                                      {"chunk_size": 1}, {"workers": 3}])
def test_chunks_and_threads_change_no_score(settings):
    whole = scores(step=(3, 5), workers=1)
    other = scores(step=(3, 5), **settings)
    for name in ("cost", "log_alpha", "residual"):  # BLAS blocking only
        np.testing.assert_allclose(getattr(other, name), getattr(whole, name), rtol=1e-12)
    np.testing.assert_array_equal(other.at_edge, whole.at_edge)


def test_fft_projection_gives_the_gemm_scores_on_a_dense_grid():
    gemm = scores(patch=(6, 6), step=1, projection="gemm", chunk_size=300)
    fft = scores(patch=(6, 6), step=1, projection="fft", chunk_size=300)
    assert gemm.timings["projection"] == "gemm" and fft.timings["projection"] == "fft"
    np.testing.assert_allclose(fft.cost, gemm.cost, atol=1e-9)
    clear = clear_labels(gemm.cost)
    np.testing.assert_array_equal(np.argmin(fft.cost, 0)[clear], np.argmin(gemm.cost, 0)[clear])


def test_auto_route_follows_the_cost_model_and_not_a_clock():
    def route(grid, chunk_size=4096):
        tiles = len(grid.tiles(max(1, chunk_size // len(grid.cols))))
        return choose_route(grid, grid.size, grid.n_pixels - 1, tiles)

    assert route(PatchGrid.for_image((225, 210), 25, step=1)) == "gemm"  # 2 to 3x faster
    large = PatchGrid.for_image((400, 400), 61, step=1)
    assert route(large) == "gemm"  # short tiles: every FFT pays a halo of 60 rows
    assert route(large, chunk_size=large.size) == "fft"  # one tile: the FFT's own case
    sparse = PatchGrid.for_image((400, 400), 61, step=2)
    assert projection_costs(sparse, sparse.size, 3720, 20)[1] == np.inf
    routes = {scores(patch=(6, 6), step=1).timings["projection"] for _ in range(3)}
    assert routes == {choose_route(PatchGrid.for_image((40, 60), 6, step=1), 35 * 55, 35, 1)}


def test_float32_projections_agree_with_float64():
    blurred, _ = simulate(data.camera()[200:400, 100:300] / 255.0, BANK, layout="cols",
                          noise=0.01, seed=0)
    double = identify(blurred, BANK, patch=15, step=8, cache=False)
    single = identify(blurred, BANK, patch=15, step=8, cache=False, dtype="float32")
    est = double.estimated
    # over 50 noise seeds: labels agree on 100 %, costs to 1.3e-6 at most
    assert np.mean(single.label[est] == double.label[est]) > 0.99
    np.testing.assert_allclose(single.cost[:, est], double.cost[:, est], atol=1e-5)


@pytest.mark.parametrize("projection", ["gemm", "fft"])
def test_skipping_negligible_modes_keeps_costs_within_the_tolerance(projection):
    bank = PSFBank.gaussian([1.5, 2.5, 3.5])
    blurred, _ = simulate(data.camera()[250:330, 150:240] / 255.0, bank, layout="cols",
                          noise=0.01, seed=2)
    grid = PatchGrid.for_image(blurred.shape, 15, step=1 if projection == "fft" else 5)
    run = {"execution": Execution(projection=projection), "cache": False}
    exact = score_grid(blurred, bank, grid, search=AlphaSearch((1e-6, 1e4), mode_tol=0.0),
                       **run)
    fast = score_grid(blurred, bank, grid, search=AlphaSearch((1e-6, 1e4), mode_tol=1e-6),
                      **run)
    assert fast.timings["modes_projected"] < 0.8 * exact.timings["modes_projected"]
    assert np.nanmax(np.abs(fast.cost - exact.cost)) <= 1e-6


def test_timings_break_the_scoring_into_projections_and_alpha_search():
    image = np.random.default_rng(3).random((60, 80))
    bmap = identify(image, BANK, patch=(9, 9), cache=False)
    t = bmap.timings
    assert t["projection_s"] > 0 and t["search_s"] > 0 and t["texture_s"] > 0
    assert t["projection_s"] + t["search_s"] <= t["score_s"]
    assert t["texture_s"] + t["decompose_s"] + t["score_s"] <= t["total_s"]


def test_score_grid_checks_its_inputs():
    grid = PatchGrid.for_image(TEXTURE.shape, (1, 20))
    with pytest.raises(ValueError, match="grid must be a PatchGrid of the image's shape"):
        score_grid(TEXTURE[:20], BANK, grid, cache=False)
    with pytest.raises(TypeError, match="bank must be a PSFBank"):
        score_grid(TEXTURE, "box:1-3", grid, cache=False)
    with pytest.raises(ValueError, match="method must be one of"):
        score_grid(TEXTURE, BANK, grid, method="gsvd", cache=False)
    with pytest.raises(ValueError, match="needs a dense grid"):
        score_grid(TEXTURE, BANK, grid, execution=Execution(projection="fft"), cache=False)
