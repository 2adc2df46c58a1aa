"""identify: image checks, patch grid, texture test, result fields, files, paper checks."""

import numpy as np
import pytest
from skimage import data, feature

from blurmap import BlurMap, PSFBank, identify, simulate, thin_lens_blur_diameter
from blurmap.cache import DecompositionCache
from blurmap.datasets import levin_coded_aperture
from blurmap.identify import as_float_image, count_in_patches, edge_map, patch_grid
from blurmap.simulation import accuracy

RNG = np.random.default_rng(0)
TEXTURE = RNG.random((40, 60))
BANK = PSFBank.motion([1, 2, 3])


def small(**kwargs):
    kwargs.setdefault("patch", (1, 20))
    kwargs.setdefault("cache", False)
    return identify(TEXTURE, BANK, **kwargs)


# -- inputs ---------------------------------------------------------------------------------

@pytest.mark.parametrize(("image", "message"), [
    (np.full((10, 10), np.nan), "NaN or infinite"),
    (np.where(np.eye(10) > 0, np.inf, 0.5), "NaN or infinite"),
    (np.zeros((0, 10)), "empty"),
    (np.full((10, 10), 0.3), "constant"),
    (np.zeros((4, 4, 4, 4)), "2-D"),
])
def test_bad_image_is_rejected(image, message):
    with pytest.raises(ValueError, match=message):
        identify(image, BANK, patch=(1, 4), cache=False)


@pytest.mark.parametrize("image", ["camera.png", [[1, 2], [3, 4]], np.ones((4, 4), dtype=bool)])
def test_image_of_wrong_type_is_a_type_error(image):
    with pytest.raises(TypeError):
        identify(image, BANK, patch=(1, 2), cache=False)


def test_integer_images_are_scaled_as_scikit_image_does():
    img8 = (TEXTURE * 255).astype(np.uint8)
    assert as_float_image(img8).max() <= 1.0
    np.testing.assert_allclose(as_float_image(img8), img8 / 255.0)
    img16 = (TEXTURE * 65535).astype(np.uint16)
    np.testing.assert_allclose(as_float_image(img16), img16 / 65535.0)


def test_colour_is_converted_to_luminance():
    rgb = np.stack([TEXTURE, TEXTURE * 0.5, TEXTURE * 0.2], axis=0)
    grey = as_float_image(rgb, channel_axis=0)
    np.testing.assert_allclose(grey, 0.2125 * TEXTURE + 0.7154 * 0.5 * TEXTURE
                               + 0.0721 * 0.2 * TEXTURE)
    bmap = identify(rgb, BANK, patch=(1, 20), channel_axis=0, cache=False)
    assert bmap.image_shape == (40, 60)


@pytest.mark.parametrize(("kwargs", "error", "message"), [
    ({"patch": (50, 10)}, ValueError, "larger than the image"),
    ({"patch": (1, 1)}, ValueError, "smaller than 2 pixels"),
    ({"patch": (1, 0)}, ValueError, "smaller than 2 pixels"),
    ({"patch": (1, 20), "step": 0}, ValueError, "step must be at least 1"),
    ({"patch": (1, 20), "overlap": 1.0}, ValueError, r"overlap must be in \[0, 1\)"),
    ({"patch": (1, 20), "overlap": -0.1}, ValueError, r"overlap must be in \[0, 1\)"),
    ({"patch": (1, 20), "step": 2, "overlap": 0.5}, ValueError, "not both"),
    ({"patch": "big"}, TypeError, "patch must be"),
    ({"patch": (1, 20), "method": "gsvd"}, ValueError, "method must be"),
    ({"patch": (1, 20), "texture": "sobel"}, ValueError, "texture must be"),
])
def test_bad_options_are_rejected(kwargs, error, message):
    with pytest.raises(error, match=message):
        identify(TEXTURE, BANK, cache=False, **kwargs)


def test_bad_bank_is_rejected():
    with pytest.raises(TypeError, match="bank must be"):
        identify(TEXTURE, [np.ones((1, 3))], patch=(1, 20), cache=False)
    with pytest.raises(ValueError, match="unknown bank spec"):
        identify(TEXTURE, "blob:1-3", patch=(1, 20), cache=False)


# -- grid -----------------------------------------------------------------------------------

def test_grid_starts_at_zero_and_stops_while_the_patch_fits():
    rows, cols, patch, step = patch_grid((40, 60), (25, 25), step=(12, 7))
    assert rows.tolist() == [0, 12] and cols.tolist() == [0, 7, 14, 21, 28, 35]
    assert patch_grid((40, 60), (1, 20), overlap=0.3)[3] == (1, 14)
    assert patch_grid((40, 60), 10)[3] == (10, 10)


def test_result_fields_have_grid_shapes():
    bmap = small(step=(1, 10))
    grid = (40, 5)
    for name in ("label", "value", "alpha", "noise_sigma", "confidence", "textured"):
        assert getattr(bmap, name).shape == grid
    assert bmap.cost.shape == (3, *grid)
    est = bmap.estimated
    assert np.all(np.isnan(bmap.value[~est])) and np.all(bmap.label[~est] == -1)
    np.testing.assert_array_equal(bmap.value[est], BANK.values[bmap.label[est]])
    assert np.all((bmap.confidence[est] > 0) & (bmap.confidence[est] <= 1))


def test_label_is_the_argmin_of_cost_and_confidence_its_posterior():
    bmap = small(texture=None)
    np.testing.assert_array_equal(bmap.label, np.argmin(bmap.cost, axis=0))
    dof = 19
    weights = np.exp(-0.5 * dof * (bmap.cost - bmap.cost.min(axis=0)))
    np.testing.assert_allclose(bmap.confidence, 1 / weights.sum(axis=0))


def test_chunking_does_not_change_results():
    whole = small(texture=None, step=(3, 5))
    pieces = small(texture=None, step=(3, 5), chunk_size=7)
    np.testing.assert_allclose(whole.cost, pieces.cost, rtol=1e-12)  # BLAS blocking only
    ordered = np.sort(whole.cost, axis=0)
    clear = ordered[1] - ordered[0] > 1e-9  # a tie at rounding level may go either way
    np.testing.assert_array_equal(whole.label[clear], pieces.label[clear])


def test_flat_patches_are_never_estimated():
    image = TEXTURE.copy()
    image[:10] = 0.5
    bmap = identify(image, BANK, patch=(1, 20), texture=None, cache=False)
    assert np.all(bmap.label[:10] == -1) and np.all(bmap.label[10:] >= 0)


def test_texture_test_rejects_textureless_patches():
    image = np.full((40, 60), 0.5)
    image[20:, :] = TEXTURE[20:, :]
    bmap = identify(image, BANK, patch=(5, 5), cache=False)
    assert not bmap.textured[:3].any()
    assert bmap.textured[5:].mean() > 0.9
    with_none = identify(image + 1e-3 * TEXTURE, BANK, patch=(5, 5), texture=None, cache=False)
    assert with_none.estimated.all()


def test_to_pixels_maps_each_pixel_to_its_nearest_patch():
    bmap = small(texture=None, step=(1, 20))
    pixels = bmap.to_pixels("label")
    assert pixels.shape == (40, 60)
    np.testing.assert_array_equal(pixels[:, 0:20], np.repeat(bmap.label[:, :1], 20, axis=1))
    np.testing.assert_array_equal(pixels[:, 40:60], np.repeat(bmap.label[:, 2:3], 20, axis=1))
    gaps = identify(TEXTURE, BANK, patch=(1, 20), step=(1, 25), texture=None, cache=False)
    assert np.all(np.isnan(gaps.to_pixels()[:, 20:25]))


def test_save_and_load_round_trip(tmp_path):
    bmap = small()
    bmap.save(tmp_path / "m.npz")
    back = BlurMap.load(tmp_path / "m.npz")
    for name in ("label", "value", "alpha", "noise_sigma", "cost", "confidence", "rows",
                 "cols", "textured", "alpha_at_edge"):
        np.testing.assert_array_equal(getattr(back, name), getattr(bmap, name))
    assert back.patch == bmap.patch and back.step == bmap.step and back.bank == bmap.bank
    with np.load(tmp_path / "m.npz", allow_pickle=True) as data:
        assert {"label", "value", "alpha", "noise_sigma", "cost", "confidence", "rows",
                "cols", "patch", "step"} <= set(data.files)


def test_loading_a_file_that_is_not_a_blurmap(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.ones(2))
    with pytest.raises(ValueError, match="not a blurmap file"):
        BlurMap.load(tmp_path / "x.npz")


def test_grid_only_search_is_never_better_than_refined():
    refined = small(texture=None)
    coarse = small(texture=None, refine_alpha=False)
    assert np.all(refined.cost <= coarse.cost + 1e-12)


# -- the paper's simulations ("done when" of the core issue) --------------------------------

def test_exact_beats_periodic_on_1d_motion_like_fig_1():
    bank = PSFBank.motion(range(1, 11))
    scene = data.camera()[::2, ::2] / 255.0
    blurred, truth = simulate(scene, bank, layout="rows", noise=0.01, seed=1)
    cache = DecompositionCache(disk=False)
    exact = accuracy(identify(blurred, bank, patch=(1, 45), cache=cache), truth)
    periodic = accuracy(identify(blurred, bank, patch=(1, 45), method="fourier", cache=cache),
                        truth)
    assert exact["patches"] > 500
    assert exact["correct"] > periodic["correct"] + 0.1
    assert exact["within_one"] > periodic["within_one"] + 0.1


def test_coded_aperture_depth_bias_is_under_a_decimetre():
    _, aperture = levin_coded_aperture()
    depths = np.round(np.arange(2.4, 3.81, 0.1), 2)
    diameters = thin_lens_blur_diameter(depths, focal_length=0.035, f_number=3.2,
                                        focus_distance=1.9, pixel_pitch=5e-6)
    bank = PSFBank.coded_aperture(aperture, diameters, size=21, values=depths, unit="m")
    scene = data.camera()[100:289, 150:339] / 255.0
    cache = DecompositionCache(disk=False)
    bias = []
    for k, depth in enumerate(depths):
        blurred, _ = simulate(scene, bank, layout=f"uniform:{k}", noise=0.01, seed=k)
        bmap = identify(blurred, bank, patch=21, cache=cache)
        assert bmap.estimated.sum() >= 20
        bias.append(np.mean(bmap.value[bmap.estimated]) - depth)
    assert np.mean(np.abs(bias)) < 0.1


@pytest.mark.parametrize(("shape", "patch", "step"), [
    ((37, 53), (5, 7), (3, 2)), ((40, 60), (1, 9), (1, 4)), ((30, 30), (30, 30), (1, 1)),
    ((20, 25), (4, 4), (4, 4))])
def test_edge_counts_match_a_direct_sum(shape, patch, step):
    mask = np.random.default_rng(1).random(shape) < 0.3
    rows, cols, patch, step = patch_grid(shape, patch, step=step)
    direct = [[mask[r:r + patch[0], c:c + patch[1]].sum() for c in cols] for r in rows]
    np.testing.assert_array_equal(count_in_patches(mask, rows, cols, patch), direct)


@pytest.mark.parametrize("threads", [1, 3])
def test_banded_edges_match_a_single_pass(threads):
    scene = data.camera() / 255.0
    whole = feature.canny(scene.astype(np.float32), sigma=1.0, mode="nearest")
    banded = edge_map(scene, band_rows=100, threads=threads)
    assert np.mean(whole != banded) < 1e-3
    assert np.array_equal(banded, edge_map(scene, band_rows=100, threads=1))


@pytest.mark.parametrize("noise", [1e-4, 1e-3, 1e-2, 1e-1])
def test_alpha_range_holds_the_optimum_and_noise_is_recovered(noise):
    bank = PSFBank.gaussian([1.0, 1.5, 2.0])
    scene = data.camera()[250:450, 100:300] / 255.0
    blurred, _ = simulate(scene, bank, layout="uniform:1", noise=noise, seed=3)
    bmap = identify(blurred, bank, patch=25, step=12, cache=False)
    est = bmap.estimated
    assert est.sum() >= 40
    assert np.mean(bmap.alpha_at_edge[est]) < 0.2
    assert np.nanmedian(bmap.noise_sigma) == pytest.approx(noise, rel=0.2)


# -- speed options give the same answers -------------------------------------------------------

def test_rejected_patches_are_not_scored_unless_asked():
    image = np.full((40, 60), 0.5)
    image[20:, :] = TEXTURE[20:, :]
    image[:20] += 0.01 * np.sin(np.arange(60) / 7.0)  # smooth, not flat: fails Canny only
    default = identify(image, BANK, patch=(5, 5), cache=False)
    rejected = ~default.textured
    assert rejected.any() and np.all(np.isnan(default.cost[:, rejected]))
    scored = identify(image, BANK, patch=(5, 5), cache=False, score_rejected=True)
    assert np.all(np.isfinite(scored.cost[:, rejected]))
    np.testing.assert_array_equal(scored.label, default.label)


def test_fft_projection_matches_gemm_on_a_dense_grid():
    gemm = identify(TEXTURE, BANK, patch=(6, 6), step=1, projection="gemm", cache=False,
                    texture=None, chunk_size=300)
    fft = identify(TEXTURE, BANK, patch=(6, 6), step=1, projection="fft", cache=False,
                   texture=None, chunk_size=300)
    assert fft.timings["projection"] == "fft"
    np.testing.assert_allclose(fft.cost, gemm.cost, atol=1e-9)
    auto = identify(TEXTURE, BANK, patch=(6, 6), step=1, cache=False, texture=None)
    assert auto.timings["projection"] in ("gemm", "fft")
    np.testing.assert_allclose(auto.cost, gemm.cost, atol=1e-9)


def test_threads_give_the_same_scores():
    one = small(texture=None, step=(2, 5), chunk_size=16)
    two = small(texture=None, step=(2, 5), chunk_size=16, n_jobs=2)
    np.testing.assert_allclose(two.cost, one.cost, rtol=1e-12)


def test_float32_projections_agree_with_float64():
    blurred, _ = simulate(data.camera()[200:400, 100:300] / 255.0, BANK, layout="cols",
                          noise=0.01, seed=0)
    double = identify(blurred, BANK, patch=15, step=8, cache=False)
    single = identify(blurred, BANK, patch=15, step=8, cache=False, dtype="float32")
    est = double.estimated
    assert np.mean(single.label[est] == double.label[est]) > 0.97
    np.testing.assert_allclose(single.cost[:, est], double.cost[:, est], atol=1e-3)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"dtype": "float16"}, "dtype must be"),
    ({"projection": "magic"}, "projection must be"),
    ({"projection": "fft", "step": 2}, "needs a dense grid"),
    ({"n_jobs": 0}, "n_jobs must be"),
])
def test_bad_speed_options_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        small(**kwargs)


@pytest.mark.parametrize("projection", ["gemm", "fft"])
def test_skipping_negligible_modes_keeps_costs_within_the_tolerance(projection):
    bank = PSFBank.gaussian([1.5, 2.5, 3.5])
    blurred, _ = simulate(data.camera()[250:330, 150:240] / 255.0, bank, layout="cols",
                          noise=0.01, seed=2)
    options = {"patch": 15, "step": 1 if projection == "fft" else 5, "cache": False,
               "alpha_range": (1e-6, 1e4), "projection": projection}
    exact = identify(blurred, bank, mode_tol=0.0, **options)
    fast = identify(blurred, bank, mode_tol=1e-6, **options)
    assert fast.timings["modes_projected"] < 0.8 * exact.timings["modes_projected"]
    est = exact.estimated
    assert np.nanmax(np.abs(fast.cost[:, est] - exact.cost[:, est])) <= 1e-6


def test_timings_break_the_scoring_into_projections_and_alpha_search():
    image = np.random.default_rng(3).random((60, 80))
    bmap = identify(image, PSFBank.motion([1, 2, 3]), patch=(9, 9), cache=False)
    t = bmap.timings
    assert t["projection_s"] > 0 and t["search_s"] > 0 and t["texture_s"] > 0
    assert t["projection_s"] + t["search_s"] <= t["score_s"]
    assert t["texture_s"] + t["decompose_s"] + t["score_s"] <= t["total_s"]
