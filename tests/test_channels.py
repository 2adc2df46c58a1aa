"""Colour channels as joint evidence for one PSF per patch."""

import numpy as np
import pytest
from skimage import data

from blurmap import DecompositionCache, PSFBank, identify
from blurmap.channels import joint_scores
from blurmap.checks import as_float_channels
from blurmap.grid import PatchGrid
from blurmap.scoring import GridScores, score_grid
from blurmap.simulation import blur

BANK = PSFBank.motion(range(1, 9))


def colour_scene_moving(length, seed=0):
    """Astronaut (colour) moved ``length`` px horizontally, noise 0.01 per channel."""
    scene = data.astronaut()[::2, ::2] / 255.0
    psf = np.ones((1, length)) / length
    rng = np.random.default_rng(seed)
    return np.stack([blur(scene[..., c], psf) + 0.01 * rng.normal(size=scene.shape[:2])
                     for c in range(3)], axis=-1)


def test_joint_scores_average_the_channels_that_scored():
    rng = np.random.default_rng(0)
    grid = PatchGrid.for_image((6, 40), (1, 20))
    bank = PSFBank.motion([1, 2, 3])
    textured = [score_grid(rng.random((6, 40)), bank, grid, cache=False) for _ in range(2)]
    nothing = GridScores.empty(grid, len(bank))  # what a constant channel gives
    joint = joint_scores([*textured, nothing])
    assert np.allclose(joint.cost, (textured[0].cost + textured[1].cost) / 2)
    assert np.allclose(joint.residual, (textured[0].residual + textured[1].residual) / 2)
    assert joint.scored.all() and joint.timings["channels"] == 3
    with pytest.raises(ValueError, match="one grid"):
        joint_scores([textured[0], score_grid(rng.random((6, 40)), PSFBank.motion([1, 2]),
                                              grid, cache=False)])


def test_a_constant_channel_is_left_out():
    image = colour_scene_moving(3)
    image[..., 2] = 0.25
    cache = DecompositionCache(disk=False)
    joint = identify(image, BANK, patch=(1, 31), channel_axis=-1, channels="joint",
                     cache=cache)
    two = [identify(image[..., c], BANK, patch=(1, 31), mask=joint.mask, cache=cache)
           for c in (0, 1)]
    assert np.allclose(joint.cost, (two[0].cost + two[1].cost) / 2, equal_nan=True)


def test_joint_channels_are_evidence_the_luminance_lacks():
    cache = DecompositionCache(disk=False)
    image = colour_scene_moving(5)
    grey = identify(image, BANK, patch=(1, 31), channel_axis=-1, cache=cache)
    joint = identify(image, BANK, patch=(1, 31), channel_axis=-1, channels="joint",
                     cache=cache)
    assert np.array_equal(joint.mask, grey.mask)  # the texture test reads the luminance
    right = {name: np.mean(m.label[m.estimated] == 4) for name, m in
             (("grey", grey), ("joint", joint))}
    assert right["joint"] > right["grey"]
    one = identify(image[..., 0], BANK, patch=(1, 31), mask=grey.mask, cache=cache)
    assert np.mean(joint.label[joint.estimated] == 4) > np.mean(one.label[one.estimated] == 4)


def test_joint_equals_single_channel_scores_for_a_grey_image_in_three_channels():
    cache = DecompositionCache(disk=False)
    grey = colour_scene_moving(3)[..., 1]
    stacked = np.stack([grey] * 3, axis=-1)
    joint = identify(stacked, BANK, patch=(1, 31), channel_axis=-1, channels="joint",
                     cache=cache)
    single = identify(grey, BANK, patch=(1, 31), mask=joint.mask, cache=cache)
    assert np.array_equal(joint.label, single.label)
    assert np.allclose(joint.cost, single.cost, equal_nan=True)


def test_channel_checks():
    rgba = np.zeros((5, 6, 4))
    rgba[2, 3, 0] = 1.0
    assert len(as_float_channels(rgba, channel_axis=-1)) == 3
    bad = np.zeros((5, 6, 3))
    bad[0, 0, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        as_float_channels(bad, channel_axis=-1)
    with pytest.raises(ValueError, match="channels"):
        identify(colour_scene_moving(2), BANK, patch=(1, 31), channel_axis=-1,
                 channels="rgb", cache=False)
    with pytest.raises(ValueError, match="scales=1"):
        identify(colour_scene_moving(2), PSFBank.gaussian([1, 4, 8]), patch=21,
                 channel_axis=-1, channels="joint", scales="auto", cache=False)


def test_cli_channels_joint(tmp_path):
    import imageio.v3 as iio

    from blurmap import BlurMap
    from blurmap.cli import main

    rgb = np.clip(colour_scene_moving(4)[:120, :160] * 255, 0, 255).astype(np.uint8)
    iio.imwrite(tmp_path / "scene.png", rgb)
    out = tmp_path / "out"
    assert main(["identify", str(tmp_path / "scene.png"), "--bank", "box:1-8", "--patch",
                 "1x31", "--channels", "joint", "--no-cache", "--quiet", "--out",
                 str(out)]) == 0
    written = BlurMap.load(out / "blurmap.npz")
    expected = identify(rgb, PSFBank.from_spec("box:1-8"), patch=(1, 31), channel_axis=-1,
                        channels="joint", mask=written.mask, cache=False)
    assert np.array_equal(written.label, expected.label)
