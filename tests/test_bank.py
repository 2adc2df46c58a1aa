"""PSF families, the bank container, the spec grammar and bank files."""

import numpy as np
import pytest
import tifffile
from scipy import io as scipy_io

from blurmap import PSFBank, thin_lens_blur_diameter
from blurmap.bank import disk_psf, gaussian_psf, motion_psf, rescale_aperture
from blurmap.datasets import coded_aperture_kernels_path, levin_coded_aperture


@pytest.mark.parametrize("length", [1, 2, 5, 10])
def test_integer_horizontal_motion_is_exactly_a_box(length):
    assert np.array_equal(motion_psf(length), np.ones((1, length)) / length)
    assert np.array_equal(motion_psf(length, 90), np.ones((length, 1)) / length)


def test_motion_is_continuous_in_length():
    a, b, c = motion_psf(2.5), motion_psf(2.0), motion_psf(3.0)
    assert a.shape == (1, 3)
    assert not np.allclose(a[:, :2], b) and not np.allclose(a, c)
    near = motion_psf(3.0 - 1e-6)
    assert np.abs(near - c).max() < 1e-5


@pytest.mark.parametrize("angle", [0, 17, 45, 90, 135, 200])
def test_motion_mass_lies_on_the_segment(angle):
    psf = motion_psf(7, angle)
    rows, cols = np.indices(psf.shape)
    centre_r, centre_c = (rows * psf).sum(), (cols * psf).sum()
    spread = ((rows - centre_r) ** 2 + (cols - centre_c) ** 2) * psf
    assert psf.sum() == pytest.approx(1.0)
    assert np.sqrt(spread.sum()) == pytest.approx(7 / np.sqrt(12), rel=0.1)


def test_gaussian_matches_its_sigma():
    psf = gaussian_psf(2.0)
    x = np.arange(psf.shape[1]) - psf.shape[1] // 2
    assert np.sqrt((psf.sum(axis=0) * x**2).sum()) == pytest.approx(np.sqrt(4 + 1 / 12), 1e-3)


def test_disk_area_grows_continuously_with_radius():
    small, large = disk_psf(2.0), disk_psf(2.05)
    assert small.shape == large.shape == (5, 5)
    assert 0 < np.abs(small - large).max() < 0.01
    assert disk_psf(3).max() == pytest.approx(1 / (np.pi * 9), rel=0.01)


def test_coded_aperture_is_continuous_in_diameter():
    _, mask = levin_coded_aperture()
    a, b = rescale_aperture(mask, 12.0, size=21), rescale_aperture(mask, 12.1, size=21)
    assert a.shape == (21, 21) and a.min() >= 0
    assert 0 < np.abs(a - b).max() < 0.01
    with pytest.raises(ValueError, match="does not fit"):
        rescale_aperture(mask, 30.0, size=21)


def test_thin_lens_blur_is_zero_in_focus_and_grows_away():
    d = thin_lens_blur_diameter([1.9, 2.4, 3.8], focal_length=0.035, f_number=3.2,
                                focus_distance=1.9, pixel_pitch=5e-6)
    assert d[0] == 0 and 0 < d[1] < d[2]
    with pytest.raises(ValueError, match="focus_distance must exceed"):
        thin_lens_blur_diameter(2.0, focal_length=0.05, f_number=2, focus_distance=0.04,
                                pixel_pitch=5e-6)


def test_bank_normalises_and_keeps_values():
    bank = PSFBank.from_arrays([np.ones((2, 3)), 2 * np.ones((3, 3))], values=[2.4, 2.5],
                               unit="m", name="cal")
    assert [p.sum() for p in bank] == pytest.approx([1.0, 1.0])
    assert bank.values.tolist() == [2.4, 2.5] and bank.unit == "m"


def test_joining_banks_mixes_families_and_rejects_unit_mismatch():
    both = PSFBank.motion([1, 2]) + PSFBank.motion([3], angle=90)
    assert len(both) == 3 and both[2].shape == (3, 1)
    with pytest.raises(ValueError, match="cannot join"):
        PSFBank.motion([1]) + PSFBank.from_arrays(np.ones((1, 3, 3)), unit="m")


@pytest.mark.parametrize(("psf", "message"), [
    (np.zeros((0, 3)), "empty"),
    (np.zeros((3, 3)), "all zero"),
    (np.array([[1.0, np.nan]]), "NaN"),
    (np.array([[1.0, -2.0]]), "non-positive sum"),
    (np.ones((2, 2, 2)), "2-D"),
])
def test_bad_psf_is_rejected(psf, message):
    with pytest.raises(ValueError, match=message):
        PSFBank([psf])


def test_non_numeric_psf_is_a_type_error():
    with pytest.raises(TypeError, match="numeric"):
        PSFBank([np.array([["a"]])])


@pytest.mark.parametrize(("spec", "values", "shape"), [
    ("box:1-10", list(range(1, 11)), (1, 10)),
    ("box:1-10@90", list(range(1, 11)), (10, 1)),
    ("box:2-8:0.5", list(np.arange(2, 8.01, 0.5)), (1, 8)),
    ("gaussian:0.5-3:0.5", [0.5, 1, 1.5, 2, 2.5, 3], (25, 25)),
    ("disk:1-6:0.5", list(np.arange(1, 6.01, 0.5)), (13, 13)),
    ("box:1,3,5", [1, 3, 5], (1, 5)),
])
def test_spec_grammar(spec, values, shape):
    bank = PSFBank.from_spec(spec)
    assert bank.values.tolist() == pytest.approx(values)
    assert bank[len(bank) - 1].shape == shape


def test_spec_joins_terms():
    bank = PSFBank.from_spec("box:1-10+box:2-10@90")
    assert len(bank) == 19 and bank[10].shape == (2, 1)


@pytest.mark.parametrize(("spec", "message"), [
    ("blob:1-3", "unknown bank spec 'blob:1-3'"), ("box:", "unknown bank spec"),
    ("box:3-1", "need a <= b and step > 0"), ("box:1-3:0", "need a <= b and step > 0"),
    ("gaussian:1@90", "only applies to box"), ("box:1-3@x", "unknown bank spec"),
    ("box:a-b", "bad range"),
    ("", "unknown bank spec ''"), ("box:0-3", "must be finite and positive"),
    ("missing.npz", "no such file")])
def test_unknown_spec_is_rejected(spec, message):
    with pytest.raises(ValueError, match=message):
        PSFBank.from_spec(spec)


def test_npz_round_trip_with_mixed_sizes(tmp_path):
    bank = PSFBank.motion([1, 2.5]) + PSFBank.motion([3], angle=90)
    bank.save(tmp_path / "bank.npz")
    loaded = PSFBank.load(tmp_path / "bank.npz")
    assert loaded == bank and loaded.descriptions == bank.descriptions


def test_npz_round_trip_with_equal_sizes(tmp_path):
    bank = PSFBank.gaussian([0.9, 1.0])
    bank.save(tmp_path / "bank.npz")
    with np.load(tmp_path / "bank.npz") as data:
        assert data["psfs"].shape == (2, 9, 9)
    assert PSFBank.load(tmp_path / "bank.npz") == bank


def test_tiff_stack_is_read_as_a_bank(tmp_path):
    stack = np.random.default_rng(0).random((4, 7, 7)).astype(np.float32)
    tifffile.imwrite(tmp_path / "bank.tif", stack, photometric="minisblack")
    bank = PSFBank.load(tmp_path / "bank.tif")
    assert len(bank) == 4
    np.testing.assert_allclose(bank[2], stack[2] / stack[2].sum(), rtol=1e-6)


def test_real_calibrated_cell_arrays_load_from_mat():
    bank = PSFBank.load(coded_aperture_kernels_path("recover_kernel.mat"))
    assert len(bank) == 8 and bank[0].shape == (15, 15) and bank.name == "mKers"
    bank = PSFBank.load(coded_aperture_kernels_path("FinalKernelResult.mat"))
    assert len(bank) == 10 and bank[0].shape == (11, 11)


def test_mat_3d_array_has_kernels_on_last_axis(tmp_path):
    kernels = np.random.default_rng(1).random((5, 6, 3))
    scipy_io.savemat(tmp_path / "k.mat", {"K": kernels})
    bank = PSFBank.load(tmp_path / "k.mat")
    assert len(bank) == 3 and bank[1].shape == (5, 6)
    np.testing.assert_allclose(bank[1], kernels[:, :, 1] / kernels[:, :, 1].sum())


def test_mat_without_kernels_is_rejected(tmp_path):
    scipy_io.savemat(tmp_path / "k.mat", {"x": np.ones(3)})
    with pytest.raises(ValueError, match="no cell array"):
        PSFBank.load(tmp_path / "k.mat")


@pytest.mark.parametrize(("name", "message"), [("missing.npz", "no such file"),
                                             ("bank.txt", "unsupported bank file"),
                                             ("missing.tif", "no such file"),
                                             ("missing.mat", "no such file")])
def test_unreadable_or_unsupported_bank_file(tmp_path, name, message):
    with pytest.raises(ValueError, match=message):
        PSFBank.load(tmp_path / name)


def test_families_follow_the_constructors_and_the_files(tmp_path):
    bank = PSFBank.motion([1, 2]) + PSFBank.motion([2], angle=90) + PSFBank.gaussian([1])
    assert bank.families == ("motion @ 0 deg",) * 2 + ("motion @ 90 deg", "gaussian")
    bank.save(tmp_path / "bank.npz")
    assert PSFBank.load(tmp_path / "bank.npz").families == bank.families
    assert PSFBank.from_arrays(np.ones((2, 3, 3)), name="cal").families == ("cal", "cal")


def test_damaged_bank_file_is_a_value_error(tmp_path):
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="cannot read"):
        PSFBank.load(tmp_path / "bad.npz")
