"""PSF banks calibrated from pairs of sharp and blurred images."""

import numpy as np
import pytest
from scipy import ndimage
from skimage import data

from blurmap import PSFBank
from blurmap.bank import disk_psf, gaussian_psf
from blurmap.calibrate import calibrate
from blurmap.cli import main
from blurmap.simulation import blur


def asymmetric_psf():
    """An L-shaped blur, its centroid on the centre (a calibration cannot tell a PSF's
    off-centre mass from a shift of the scene): tells a flipped estimate from the right one."""
    psf = np.zeros((9, 9))
    psf[4, 4:8] = 1.0
    psf[1:5, 4] = 1.0
    psf = ndimage.gaussian_filter(psf, 0.7)
    psf = ndimage.shift(psf, np.array([4.0, 4.0]) - ndimage.center_of_mass(psf), order=3)
    psf = np.clip(psf, 0, None)
    return psf / psf.sum()


def scene(seed=0):
    image = data.camera()[100:300, 100:300] / 255.0
    return np.roll(image, 37 * seed, axis=1)


def observed(sharp, psf, *, seed=0, gain=0.8, offset=0.05, noise=0.002):
    rng = np.random.default_rng(seed)
    return gain * blur(sharp, psf) + offset + noise * rng.normal(size=sharp.shape)


def test_an_asymmetric_psf_is_recovered_through_gain_offset_noise_and_a_shift():
    psf = asymmetric_psf()
    sharp = scene()
    blurred = observed(sharp, psf)
    shifted = ndimage.shift(sharp, (0.4, -0.7), order=3, mode="nearest")  # misregistered
    bank = calibrate(shifted, blurred, size=9)
    estimate = bank[0]
    assert estimate.shape == (9, 9) and estimate.sum() == pytest.approx(1.0)
    assert np.all(estimate >= 0)
    assert np.corrcoef(estimate.ravel(), psf.ravel())[0, 1] > 0.95
    flipped = psf[::-1, ::-1]
    assert np.abs(estimate - psf).sum() < 0.5 * np.abs(estimate - flipped).sum()
    unregistered = calibrate(shifted, blurred, size=9, register=False)[0]
    assert np.abs(estimate - psf).sum() < np.abs(unregistered - psf).sum()


def test_one_psf_per_depth_bin():
    sharp = scene()
    near, far = gaussian_psf(1.0), disk_psf(3.0)
    blurred = np.hstack([observed(sharp[:, :100], near), observed(sharp[:, 100:], far)])
    depth = np.hstack([np.full((200, 100), 1.0), np.full((200, 100), 3.0)])
    depth[:10] = 0  # no measurement
    bank = calibrate(sharp, blurred, depth=depth, bins=[0.5, 2.0, 4.0, 8.0], size=11,
                     register=False)
    assert bank.values.tolist() == [1.25, 3.0] and bank.unit == "m"  # 4..8 m: no pixel
    for estimate, truth in zip(bank, (near, far), strict=True):
        padded = np.zeros((11, 11))
        r0, c0 = (11 - truth.shape[0]) // 2, (11 - truth.shape[1]) // 2
        padded[r0:r0 + truth.shape[0], c0:c0 + truth.shape[1]] = truth
        assert np.corrcoef(estimate.ravel(), padded.ravel())[0, 1] > 0.9


def test_pairs_are_joint_evidence():
    psf = asymmetric_psf()
    sharps = [scene(seed) for seed in (0, 1)]
    blurreds = [observed(x, psf, seed=s, noise=0.02) for s, x in enumerate(sharps)]
    one = calibrate(sharps[0], blurreds[0], size=9, register=False)[0]
    both = calibrate(sharps, blurreds, size=9, register=False)[0]
    assert np.abs(both - psf).sum() < np.abs(one - psf).sum()


@pytest.mark.parametrize("kwargs, match", [
    ({"size": 8}, "odd"),
    ({"bins": [1.0, 2.0]}, "together"),
    ({"depth": np.ones((200, 200))}, "together"),
    ({"depth": np.ones((200, 200)), "bins": [2.0, 1.0]}, "increasing"),
    ({"depth": np.ones((200, 200)), "bins": [5.0, 6.0]}, "enough pixels"),
    ({"depth": np.ones((20, 20)), "bins": [0.5, 2.0]}, "shape"),
])
def test_bad_calibrations_are_refused(kwargs, match):
    sharp = scene()
    with pytest.raises(ValueError, match=match):
        calibrate(sharp, observed(sharp, gaussian_psf(1.0)), register=False, **kwargs)


def test_shapes_and_counts_must_match():
    sharp = scene()
    with pytest.raises(ValueError, match="differ in shape"):
        calibrate(sharp, sharp[:-1])
    with pytest.raises(ValueError, match="one of each"):
        calibrate([sharp, sharp], [sharp])


def test_cli_calibrate(tmp_path):
    import imageio.v3 as iio

    sharp = scene()
    blurred = observed(sharp, gaussian_psf(1.5), offset=0.0)
    iio.imwrite(tmp_path / "sharp.png", np.clip(sharp * 255, 0, 255).astype(np.uint8))
    iio.imwrite(tmp_path / "blurred.png", np.clip(blurred * 255, 0, 255).astype(np.uint8))
    depth = np.hstack([np.full((200, 100), 1000), np.full((200, 100), 3000)]).astype(np.uint16)
    iio.imwrite(tmp_path / "depth.png", depth)
    out = tmp_path / "bank.npz"
    assert main(["calibrate", str(tmp_path / "sharp.png"), str(tmp_path / "blurred.png"),
                 "--depth", str(tmp_path / "depth.png"), "--bins", "0.5-4:1.5",
                 "--size", "9", "--out", str(out)]) == 0
    bank = PSFBank.load(out)
    assert bank.values.tolist() == [1.25, 2.75] and bank.unit == "m"
    assert main(["calibrate", str(tmp_path / "sharp.png"), str(tmp_path / "blurred.png"),
                 "--bins", "0.5-4:1.5", "--out", str(tmp_path / "bad.npz")]) == 2
    assert not (tmp_path / "bad.npz").exists()
