"""Pictures of banks and blur maps (matplotlib, no global pyplot state)."""

import numpy as np
from matplotlib import colormaps
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure

from . import io

NOT_ESTIMATED_GREY = (0.6, 0.6, 0.6, 1.0)


# One light-to-dark ramp per family of a mixed bank (say horizontal and vertical motion)
FAMILY_RAMPS = ("Greens", "Blues", "Oranges", "Purples", "Reds", "YlOrBr")


def _family_colours(bank):
    """Colours along each family's ramp by value, or None when the bank is not made of a few
    families of several PSFs each."""
    families = bank.families
    names = list(dict.fromkeys(families))
    if not 1 < len(names) <= len(FAMILY_RAMPS) or len(names) == len(bank):
        return None
    colours = []
    for family, value in zip(families, bank.values, strict=True):
        members = bank.values[[f == family for f in families]]
        low, high = members.min(), members.max()
        share = 0.5 if high == low else (value - low) / (high - low)
        colours.append(colormaps[FAMILY_RAMPS[names.index(family)]](0.3 + 0.65 * share))
    return colours


def _label_colormap(bank):
    """Ordered colours when the values order the PSFs; for mixed banks one ramp per family
    (light to dark with the value), else categorical colours without the greys that mean
    "not estimated"."""
    n_labels = len(bank)
    colours = None
    if len(np.unique(bank.values)) < n_labels:
        colours = _family_colours(bank)
        if colours is None and n_labels <= 20:
            palette = colormaps["tab10"].colors if n_labels <= 9 else colormaps["tab20"].colors
            colours = [c for c in palette if len(set(np.round(c, 3))) > 1][:n_labels]
    if colours is None:
        base = colormaps["viridis"] if n_labels <= 12 else colormaps["turbo"]
        colours = base(np.linspace(0.0, 1.0, n_labels))
    cmap = ListedColormap(colours).with_extremes(bad=NOT_ESTIMATED_GREY)
    return cmap, BoundaryNorm(np.arange(-0.5, n_labels), n_labels)


def _tick_labels(bank):
    """Values in the bank's unit when they tell the PSFs apart, else each PSF's description."""
    if len(np.unique(bank.values)) == len(bank):
        return [f"{v:g}" for v in bank.values], bank.unit
    return list(bank.descriptions), "PSF"


def _label_image(bmap):
    labels = bmap.to_pixels("label").astype(np.float64)
    labels[labels < 0] = np.nan
    return labels


def _colorbar(fig, mappable, ax, bank):
    ticks, unit = _tick_labels(bank)
    every = max(1, len(bank) // 20)
    bar = fig.colorbar(mappable, ax=ax, ticks=np.arange(len(bank))[::every], shrink=0.85)
    bar.ax.set_yticklabels(ticks[::every])
    bar.set_label(f"{bank.name or 'label'} ({unit})" if unit else (bank.name or "label"))
    return bar


def _figure_for(shape, scale=6.0):
    aspect = shape[0] / shape[1]
    return Figure(figsize=(scale * 1.45, max(2.5, scale * aspect)), layout="constrained")


def map_figure(bmap, *, title=None):
    """The label map at full resolution with a colour bar in the bank's unit.

    Patches that were not estimated (no texture) are grey.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> img = np.random.default_rng(0).random((20, 40))
    >>> fig = map_figure(identify(img, PSFBank.motion([1, 2]), patch=(1, 10), cache=False))
    >>> len(fig.axes)
    2
    """
    fig = _figure_for(bmap.image_shape)
    ax = fig.add_subplot()
    cmap, norm = _label_colormap(bmap.bank)
    shown = ax.imshow(_label_image(bmap), cmap=cmap, norm=norm, interpolation="nearest")
    _colorbar(fig, shown, ax, bmap.bank)
    estimated = int(bmap.estimated.sum())
    ax.set_title(title or f"{bmap.method} GL, patch {bmap.patch[0]}x{bmap.patch[1]}: "
                          f"{estimated}/{bmap.label.size} patches estimated (grey: not)")
    ax.set_xlabel("column (px)")
    ax.set_ylabel("row (px)")
    return fig


def truth_figure(truth, bank, *, title="true labels"):
    """A pixel map of true labels (from :func:`blurmap.simulation.simulate`), same colours."""
    fig = _figure_for(truth.shape)
    ax = fig.add_subplot()
    cmap, norm = _label_colormap(bank)
    shown = ax.imshow(truth, cmap=cmap, norm=norm, interpolation="nearest")
    _colorbar(fig, shown, ax, bank)
    ax.set_title(title)
    ax.set_xlabel("column (px)")
    ax.set_ylabel("row (px)")
    return fig


def overlay_figure(image, bmap, *, opacity=0.55, title=None):
    """The label map drawn over the grey image; patches not estimated show the image only.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> img = np.random.default_rng(0).random((20, 40))
    >>> bmap = identify(img, PSFBank.motion([1, 2]), patch=(1, 10), cache=False)
    >>> overlay_figure(img, bmap).axes[0].get_title()
    'blur map over the image'
    """
    image = np.asarray(image, dtype=np.float64)
    fig = _figure_for(image.shape)
    ax = fig.add_subplot()
    ax.imshow(image, cmap="gray", interpolation="nearest")
    cmap, norm = _label_colormap(bmap.bank)
    cmap = cmap.with_extremes(bad=(0, 0, 0, 0))
    shown = ax.imshow(_label_image(bmap), cmap=cmap, norm=norm, alpha=opacity,
                      interpolation="nearest")
    _colorbar(fig, shown, ax, bmap.bank)
    ax.set_title(title or "blur map over the image")
    ax.set_axis_off()
    return fig


def bank_figure(bank, *, columns=None):
    """Every PSF of the bank on a common scale, with its description.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> len(bank_figure(PSFBank.disk([1, 2, 3])).axes)
    3
    """
    count = len(bank)
    columns = columns or min(count, 8)
    rows = int(np.ceil(count / columns))
    fig = Figure(figsize=(1.6 * columns, 1.8 * rows), layout="constrained")
    size = max(max(p.shape) for p in bank)
    for k, psf in enumerate(bank):
        ax = fig.add_subplot(rows, columns, k + 1)
        canvas = np.zeros((size, size))
        top, left = (size - psf.shape[0]) // 2, (size - psf.shape[1]) // 2
        canvas[top:top + psf.shape[0], left:left + psf.shape[1]] = psf
        ax.imshow(canvas, cmap="magma", interpolation="nearest")
        ax.set_title(f"{k}: {bank.descriptions[k]}", fontsize=7)
        ax.set_axis_off()
    fig.suptitle(bank.name or "PSF bank")
    return fig


def save_figure(fig, path, *, dpi=110):
    """Write a figure to ``path`` (PNG), atomically."""
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
