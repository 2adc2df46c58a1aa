"""Dask arrays in: the same map as in memory on any chunking, on threads and on a cluster."""

import dataclasses
import functools

import numpy as np
import pytest

da = pytest.importorskip("dask.array")
distributed = pytest.importorskip("distributed")
zarr = pytest.importorskip("zarr")

from skimage import data  # noqa: E402

from blurmap import BlurMap, PSFBank, identify, regularize, simulate  # noqa: E402
from blurmap.grid import PatchGrid  # noqa: E402
from blurmap.scale_out import QUIET_CLUSTER, grid_blocks, texture_counts  # noqa: E402
from blurmap.texture import edge_map  # noqa: E402

BANK = PSFBank.from_spec("box:1-4+box:2-4@90")
SCENE = data.camera()[:120, :100] / 255.0
BLURRED, _ = simulate(SCENE, BANK, layout="cols", noise=0.01, seed=0)
GRID = {"patch": 15, "step": 7}


def in_memory(image=BLURRED, **options):
    if image is BLURRED and not options:
        return default_map()
    return identify(image, BANK, cache=False, **{**GRID, **options})


@functools.cache
def default_map():
    """The in-memory map of ``BLURRED`` at the defaults, made once for every test."""
    return identify(BLURRED, BANK, cache=False, **GRID)


def assert_same_map(lazy, eager):
    np.testing.assert_array_equal(lazy.label, eager.label)
    np.testing.assert_array_equal(lazy.ambiguous, eager.ambiguous)
    np.testing.assert_allclose(lazy.posterior, eager.posterior, atol=1e-9, equal_nan=True)
    np.testing.assert_array_equal(lazy.mask, eager.mask)
    np.testing.assert_allclose(lazy.cost, eager.cost, atol=1e-10, equal_nan=True)
    np.testing.assert_allclose(lazy.log_alpha, eager.log_alpha, atol=1e-8, equal_nan=True)


@pytest.mark.parametrize("chunks", [(120, 100), (49, 49), (50, 37), (13, 100), (7, 7)])
def test_a_dask_image_gives_the_in_memory_map_on_any_chunking(chunks):
    lazy = identify(da.from_array(BLURRED, chunks=chunks), BANK, cache=False, **GRID)
    assert_same_map(lazy, in_memory())
    assert lazy.timings["blocks"] >= 1


def test_the_aperture_evidence_is_that_of_the_whole_image_on_any_chunking():
    boards = np.repeat(np.random.default_rng(2).random((60, 1)), 80, axis=1)  # stripes
    scene = np.hstack([boards, SCENE[:60, :40]])
    blurred, _ = simulate(scene, BANK, layout="uniform:5", noise=0.01, seed=0)
    eager = in_memory(blurred)
    assert eager.ambiguous.sum() >= 10
    for chunks in ((60, 120), (23, 31)):
        lazy = identify(da.from_array(blurred, chunks=chunks), BANK, cache=False, **GRID)
        assert_same_map(lazy, eager)
        np.testing.assert_allclose(lazy.aperture.coherence, eager.aperture.coherence,
                                   atol=1e-12)


def test_integer_and_colour_dask_images_are_converted_as_in_memory():
    grey = (np.clip(BLURRED, 0, 1) * 255).astype(np.uint8)
    lazy = identify(da.from_array(grey, chunks=(40, 90)), BANK, cache=False, **GRID)
    assert_same_map(lazy, in_memory(grey))
    colour = np.stack([grey, grey // 2, 255 - grey], axis=0)
    lazy = identify(da.from_array(colour, chunks=(3, 50, 50)), BANK, channel_axis=0,
                    cache=False, **GRID)
    assert_same_map(lazy, in_memory(colour, channel_axis=0))


def test_a_mask_and_score_all_are_honoured():
    mask = np.zeros(PatchGrid.for_image(BLURRED.shape, 15, step=7).shape, dtype=bool)
    mask[:, :5] = True
    lazy = identify(da.from_array(BLURRED, chunks=33), BANK, mask=mask, score_all=True,
                    cache=False, **GRID)
    eager = in_memory(mask=mask, score_all=True)
    assert_same_map(lazy, eager)
    assert lazy.scores.scored.all() and not lazy.estimated[:, 5:].any()


def test_the_texture_test_counts_the_in_memory_edges_band_by_band():
    rng = np.random.default_rng(0)
    tall = np.repeat(rng.random((700, 50)), 1, axis=0)  # several bands of edge_map
    tall[300:320] = 0.5  # a flat stretch where bands meet
    grid = PatchGrid.for_image(tall.shape, (11, 9), step=(6, 5))
    expected = grid.count_in_patches(edge_map(tall))
    found = texture_counts(da.from_array(tall, chunks=(97, 23)), grid)
    np.testing.assert_array_equal(found, expected)


def test_grid_blocks_cover_every_patch_once():
    grid = PatchGrid.for_image((120, 100), 15, step=7)
    cover = np.zeros(grid.shape, dtype=int)
    for block in grid_blocks(grid, (50, 37)):
        cover[block] += 1
    assert (cover == 1).all()


def test_a_zarr_store_is_read_lazily_and_maps_are_written_to_zarr(tmp_path):
    store = zarr.create_array(str(tmp_path / "image.zarr"), shape=BLURRED.shape,
                              chunks=(32, 32), dtype="float64")
    store[...] = BLURRED
    lazy = identify(da.from_zarr(str(tmp_path / "image.zarr")), BANK, cache=False, **GRID)
    assert_same_map(lazy, in_memory())
    smooth = regularize(lazy)
    smooth.to_zarr(tmp_path / "map.zarr")
    back = BlurMap.from_zarr(tmp_path / "map.zarr")
    assert back == smooth and back.raw() == lazy
    cost = zarr.open_group(str(tmp_path / "map.zarr"), mode="r")["cost"]
    assert cost.shape == lazy.cost.shape  # the cost volume, readable by any Zarr reader
    smooth.to_zarr(tmp_path / "map.zarr")  # rewritten in place
    assert BlurMap.from_zarr(tmp_path / "map.zarr") == smooth


def test_unreadable_stores_and_bad_options_are_one_line_errors(tmp_path):
    with pytest.raises(ValueError, match="Zarr"):
        BlurMap.from_zarr(tmp_path / "nothing.zarr")
    lazy = da.from_array(BLURRED, chunks=50)
    colour = da.from_array(np.stack([BLURRED] * 3, axis=-1), chunks=50)
    with pytest.raises(ValueError, match="need scales=1"):
        identify(colour, BANK, cache=False, **GRID, channel_axis=-1, channels="joint",
                 scales=(1, 2))
    with pytest.raises(ValueError, match="scene_blur must be"):
        identify(lazy, BANK, cache=False, **GRID, scene_blur="sharp")
    with pytest.raises(ValueError, match="no-blur"):
        identify(lazy, PSFBank.motion([2, 3]), cache=False, **GRID, scene_blur="sharpest")
    with pytest.raises(ValueError, match="scales=1"):
        identify(lazy, BANK, cache=False, **GRID, scales=(1, 2), score_all=True)
    with pytest.raises(ValueError, match="constant"):
        identify(da.zeros((40, 40), chunks=10), BANK, patch=9, cache=False)
    with pytest.raises(ValueError, match="NaN"):
        identify(da.full((40, 40), np.nan, chunks=10), BANK, patch=9, cache=False)
    with pytest.raises(TypeError, match="dtype"):
        identify(da.zeros((40, 40), dtype=bool, chunks=10), BANK, patch=9, cache=False)


DEFOCUS_SCENE = data.camera()[:150, :190] / 255.0


@pytest.mark.parametrize("spec", ["gaussian:0.5-4:0.5", "disk:1-6:1"])
def test_an_8_bit_dask_image_takes_the_defaults_for_photographs_as_in_memory(spec):
    # several scales and the noise floor: on the full resolution only (Gaussians) or on the
    # image before the block means (disks)
    bank = PSFBank.from_spec(spec)
    blurred, _ = simulate(DEFOCUS_SCENE, bank, layout="uniform:3", noise=0.003, seed=0)
    photo = np.clip(np.round(blurred * 255), 0, 255).astype(np.uint8)
    eager = identify(photo, bank, patch=21, step=10, cache=False)
    assert len(eager.settings["scales"]) > 1 and eager.settings["dither"] > 0
    assert set(np.unique(eager.scale)) >= {1, 2}
    lazy = identify(da.from_array(photo, chunks=(37, 91)), bank, patch=21, step=10,
                    cache=False)  # chunks aligned with neither the step nor the blocks
    assert lazy.settings == eager.settings
    np.testing.assert_array_equal(lazy.scale, eager.scale)
    np.testing.assert_array_equal(lazy.label, eager.label)
    np.testing.assert_allclose(lazy.cost, eager.cost, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(lazy.noise_sigma, eager.noise_sigma, rtol=1e-9,
                               equal_nan=True)


def test_a_dask_image_takes_a_given_floor_and_scales_as_in_memory():
    lazy = da.from_array(BLURRED, chunks=(50, 37))
    for options in ({"dither": 0.01}, {"scales": (1, 2), "dither": 0.0}):
        eager = in_memory(**options)
        assert eager != in_memory()  # the options change the map
        found = identify(lazy, BANK, cache=False, **GRID, **options)
        assert found.settings == eager.settings
        assert_same_map(found, eager)


@pytest.mark.parametrize("options", [{"scene_blur": "auto"},
                                     {"scene_blur": "sharpest", "local_smoothness": True},
                                     {"scene_blur": "sharpest", "scales": (1, 2)}])
def test_the_fitted_scene_priors_are_those_of_the_image_in_memory(options):
    # "auto" fitted on the windows of its patches, "sharpest" measured on a pilot's sharp
    # windows, both read from the array without loading it
    eager = in_memory(**options)
    assert eager != in_memory()  # the fitted prior changes the map
    found = identify(da.from_array(BLURRED, chunks=(50, 37)), BANK, cache=False, **GRID,
                     **options)
    assert found.scene_blur == eager.scene_blur
    assert found.timings.get("sharp_patches") == eager.timings.get("sharp_patches")
    assert_same_map(found, eager)


@pytest.mark.parametrize("options", [{"dither": 0.01}, {"scene_blur": "sharpest"}])
def test_joint_colour_channels_are_those_of_the_image_in_memory(options):
    # each channel its own noise (the stacked channels' in memory), the spectrum measured on
    # every channel's sharp windows; chunks across the channels too
    colour = np.stack([simulate(SCENE, BANK, layout="cols", noise=0.01, seed=c)[0]
                       for c in range(3)], axis=-1)
    joint = {"channel_axis": -1, "channels": "joint", **options}
    eager = identify(colour, BANK, cache=False, **GRID, **joint)
    if "dither" in options:  # the joint floor is not the luminance's
        assert eager != identify(colour, BANK, cache=False, **GRID, channel_axis=-1,
                                 **options)
    found = identify(da.from_array(colour, chunks=(50, 41, 1)), BANK, cache=False, **GRID,
                     **joint)  # a chunk per channel
    assert found.scene_blur == eager.scene_blur and found.settings == eager.settings
    assert_same_map(found, eager)


def test_the_deprecated_every_patch_and_a_constant_channel_as_in_memory():
    half_flat = BLURRED.copy()
    half_flat[:, 50:] = 0.5
    with pytest.warns(DeprecationWarning):
        eager = in_memory(half_flat, texture=None)
    with pytest.warns(DeprecationWarning):
        found = identify(da.from_array(half_flat, chunks=(50, 37)), BANK, cache=False, **GRID,
                         texture=None)
    assert eager.mask.all() and found.mask.all()  # every patch asked (flat ones unscored)
    assert_same_map(found, eager)
    # a constant channel is kept, in the spectrum's windows too
    colour = np.stack([BLURRED, BLURRED[::-1], np.full_like(BLURRED, 0.3)], axis=-1)
    joint = {"channel_axis": -1, "channels": "joint", "scene_blur": "sharpest"}
    eager = identify(colour, BANK, cache=False, **GRID, **joint)
    found = identify(da.from_array(colour, chunks=(50, 37, 3)), BANK, cache=False, **GRID,
                     **joint)
    assert found.scene_blur == eager.scene_blur
    assert_same_map(found, eager)


def test_the_flat_patch_test_reads_the_whole_image_scale_on_dask():
    # a patch flat to 1e-13 is flat beside a pixel of 10 (which no patch covers), as in
    # memory, though no block of the dask path holds that pixel
    rng = np.random.default_rng(0)
    image = rng.random((120, 120))
    image[:40, :40] = 0.5 + 1e-13 * rng.random((40, 40))
    image[-1, -1] = 10.0
    options = {"patch": 9, "step": 4, "mask": np.ones((28, 28), dtype=bool),
               "cache": False, "aperture": False}
    eager = identify(image, PSFBank.motion([1, 2]), **options)
    assert not eager.estimated[:6, :6].any() and eager.estimated.sum() > 600
    found = identify(da.from_array(image, chunks=60), PSFBank.motion([1, 2]), **options)
    np.testing.assert_array_equal(found.estimated, eager.estimated)
    np.testing.assert_array_equal(found.label, eager.label)


def test_an_8_bit_dask_image_fits_its_scene_blur_at_every_scale_as_in_memory():
    bank = PSFBank.from_spec("gaussian:1-4:1")
    blurred, _ = simulate(DEFOCUS_SCENE[:100, :130], bank, layout="uniform:2", noise=0.003,
                          seed=0)
    photo = np.clip(np.round(blurred * 255), 0, 255).astype(np.uint8)
    eager = identify(photo, bank, patch=21, step=10, scene_blur="auto", cache=False)
    lazy = identify(da.from_array(photo, chunks=(64, 64)), bank, patch=21, step=10,
                    scene_blur="auto", cache=False)
    assert lazy.settings == eager.settings and len(eager.settings["scales"]) > 1
    np.testing.assert_array_equal(lazy.label, eager.label)
    np.testing.assert_allclose(lazy.cost, eager.cost, atol=1e-9, equal_nan=True)


def test_lazy_noise_and_block_means_are_those_of_the_image_in_memory():
    from skimage.transform import downscale_local_mean

    from blurmap.eight_bit import dithered
    from blurmap.scale_out import block_means, dithered_lazily

    for chunks in ((120, 100), (13, 41), (7, 7)):
        lazy = da.from_array(BLURRED, chunks=chunks)
        np.testing.assert_array_equal(dithered_lazily(lazy, 0.02).compute(),
                                      dithered(BLURRED, 0.02))
        for factor in (2, 3):
            rows, cols = (n // factor * factor for n in BLURRED.shape)
            np.testing.assert_allclose(
                block_means(lazy, factor).compute(),
                downscale_local_mean(BLURRED[:rows, :cols], (factor, factor)), atol=1e-15)


@pytest.mark.parametrize("processes", [False, True])
def test_a_local_cluster_gives_the_same_map(processes):
    with distributed.LocalCluster(n_workers=2, processes=processes, threads_per_worker=1,
                                  **QUIET_CLUSTER) as cluster, \
            distributed.Client(cluster):
        lazy = identify(da.from_array(BLURRED, chunks=(50, 37)), BANK, cache=False, **GRID)
    assert_same_map(lazy, in_memory())


def test_regularized_dask_maps_are_plain_maps():
    lazy = identify(da.from_array(BLURRED, chunks=40), BANK, cache=False, **GRID)
    assert isinstance(lazy, BlurMap) and isinstance(lazy.label, np.ndarray)
    again = dataclasses.replace(lazy)
    assert again == lazy


@pytest.fixture
def frames(tmp_path):
    import tifffile

    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(2):
        image, _ = simulate(SCENE[:60, :80], PSFBank.motion([1, 3]), layout="cols",
                            noise=0.01, seed=i)
        tifffile.imwrite(folder / f"frame{i}.tif", image)
    tifffile.imwrite(folder / "flat.tif", np.full((40, 40), 0.5))
    return folder


def batch(capsys, frames, out, *extra):
    from blurmap.cli import main

    code = main(["batch", str(frames / "*.tif"), "--bank", "box:1,3", "--patch", "1x21",
                 "--out", str(out), "--quiet", *extra])
    return code, capsys.readouterr()


def test_a_batch_writes_each_image_reports_failures_and_skips_what_is_done(
        tmp_path, frames, capsys):
    out = tmp_path / "out"
    code, printed = batch(capsys, frames, out)
    assert code == 1  # one image failed
    assert "3 images: 2 done, 0 skipped (done before), 1 failed" in printed.out
    assert "flat.tif: ValueError: image is constant" in printed.out
    for stem in ("frame0", "frame1"):
        single = BlurMap.load(out / stem / "blurmap.npz")
        assert (out / stem / "summary.json").is_file() and single.bank.values.tolist() == [1, 3]
    assert not (out / "flat").exists()
    first = (out / "frame0" / "summary.json").stat().st_mtime_ns
    code, printed = batch(capsys, frames, out)
    assert "0 done, 2 skipped" in printed.out
    assert (out / "frame0" / "summary.json").stat().st_mtime_ns == first
    code, printed = batch(capsys, frames, out, "--force", "--scheduler", "processes",
                          "--workers", "2")
    assert "2 done, 0 skipped" in printed.out and code == 1


def test_a_batch_reports_bad_options_once(tmp_path, frames, capsys):
    code, printed = batch(capsys, frames, tmp_path / "out", "--scheduler", "distributed")
    assert code == 2 and "--address" in printed.err
    code, printed = batch(capsys, tmp_path / "nothing", tmp_path / "out")
    assert code == 2 and "no file matches" in printed.err


def test_a_tiled_tiff_is_read_tile_by_tile(tmp_path):
    import tifffile

    tifffile.imwrite(tmp_path / "tiled.tif", BLURRED.astype(np.float32), tile=(32, 32))
    with tifffile.imread(tmp_path / "tiled.tif", aszarr=True) as store:
        lazy = identify(da.from_zarr(zarr.open(store, mode="r")), BANK, cache=False, **GRID)
    assert_same_map(lazy, in_memory(BLURRED.astype(np.float32)))


def test_a_map_under_a_scene_spectrum_goes_through_dask_and_zarr(tmp_path):
    from blurmap.engine import SceneSpectrum

    omega = [np.pi * np.arange(n) / n for n in (9, 9)]
    spectrum = SceneSpectrum(np.exp(-0.4 * (omega[0][:, None] ** 2 + omega[1][None, :] ** 2)))
    lazy = identify(da.from_array(BLURRED, chunks=32), BANK, cache=False, scene_blur=spectrum,
                    **GRID)
    assert_same_map(lazy, identify(BLURRED, BANK, cache=False, scene_blur=spectrum, **GRID))
    lazy.to_zarr(tmp_path / "map.zarr")
    back = BlurMap.from_zarr(tmp_path / "map.zarr")
    assert back == lazy and back.scene_blur == spectrum
