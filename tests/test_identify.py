"""identify: the whole job, its checks before any work, the old arguments, the paper's checks."""

import sys
import warnings

import numpy as np
import pytest
from skimage import data

from blurmap import PSFBank, identify, simulate, texture_mask, thin_lens_blur_diameter
from blurmap.cache import DecompositionCache
from blurmap.datasets import levin_coded_aperture
from blurmap.grid import PatchGrid
from blurmap.simulation import accuracy

RNG = np.random.default_rng(0)
TEXTURE = RNG.random((40, 60))
BANK = PSFBank.motion([1, 2, 3])


def small(**kwargs):
    kwargs.setdefault("patch", (1, 20))
    kwargs.setdefault("cache", False)
    return identify(TEXTURE, BANK, **kwargs)


def every_patch():
    return np.ones(TEXTURE.shape, dtype=bool)


# -- options are checked before any work ------------------------------------------------------

@pytest.mark.parametrize(("kwargs", "error", "message"), [
    ({"patch": (50, 10)}, ValueError, "larger than the image"),
    ({"patch": (1, 20), "step": 0}, ValueError, "step must be at least 1"),
    ({"patch": "big"}, TypeError, "patch must be"),
    ({"patch": (1, 20), "method": "gsvd"}, ValueError, "method must be one of"),
    ({"patch": (1, 20), "dtype": "float16"}, ValueError, "dtype must be one of"),
    ({"patch": (1, 20), "projection": "magic"}, ValueError, "projection must be one of"),
    ({"patch": (1, 20), "projection": "fft", "step": 2}, ValueError, "needs a dense grid"),
    ({"patch": (1, 20), "workers": 0}, ValueError, "workers must be at least 1"),
    ({"patch": (1, 20), "workers": 1.5}, TypeError, "workers must be an int"),
    ({"patch": (1, 20), "chunk_size": 0}, ValueError, "chunk_size must be at least 1"),
    ({"patch": (1, 20), "mode_tol": 1.0}, ValueError, r"mode_tol must be in \[0, 1\)"),
    ({"patch": (1, 20), "mode_tol": np.nan}, ValueError, "mode_tol must be in"),
    ({"patch": (1, 20), "alpha_range": (1.0, 0.1)}, ValueError, "alpha_range must be"),
    ({"patch": (1, 20), "alpha_range": 3}, TypeError, "alpha_range must be a pair"),
    ({"patch": (1, 20), "alpha_per_decade": 0}, ValueError, "alpha_per_decade must be"),
    ({"patch": (1, 20), "refine_alpha": "yes"}, TypeError, "refine_alpha must be a bool"),
    ({"patch": (1, 20), "score_all": 1}, TypeError, "score_all must be a bool"),
    ({"patch": (1, 20), "progress": "no"}, TypeError, "progress must be a bool"),
    ({"patch": (1, 20), "mask": np.ones((3, 3), bool)}, ValueError, "neither the grid"),
    ({"patch": (1, 20), "mask": np.ones((40, 60))}, TypeError, "mask must be boolean"),
    ({"patch": (1, 20), "cache": 3}, TypeError, "cache must be"),
    ({"patch": (1, 20), "min_edges": -5}, ValueError, "min_edges must be at least 0"),
    ({"patch": (1, 20), "min_edges": 0.5}, TypeError, "min_edges must be an int"),
    ({"patch": (1, 20), "texture": "sobel"}, ValueError, "texture must be"),
])
def test_bad_options_are_rejected_before_any_work(kwargs, error, message, monkeypatch):
    def no_work(*args, **kwargs):
        raise AssertionError("work started before the options were checked")

    pipeline = sys.modules["blurmap.identify"]  # the module, which the function hides
    monkeypatch.setattr(pipeline, "edge_mask", no_work)
    monkeypatch.setattr(pipeline, "score_checked", no_work)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        with pytest.raises(error, match=message):
            identify(TEXTURE, BANK, **{"cache": False, **kwargs})


def test_bad_bank_is_rejected():
    with pytest.raises(TypeError, match="bank must be"):
        identify(TEXTURE, [np.ones((1, 3))], patch=(1, 20), cache=False)
    with pytest.raises(ValueError, match="unknown bank spec"):
        identify(TEXTURE, "blob:1-3", patch=(1, 20), cache=False)


# -- the result -------------------------------------------------------------------------------

def test_result_fields_have_grid_shapes():
    bmap = small(step=(1, 10))
    grid = (40, 5)
    assert bmap.grid == PatchGrid.for_image(TEXTURE.shape, (1, 20), step=(1, 10))
    for name in ("label", "value", "alpha", "noise_sigma", "confidence", "mask",
                 "alpha_at_edge"):
        assert getattr(bmap, name).shape == grid
    for name in ("cost", "log_alpha", "residual"):
        assert getattr(bmap, name).shape == (3, *grid)
    est = bmap.estimated
    assert np.all(np.isnan(bmap.value[~est])) and np.all(bmap.label[~est] == -1)
    np.testing.assert_array_equal(bmap.value[est], BANK.values[bmap.label[est]])
    label = bmap.label[est]
    np.testing.assert_allclose(bmap.alpha[est], np.exp(bmap.log_alpha[label, est]))


def test_a_patch_mask_chooses_the_patches_to_estimate():
    grid = PatchGrid.for_image(TEXTURE.shape, (1, 20))
    chosen = np.zeros(grid.shape, dtype=bool)
    chosen[::3, 1] = True
    bmap = small(mask=chosen)
    np.testing.assert_array_equal(bmap.estimated, chosen)
    assert np.all(np.isnan(bmap.cost[:, ~chosen]))


def test_a_pixel_mask_keeps_the_patches_that_lie_inside_it():
    pixels = np.ones(TEXTURE.shape, dtype=bool)
    pixels[:, 25] = False  # a dead column: the patches over it are left out
    bmap = small(mask=pixels)
    assert np.all(bmap.estimated[:, 0]) and np.all(bmap.estimated[:, 2])
    assert not bmap.estimated[:, 1].any()


def test_the_default_mask_is_the_texture_test():
    image = np.full((40, 60), 0.5)
    image[20:, :] = TEXTURE[20:, :]
    bmap = identify(image, BANK, patch=(5, 5), cache=False)
    np.testing.assert_array_equal(bmap.mask, texture_mask(image, bmap.grid))
    assert not bmap.estimated[:3].any() and bmap.estimated[5:].mean() > 0.9


def test_flat_patches_are_never_estimated():
    image = TEXTURE.copy()
    image[:10] = 0.5
    bmap = identify(image, BANK, patch=(1, 20), mask=np.ones(image.shape, bool), cache=False)
    assert np.all(bmap.label[:10] == -1) and np.all(bmap.label[10:] >= 0)
    assert not bmap.scores.scored[:10].any()


def test_patches_outside_the_mask_are_scored_only_with_score_all():
    image = np.full((40, 60), 0.5)
    image[20:, :] = TEXTURE[20:, :]
    image[:20] += 0.01 * np.sin(np.arange(60) / 7.0)  # smooth, not flat: fails Canny only
    default = identify(image, BANK, patch=(5, 5), cache=False)
    rejected = ~default.mask
    assert rejected.any() and np.all(np.isnan(default.cost[:, rejected]))
    scored = identify(image, BANK, patch=(5, 5), cache=False, score_all=True)
    assert np.all(np.isfinite(scored.cost[:, rejected]))
    np.testing.assert_array_equal(scored.label, default.label)
    np.testing.assert_array_equal(scored.cost[:, ~rejected], default.cost[:, ~rejected])


# -- the old arguments still work, with a warning naming the new form -----------------------

def half_textured():
    image = np.full((40, 60), 0.5)
    image[15:, :] = TEXTURE[15:, :]
    image[:15] += 0.01 * np.sin(np.arange(60) / 7.0)  # smooth, not flat: fails Canny only
    return image


@pytest.mark.parametrize(("old", "new", "names"), [
    ({"texture": None}, lambda grid: {"mask": np.ones((40, 60), bool)}, "mask=np.ones"),
    ({"min_edges": 3},
     lambda grid: {"mask": texture_mask(half_textured(), grid, min_edges=3)}, "texture_mask"),
    ({"canny_sigma": 2.0},
     lambda grid: {"mask": texture_mask(half_textured(), grid, sigma=2.0)}, "texture_mask"),
    ({"score_rejected": True}, lambda grid: {"score_all": True}, "use score_all"),
    ({"n_jobs": 2}, lambda grid: {"workers": 2}, "use workers"),
])
def test_deprecated_arguments_do_what_they_did(old, new, names):
    image = half_textured()
    grid = PatchGrid.for_image(image.shape, (5, 5))
    with pytest.warns(DeprecationWarning, match=names):
        before = identify(image, BANK, patch=(5, 5), cache=False, **old)
    after = identify(image, BANK, patch=(5, 5), cache=False, **new(grid))
    assert before == after
    if "n_jobs" not in old:  # the option does something: the result is not the default's
        assert before != identify(image, BANK, patch=(5, 5), cache=False)


def test_mask_and_the_old_texture_arguments_do_not_mix():
    with pytest.raises(ValueError, match="not both"):
        small(mask=every_patch(), min_edges=2)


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
    # over 50 noise seeds: exact 0.49..0.55 correct, 0.73..0.79 within one; the margins
    # over the periodic model 0.21..0.28 and 0.25..0.31
    assert exact["correct"] > 0.45 and exact["within_one"] > 0.65
    assert exact["correct"] > periodic["correct"] + 0.15
    assert exact["within_one"] > periodic["within_one"] + 0.15


def test_coded_aperture_depth_bias_is_under_8_cm():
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
    # 0.049..0.063 m over 20 noise seeds; a wrong model (periodic, random labels) 0.36..0.41
    assert np.mean(np.abs(bias)) < 0.08


@pytest.mark.parametrize("noise", [1e-4, 1e-3, 1e-2, 1e-1])
def test_alpha_range_holds_the_optimum_and_noise_is_recovered(noise):
    bank = PSFBank.gaussian([1.0, 1.5, 2.0])
    scene = data.camera()[250:450, 100:300] / 255.0
    blurred, _ = simulate(scene, bank, layout="uniform:1", noise=noise, seed=3)
    bmap = identify(blurred, bank, patch=25, step=12, cache=False)
    est = bmap.estimated
    assert est.sum() >= 40
    assert np.mean(bmap.alpha_at_edge[est]) < 0.15
    # over 20 seeds per level the median is 0.96..1.03 of the truth (the scene is not the
    # prior's); a wrong bank reads 1.06..2.5 below noise 0.1
    assert np.nanmedian(bmap.noise_sigma) == pytest.approx(noise, rel=0.05)


def jpeg_of(image, quality):
    import imageio.v3 as iio

    encoded = iio.imwrite("<bytes>", np.round(np.clip(image, 0, 1) * 255).astype(np.uint8),
                          extension=".jpg", quality=quality)
    return iio.imread(encoded, extension=".jpg")


def test_dither_restores_the_white_noise_jpeg_rounds_away():
    # JPEG rounds the small high-frequency coefficients of a small disk's blur to zero,
    # noise and all: the void reads as a wider disk. A white floor mends it.
    from blurmap.bank import disk_psf
    from blurmap.simulation import blur

    scene = data.camera()[::2, ::2] / 255.0
    noise = np.random.default_rng(0).normal(size=scene.shape)
    photo = jpeg_of(blur(scene, disk_psf(4.0)) + 0.003 * noise, 90)
    bank = PSFBank.disk(np.arange(1.0, 9.01))
    plain = identify(photo, bank, patch=21, step=10, scales=1, dither=0, cache=False)
    floor = identify(photo, bank, patch=21, step=10, scales=1, dither=0.006, cache=False)
    assert np.array_equal(floor.estimated, plain.estimated)  # texture read on the file
    share = [np.mean(np.abs(m.value[m.estimated] - 4) <= 1) for m in (plain, floor)]
    assert share[1] > share[0] + 0.15 and share[1] > 0.65
    fitted = np.median(floor.noise_sigma[floor.estimated])
    assert fitted == pytest.approx(np.hypot(0.006, np.median(
        plain.noise_sigma[plain.estimated])), rel=0.2)
    # the default for an 8-bit image and a disk bank is a floor of DISK_DITHER; none for
    # the same pixels as floats
    from blurmap.eight_bit import DISK_DITHER

    default = identify(photo, bank, patch=21, step=10, scales=1, cache=False)
    assert default == identify(photo, bank, patch=21, step=10, scales=1, dither=DISK_DITHER,
                               cache=False)
    as_floats = identify(photo / 255.0, bank, patch=21, step=10, scales=1, cache=False)
    assert np.array_equal(as_floats.label, plain.label)


def test_dither_is_seeded_and_checked():
    image = data.camera()[:64, :64] / 255.0
    bank = PSFBank.gaussian([1.0, 2.0])
    once = identify(image, bank, patch=15, dither=0.01, cache=False)
    assert once == identify(image, bank, patch=15, dither=0.01, cache=False)
    assert once != identify(image, bank, patch=15, cache=False)
    for bad in (-0.1, float("nan"), True, "some"):
        with pytest.raises(ValueError, match="dither"):
            identify(image, bank, patch=15, dither=bad, cache=False)
    da = pytest.importorskip("dask.array")
    with pytest.raises(ValueError, match="dither"):
        identify(da.from_array(image, chunks=32), bank, patch=15, dither=-0.01, cache=False)


def test_cli_dither_is_recorded_and_checked(tmp_path):
    import json

    from blurmap.cli import main

    np.save(tmp_path / "image.npy", data.camera()[:96, :96] / 255.0)
    out = tmp_path / "out"
    assert main(["identify", str(tmp_path / "image.npy"), "--bank", "gaussian:1-3",
                 "--patch", "15", "--dither", "0.004", "--no-cache", "--quiet",
                 "--out", str(out)]) == 0
    assert json.loads((out / "summary.json").read_text())["settings"]["dither"] == 0.004
    assert main(["identify", str(tmp_path / "image.npy"), "--bank", "gaussian:1-3",
                 "--patch", "15", "--dither", "-1", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists() or not any((tmp_path / "bad").iterdir())


def test_8_bit_colour_with_joint_channels_gets_its_floor_on_every_channel():
    from blurmap.eight_bit import GAUSSIAN_DITHER

    rgb = data.astronaut()[:96, :96]
    bank = PSFBank.gaussian([0.5, 1.0, 2.0])
    default = identify(rgb, bank, patch=21, step=10, channel_axis=-1, channels="joint",
                       cache=False)
    assert default.settings["dither"] == GAUSSIAN_DITHER and default.settings["eight_bit"]
    plain = identify(rgb, bank, patch=21, step=10, channel_axis=-1, channels="joint",
                     dither=0, cache=False)
    assert not np.allclose(default.cost[:, default.estimated],
                           plain.cost[:, plain.estimated])
