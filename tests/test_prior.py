"""The prior's scene blur: exact against a dense evaluation, fitted per image, recorded."""

import json

import numpy as np
import pytest
from scipy import fft, ndimage, signal

from blurmap import BlurMap, DecompositionCache, PSFBank, identify
from blurmap.bank import gaussian_psf
from blurmap.cli import main
from blurmap.engine import SceneSpectrum, decompose, log_gl_grid, prior_axes
from blurmap.prior import (
    MIN_SHARP_PATCHES,
    SCENE_BLURS,
    fit_patch_shape,
    fit_scene_blur,
    scene_spectrum,
)
from blurmap.simulation import patch_truth, simulate
from cli_runs import identify_args
from test_engine import convolution_matrix, difference_operator


def dct_basis(m):
    """Orthonormal DCT-II basis vectors (columns) of length ``m``, built from unit vectors."""
    return fft.dct(np.eye(m), type=2, norm="ortho", axis=0).T


def scene_blur_spectrum(grid_shape, axes, scene_blur, power):
    """``Phi diag((lambda exp(s^2 omega^2))^power) Phi^T`` built densely (0 on the null
    space): the prior precision (power 1) or covariance (-1). The eigenbasis of ``D^T D`` is
    checked and each mode's frequency read off its eigenvalue. A table ``scene_blur`` of the
    grid's shape is ``1 / r`` of each mode instead of ``exp(s^2 omega^2)``."""
    laplacian = difference_operator(grid_shape, axes).T @ difference_operator(grid_shape, axes)
    bases = [dct_basis(m) if a in axes else np.eye(m) for a, m in enumerate(grid_shape)]
    phi = np.kron(bases[0], bases[1])
    eigenvalues = np.diag(phi.T @ laplacian @ phi)
    assert np.allclose(phi.T @ laplacian @ phi, np.diag(eigenvalues), atol=1e-10)
    squared = np.zeros(grid_shape)
    for axis in axes:
        m = grid_shape[axis]
        per_axis = 2 - 2 * np.cos(np.pi * np.arange(m) / m)  # eigenvalues along the axis
        omega = np.arccos(1 - per_axis / 2)
        shape = [1, 1]
        shape[axis] = m
        squared = squared + (omega ** 2).reshape(shape)
    if np.ndim(scene_blur) == 2:
        spectrum = eigenvalues / np.asarray(scene_blur).ravel()
    else:
        spectrum = eigenvalues * np.exp(scene_blur ** 2 * squared.ravel())
    null = eigenvalues < 1e-12
    spectrum = np.where(null, 0.0, np.where(null, 1.0, spectrum) ** power)
    return phi @ np.diag(spectrum) @ phi.T


def dense_log_gl(y, psf, patch_shape, log_alpha, scene_blur, *, form):
    """log GL from explicit matrices: the paper's precision form, ``I - B`` with
    ``B = H (H^T H + alpha R_s)^-1 H^T``, or (stable where ``R_s`` is ill-conditioned) the
    covariance form, ``Q^T (I - B) Q = (I + Q^T H C_s H^T Q / alpha)^-1``."""
    h, grid = convolution_matrix(psf, patch_shape)
    axes = prior_axes(patch_shape)
    n = len(y)
    ones = np.ones(n) / np.sqrt(n)
    complement = np.linalg.svd(np.eye(n) - np.outer(ones, ones))[0][:, : n - 1]
    alpha = np.exp(log_alpha)
    if form == "precision":
        precision = scene_blur_spectrum(grid, axes, scene_blur, 1)
        b = h @ np.linalg.solve(h.T @ h + alpha * precision, h.T)
        reduced = complement.T @ (np.eye(n) - b) @ complement
    else:
        covariance = complement.T @ h @ scene_blur_spectrum(grid, axes, scene_blur, -1) \
            @ h.T @ complement
        reduced = np.linalg.inv(np.eye(n - 1) + covariance / alpha)
    z = complement.T @ y
    return np.log(z @ reduced @ z) - np.log(np.linalg.eigvalsh(reduced)).mean()


@pytest.mark.parametrize("patch_shape, psf", [
    ((4, 5), gaussian_psf(0.8)),
    ((1, 9), np.ones((1, 3)) / 3),
    ((5, 1), np.array([[0.2], [0.5], [0.3]])),
])
@pytest.mark.parametrize("scene_blur", [0.0, 0.6, 1.3])
def test_scene_blur_prior_matches_the_dense_formula(patch_shape, psf, scene_blur):
    rng = np.random.default_rng(3)
    y = rng.normal(size=patch_shape[0] * patch_shape[1])
    d = decompose(psf, patch_shape, scene_blur=scene_blur)
    # R_s = R exp(s^2 Omega^2) grows to e^33 at s = 1.3: its dense solve loses digits there
    forms = ("precision", "covariance") if scene_blur < 1 else ("covariance",)
    for log_alpha in (-6.0, -1.0, 2.0):
        engine, _ = log_gl_grid((y @ d.basis)[None] ** 2, d.g, np.array([log_alpha]))
        for form in forms:
            assert engine[0, 0] == pytest.approx(
                dense_log_gl(y, psf, patch_shape, log_alpha, scene_blur, form=form), abs=1e-8)


@pytest.mark.parametrize("patch_shape, psf", [
    ((4, 5), gaussian_psf(0.8)), ((5, 4), np.ones((1, 3)) / 3)])
def test_a_scene_spectrum_matches_the_dense_formula(patch_shape, psf):
    rng = np.random.default_rng(4)
    grid = (patch_shape[0] + psf.shape[0] - 1, patch_shape[1] + psf.shape[1] - 1)
    spectrum = SceneSpectrum(rng.uniform(0.2, 2.0, size=grid))  # read at its own nodes
    y = rng.normal(size=patch_shape[0] * patch_shape[1])
    d = decompose(psf, patch_shape, scene_blur=spectrum)
    for log_alpha in (-6.0, -1.0, 2.0):
        engine, _ = log_gl_grid((y @ d.basis)[None] ** 2, d.g, np.array([log_alpha]))
        for form in ("precision", "covariance"):
            assert engine[0, 0] == pytest.approx(dense_log_gl(
                y, psf, patch_shape, log_alpha, spectrum.ratio, form=form), abs=1e-8)


def test_a_scene_spectrum_of_a_scene_blur_is_that_scene_blur():
    omega = [np.pi * np.arange(n) / n for n in (30, 24)]
    table = np.exp(-0.7 ** 2 * (omega[0][:, None] ** 2 + omega[1][None, :] ** 2))
    psf = gaussian_psf(1.0)
    by_table = decompose(psf, (7, 7), scene_blur=SceneSpectrum(table))
    by_blur = decompose(psf, (7, 7), scene_blur=0.7)
    # the same prior up to the interpolation between the table's frequencies (and a scale)
    ratio = by_table.g[1:] / by_blur.g[1:]
    assert np.ptp(np.log(ratio)) < 0.1
    flat = decompose(psf, (7, 7), scene_blur=SceneSpectrum(np.full((4, 4), 2.0)))
    np.testing.assert_allclose(flat.g, decompose(psf, (7, 7)).g, atol=1e-10)


def test_a_scene_spectrum_is_checked_compared_and_named_in_the_cache():
    table = np.random.default_rng(0).uniform(1, 2, size=(6, 6))
    a, b = SceneSpectrum(table), SceneSpectrum(table.copy())
    assert a == b and hash(a) == hash(b)
    assert SceneSpectrum(4 * table) == a  # the scale is alpha's (kept to a power of two)
    rng = np.random.default_rng(1)
    for _ in range(200):  # a table read back from a file is the same prior
        spectrum = SceneSpectrum(rng.uniform(0.1, 3.0, size=(6, 7)))
        assert SceneSpectrum(spectrum.ratio) == spectrum
    assert a != SceneSpectrum(table.T) and a != 0.0
    key = DecompositionCache.key
    psf = gaussian_psf(1.0)
    assert key(psf, (6, 6), "exact", a) == key(psf, (6, 6), "exact", b)
    assert key(psf, (6, 6), "exact", a) not in {key(psf, (6, 6), "exact", SceneSpectrum(
        table.T)), key(psf, (6, 6), "exact"), key(psf, (6, 6), "exact", 0.5)}
    for bad in (np.ones(5), np.ones((1, 5)), -table, table * np.nan):
        with pytest.raises(ValueError, match="scene spectrum"):
            SceneSpectrum(bad)


def test_no_scene_blur_is_the_papers_prior_and_keeps_its_cache_names():
    psf = gaussian_psf(1.0)
    plain, zero = decompose(psf, (6, 6)), decompose(psf, (6, 6), scene_blur=0.0)
    assert np.array_equal(plain.g, zero.g) and np.array_equal(plain.basis, zero.basis)
    key = DecompositionCache.key
    assert key(psf, (6, 6), "exact") == key(psf, (6, 6), "exact", 0.0)
    assert key(psf, (6, 6), "exact", 0.5) != key(psf, (6, 6), "exact")
    assert key(psf, (6, 6), "exact", 0.5) != key(psf, (6, 6), "fourier", 0.5)


def test_periodic_route_takes_the_scene_blur():
    psf = np.ones((1, 3)) / 3
    sharp, smooth = (decompose(psf, (1, 12), method="fourier", scene_blur=s) for s in (0, 1))
    # the prior's spectrum falls: the scene's high frequencies, and so g, shrink
    assert smooth.g.sum() < sharp.g.sum()
    assert np.allclose(smooth.basis.sum(axis=0), 0)


@pytest.mark.parametrize("bad", [-0.1, np.nan, np.inf])
def test_bad_scene_blur_is_refused(bad):
    with pytest.raises(ValueError, match="scene_blur"):
        decompose(np.ones((1, 2)) / 2, (1, 8), scene_blur=bad)


def test_identify_refuses_an_unknown_scene_blur_before_any_work():
    image = np.random.default_rng(0).random((8, 40))
    with pytest.raises(ValueError, match="'auto'"):
        identify(image, PSFBank.motion([1, 2]), patch=(1, 20), scene_blur="fast", cache=False)
    with pytest.raises(ValueError, match="no-blur PSF"):
        identify(image, PSFBank.motion([2, 3]), patch=(1, 20), scene_blur="sharpest",
                 cache=False)
    with pytest.raises(ValueError, match="2-D patches"):
        identify(image, PSFBank.motion([1, 2]), patch=(1, 20), scene_blur="sharpest",
                 cache=False)
    with pytest.raises(TypeError, match="scene_blur"):
        identify(image, PSFBank.motion([1, 2]), patch=(1, 20), scene_blur=[1], cache=False)


def smooth_scene(shape, scene_blur, seed=0):
    """Rows drawn from the paper's 1-D prior (independent random walks), blurred along the
    rows by a Gaussian of ``scene_blur`` px: the scene a 1-row patch's prior with that scene
    blur describes."""
    rows = np.cumsum(np.random.default_rng(seed).normal(size=shape), axis=1)
    if scene_blur > 0:
        rows = ndimage.gaussian_filter1d(rows, scene_blur, axis=1, mode="nearest")
    return rows


def observed(scene, psf, seed=0):
    """``scene`` blurred by ``psf`` (valid), with white noise of a third of the scene's
    step."""
    image = signal.convolve2d(scene, psf, mode="valid")
    return image + 0.3 * np.random.default_rng(seed + 100).normal(size=image.shape)


@pytest.mark.parametrize("truth", [0.0, 0.8])
def test_the_fit_finds_the_scene_blur_of_the_scene(truth):
    bank = PSFBank.motion([1, 3, 5])
    image = observed(smooth_scene((150, 150), truth), bank[1])
    fit = fit_scene_blur(image, bank, patch=(1, 31), cache=False)
    assert abs(fit.scene_blur - truth) <= 0.25
    assert fit.log_likelihood.max() == fit.log_likelihood[fit.candidates == fit.scene_blur]
    assert len(fit.candidates) < len(SCENE_BLURS)  # coarse to fine, not every candidate


def gaussian_free_field(shape, seed):
    """A 2-D scene from the paper's prior (spectrum 1 / lambda of the grid Laplacian, by
    periodic FFT), grey levels in [0, 1]."""
    rng = np.random.default_rng(seed)
    w1, w2 = np.meshgrid(*(2 * np.pi * fft.fftfreq(n) for n in shape), indexing="ij")
    laplacian = 4 - 2 * np.cos(w1) - 2 * np.cos(w2)
    laplacian[0, 0] = np.inf
    field = fft.ifft2(fft.fft2(rng.normal(size=shape)) / np.sqrt(laplacian)).real
    return (field - field.min()) / np.ptp(field)


def half_moving(scene_blur, seed=0):
    """A scene of the prior blurred by ``scene_blur`` px: the left half static, the right
    half moving 5 px horizontally; noise 0.005."""
    bank = PSFBank.from_spec("box:1,3,5")
    scene = ndimage.gaussian_filter(gaussian_free_field((96, 160), seed), scene_blur)
    labels = np.zeros(scene.shape, dtype=np.int64)
    labels[:, 80:] = 2
    return (*simulate(scene, bank, labels=labels, noise=0.005, seed=seed), bank)


def test_fitted_scene_blur_finds_the_static_half_again(tmp_path):
    image, truth, bank = half_moving(0.8)
    cache = DecompositionCache(disk=False)
    fitted = identify(image, bank, patch=15, step=8, scene_blur="auto", cache=cache)
    expected = fit_scene_blur(image, bank, patch=15, cache=cache).scene_blur
    assert fitted.scene_blur == expected and abs(expected - 0.8) <= 0.3
    assert identify(image, bank, patch=15, step=8, scene_blur=expected, cache=cache) == fitted
    plain = identify(image, bank, patch=15, step=8, cache=cache)
    assert plain.scene_blur == 0.0 and plain != fitted
    true = patch_truth(truth, plain.grid)
    static = (true == 0) & plain.estimated & fitted.estimated
    # the paper's prior explains the scene's own smoothness by a motion; the fitted one not
    assert np.mean(fitted.label[static] == 0) > np.mean(plain.label[static] == 0) + 0.3
    moving = (true == 2) & fitted.estimated
    assert np.mean(fitted.label[moving] == 2) > 0.6
    fitted.save(tmp_path / "map.npz")
    assert BlurMap.load(tmp_path / "map.npz").scene_blur == expected


def test_maps_of_earlier_versions_have_the_papers_prior(tmp_path):
    image = np.random.default_rng(0).random((8, 40))
    bmap = identify(image, PSFBank.motion([1, 2]), patch=(1, 20), cache=False)
    bmap.save(tmp_path / "map.npz")
    with np.load(tmp_path / "map.npz") as data:
        arrays = {k: data[k] for k in data.files if k != "scene_blur"}
    np.savez(tmp_path / "old.npz", **arrays)
    assert BlurMap.load(tmp_path / "old.npz").scene_blur == 0.0
    arrays["scene_blur"] = np.array([1.0, 2.0])
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="scene_blur"):
        BlurMap.load(tmp_path / "bad.npz")


def test_fit_needs_textured_patches_and_a_pixel_mask():
    image = np.random.default_rng(0).random((40, 40))
    bank = PSFBank.motion([1, 2])
    with pytest.raises(ValueError, match="no textured patch"):
        fit_scene_blur(image, bank, patch=(1, 20), mask=np.zeros(image.shape, bool),
                       cache=False)
    with pytest.raises(ValueError, match="pixel mask"):
        fit_scene_blur(image, bank, patch=(1, 20), mask=np.ones((3, 3), bool), cache=False)
    with pytest.raises(ValueError, match="scene_blur"):
        fit_scene_blur(image, bank, patch=(1, 20), candidates=[0.0, -1.0], cache=False)


def test_large_patches_are_fitted_on_small_ones():
    assert fit_patch_shape((25, 25)) == (15, 15)
    assert fit_patch_shape((15, 15)) == (15, 15)
    assert fit_patch_shape((1, 61)) == (1, 61)


def test_cli_scene_blur(tmp_path):
    image, _, _ = half_moving(0.8, seed=1)
    np.save(tmp_path / "scene.npy", image)
    out = tmp_path / "out"
    assert main(["identify", str(tmp_path / "scene.npy"), "--bank", "box:1,3,5", "--patch",
                 "15", "--scene-blur", "auto", "--no-cache", "--quiet", "--out",
                 str(out)]) == 0
    assert abs(BlurMap.load(out / "blurmap.npz").scene_blur - 0.8) <= 0.3
    assert main(["identify", str(tmp_path / "scene.npy"), "--bank", "box:1,3,5", "--patch",
                 "15", "--scene-blur", "-1", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad" / "blurmap.npz").exists()


# -- the spectrum of the sharpest patches ------------------------------------------------------

def test_the_spectrum_of_the_static_half_keeps_an_oriented_texture_static():
    # a scene of the prior seen through an anisotropic Gaussian (1.4 px along the rows, 0.3
    # across): no scene blur of one width fits it, and a horizontal motion explains it best
    bank = PSFBank.from_spec("box:1,3,5+box:3,5@90")
    scene = ndimage.gaussian_filter(gaussian_free_field((96, 160), 0), (0.3, 1.4))
    labels = np.zeros(scene.shape, dtype=np.int64)
    labels[:, 80:] = 2
    image, truth = simulate(scene, bank, labels=labels, noise=0.005, seed=0)
    cache = DecompositionCache(disk=False)
    # a pilot that reads the static half as sharp (its only PSF): its spectrum is measured
    static_half = np.zeros(image.shape, bool)
    static_half[:, :80] = True
    pilot = identify(image, PSFBank.from_spec("box:1"), patch=15, step=6, mask=static_half,
                     scene_blur="auto", cache=cache)
    fit = scene_spectrum(image, pilot)
    assert fit.pilot == pilot.scene_blur and fit.patches == pilot.estimated.sum() >= 20
    ratio = fit.scene_blur.ratio
    assert ratio[8, 1] > 10 * ratio[1, 8]  # smoother along the rows (axis 1) than across
    fitted = identify(image, bank, patch=15, step=6, scene_blur="auto", cache=cache)
    spectral = identify(image, bank, patch=15, step=6, scene_blur=fit.scene_blur, cache=cache)
    true = patch_truth(truth, fitted.grid)
    static = (true == 0) & fitted.estimated & spectral.estimated
    assert np.mean(spectral.label[static] == 0) > np.mean(fitted.label[static] == 0) + 0.5
    moving = (true == 2) & spectral.estimated
    assert np.mean(spectral.label[moving] == 2) > 0.6


def test_sharpest_measures_the_spectrum_on_its_pilots_sharp_patches(tmp_path):
    image, _, bank = half_moving(0.8)
    cache = DecompositionCache(disk=False)
    pilot = identify(image, bank, patch=15, step=8, scene_blur="auto", cache=cache)
    fit = scene_spectrum(image, pilot)
    assert fit.patches >= MIN_SHARP_PATCHES and isinstance(fit.scene_blur, SceneSpectrum)
    sharpest = identify(image, bank, patch=15, step=8, scene_blur="sharpest", cache=cache)
    assert sharpest.scene_blur == fit.scene_blur
    assert sharpest.timings["sharp_patches"] == fit.patches
    # a joint pilot's channels: the spectrum of their windows, not of the image's
    other = half_moving(0.3, seed=2)[0]
    assert scene_spectrum(image, pilot, channels=[other]) == scene_spectrum(other, pilot)
    assert scene_spectrum(image, pilot, channels=[image, other]).scene_blur not in (
        fit.scene_blur, scene_spectrum(other, pilot).scene_blur)
    with pytest.raises(ValueError, match="shape"):
        scene_spectrum(image, pilot, channels=[other[:, :40]])
    with pytest.raises(ValueError, match="shape"):
        scene_spectrum(image[:, :40], pilot, channels=[other])
    assert sharpest == identify(image, bank, patch=15, step=8, scene_blur=fit.scene_blur,
                                cache=cache)
    scaled = identify(image, bank, patch=15, step=8, scene_blur="sharpest", scales=(1, 2),
                      cache=cache)  # the coarse scale reads block means: its own prior
    assert isinstance(scaled.scene_blur, SceneSpectrum) and scaled.timings["sharp_patches"] > 0
    sharpest.save(tmp_path / "map.npz")
    loaded = BlurMap.load(tmp_path / "map.npz")
    assert loaded == sharpest and loaded.scene_blur == fit.scene_blur
    assert BlurMap.load(tmp_path / "map.npz").scene_blur != pilot.scene_blur
    # one image's own prior does not fill the disk cache; the pilot's decompositions do go
    disk = DecompositionCache(tmp_path / "cache")
    identify(image, bank, patch=15, step=8, scene_blur="sharpest", cache=disk)
    assert all(disk.path(disk.key(psf, (15, 15), "exact", pilot.scene_blur)).exists()
               for psf in bank)
    assert not any(disk.path(disk.key(psf, (15, 15), "exact", fit.scene_blur)).exists()
                   for psf in bank)


def test_too_few_sharp_patches_keep_the_pilots_prior():
    image, _, bank = half_moving(0.8, seed=1)
    moving = image[:, 80:]
    pilot = identify(moving, bank, patch=15, step=6, scene_blur="auto", cache=False)
    fit = scene_spectrum(moving, pilot)
    assert fit.patches < MIN_SHARP_PATCHES and fit.scene_blur == pilot.scene_blur
    with pytest.raises(ValueError, match="no-blur PSF"):
        scene_spectrum(image, identify(image, PSFBank.gaussian([1.0, 2.0]), patch=15, step=20,
                                       cache=False))
    with pytest.raises(ValueError, match="shape"):
        scene_spectrum(image, pilot)
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        scene_spectrum(moving, pilot, no_blur_prior=1.0)
    with pytest.raises(ValueError, match="2-D patches"):
        scene_spectrum(moving, identify(moving, bank, patch=(1, 20), cache=False))


def test_cli_sharpest_and_the_no_blur_prior(tmp_path):
    image, _, _ = half_moving(0.8, seed=1)
    out = tmp_path / "out"
    common = identify_args(tmp_path, image, "box:1,3,5", step="8")
    assert main([*common, "--scene-blur", "sharpest", "--regularize", "--no-blur-prior",
                 "0.5", "--out", str(out)]) == 0
    bmap = BlurMap.load(out / "blurmap.npz")
    assert isinstance(bmap.scene_blur, SceneSpectrum)
    assert bmap.regularization["label_prior"] == pytest.approx([0.5, 0.25, 0.25])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["scene_blur"] == {"spectrum": list(bmap.scene_blur.ratio.shape)}
    assert main(["regularize", str(out), "--no-blur-prior", "0.8", "--out",
                 str(tmp_path / "again")]) == 0
    again = BlurMap.load(tmp_path / "again" / "blurmap.npz")
    assert again.regularization["label_prior"] == pytest.approx([0.8, 0.1, 0.1])
    assert (again.label == 0).sum() >= (bmap.label == 0).sum()
    for bad in (["--regularize", "--no-blur-prior", "1.5"], ["--no-blur-prior", "0.5"]):
        assert main([*common, *bad, "--out", str(tmp_path / "bad")]) == 2
    assert main(["identify", str(tmp_path / "scene.npy"), "--bank", "box:2,3", "--patch",
                 "15", "--scene-blur", "sharpest", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()
    # a batch checks them once, before any image; a bare --patch N works there too
    frames = tmp_path / "frames"
    frames.mkdir()
    np.save(frames / "a.npy", image[:48, :64])
    batch = ["batch", str(frames / "*.npy"), "--patch", "15", "--no-cache", "--quiet",
             "--out", str(tmp_path / "batch")]
    assert main([*batch, "--bank", "box:1,3,5", "--no-blur-prior", "0.5"]) == 2
    assert main([*batch, "--bank", "box:2,3", "--scene-blur", "sharpest"]) == 2
    assert not (tmp_path / "batch").exists()
    assert main([*batch, "--bank", "box:1,3,5", "--step", "8"]) == 0
    assert (tmp_path / "batch" / "a" / "blurmap.npz").is_file()
