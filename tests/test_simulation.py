"""Simulation and its scores: layouts, truth per patch, accuracy within a family."""

import numpy as np
import pytest

from blurmap import PatchGrid, PSFBank, identify, simulate
from blurmap.simulation import accuracy, layout_labels, patch_truth

TEXTURE = np.random.default_rng(0).random((40, 90))


def map_with_labels(bank, truth_label, picked):
    """A map of ``bank`` on a uniform scene whose every patch is labelled ``picked``."""
    image, truth = simulate(TEXTURE, bank, layout=f"uniform:{truth_label}", noise=0.01, seed=0)
    bmap = identify(image, bank, patch=(1, 30), mask=np.ones(image.shape, bool), cache=False)
    bmap.label[:] = picked
    return bmap, truth


@pytest.mark.parametrize(("picked", "correct", "within_one"), [
    (2, 1.0, 1.0), (1, 0.0, 1.0), (3, 0.0, 1.0), (0, 0.0, 0.0),
    (4 + 2, 0.0, 0.0),  # the same length, the other direction
    (4 + 1, 0.0, 0.0)])
def test_within_one_means_a_neighbour_in_the_same_family(picked, correct, within_one):
    bank = PSFBank.motion([1, 2, 3, 4]) + PSFBank.motion([1, 2, 3], angle=90)
    score = accuracy(*map_with_labels(bank, 2, picked))
    assert score["correct"] == correct and score["within_one"] == within_one


def test_within_one_follows_the_order_of_values_not_of_the_bank():
    depths = [3.0, 2.4, 2.6, 2.8]  # out of order, in metres: "one" is no unit here
    bank = PSFBank.from_arrays([np.ones((1, k)) / k for k in (7, 1, 3, 5)], values=depths,
                               unit="m")
    assert accuracy(*map_with_labels(bank, 2, 1))["within_one"] == 1.0  # 2.4 next to 2.6
    assert accuracy(*map_with_labels(bank, 2, 0))["within_one"] == 0.0  # 3.0 is two away
    assert accuracy(*map_with_labels(bank, 3, 0))["within_one"] == 1.0


def test_patch_truth_marks_patches_that_straddle_regions():
    truth = layout_labels((10, 40), 2, "cols")
    grid = PatchGrid.for_image(truth.shape, (2, 10), step=5)
    labels = patch_truth(truth, grid)
    assert labels[0].tolist() == [0, 0, 0, -1, 1, 1, 1]


def test_accuracy_of_no_comparable_patch_is_nan():
    bank = PSFBank.motion([1, 2])
    image, truth = simulate(TEXTURE, bank, layout="uniform:0", noise=0.01, seed=0)
    bmap = identify(image, bank, patch=(1, 30), mask=np.zeros((40, 3), bool), cache=False)
    score = accuracy(bmap, truth)
    assert score["patches"] == 0 and np.isnan(score["correct"])
