"""Several scales: wide blurs read on block means, merged into one full-resolution map."""

import json

import numpy as np
import pytest
from skimage import data

from blurmap import BlurMap, DecompositionCache, PSFBank, identify, regularize
from blurmap.bank import gaussian_psf
from blurmap.cli import main
from blurmap.multiscale import (
    downscale_bank,
    downscale_psf,
    psf_spread,
    scale_factors,
    widest_trusted,
)
from blurmap.simulation import blur

BANK = PSFBank.gaussian(np.arange(0.5, 8.01, 0.5))


@pytest.fixture(scope="module")
def cache():
    return DecompositionCache(disk=False)


def blurred_camera(sigma, seed=0):
    scene = data.camera()[::2, ::2] / 255.0
    noise = np.random.default_rng(seed).normal(size=scene.shape)
    return np.clip(blur(scene, gaussian_psf(sigma)) + 0.003 * noise, 0, 1)


def within_one_step(bmap, sigma):
    return np.mean(np.abs(bmap.value[bmap.estimated] - sigma) <= 0.5 + 1e-9)


def test_spread_and_downscaling_of_psfs():
    assert psf_spread(gaussian_psf(3.0)) == pytest.approx(3.0, abs=0.02)
    small = downscale_psf(gaussian_psf(4.0), 2)
    assert small.sum() == pytest.approx(1.0)
    # the block integration adds its own variance (2 x 2 box: 1/12 px^2 per coarse pixel)
    assert psf_spread(small) == pytest.approx(np.sqrt(2.0 ** 2 + 1 / 12), abs=0.05)
    line = downscale_psf(np.ones((1, 8)) / 8, 4)
    assert line.shape == (1, 2) and np.allclose(line, 0.5)
    coarse = downscale_bank(BANK, 2)
    assert np.array_equal(coarse.values, BANK.values) and coarse.families == BANK.families


def test_scales_follow_the_widest_psf_and_the_patch():
    assert widest_trusted(21) == pytest.approx(2.1)
    assert widest_trusted((1, 45)) == pytest.approx(4.5)
    assert scale_factors(BANK, 21) == (1, 2, 4)
    assert scale_factors(PSFBank.gaussian([0.5, 1, 2]), 21) == (1,)
    assert scale_factors(BANK, 41) == (1, 2)


def test_wide_blur_is_read_at_a_coarse_scale(cache):
    image = blurred_camera(6.0)
    one = identify(image, BANK, patch=21, step=10, cache=cache)
    several = identify(image, BANK, patch=21, step=10, scales="auto", cache=cache)
    assert np.array_equal(several.estimated, one.estimated)  # the same patches, read again
    assert within_one_step(several, 6.0) >= 0.7
    assert within_one_step(several, 6.0) > within_one_step(one, 6.0) + 0.1
    assert set(np.unique(several.scale[several.estimated])) <= {1, 2, 4}
    assert np.mean(several.scale[several.estimated] > 1) > 0.5


def test_narrow_blur_stays_at_full_resolution(cache):
    image = blurred_camera(1.0)
    one = identify(image, BANK, patch=21, step=10, cache=cache)
    several = identify(image, BANK, patch=21, step=10, scales="auto", cache=cache)
    full = several.scale == 1
    assert np.mean(full[several.estimated]) > 0.95
    assert np.array_equal(several.label[full], one.label[full])
    assert np.allclose(several.cost[:, full], one.cost[:, full])


def test_a_map_of_several_scales_is_a_whole_map(cache, tmp_path):
    image = blurred_camera(4.0)
    bmap = identify(image, BANK, patch=21, step=10, scales=(1, 2, 4), cache=cache)
    cost = np.where(np.isnan(bmap.cost), np.inf, bmap.cost)
    assert np.array_equal(bmap.label[bmap.estimated], np.argmin(cost, 0)[bmap.estimated])
    assert np.allclose(np.nansum(bmap.posterior, 0)[bmap.estimated], 1)
    assert np.array_equal(bmap.scale > 0, bmap.estimated)
    smooth = regularize(bmap)
    assert (smooth.label >= 0).all() and np.array_equal(smooth.scale, bmap.scale)
    assert smooth.raw() == bmap
    bmap.save(tmp_path / "map.npz")
    loaded = BlurMap.load(tmp_path / "map.npz")
    assert loaded == bmap and np.array_equal(loaded.scale, bmap.scale)
    assert identify(image, BANK, patch=21, step=10, cache=cache).scale is None


def test_one_scale_is_the_single_scale_map(cache):
    image = blurred_camera(2.0)
    assert identify(image, BANK, patch=21, step=10, scales=(1,), cache=cache) == \
        identify(image, BANK, patch=21, step=10, cache=cache)


@pytest.mark.parametrize("scales, match", [((2, 4), "starting at 1"), ("fast", "'auto'"),
                                           ((1, 2.5), "integers")])
def test_bad_scales_are_refused(scales, match):
    with pytest.raises(ValueError, match=match):
        identify(blurred_camera(1.0), BANK, patch=21, scales=scales, cache=False)


def test_score_all_needs_one_scale():
    with pytest.raises(ValueError, match="score_all"):
        identify(blurred_camera(1.0), BANK, patch=21, scales="auto", score_all=True,
                 cache=False)


def test_cli_scales(tmp_path):
    np.save(tmp_path / "wide.npy", blurred_camera(6.0)[:160, :160])
    out = tmp_path / "out"
    assert main(["identify", str(tmp_path / "wide.npy"), "--bank", "gaussian:0.5-8:0.5",
                 "--patch", "21", "--step", "10", "--scales", "auto", "--no-cache", "--quiet",
                 "--out", str(out)]) == 0
    assert BlurMap.load(out / "blurmap.npz").scale is not None
    assert main(["identify", str(tmp_path / "wide.npy"), "--bank", "gaussian:0.5-8:0.5",
                 "--patch", "21", "--scales", "two", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists() or not any((tmp_path / "bad").iterdir())


def test_an_8_bit_image_with_a_defocus_bank_is_read_on_several_scales_by_default(cache):
    from blurmap.eight_bit import GAUSSIAN_DITHER

    eight_bit = np.round(blurred_camera(6.0) * 255).astype(np.uint8)
    default = identify(eight_bit, BANK, patch=21, step=10, cache=cache)
    several = identify(eight_bit / 255.0, BANK, patch=21, step=10, scales="auto",
                       dither=GAUSSIAN_DITHER, cache=cache)
    assert np.array_equal(default.label, several.label)
    assert default.settings == {"eight_bit": True, "scales": [1, 2, 4],
                                "dither": GAUSSIAN_DITHER}
    assert np.array_equal(default.scale, several.scale) and default.scale.max() > 1
    assert identify(eight_bit / 255.0, BANK, patch=21, step=10, cache=cache).scale is None
    motion = PSFBank.motion([1, 4, 8, 12, 16])
    assert identify(eight_bit, motion, patch=21, step=10, cache=cache).scale is None
    rgb = np.repeat(eight_bit[:100, :100, None], 3, axis=-1)
    joint = identify(rgb, BANK, patch=21, step=10, channel_axis=-1, channels="joint",
                     cache=cache)
    assert joint.scale is None  # several scales and joint channels do not go together


def test_the_cli_default_follows_the_file_as_stored(tmp_path):
    from blurmap import io

    image = blurred_camera(6.0)[:160, :160]
    io.write_image(tmp_path / "wide.png", image)
    np.save(tmp_path / "wide.npy", image)
    for name, several in (("wide.png", True), ("wide.npy", False)):
        out = tmp_path / name.replace(".", "_")
        assert main(["identify", str(tmp_path / name), "--bank", "gaussian:1-7:2",
                     "--patch", "21", "--step", "10", "--no-cache", "--quiet",
                     "--out", str(out)]) == 0
        settings = json.loads((out / "summary.json").read_text())["settings"]
        assert settings["scales_option"] == "default"
        assert (len(settings["scales"]) > 1) == several and settings["scales"][0] == 1
        assert (BlurMap.load(out / "blurmap.npz").scale is None) == (not several)


def test_the_cli_gives_8_bit_files_with_a_disk_bank_a_noise_floor(tmp_path):
    from blurmap import io
    from blurmap.eight_bit import DISK_DITHER

    io.write_image(tmp_path / "photo.png", blurred_camera(2.0)[:96, :96])
    for extra, expected in (([], DISK_DITHER), (["--dither", "0"], 0.0)):
        out = tmp_path / f"out{len(extra)}"
        assert main(["identify", str(tmp_path / "photo.png"), "--bank", "disk:1-6",
                     "--patch", "21", "--step", "10", "--no-cache", "--quiet",
                     "--out", str(out), *extra]) == 0
        assert json.loads((out / "summary.json").read_text())["settings"]["dither"] == expected


def test_the_floor_of_a_gaussian_bank_leaves_the_coarse_readings_alone(cache):
    two_blurs = np.hstack([blurred_camera(1.0)[:, :128], blurred_camera(6.0)[:, 128:]])
    eight_bit = np.round(two_blurs * 255).astype(np.uint8)
    floored = identify(eight_bit, BANK, patch=21, step=10, cache=cache)
    plain = identify(eight_bit / 255.0, BANK, patch=21, step=10, scales="auto", dither=0,
                     cache=cache)
    assert floored.settings["dither"] > 0
    coarse, fine = floored.scale > 1, floored.scale == 1
    assert coarse.any() and fine.any()
    assert np.array_equal(floored.scale > 1, plain.scale > 1)
    np.testing.assert_allclose(floored.cost[:, coarse], plain.cost[:, coarse], rtol=1e-9)
    assert not np.allclose(floored.cost[:, fine], plain.cost[:, fine])
    disks = PSFBank.disk([2.0, 6.0, 10.0])  # a disk bank's floor reaches every scale
    floored = identify(eight_bit, disks, patch=21, step=10, cache=cache)
    plain = identify(eight_bit / 255.0, disks, patch=21, step=10, scales="auto", dither=0,
                     cache=cache)
    both = (floored.scale > 1) & (plain.scale > 1)
    assert both.any() and not np.allclose(floored.cost[:, both], plain.cost[:, both])


def test_the_cli_regularises_the_map_of_an_8_bit_file_as_a_photograph(tmp_path):
    from blurmap import io
    from blurmap.eight_bit import PHOTO_CONNECTIVITY, PHOTO_SMOOTHNESS

    io.write_image(tmp_path / "photo.png", blurred_camera(1.0)[:96, :96])
    out = tmp_path / "out"  # float files: the float defaults, as tested in test_regularize
    assert main(["identify", str(tmp_path / "photo.png"), "--bank", "gaussian:0.5-1.5:0.5",
                 "--patch", "15", "--step", "10", "--no-cache", "--quiet",
                 "--regularize", "--out", str(out)]) == 0
    record = json.loads((out / "summary.json").read_text())["regularization"]
    assert (record["smoothness"], record["connectivity"]) == (PHOTO_SMOOTHNESS,
                                                              PHOTO_CONNECTIVITY)
    assert BlurMap.load(out / "blurmap.npz").settings["eight_bit"]


def test_the_block_mean_scene_blur_fits_the_spectrum_of_block_means_of_the_prior():
    from blurmap.multiscale import block_mean_scene_blur

    # sample the paper's prior (white first-order differences) on a periodic fine grid,
    # take 4 x 4 block means, and fit the scene blur to their periodogram
    n, factor = 512, 4
    lam = lambda w: 2 - 2 * np.cos(w)  # noqa: E731
    fine = 2 * np.pi * np.fft.fftfreq(n)
    power = np.zeros((n // factor, n // factor))
    rng = np.random.default_rng(0)
    for _ in range(8):
        white = np.fft.fft2(rng.normal(size=(n, n)))
        grid = lam(fine)[:, None] + lam(fine)[None, :]
        field = np.fft.ifft2(white / np.sqrt(np.where(grid > 0, grid, np.inf))).real
        blocks = field.reshape(n // factor, factor, n // factor, factor).mean(axis=(1, 3))
        power += np.abs(np.fft.fft2(blocks)) ** 2
    coarse = 2 * np.pi * np.fft.fftfreq(n // factor)
    rows, cols = np.meshgrid(coarse, coarse, indexing="ij")
    inside = (rows > 0) & (cols > 0)  # one quadrant, off the axes' zero
    ratio = np.log(power[inside] * (lam(rows) + lam(cols))[inside])
    squared = (rows ** 2 + cols ** 2)[inside]
    low = squared < 0.1
    ratio -= ratio[low].mean()
    fitted = np.sqrt(-np.sum(ratio * squared) / np.sum(squared ** 2))
    assert fitted == pytest.approx(block_mean_scene_blur(factor), abs=0.03)
    assert 0 == block_mean_scene_blur(1) < block_mean_scene_blur(2) < block_mean_scene_blur(4)


def test_wide_gaussians_read_on_block_means_are_not_biased_wide(cache):
    for sigma in (4.0, 6.0):
        eight_bit = np.round(blurred_camera(sigma) * 255).astype(np.uint8)
        bmap = identify(eight_bit, BANK, patch=21, step=10, cache=cache)
        assert bmap.scale.max() > 1
        assert np.median(bmap.value[bmap.estimated]) == pytest.approx(sigma, abs=0.25)
