"""Chromatic banks: a PSF per colour channel for each entry, scored jointly."""

import dataclasses
import json

import numpy as np
import pytest
from scipy import optimize
from scipy.ndimage import gaussian_filter
from scipy.signal import fftconvolve

from blurmap import BlurMap, PSFBank, deblur, identify
from blurmap.bank import gaussian_psf, motion_psf
from blurmap.cache import DecompositionCache
from blurmap.channels import score_joint
from blurmap.execution import Execution
from blurmap.grid import PatchGrid
from blurmap.multiscale import downscale_bank, downscale_psf
from blurmap.scoring import AlphaSearch
from test_engine import LOG_ALPHA, dense_log_gl

IMPULSE = np.ones((1, 1))
SIDES = np.array([-0.5, -0.25, 0.0, 0.25, 0.5])
"""Dioptres from the green's focus (1 / d - 1 / d_focus) of the lens below."""
CHANNEL_FOCUS = (-0.25, 0.0, 0.25)
"""Red, green and blue: the dioptres at which each is sharpest."""


def lens_bank():
    """A lens whose red and blue focus on either side of the green: its Gaussian PSFs at
    depths on both sides of the green's focus (1.6 m)."""
    banks = [PSFBank.gaussian(0.4 + 4.0 * np.abs(SIDES - focus)) for focus in CHANNEL_FOCUS]
    return PSFBank.chromatic(banks, values=1 / (1 / 1.6 + SIDES), unit="m")


def brownian_scene(shape, seed):
    """A scene with the first-order prior's spectrum (integrated white noise), in [0, 1]."""
    rng = np.random.default_rng(seed)
    scene = np.cumsum(np.cumsum(rng.normal(size=shape), axis=0), axis=1)
    scene = scene - gaussian_filter(scene, 20)
    return (scene - scene.min()) / np.ptp(scene)


def through_lens(bank, entry, seed, size=130):
    """A grey scene at one depth seen through the lens: each channel blurred by its PSF."""
    scene = brownian_scene((size + 30, size + 30), seed)
    rng = np.random.default_rng(seed + 100)
    return np.stack([fftconvolve(scene, bank.channel_psfs[c][entry], mode="valid")[:size, :size]
                     + 0.002 * rng.normal(size=(size, size)) for c in range(3)], axis=-1)


def dense_minimum(y, psf, patch_shape):
    """min over alpha of the dense eq. (3): a scan of 129 alphas over the search's range,
    refined around its least (a coarser scan can start in another basin)."""
    grid = np.linspace(LOG_ALPHA[0], LOG_ALPHA[-1], 129)
    best = int(np.argmin(dense_log_gl(y, psf, patch_shape, grid)))
    bounds = (grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)])
    return optimize.minimize_scalar(lambda t: dense_log_gl(y, psf, patch_shape, t)[0],
                                    bounds=bounds, method="bounded",
                                    options={"xatol": 1e-10}).fun


def test_the_joint_cost_is_the_mean_of_each_channels_dense_eq3_with_its_own_psf():
    channel_psfs = [[motion_psf(2), gaussian_psf(0.5)], [motion_psf(3), motion_psf(3, 90)],
                    [gaussian_psf(0.7), motion_psf(2, 90)]]
    bank = PSFBank.chromatic([PSFBank(psfs) for psfs in channel_psfs], values=[1.0, 2.0])
    rng = np.random.default_rng(4)
    scene = brownian_scene((24, 24), seed=4)
    channels = [fftconvolve(scene, psfs[1], mode="same")[4:20, 4:20]
                + 0.03 * rng.normal(size=(16, 16)) for psfs in channel_psfs]
    grid = PatchGrid.for_image((16, 16), 8, step=8)
    scores = score_joint(channels, bank, grid, np.ones(grid.shape, dtype=bool),
                         method="exact", search=AlphaSearch(per_decade=8), execution=Execution(),
                         cache=DecompositionCache(disk=False))
    compared = 0
    for k in range(len(bank)):
        for r, c in np.ndindex(grid.shape):
            if scores.at_edge[k, r, c]:  # on an edge the dense formula is ill-conditioned
                continue
            window = (slice(8 * r, 8 * r + 8), slice(8 * c, 8 * c + 8))
            dense = np.mean([dense_minimum(channel[window].ravel(), psfs[k], (8, 8))
                             for channel, psfs in zip(channels, channel_psfs, strict=True)])
            assert abs(scores.cost[k, r, c] - dense) < 1e-6
            compared += 1
    assert compared >= 4
    image = np.stack(channels, axis=-1)
    bmap = identify(image, bank, patch=8, step=8, channel_axis=-1, score_all=True,
                    aperture=False, cache=False)  # joint by default for a chromatic bank
    assert np.allclose(bmap.cost, scores.cost)


def test_the_channels_tell_the_two_sides_of_the_focus_apart():
    bank = lens_bank()
    cache = DecompositionCache(disk=False)
    right = {"joint": [], "luminance": []}
    for entry in (0, 1, 3, 4):  # 0 and 4, 1 and 3: one blur of the green, either side
        image = through_lens(bank, entry, seed=entry)
        for channels in right:
            bmap = identify(image, bank, patch=21, step=10, channel_axis=-1,
                            channels=channels, cache=cache)
            right[channels].append(np.mean(bmap.label[bmap.estimated] == entry))
    assert np.mean(right["joint"]) > 0.9 and min(right["joint"]) > 0.8
    assert np.mean(right["luminance"]) < np.mean(right["joint"]) - 0.2
    assert right["luminance"][0] < 0.5  # the far side read as the near one


def test_a_chromatic_bank_is_saved_and_read_back_with_its_map(tmp_path):
    bank = PSFBank.chromatic([PSFBank.motion([1, 3]), PSFBank.gaussian([0.6, 1.2]),
                              PSFBank.motion([2, 3], angle=90)],
                             values=[0.5, 1.5], unit="m", weights=[1, 3, 4])
    assert np.allclose(bank[1], (_centred(motion_psf(3), (11, 11)) + 3 * gaussian_psf(1.2)
                                 + 4 * _centred(motion_psf(3, 90), (11, 11))) / 8)
    bank.save(tmp_path / "bank.npz")
    read = PSFBank.load(tmp_path / "bank.npz")
    assert read == bank and read.channel_psfs[0][0].shape == (1, 1)
    assert read != bank.channel_bank(0) and read != PSFBank(bank.psfs, bank.values, unit="m")
    image = np.stack([brownian_scene((40, 40), s) for s in (0, 1, 2)], axis=-1)
    bmap = identify(image, bank, patch=10, channel_axis=-1, cache=False)
    bmap.save(tmp_path / "map.npz")
    assert BlurMap.load(tmp_path / "map.npz").bank == bank
    smaller = downscale_bank(bank, 2)
    assert all(np.array_equal(smaller.channel_psfs[c][k],
                              downscale_psf(bank.channel_psfs[c][k], 2))
               for c in range(3) for k in range(2))


def _centred(psf, shape):
    out = np.zeros(shape)
    top, left = (np.array(shape) - psf.shape) // 2
    out[top:top + psf.shape[0], left:left + psf.shape[1]] = psf
    return out


def test_chromatic_bank_checks():
    two = [PSFBank.gaussian([1.0, 2.0]), PSFBank.gaussian([2.0, 1.0])]
    with pytest.raises(ValueError, match="give the entries' values"):
        PSFBank.chromatic(two)
    with pytest.raises(ValueError, match="per colour channel"):
        PSFBank.chromatic(two[:1], values=[1, 2])
    with pytest.raises(ValueError, match="as many PSFs"):
        PSFBank.chromatic([two[0], PSFBank.gaussian([1.0])], values=[1, 2])
    with pytest.raises(ValueError, match="positive"):
        PSFBank.chromatic(two, values=[1, 2], weights=[1, -1])
    bank = PSFBank.chromatic(two, values=[1, 2], unit="px")
    with pytest.raises(ValueError, match="itself be chromatic"):
        PSFBank.chromatic([bank, bank])
    with pytest.raises(ValueError, match="colour channels"):
        bank + PSFBank.gaussian([3.0])
    assert len((bank + bank).channel_psfs[1]) == 4
    disks = PSFBank.chromatic([PSFBank.disk([1.0, 2.0]), PSFBank.disk([2.0, 1.0])] * 2,
                              values=[1.0, 2.0], unit="m")
    assert disks.families == ("disk", "disk")  # the defaults for 8-bit disk banks apply
    assert PSFBank.chromatic([*two, PSFBank.disk([1.0, 2.0])], values=[1, 2],
                             name="lens").families == ("lens", "lens")
    with pytest.raises(ValueError, match="2 colour channels, the image 3"):
        identify(np.random.default_rng(0).random((30, 30, 3)), bank, patch=10,
                 channel_axis=-1, cache=False)
    with pytest.raises(ValueError, match="channel 1 has 1 PSFs"):
        PSFBank([IMPULSE, IMPULSE], channel_psfs=[[IMPULSE, IMPULSE], [IMPULSE]])


def test_a_bad_chromatic_bank_file_is_one_value_error(tmp_path):
    bank = PSFBank.chromatic([PSFBank.gaussian([1.0, 2.0])] * 3, unit="px")
    arrays = dict(np.load(_saved(bank, tmp_path / "good.npz")))
    bad = {"float shapes": {"channel_shapes": arrays["channel_shapes"].astype(float)},
           "string PSFs": {"channel_psfs": arrays["channel_psfs"].astype(str)},
           "shapes too large": {"channel_shapes": arrays["channel_shapes"] + 50},
           "one channel": {"channel_psfs": arrays["channel_psfs"][:1],
                           "channel_shapes": arrays["channel_shapes"][:1]},
           "another K": {"channel_psfs": arrays["channel_psfs"][:, :1],
                         "channel_shapes": arrays["channel_shapes"][:, :1]},
           "no shapes": {"channel_shapes": None}}
    for name, change in bad.items():
        path = tmp_path / f"{name}.npz"
        np.savez(path, **{k: v for k, v in {**arrays, **change}.items() if v is not None})
        with pytest.raises(ValueError):
            PSFBank.load(path)


def _saved(bank, path):
    bank.save(path)
    return path


def test_deblur_restores_each_channel_with_its_own_psfs():
    bank = lens_bank()
    image = through_lens(bank, 4, seed=3, size=80)
    bmap = identify(image, bank, patch=21, step=10, channel_axis=-1, cache=False)
    restored = deblur(image, bmap, channel_axis=-1, method="gaussian")
    for c in range(3):
        alone = dataclasses.replace(bmap, bank=bank.channel_bank(c))
        assert np.allclose(restored[..., c], deblur(image[..., c], alone, method="gaussian"))
    luminance = deblur(image, dataclasses.replace(bmap, bank=PSFBank(bank.psfs, bank.values)),
                       channel_axis=-1, method="gaussian")
    assert not np.allclose(restored[..., 2], luminance[..., 2])


def test_cli_reads_a_chromatic_bank_jointly_by_default(tmp_path):
    import imageio.v3 as iio

    from blurmap.cli import main

    bank = lens_bank()
    bank.save(tmp_path / "lens.npz")
    rgb = np.clip(through_lens(bank, 0, seed=5, size=90) * 255, 0, 255).astype(np.uint8)
    iio.imwrite(tmp_path / "scene.png", rgb)
    out = tmp_path / "out"
    assert main(["identify", str(tmp_path / "scene.png"), "--bank", str(tmp_path / "lens.npz"),
                 "--patch", "21", "--step", "10", "--no-cache", "--quiet", "--out",
                 str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["channels"] == "joint"
    written = BlurMap.load(out / "blurmap.npz")
    expected = identify(rgb, bank, patch=21, step=10, channel_axis=-1, mask=written.mask,
                        cache=False)
    assert np.array_equal(written.label, expected.label)
    assert np.mean(written.label[written.estimated] == 0) > 0.8


def test_a_dask_array_gives_the_map_in_memory():
    import dask.array as da

    bank = lens_bank()
    image = through_lens(bank, 1, seed=6, size=100)
    cache = DecompositionCache(disk=False)
    in_memory = identify(image, bank, patch=21, step=10, channel_axis=-1, cache=cache)
    lazy = identify(da.from_array(image, chunks=(50, 60, 3)), bank, patch=21, step=10,
                    channel_axis=-1, cache=cache)
    assert np.array_equal(lazy.label, in_memory.label)
    assert np.allclose(lazy.cost, in_memory.cost, equal_nan=True, atol=1e-9)
    assert lazy.timings["channels"] == in_memory.timings["channels"] == 3


def test_calibrate_each_channel_gives_the_lens_psfs_of_each():
    from blurmap.calibrate import calibrate
    from blurmap.simulation import blur

    rng = np.random.default_rng(7)
    sharp = rng.random((120, 120, 3))
    truth = [[gaussian_psf(s, truncate=2.5) for s in sigmas] for sigmas in ((0.6, 1.4), (1.0, 1.0),
                                                              (1.4, 0.6))]
    near = np.arange(120) < 60
    blurred = np.stack([np.where(near[None, :], blur(sharp[..., c], _centred(truth[c][0], (9, 9))),
                                 blur(sharp[..., c], _centred(truth[c][1], (9, 9))))
                        for c in range(3)], axis=-1)
    depth = np.where(near[None, :], 1.0, 3.0) * np.ones((120, 1))
    bank = calibrate(sharp, blurred, depth=depth, bins=[0.5, 2.0, 4.0], size=9,
                     register=False, channel_axis=-1, channels="each")
    assert bank.values.tolist() == [1.25, 3.0] and len(bank.channel_psfs) == 3
    for c in range(3):
        for k in range(2):
            error = np.abs(bank.channel_psfs[c][k] - _centred(truth[c][k], (9, 9))).max()
            assert error < 0.02  # the sharpest, 0.6 px, loses 2 % of its peak to smoothness
            others = [np.abs(bank.channel_psfs[c][k] - _centred(truth[o][k], (9, 9))).max()
                      for o in range(3) if truth[o][k] is not truth[c][k]]
            assert error < min(others, default=np.inf)
    luminance = calibrate(sharp, blurred, depth=depth, bins=[0.5, 2.0, 4.0], size=9,
                          register=False, channel_axis=-1)
    assert luminance.channel_psfs is None


def test_calibrate_each_channel_keeps_the_bins_every_channel_kept(monkeypatch):
    import importlib

    from blurmap.simulation import blur

    module = importlib.import_module("blurmap.calibrate")  # the package's name is the function
    rng = np.random.default_rng(3)
    sharp = [rng.random((60, 60, 3)) for _ in range(2)]
    blurred = [np.stack([blur(x[..., c], gaussian_psf(0.8, truncate=2.5)) for c in range(3)],
                        axis=-1) for x in sharp]
    depth = [np.full((60, 60), 1.0), np.full((60, 60), 3.0)]
    options = {"depth": depth, "bins": [0.5, 2.0, 4.0], "size": 5, "register": False}
    original, calls = module.calibrate, []

    def blue_loses_the_far_bin(*args, **kwargs):  # as a channel with too few pixels would
        bank = original(*args, **kwargs)
        calls.append(bank)
        return module._bins_of(bank, {1.25}) if len(calls) == 3 else bank

    monkeypatch.setattr(module, "calibrate", blue_loses_the_far_bin)
    bank = original(sharp, blurred, channel_axis=-1, channels="each", **options)
    assert len(calls) == 3 and bank.values.tolist() == [1.25]
    assert bank.descriptions == ("1.25 m",)
    assert all(len(psfs) == 1 for psfs in bank.channel_psfs)
    assert np.array_equal(bank.channel_psfs[0][0], calls[0][0])
    monkeypatch.undo()
    with pytest.raises(ValueError, match="channel_axis"):
        original(sharp[0], blurred[0], channels="each")
    with pytest.raises(ValueError, match="one number of channels"):
        original(sharp[0], blurred[0][..., :1], channel_axis=-1, channels="each")


def test_cli_calibrates_each_channel(tmp_path, capsys):
    import imageio.v3 as iio

    from blurmap.cli import main
    from blurmap.simulation import blur

    rng = np.random.default_rng(8)
    sharp = rng.random((90, 90, 3))
    blurred = np.stack([blur(sharp[..., c], _centred(gaussian_psf(s, truncate=2.5), (9, 9)))
                        for c, s in enumerate((0.7, 1.0, 1.3))], axis=-1)
    for name, image in (("sharp", sharp), ("blurred", blurred)):
        iio.imwrite(tmp_path / f"{name}.png", np.clip(image * 255, 0, 255).astype(np.uint8))
    out = tmp_path / "lens.npz"
    assert main(["calibrate", str(tmp_path / "sharp.png"), str(tmp_path / "blurred.png"),
                 "--size", "9", "--channels", "each", "--out", str(out)]) == 0
    bank = PSFBank.load(out)
    spreads = [float((p * np.add.outer(*(np.arange(9.0) - 4,) * 2) ** 2).sum())
               for p in (bank.channel_psfs[c][0] for c in range(3))]
    assert spreads[0] < spreads[1] < spreads[2]
    iio.imwrite(tmp_path / "grey.png", np.clip(sharp[..., 0] * 255, 0, 255).astype(np.uint8))
    capsys.readouterr()
    assert main(["calibrate", str(tmp_path / "grey.png"), str(tmp_path / "grey.png"),
                 "--channels", "each", "--out", str(tmp_path / "bad.npz")]) == 2
    assert "needs colour images" in capsys.readouterr().err
    assert not (tmp_path / "bad.npz").exists()


def test_simulate_blurs_each_channel_of_a_colour_scene_with_its_own_psfs():
    from blurmap import simulate

    bank = lens_bank()
    scene = np.random.default_rng(9).random((3, 30, 40))
    labels = np.repeat([0, 4], 20)[None, :] * np.ones((30, 1), dtype=int)
    image, truth = simulate(scene, bank, labels=labels, noise=0.0, channel_axis=0)
    assert image.shape == scene.shape and np.array_equal(truth, labels)
    for c in range(3):
        alone, _ = simulate(scene[c], bank.channel_bank(c), labels=labels, noise=0.0)
        assert np.allclose(image[c], alone)
    assert not np.allclose(image[0], simulate(scene[0], bank, labels=labels, noise=0.0)[0])
    noisy, _ = simulate(scene, bank, labels=labels, noise=0.01, seed=1, channel_axis=0)
    assert 0.008 < np.std(noisy - image) < 0.012
    with pytest.raises(ValueError, match="3 colour channels, the image 2"):
        simulate(scene[:2], bank, labels=labels, channel_axis=0)
    with pytest.raises(ValueError, match="3-D"):
        simulate(scene[0], bank, labels=labels, channel_axis=0)
