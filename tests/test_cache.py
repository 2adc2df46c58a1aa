"""The decomposition cache: reuse, keys, damaged files."""

import numpy as np
import pytest

from blurmap import PSFBank, identify
from blurmap.cache import DecompositionCache, default_cache_dir, resolve_cache

PSF = np.ones((1, 3)) / 3


def test_second_read_comes_from_disk_and_is_identical(tmp_path):
    first = DecompositionCache(tmp_path).get(PSF, (1, 12), "exact")
    fresh = DecompositionCache(tmp_path)
    second = fresh.get(PSF, (1, 12), "exact")
    assert fresh.hits == 1 and fresh.misses == 0
    np.testing.assert_array_equal(first.basis, second.basis)
    np.testing.assert_array_equal(first.g, second.g)


def test_key_depends_on_psf_patch_and_method():
    keys = {DecompositionCache.key(PSF, (1, 12), "exact"),
            DecompositionCache.key(PSF, (1, 13), "exact"),
            DecompositionCache.key(PSF, (1, 12), "fourier"),
            DecompositionCache.key(np.ones((1, 4)) / 4, (1, 12), "exact"),
            DecompositionCache.key(PSF.T, (12, 1), "exact")}
    assert len(keys) == 5


@pytest.mark.parametrize("damage", ["truncate", "garbage", "tamper"])
def test_damaged_file_is_detected_recomputed_and_rewritten(tmp_path, damage):
    cache = DecompositionCache(tmp_path)
    good = cache.get(PSF, (1, 12), "exact")
    path = cache.path(cache.key(PSF, (1, 12), "exact"))
    raw = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(raw[: len(raw) // 2])
    elif damage == "garbage":
        path.write_bytes(b"\0" * 100)
    else:
        with np.load(path) as data:
            fields = {k: data[k] for k in data.files}
        fields["basis"] = fields["basis"] * 1.01
        np.savez(path, **fields)
    fresh = DecompositionCache(tmp_path)
    with pytest.warns(RuntimeWarning, match="damaged cache file"):
        again = fresh.get(PSF, (1, 12), "exact")
    np.testing.assert_allclose(again.basis, good.basis)
    assert fresh.misses == 1
    assert DecompositionCache(tmp_path).get(PSF, (1, 12), "exact") is not None  # no warning


def test_environment_variable_moves_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("BLURMAP_CACHE", str(tmp_path / "here"))
    assert default_cache_dir() == tmp_path / "here"
    identify(np.random.default_rng(0).random((8, 30)), PSFBank.motion([2]), patch=(1, 10))
    assert len(list((tmp_path / "here").glob("*.npz"))) == 1


def test_cache_false_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("BLURMAP_CACHE", str(tmp_path / "none"))
    identify(np.random.default_rng(0).random((8, 30)), PSFBank.motion([2]), patch=(1, 10),
             cache=False)
    assert not (tmp_path / "none").exists()


def test_resolve_cache_rejects_other_types():
    with pytest.raises(TypeError, match="cache must be"):
        resolve_cache(3)


def test_parallel_decompositions_equal_serial_ones(tmp_path):
    psfs = [np.ones((1, k)) / k for k in range(2, 6)]
    many = DecompositionCache(tmp_path / "a").get_many(psfs, (1, 12), "exact")
    for psf, dec in zip(psfs, many, strict=True):
        alone = DecompositionCache(disk=False).get(psf, (1, 12), "exact")
        np.testing.assert_allclose(dec.g, alone.g, atol=1e-12)
        np.testing.assert_allclose(np.abs(dec.basis.T @ alone.basis).max(axis=0), 1, atol=1e-8)
    assert len(list((tmp_path / "a").glob("*.npz"))) == 4
