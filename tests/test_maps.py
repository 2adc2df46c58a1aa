"""The BlurMap: equality, full-resolution maps, files that run no code."""

import pickle

import numpy as np
import pytest

from blurmap import BlurMap, PSFBank, identify
from blurmap.grid import NOT_COVERED, NOT_ESTIMATED

TEXTURE = np.random.default_rng(0).random((40, 60))
BANK = PSFBank.motion([1, 2, 3])


def small(**kwargs):
    kwargs.setdefault("patch", (1, 20))
    return identify(TEXTURE, BANK, cache=False, **kwargs)


class _WritesAFile:
    """Unpickling this creates the file ``path``: what a crafted .npz can make np.load do."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def crafted_npz(path, victim, **arrays):
    payload = np.empty(1, dtype=object)
    payload[0] = _WritesAFile(victim)
    np.savez(path, **arrays, bank_psfs=payload, psfs=payload)


def test_maps_compare_equal_field_by_field():
    one, two = small(), small()
    assert one == two and not (one != two)
    other = small(step=(1, 10))
    assert one != other
    changed = small()
    changed.label[0, 0] = (changed.label[0, 0] + 1) % 3
    assert changed != one
    assert one != "a map"


def test_save_and_load_round_trip_with_every_score(tmp_path):
    bmap = small(patch=(5, 5), step=3)
    bmap.save(tmp_path / "m.npz")
    back = BlurMap.load(tmp_path / "m.npz")
    assert back == bmap
    for name in ("cost", "log_alpha", "residual"):
        np.testing.assert_array_equal(getattr(back, name), getattr(bmap, name))
    assert back.grid == bmap.grid and back.bank.families == bmap.bank.families


def test_a_bank_of_mixed_sizes_is_stored_without_pickles(tmp_path):
    bank = PSFBank.motion([1, 2.5]) + PSFBank.motion([3], angle=90) + PSFBank.gaussian([1])
    bmap = identify(TEXTURE, bank, patch=9, cache=False)
    bmap.save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz", allow_pickle=False) as data:  # would raise on objects
        assert all(data[key].dtype != object for key in data.files)
    back = BlurMap.load(tmp_path / "m.npz")
    assert back.bank == bank and [p.shape for p in back.bank] == [p.shape for p in bank]
    assert back == bmap


@pytest.mark.parametrize("reader", [BlurMap.load, PSFBank.load])
def test_a_crafted_file_runs_no_code(tmp_path, reader):
    victim = tmp_path / "created_by_the_file"
    crafted_npz(tmp_path / "evil.npz", victim, label=np.zeros((1, 1)))
    with pytest.raises(ValueError, match="pickled objects, which can run code"):
        reader(tmp_path / "evil.npz")
    assert not victim.exists()


def test_old_pickled_files_need_an_explicit_allow_pickle(tmp_path):
    bank = PSFBank.motion([1, 2]) + PSFBank.motion([3], angle=90)
    psfs = np.empty(len(bank), dtype=object)
    psfs[:] = list(bank.psfs)
    np.savez(tmp_path / "old.npz", psfs=psfs, values=bank.values, unit=np.str_("px"))
    with pytest.raises(ValueError, match="allow_pickle=True"):
        PSFBank.load(tmp_path / "old.npz")
    assert PSFBank.load(tmp_path / "old.npz", allow_pickle=True) == bank


def test_to_pixels_tells_uncovered_pixels_from_patches_not_estimated():
    chosen = np.ones((40, 2), dtype=bool)
    chosen[:, 1] = False
    bmap = identify(TEXTURE, BANK, patch=(1, 20), step=(1, 25), mask=chosen, cache=False)
    labels = bmap.to_pixels("label")
    assert np.all(labels[:, 20:25] == NOT_COVERED) and np.all(labels[:, 45:] == NOT_COVERED)
    assert np.all(labels[:, 25:45] == NOT_ESTIMATED) and np.all(labels[:, :20] >= 0)
    values = bmap.to_pixels("value", uncovered=-np.inf)
    assert np.all(np.isneginf(values[:, 20:25])) and np.all(np.isnan(values[:, 25:45]))
    assert np.all(np.isnan(bmap.to_pixels()[:, 20:25]))  # both NaN by default
    np.testing.assert_array_equal(bmap.to_pixels("estimated"),
                                  bmap.grid.coverage() & (labels >= 0))


def test_to_pixels_rejects_a_field_that_is_not_a_map():
    with pytest.raises(ValueError, match="not a map of the patch grid"):
        small().to_pixels("cost")


@pytest.mark.parametrize("content", [b"not a zip", b"PK\x03\x04garbage", b""])
def test_damaged_files_are_one_line_errors(tmp_path, content):
    (tmp_path / "bad.npz").write_bytes(content)
    with pytest.raises(ValueError, match="cannot read") as caught:
        BlurMap.load(tmp_path / "bad.npz")
    assert "\n" not in str(caught.value)


def test_loading_a_file_that_is_not_a_blurmap(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.ones(2))
    with pytest.raises(ValueError, match="not a blurmap file: no 'image_shape'"):
        BlurMap.load(tmp_path / "x.npz")
    small().save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as data:
        fields = {k: data[k] for k in data.files}
    fields["label"] = fields["label"][:, :1]
    np.savez(tmp_path / "cut.npz", **fields)
    with pytest.raises(ValueError, match="label .* is not a map of the grid"):
        BlurMap.load(tmp_path / "cut.npz")


def test_a_map_pickles_for_the_users_own_use():
    bmap = small()
    assert pickle.loads(pickle.dumps(bmap)) == bmap


def test_posterior_sums_to_one_where_scored_and_confidence_is_its_maximum():
    bmap = small(patch=(1, 15), mask=np.arange(40 * 4).reshape(40, 4) % 3 > 0)
    scored = bmap.scores.scored
    assert bmap.posterior.shape == (len(BANK), *bmap.grid.shape)
    np.testing.assert_allclose(bmap.posterior.sum(axis=0)[scored], 1.0, rtol=1e-12)
    assert np.isnan(bmap.posterior[:, ~scored]).all()
    est = bmap.estimated
    np.testing.assert_array_equal(bmap.confidence[est], bmap.posterior.max(axis=0)[est])
    np.testing.assert_array_equal(bmap.posterior.argmax(axis=0)[est], bmap.label[est])
    assert np.isnan(bmap.value_refined[~est]).all()


def test_regularization_record_and_posterior_survive_a_file(tmp_path):
    import dataclasses

    bmap = small(patch=(5, 5), step=3)
    marked = dataclasses.replace(bmap, posterior=bmap.posterior[::-1].copy(),
                                 regularization={"smoothness": 1.5, "solver": "test"})
    assert marked != bmap
    marked.save(tmp_path / "m.npz")
    back = BlurMap.load(tmp_path / "m.npz")
    assert back == marked and back.regularization == {"smoothness": 1.5, "solver": "test"}
    np.testing.assert_array_equal(back.posterior, marked.posterior)
