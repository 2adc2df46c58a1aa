"""Local smoothness: the members against a dense evaluation, the cheapest member per PSF and
patch, what it does on a static texture smoother along its rows, and where it is refused."""

import importlib.util
import json

import numpy as np
import pytest
from scipy import fft, ndimage

from blurmap import BlurMap, DecompositionCache, PSFBank, identify, outlines, regularize, simulate
from blurmap.bank import gaussian_psf
from blurmap.channels import joint_scores, score_joint
from blurmap.checks import as_float_image
from blurmap.cli import main
from blurmap.engine import (
    SMOOTHNESS_PRICE,
    LocalSmoothness,
    SceneSpectrum,
    decompose,
    log_gl_grid,
)
from blurmap.execution import Execution
from blurmap.grid import PatchGrid
from blurmap.outlines import refine_outlines
from blurmap.posterior import no_blur_prior
from blurmap.prior import MIN_SHARP_PATCHES
from blurmap.scoring import AlphaSearch, score_grid
from blurmap.simulation import patch_truth
from cli_runs import identify_args
from test_prior import dense_log_gl, gaussian_free_field

BANK = "box:1,3,5+box:3,5@90"


def power_law(n, exponent, knee=0.1):
    """``((4 sin^2(omega / 2) + lambda_0) / lambda_0) ** -q`` at the DCT nodes ``pi k / n``."""
    omega = np.pi * np.arange(n) / n
    floor = 4 * np.sin(np.pi * knee) ** 2
    return ((4 * np.sin(omega / 2) ** 2 + floor) / floor) ** -exponent


def test_the_members_are_the_base_made_smoother_along_one_axis():
    rng = np.random.default_rng(0)
    base = SceneSpectrum(rng.uniform(0.5, 2.0, size=(6, 7)))
    prior = LocalSmoothness(base, exponents=(0.5, 2.0))
    assert prior.members[0] is base and prior.member_exponents == (0.0, 0.5, 2.0, 0.5, 2.0)
    expected = [base.ratio * power_law(6, 0.5)[:, None], base.ratio * power_law(6, 2.0)[:, None],
                base.ratio * power_law(7, 0.5)[None, :], base.ratio * power_law(7, 2.0)[None, :]]
    for member, table in zip(prior.members[1:], expected, strict=True):
        ratio = member.ratio / table  # a SceneSpectrum keeps its table up to a scale
        np.testing.assert_allclose(ratio, ratio[0, 0], rtol=1e-12)
    blur = LocalSmoothness(0.7)  # a scene blur's members: its spectrum as a table
    omega = np.pi * np.arange(32) / 32
    table = np.exp(-0.49 * omega[None, :] ** 2) * power_law(32, 1.0)[None, :]
    assert blur.members[0] == 0.7
    np.testing.assert_allclose(blur.members[4].ratio[0] / table[0],
                               blur.members[4].ratio[0, 0] / table[0, 0], rtol=1e-12)


@pytest.mark.parametrize("patch_shape, psf", [((4, 5), gaussian_psf(0.8)),
                                              ((5, 4), np.ones((1, 3)) / 3)])
def test_a_smoother_member_matches_the_dense_formula(patch_shape, psf):
    rng = np.random.default_rng(5)
    grid = (patch_shape[0] + psf.shape[0] - 1, patch_shape[1] + psf.shape[1] - 1)
    base = SceneSpectrum(rng.uniform(0.5, 2.0, size=grid))  # read at its own nodes
    y = rng.normal(size=patch_shape[0] * patch_shape[1])
    for member in LocalSmoothness(base).members[1:]:
        d = decompose(psf, patch_shape, scene_blur=member)
        for log_alpha in (-6.0, -1.0, 2.0):
            engine, _ = log_gl_grid((y @ d.basis)[None] ** 2, d.g, np.array([log_alpha]))
            assert engine[0, 0] == pytest.approx(dense_log_gl(
                y, psf, patch_shape, log_alpha, member.ratio, form="covariance"), abs=1e-8)


def test_each_psf_takes_the_member_of_least_cost_plus_price():
    image = gaussian_free_field((30, 40), 2)
    image[:, 20:] = smoother_along_rows(gaussian_free_field((30, 40), 3), 1.0)[:, 20:]
    image += np.random.default_rng(1).normal(0, 0.005, image.shape)
    bank = PSFBank.from_spec(BANK)
    grid = PatchGrid.for_image(image.shape, (9, 9), step=4)
    cache = DecompositionCache(disk=False)
    prior = LocalSmoothness(0.3, price=0.02)  # nats per pixel difference
    members = [score_grid(image, bank, grid, scene_blur=m, cache=cache) for m in prior.members]
    family = score_grid(image, bank, grid, scene_blur=prior, cache=cache)
    priced = np.stack([s.cost + 2 * 0.02 * q for s, q in
                       zip(members, prior.member_exponents, strict=True)])
    np.testing.assert_allclose(family.cost, priced.min(axis=0), rtol=0, atol=1e-14)
    chosen = priced.argmin(axis=0)
    np.testing.assert_array_equal(family.member, chosen)
    assert 0 < np.mean(chosen > 0) < 1  # some patches and PSFs each way
    for name in ("log_alpha", "residual"):
        expected = np.take_along_axis(np.stack([getattr(s, name) for s in members]),
                                      chosen[None], axis=0)[0]
        np.testing.assert_array_equal(getattr(family, name), expected)
    assert family.scene_blur == prior
    priceless = score_grid(image, bank, grid, scene_blur=LocalSmoothness(0.3, price=1e9),
                           cache=cache)
    np.testing.assert_array_equal(priceless.cost, members[0].cost)


def smoother_along_rows(field, exponent):
    """``field`` with its spectrum along the rows multiplied by the members' power law."""
    omega = 2 * np.pi * fft.fftfreq(field.shape[1])
    floor = 4 * np.sin(np.pi * 0.1) ** 2
    amplitude = ((4 * np.sin(omega / 2) ** 2 + floor) / floor) ** (-exponent / 2)
    out = fft.ifft2(fft.fft2(field) * amplitude[None, :]).real
    return (out - out.min()) / np.ptp(out)


@pytest.fixture(scope="module")
def three_thirds():
    """A scene of the paper's prior: its left third static, its middle third static and
    smoother along the rows (the members' power law, exponent 1), its right third moving
    5 px horizontally; noise 0.005."""
    bank = PSFBank.from_spec(BANK)
    scene = gaussian_free_field((96, 240), 0)
    scene[:, 80:160] = smoother_along_rows(gaussian_free_field((96, 240), 1), 1.0)[:, 80:160]
    labels = np.zeros(scene.shape, dtype=np.int64)
    labels[:, 160:] = 2
    image, truth = simulate(scene, bank, labels=labels, noise=0.005, seed=0)
    return image, truth, bank, DecompositionCache(disk=False)


def three_thirds_moving():
    """The scene of ``three_thirds`` moving 5 px horizontally everywhere."""
    bank = PSFBank.from_spec(BANK)
    scene = gaussian_free_field((96, 240), 0)
    image, truth = simulate(scene, bank, labels=np.full(scene.shape, 2), noise=0.005, seed=0)
    return image, truth, bank, DecompositionCache(disk=False)


def shares(bmap, truth):
    """'No motion' on the static thirds, the true label on the moving one."""
    true = patch_truth(truth, bmap.grid)
    cols = bmap.grid.centres()[1][None, :]
    where = bmap.estimated if bmap.regularization is None else np.ones(true.shape, bool)
    left, middle = (true == 0) & where & (cols < 80), (true == 0) & where & (cols > 80)
    moving = (true == 2) & where
    return (np.mean(bmap.label[left] == 0), np.mean(bmap.label[middle] == 0),
            np.mean(bmap.label[moving] == 2))


def test_a_static_texture_smoother_along_its_rows_reads_static(three_thirds):
    image, truth, bank, cache = three_thirds
    options = {"patch": 25, "step": 8, "cache": cache}
    plain = identify(image, bank, **options)
    free = identify(image, bank, local_smoothness=0.0, **options)
    priced = identify(image, bank, local_smoothness=10 / 624, **options)  # 10 nats a patch
    left, middle, moving = shares(plain, truth)
    # the paper's prior reads the smoother texture as a horizontal motion ...
    assert middle < 0.2 and left > 0.9 and moving > 0.9
    # ... a free choice of smoothness as static, and a 5 px motion stays a motion
    assert shares(free, truth)[1] > 0.9 and shares(free, truth)[2] > 0.9
    assert shares(priced, truth)[1] > middle + 0.4  # a price keeps part of them moving
    # the member each patch took: the scene's smoothness fitted per patch
    axes = np.array([-1 if a is None else a for a in priced.scene_blur.member_axes])
    cols = priced.grid.centres()[1][None, :] + np.zeros(priced.grid.shape)
    member = priced.prior_member
    estimated = priced.estimated
    assert np.all(member[estimated] >= 0) and np.all(member[~estimated] == -1)
    assert np.mean(member[estimated & (cols < 70)] == 0) > 0.9  # the paper's texture: base
    assert np.mean(axes[member[estimated & (cols > 90) & (cols < 150)]] == 1) > 0.5
    assert np.mean(member[estimated & (cols > 170)] == 0) > 0.8  # the motion: base
    assert np.all(plain.prior_member == -1) and plain.scores.member is None
    prior = no_blur_prior(bank, 0.7)
    regularised = [shares(regularize(m, image=image, label_prior=prior), truth)
                   for m in (plain, priced)]
    assert regularised[1][1] > 0.9 > regularised[0][1] + 0.5
    assert min(regularised[1][0], regularised[1][2]) > 0.9


def test_the_map_keeps_its_local_smoothness(three_thirds, tmp_path, monkeypatch):
    image, truth, bank, cache = three_thirds
    bmap = identify(image, bank, patch=25, step=8, scene_blur="sharpest",
                    local_smoothness=True, cache=cache)
    assert isinstance(bmap.scene_blur, LocalSmoothness)
    assert isinstance(bmap.scene_blur.base, SceneSpectrum)  # the measured spectrum
    assert bmap.scene_blur.price == SMOOTHNESS_PRICE
    bmap.save(tmp_path / "map.npz")
    back = BlurMap.load(tmp_path / "map.npz")
    assert back == bmap
    np.testing.assert_array_equal(back.prior_member, bmap.prior_member)
    assert (bmap.prior_member[bmap.estimated] >= 0).all()
    if importlib.util.find_spec("zarr"):
        bmap.to_zarr(tmp_path / "map.zarr")
        zarr_back = BlurMap.from_zarr(tmp_path / "map.zarr")
        assert zarr_back.scene_blur == bmap.scene_blur
        np.testing.assert_array_equal(zarr_back.scores.member, bmap.scores.member)
    # the outlines score their smaller windows under the same family, in memory (a prior
    # measured on this image)
    priors = []

    def recorded(*args, **kwargs):
        priors.append(kwargs["scene_blur"])
        return identify(*args, **kwargs)

    monkeypatch.setattr(outlines, "identify", recorded)
    refine_outlines(bmap, image, cache=tmp_path / "cache")
    assert priors and all(prior == bmap.scene_blur for prior in priors)
    assert not list((tmp_path / "cache").glob("*.npz"))


@pytest.mark.parametrize("options, error, match", [
    ({"local_smoothness": -1.0}, ValueError, "price must be >= 0"),
    ({"local_smoothness": "yes"}, TypeError, "a bool or a price"),
    ({"local_smoothness": True, "scene_blur": LocalSmoothness(0.0)}, ValueError, "once"),
])
def test_bad_local_smoothness_is_refused(options, error, match):
    image = np.random.default_rng(0).random((40, 40))
    with pytest.raises(error, match=match):
        identify(image, PSFBank.from_spec(BANK), patch=15, cache=False, **options)


@pytest.mark.parametrize("given", ["price", "family"])
def test_several_scales_under_a_family(tmp_path, given):
    # an 8-bit image with a defocus bank takes several scales by default, a family too
    scene = gaussian_free_field((96, 96), 8)
    scene[:, 48:] = ndimage.gaussian_filter(scene, 2.0)[:, 48:]  # read at scale 2 (15 px)
    image = (np.clip(scene + np.random.default_rng(9).normal(0, 0.005, scene.shape), 0, 1)
             * 255).astype(np.uint8)
    bank = PSFBank.gaussian([0.5, 1.0, 2.0, 4.0, 8.0])
    cache = DecompositionCache(disk=False)
    options = {"patch": 15, "step": 8, "cache": cache}
    prior = ({"local_smoothness": 10 / 624} if given == "price" else
             {"scene_blur": LocalSmoothness(0.0, exponents=(1.0,), price=10 / 624, knee=0.2)})
    family = identify(image, bank, **prior, **options)
    plain = identify(image, bank, **options)
    assert family.settings["scales"] == plain.settings["scales"] and len(
        plain.settings["scales"]) > 1
    assert isinstance(family.scene_blur, LocalSmoothness)
    coarse = (family.scale > 1) & (plain.scale == family.scale)
    assert coarse.sum() >= 5  # patches the coarse scales decided, in both maps
    assert np.all(family.scores.member[:, coarse] >= 0)
    assert family.scene_blur.price == 10 / 624
    assert family.scores.member.max() == len(family.scene_blur.members) - 1  # 3 or 5
    assert np.all(family.cost[:, coarse] <= plain.cost[:, coarse] + 1e-12)
    assert (family.cost[:, coarse] < plain.cost[:, coarse] - 1e-6).any()
    priceless = identify(image, bank, local_smoothness=1e9, **options)  # the base everywhere
    np.testing.assert_array_equal(priceless.label, plain.label)
    np.testing.assert_array_equal(priceless.scale, plain.scale)
    np.testing.assert_allclose(priceless.cost, plain.cost, rtol=0, atol=1e-12, equal_nan=True)
    family.save(tmp_path / "map.npz")
    assert BlurMap.load(tmp_path / "map.npz") == family


def test_one_row_patches_and_profiles_take_the_base():
    image = np.random.default_rng(2).random((6, 60))
    bank = PSFBank.motion([1, 3])
    grid = PatchGrid.for_image(image.shape, (1, 20), step=(1, 10))
    prior = LocalSmoothness(0.0, price=0.0)  # free: any member would win somewhere
    assert prior.scored_on((1,)) == [0] and prior.scored_on((0, 1)) == [0, 1, 2, 3, 4]
    family = score_grid(image, bank, grid, scene_blur=prior, cache=False)
    base = score_grid(image, bank, grid, cache=False)
    np.testing.assert_array_equal(family.cost, base.cost)
    assert family.timings["modes_total"] == len(bank) * 19
    spectrum = SceneSpectrum(np.random.default_rng(3).uniform(0.5, 2, (6, 6)))
    assert LocalSmoothness(spectrum).along(0.3) == spectrum.along(0.3)
    assert LocalSmoothness(0.4).along(0.3) == 0.4


def test_a_wide_scene_blur_has_members_too():
    prior = LocalSmoothness(8.0)
    assert all(np.all(m.ratio > 0) for m in prior.members[1:])


def test_sharpest_with_too_few_sharp_patches_keeps_the_pilots_blur_in_a_family():
    # every patch moves: no sharp patch to measure a spectrum on
    image, truth, bank, cache = three_thirds_moving()
    bmap = identify(image, bank, patch=25, step=8, scene_blur="sharpest",
                    local_smoothness=True, cache=cache)
    assert isinstance(bmap.scene_blur, LocalSmoothness)
    assert not isinstance(bmap.scene_blur.base, SceneSpectrum)
    assert bmap.timings["sharp_patches"] < MIN_SHARP_PATCHES


@pytest.mark.parametrize("options", [
    {"exponents": ()}, {"exponents": (0.5, -1.0)}, {"price": np.nan}, {"knee": 0.5},
    {"knee": 0.0}])
def test_bad_members_are_refused(options):
    with pytest.raises(ValueError):
        LocalSmoothness(0.0, **options)


@pytest.mark.parametrize("chunks", [(96, 120), (41, 37)])
def test_a_dask_image_gives_the_in_memory_map_under_local_smoothness(three_thirds, chunks):
    da = pytest.importorskip("dask.array")
    image, _, bank, cache = three_thirds
    image = image[:, 40:200]
    options = {"patch": 25, "step": 8, "local_smoothness": 10 / 624, "scene_blur": 0.3}
    eager = identify(image, bank, cache=cache, **options)
    lazy = identify(da.from_array(image, chunks=chunks), bank, cache=cache, **options)
    assert lazy.scene_blur == eager.scene_blur == LocalSmoothness(0.3, price=10 / 624)
    np.testing.assert_array_equal(lazy.label, eager.label)
    np.testing.assert_array_equal(lazy.ambiguous, eager.ambiguous)
    np.testing.assert_allclose(lazy.cost, eager.cost, atol=1e-10, equal_nan=True)
    np.testing.assert_allclose(lazy.posterior, eager.posterior, atol=1e-9, equal_nan=True)
    assert 0.1 < np.mean(eager.label[eager.estimated] == 0) < 0.9  # static and moving
    np.testing.assert_array_equal(lazy.scores.member, eager.scores.member)


def test_cli_local_smoothness(three_thirds, tmp_path):
    image, _, _, _ = three_thirds
    # 15 x 15 patches: every run makes its decompositions (--no-cache)
    common = identify_args(tmp_path, image[:, :120], BANK, patch="15", step="8")
    out = tmp_path / "out"
    assert main([*common, "--local-smoothness", "--out", str(out)]) == 0
    bmap = BlurMap.load(out / "blurmap.npz")
    assert isinstance(bmap.scene_blur, LocalSmoothness)
    counts = json.loads((out / "summary.json").read_text())["counts"]["per_prior_member"]
    assert list(counts) == ["0: the prior", "1: smoother along the columns, q = 0.5",
                            "2: smoother along the columns, q = 1",
                            "3: smoother along the rows, q = 0.5",
                            "4: smoother along the rows, q = 1"]
    assert sum(counts.values()) == bmap.estimated.sum()
    assert np.array_equal([counts[k] for k in counts], np.bincount(
        bmap.prior_member[bmap.estimated], minlength=5))
    assert (out / "smoothness.png").is_file()
    record = json.loads((out / "summary.json").read_text())["settings"]["scene_blur"]
    assert record == {"base": 0.0, "local smoothness": {
        "price": SMOOTHNESS_PRICE, "knee": 0.1, "exponents": [0.5, 1.0]}}
    regularised = tmp_path / "regularised"  # several scales, regularised
    assert main([*common, "--local-smoothness", "--scales", "1,2", "--regularize", "--out",
                 str(regularised)]) == 0
    assert (regularised / "smoothness.png").is_file()
    counts = json.loads((regularised / "summary.json").read_text())["counts"]
    smooth = BlurMap.load(regularised / "blurmap.npz")
    assert smooth.settings["scales"] == [1, 2]
    assert sum(counts["per_prior_member"].values()) == smooth.scores.scored.sum()
    colour = identify_args(tmp_path, np.repeat(image[:, :120, None], 3, axis=-1), BANK,
                           name="colour.npy", patch="15", step="8")
    joint = tmp_path / "joint"
    assert main([*colour, "--channels", "joint", "--scene-blur", "sharpest",
                 "--local-smoothness", "--out", str(joint)]) == 0
    record = json.loads((joint / "summary.json").read_text())["settings"]
    assert record["scene_blur"]["base"] == {"spectrum": [15, 15]}
    assert record["channels"] == "joint"


def test_joint_channels_share_each_patchs_member():
    # one channel smoother along its rows, one along its columns: each alone would take
    # its own member; jointly a patch takes one, its price counted once on the mean cost
    along_rows = smoother_along_rows(gaussian_free_field((40, 40), 4), 1.0)
    along_cols = smoother_along_rows(gaussian_free_field((40, 40), 5), 1.0).T
    noise = np.random.default_rng(6).normal(0, 0.005, (3, 40, 40))
    channels = [along_rows + noise[0], along_cols + noise[1],
                gaussian_free_field((40, 40), 7) + noise[2]]
    bank = PSFBank.from_spec(BANK)
    grid = PatchGrid.for_image((40, 40), (9, 9), step=4)
    cache = DecompositionCache(disk=False)
    prior = LocalSmoothness(0.3, price=0.02)
    member_costs = np.stack([np.mean([score_grid(c, bank, grid, scene_blur=m, cache=cache).cost
                                      for c in channels], axis=0) for m in prior.members])
    priced = member_costs + 2 * 0.02 * np.array(prior.member_exponents)[:, None, None, None]
    joint = score_joint(channels, bank, grid, np.ones(grid.shape, bool), method="exact",
                        search=AlphaSearch(), execution=Execution(), cache=cache,
                        scene_blur=prior)
    np.testing.assert_allclose(joint.cost, priced.min(axis=0), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(joint.member, priced.argmin(axis=0))
    assert joint.timings["channels"] == 3  # counted once, not once per member
    with pytest.raises(ValueError, match="score_joint"):
        joint_scores([score_grid(c, bank, grid, scene_blur=prior, cache=cache)
                      for c in channels])
    assert joint.scene_blur == prior
    each_its_own = np.mean([score_grid(c, bank, grid, scene_blur=prior, cache=cache).cost
                            for c in channels], axis=0)
    assert np.all(joint.cost >= each_its_own - 1e-14)
    assert np.mean(joint.cost > each_its_own + 1e-9) > 0.2  # the channels disagree there
    image = np.stack(channels, axis=-1)
    bmap = identify(image, bank, patch=9, step=4, channel_axis=-1, channels="joint",
                    local_smoothness=0.02, scene_blur=0.3, score_all=True, cache=cache)
    np.testing.assert_allclose(bmap.scores.cost, joint.cost, rtol=0, atol=1e-14)


def test_sharpest_on_joint_channels_of_a_grey_scene_is_the_grey_map(three_thirds):
    image, _, bank, cache = three_thirds
    rgb = np.repeat(image[:, :120, None], 3, axis=-1)
    grey = as_float_image(rgb, channel_axis=-1)  # what the texture test and the pilot read
    options = {"patch": 15, "step": 8, "scene_blur": "sharpest", "local_smoothness": True,
               "cache": cache}
    joint = identify(rgb, bank, channel_axis=-1, channels="joint", **options)
    alone = identify(grey, bank, **options)
    assert isinstance(joint.scene_blur.base, SceneSpectrum)
    np.testing.assert_allclose(joint.scene_blur.base.ratio, alone.scene_blur.base.ratio,
                               rtol=1e-9)
    np.testing.assert_array_equal(joint.label, alone.label)
    np.testing.assert_allclose(joint.cost, alone.cost, rtol=0, atol=1e-9, equal_nan=True)


@pytest.mark.parametrize("damage, match", [
    (lambda data: {**data, "member": data["member"] + 5}, "member must lie"),
    (lambda data: {**data, "member": np.maximum(data["member"], 0)}, "no cost"),
    (lambda data: {**data, "member": data["member"][:1]}, "member must be integers"),
    (lambda data: {**{k: v for k, v in data.items() if k != "local_smoothness"},
                   "member": data["member"]}, "local smoothness"),
])
def test_a_damaged_member_array_is_one_line(tmp_path, damage, match):
    image = np.random.default_rng(0).random((40, 40))
    some = np.ones((4, 4), bool)
    some[0] = False  # a row of patches left unscored: no cost, no member
    bmap = identify(image, PSFBank.from_spec(BANK), patch=15, step=8, local_smoothness=0.0,
                    mask=some, cache=False)
    assert (bmap.scores.member[:, 0] == -1).all() and (bmap.scores.member[:, 1:] >= 0).all()
    bmap.save(tmp_path / "map.npz")
    with np.load(tmp_path / "map.npz") as stored:
        np.savez(tmp_path / "bad.npz", **damage(dict(stored)))
    with pytest.raises(ValueError, match=match):
        BlurMap.load(tmp_path / "bad.npz")


def test_the_pictures_name_the_member_and_need_it():
    from blurmap.plot import member_names, patch_figure, smoothness_figure

    image = np.random.default_rng(0).random((40, 40))
    plain = identify(image, PSFBank.from_spec(BANK), patch=15, step=8, cache=False)
    with pytest.raises(ValueError, match="local_smoothness"):
        smoothness_figure(plain)
    assert "; prior" not in patch_figure(plain, image, 20, 20).axes[1].get_title()
    family = identify(image, PSFBank.from_spec(BANK), patch=15, step=8, local_smoothness=0.0,
                      cache=False)
    i, j = family.grid.nearest_patch(20, 20)
    name = member_names(family.scene_blur)[family.prior_member[i, j]]
    assert f"; prior {name}" in patch_figure(family, image, 20, 20).axes[1].get_title()
