"""defocus: the evidence of a defocus bank against the no-blur PSF, against the joint
posterior it is defined by; the pruning's static regions out of focus, their energy against
a direct evaluation; the refusals; the CLI's --defocus."""

import numpy as np
import pytest
from scipy import ndimage

from blurmap import PSFBank, identify, simulate
from blurmap.appearance import labels_energy, prune_regions, refine_with_appearance
from blurmap.defocus import DefocusEvidence, defocus_evidence, defocus_map
from blurmap.posterior import EFFECTIVE_PIXELS, calibration_model, effective_pixels, posterior
from cli_runs import identify_args, regularization

BANK = PSFBank.motion([1, 3])
DEFOCUS = PSFBank.gaussian([1.0, 1.5, 2.0])


@pytest.fixture(scope="module")
def defocused_block():
    """A static texture whose top-left block is out of focus (Gaussian, sigma 1.5 px) and
    whose right part moves 3 px: the motion bank reads the block as the motion too."""
    rng = np.random.default_rng(4)
    texture = ndimage.gaussian_filter(rng.random((60, 80)), 0.7)
    scene = 0.5 + 0.15 * (texture - texture.mean()) / texture.std()
    moving = np.zeros(scene.shape, bool)
    moving[:, 48:] = True
    image, _ = simulate(scene, BANK, labels=moving.astype(int), noise=0.01, seed=0)
    block = np.zeros(scene.shape, bool)
    block[:30, :32] = True
    out_of_focus = ndimage.gaussian_filter(scene, 1.5) + 0.01 * rng.standard_normal(scene.shape)
    image[block] = out_of_focus[block]
    bmap = identify(image, BANK, patch=9, step=4, cache=False)
    rows, cols = (np.rint(c).astype(int) for c in bmap.grid.centres())
    at_centres = {name: mask[np.ix_(rows, cols)] for name, mask in
                  (("block", block), ("moving", moving))}
    return image, bmap, defocus_map(bmap, image, DEFOCUS, cache=False), at_centres


def test_defocus_map_scores_the_same_patches_under_the_same_prior(defocused_block):
    image, bmap, defocus, _ = defocused_block
    assert defocus.bank is DEFOCUS or defocus.bank.values.tolist() == [1.0, 1.5, 2.0]
    assert defocus.grid.shape == bmap.grid.shape and defocus.grid.patch == bmap.grid.patch
    assert np.array_equal(defocus.scores.scored, bmap.scores.scored)
    assert defocus.scene_blur == bmap.scene_blur and defocus.method == bmap.method


def test_defocus_map_keeps_the_maps_dither_on_8_bit_images(defocused_block):
    image = (np.clip(defocused_block[0], 0, 1) * 255).astype(np.uint8)
    bmap = identify(image, BANK, patch=9, step=4, cache=False)
    own = identify(image, DEFOCUS, patch=9, step=4, cache=False)
    assert own.settings["dither"] != bmap.settings["dither"]  # 8-bit Gaussians: dithered
    defocus = defocus_map(bmap, image, DEFOCUS, cache=False)
    assert defocus.settings["dither"] == bmap.settings["dither"]


def test_defocus_evidence_is_the_log_ratio_of_the_posterior_over_both_banks(defocused_block):
    _, bmap, defocus, _ = defocused_block
    evidence = defocus_evidence(bmap, defocus)
    assert isinstance(evidence, DefocusEvidence) and evidence.cost.shape == (3, *bmap.grid.shape)
    known = bmap.estimated
    chosen = np.take_along_axis(bmap.log_alpha, bmap.label.clip(0)[None], axis=0)[0]
    cost = np.where(known, np.concatenate([bmap.cost, defocus.cost]), np.nan)
    joint = posterior(cost, bmap.grid,
                      n_eff=effective_pixels(bmap.grid, log_alpha=np.where(known, chosen, 0),
                                             bank=BANK),
                      shape=EFFECTIVE_PIXELS[calibration_model(bmap.grid.patch, BANK)]["SHAPE"])
    ratio = joint[2:, known] / joint[0, known]
    assert np.allclose(np.exp(-evidence.cost[:, known]), ratio, rtol=1e-9)
    assert np.all(evidence.cost[:, ~known] == 0)
    assert evidence.penalty == pytest.approx(np.log(3 / 0.5))
    assert defocus_evidence(bmap, defocus, region_prior=0.25).penalty == pytest.approx(
        np.log(3 / 0.25))


def test_defocus_evidence_finds_the_blocks_blur_and_not_elsewhere(defocused_block):
    _, bmap, defocus, at = defocused_block
    evidence = defocus_evidence(bmap, defocus)
    sharp = ~at["block"] & ~at["moving"] & bmap.estimated
    assert evidence.cost[:, at["block"]].sum(axis=1).max() < -300  # every sigma beats sharp
    assert np.median(evidence.cost[:, sharp].min(axis=0)) > 0  # the sharp static part


def test_prune_regions_gives_an_out_of_focus_region_its_defocus(defocused_block):
    image, bmap, defocus, at = defocused_block
    labels = (at["block"] | at["moving"]).astype(int)  # two regions of motion 3 px
    kept = prune_regions(bmap, image, labels, label_prior=0.7)
    assert kept.removed == [] and kept.defocus is None  # its evidence holds the block
    pruned = prune_regions(bmap, image, labels, label_prior=0.7, defocus=defocus)
    evidence = defocus_evidence(bmap, defocus)
    best = int(np.argmin(evidence.cost[:, at["block"]].sum(axis=1)))
    assert pruned.removed == [int(at["block"].sum())]
    assert pruned.defocus == [DEFOCUS.values[best]]
    assert np.array_equal(pruned.labels, at["moving"].astype(int))  # the motion stays
    direct = (labels_energy(bmap, image, pruned.labels, label_prior=0.7)
              + evidence.cost[best, at["block"]].sum() + evidence.penalty)
    assert pruned.energy == pytest.approx(direct, rel=1e-12)
    again = prune_regions(bmap, image, labels, label_prior=0.7, defocus=evidence)
    assert again.defocus == pruned.defocus and again.energy == pruned.energy


def test_a_region_sharp_static_is_given_no_defocus(defocused_block):
    image, bmap, defocus, at = defocused_block
    sharp = ~at["block"] & ~at["moving"] & (bmap.label == 0)  # read as sharp too
    whole = ndimage.minimum_filter(sharp.astype(int), size=3, mode="constant") == 1
    centre = np.argwhere(whole)[0]  # a 3 x 3 block of such patches
    square = np.zeros_like(sharp)
    square[centre[0] - 1:centre[0] + 2, centre[1] - 1:centre[1] + 2] = True
    labels = (square | at["moving"]).astype(int)  # beside the motion, as a false part
    pruned = prune_regions(bmap, image, labels, label_prior=0.7, defocus=defocus)
    assert pruned.removed == [9] and pruned.defocus == [None]
    assert pruned.energy == pytest.approx(
        labels_energy(bmap, image, pruned.labels, label_prior=0.7), rel=1e-12)


def test_refine_with_appearance_records_the_defocus_given(defocused_block):
    image, bmap, defocus, _ = defocused_block
    found = refine_with_appearance(bmap, image, label_prior=0.7, defocus=defocus, cache=False)
    record = found.regularization["appearance"]
    assert len(record["defocus"]) == len(record["pruned"])
    assert all(value is None or value in DEFOCUS.values for value in record["defocus"])
    with pytest.raises(ValueError, match="needs prune=True"):
        refine_with_appearance(bmap, image, label_prior=0.7, defocus=defocus, prune=False)


def test_defocus_refuses_bad_input(defocused_block):
    image, bmap, defocus, _ = defocused_block
    with pytest.raises(TypeError, match="bmap must be a BlurMap"):
        defocus_map(image, image, DEFOCUS)
    with pytest.raises(TypeError, match="bank must be a PSFBank"):
        defocus_map(bmap, image, "gaussian:1-2")
    with pytest.raises(TypeError, match="takes patch from bmap"):
        defocus_map(bmap, image, DEFOCUS, patch=7)
    with pytest.raises(TypeError, match="defocus must be a BlurMap"):
        defocus_evidence(bmap, DEFOCUS)
    with pytest.raises(ValueError, match="region_prior must lie in"):
        defocus_evidence(bmap, defocus, region_prior=1.0)
    other_grid = identify(image, DEFOCUS, patch=9, step=5, cache=False)
    with pytest.raises(ValueError, match="another grid"):
        defocus_evidence(bmap, other_grid)
    other_prior = identify(image, DEFOCUS, patch=9, step=4, mask=bmap.mask, scene_blur=0.5,
                           cache=False)
    with pytest.raises(ValueError, match="another scene prior"):
        defocus_evidence(bmap, other_prior)
    rows = identify(image, BANK, patch=(1, 15), step=(1, 15), cache=False)
    with pytest.raises(ValueError, match="defocus needs 2-D patches"):
        defocus_map(rows, image, DEFOCUS)
    with pytest.raises(ValueError, match="defocus needs 2-D patches"):
        defocus_evidence(rows, identify(image, DEFOCUS, patch=(1, 15), step=(1, 15),
                                        mask=rows.mask, cache=False))
    no_sharp = identify(image, PSFBank.motion([2, 3]), patch=9, step=4, cache=False)
    with pytest.raises(ValueError, match="no no-blur PSF"):
        defocus_evidence(no_sharp, defocus)
    with pytest.raises(TypeError, match="defocus must be a BlurMap or DefocusEvidence"):
        prune_regions(bmap, image, bmap.label, label_prior=0.7, defocus=DEFOCUS)
    evidence = defocus_evidence(bmap, defocus)
    with pytest.raises(ValueError, match="defocus evidence of a grid"):
        prune_regions(bmap, image, bmap.label, label_prior=0.7,
                      defocus=evidence._replace(cost=evidence.cost[:, 1:]))


def test_cli_defocus(tmp_path, defocused_block):
    from blurmap.cli import main

    image, _, _, _ = defocused_block
    common = [*identify_args(tmp_path, image, "box:1,3", patch="9", step="4"),
              "--regularize", "--no-blur-prior", "0.7", "--appearance", "--outlines"]
    out = tmp_path / "out"
    assert main([*common, "--defocus", "gaussian:1-2:0.5", "--out", str(out)]) == 0
    record = regularization(out)["appearance"]
    assert len(record["defocus"]) == len(record["pruned"])
    assert any(value is not None for value in record["defocus"])
    assert main(["regularize", str(out), "--appearance", "--outlines", "--no-blur-prior",
                 "0.7", "--defocus", "gaussian:1-2:0.5", "--no-cache",
                 "--out", str(tmp_path / "again")]) == 0
    assert regularization(tmp_path / "again")["appearance"]["defocus"] == record["defocus"]
    bad = tmp_path / "bad"
    assert main([*common, "--defocus", "gaussian:oops", "--out", str(bad)]) == 2
    assert main([*common, "--no-prune", "--defocus", "gaussian:1-2", "--out", str(bad)]) == 2
    assert main([*common[:-2], "--defocus", "gaussian:1-2", "--out", str(bad)]) == 2
    rows = [*identify_args(tmp_path, image, "box:1,3", patch="1x15"), "--regularize",
            "--no-blur-prior", "0.7", "--appearance", "--outlines"]
    assert main([*rows, "--defocus", "gaussian:1-2", "--out", str(bad)]) == 2
    assert not bad.exists()
