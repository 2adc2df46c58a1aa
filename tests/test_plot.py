"""Pictures: colours that tell labels apart, grey for "not estimated", files that open."""

import imageio.v3 as iio
import numpy as np
import pytest
from matplotlib.colors import rgb_to_hsv

from blurmap import PSFBank, identify
from blurmap.plot import (
    NOT_ESTIMATED_GREY,
    _label_colormap,
    bank_figure,
    before_after_figure,
    confidence_figure,
    map_figure,
    overlay_figure,
    overview_figure,
    patch_figure,
    reliability_figure,
    save_figure,
)


def label_colours(bank):
    cmap, norm = _label_colormap(bank)
    return np.array([cmap(norm(k)) for k in range(len(bank))]), cmap


def test_every_label_has_its_own_colour_and_nan_is_grey():
    for bank in (PSFBank.motion(range(1, 8)), PSFBank.from_spec("box:1-10+box:2-10@90"),
                 PSFBank.from_arrays([np.ones((1, 1)), np.ones((2, 2)), np.ones((1, 3))],
                                     values=[1, 1, 2])):
        colours, cmap = label_colours(bank)
        assert len({tuple(np.round(c, 4)) for c in colours}) == len(bank)
        assert tuple(cmap(np.nan)) == NOT_ESTIMATED_GREY
        assert not any(np.allclose(c, NOT_ESTIMATED_GREY, atol=0.05) for c in colours)


def test_mixed_motion_bank_has_one_hue_per_direction_darker_with_length():
    bank = PSFBank.from_spec("box:1-10+box:2-10@90")
    colours, _ = label_colours(bank)
    hsv = rgb_to_hsv(colours[:, :3])
    horizontal, vertical = hsv[:10], hsv[10:]
    assert horizontal[:, 0].max() < vertical[:, 0].min()  # greens, then blues
    assert np.all(np.diff(horizontal[:, 2]) <= 1e-9) and np.all(np.diff(vertical[:, 2]) <= 1e-9)


def test_figures_render_to_png_files(tmp_path):
    image = np.random.default_rng(0).random((40, 60))
    bank = PSFBank.from_spec("box:1-3+box:2-3@90")
    bmap = identify(image, bank, patch=(9, 9), cache=False)
    curve = (np.array([0.3, 0.7]), np.array([0.25, 0.75]), np.array([10, 30]), 0.05)
    for name, fig in (("map", map_figure(bmap, title="t")), ("bank", bank_figure(bank)),
                      ("overlay", overlay_figure(image, bmap)),
                      ("confidence", confidence_figure(bmap)),
                      ("overview", overview_figure(image, bmap)),
                      ("pair", before_after_figure(bmap, bmap)),
                      ("reliability", reliability_figure({"one": curve})),
                      ("patch", patch_figure(bmap, image, 20, 30))):
        save_figure(fig, tmp_path / f"{name}.png")
        picture = iio.imread(tmp_path / f"{name}.png")
        assert picture.ndim == 3 and picture.shape[0] > 100 and picture[..., :3].std() > 0


@pytest.mark.parametrize("shape", [(60, 400), (300, 200), (100, 100), (432, 645)])
def test_the_label_map_fills_its_figure(shape):
    image = np.random.default_rng(1).random(shape)
    bmap = identify(image, PSFBank.motion([1, 2, 3]), patch=(1, 15), step=(5, 5), cache=False)
    fig = map_figure(bmap)
    fig.draw_without_rendering()  # runs the constrained layout
    ax = fig.axes[0]
    ax.apply_aspect()
    box = ax.get_position()  # the image's own box, in figure fractions
    assert box.width * box.height > 0.55  # was 0.36 to 0.58: margins a third of the width
