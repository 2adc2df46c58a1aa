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


def _figure_for(shape, *, height=6.0, extra_width=2.2, max_width=14.0):
    """A figure sized to one image of ``shape`` plus a colour bar: no empty margins."""
    aspect = shape[1] / shape[0]
    width = height * aspect + extra_width
    if width > max_width:  # a wide image: as wide as allowed, less tall
        height, width = (max_width - extra_width) / aspect, max_width
    return Figure(figsize=(max(width, 4.0), max(height + 0.7, 2.5)), layout="constrained")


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


def _show_confidence(fig, ax, bmap):
    """The confidence map on ``ax``, from 1/K to 1, grey where not estimated."""
    cmap = colormaps["magma"].with_extremes(bad=NOT_ESTIMATED_GREY)
    shown = ax.imshow(bmap.to_pixels("confidence"), cmap=cmap, vmin=1.0 / len(bmap.bank),
                      vmax=1.0, interpolation="nearest")
    fig.colorbar(shown, ax=ax, shrink=0.85).set_label("probability of the chosen PSF")


def overview_figure(image, bmap, *, title=None):
    """The photograph, its map in the bank's unit and the confidence, side by side (one
    above the other for wide images): a map that reads at a glance beside its photo.

    The map shows ``value_refined`` where the bank is one ordered family (in the bank's
    unit), else the labels in the colours of :func:`map_figure`; grey: not estimated.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> img = np.random.default_rng(0).random((20, 40))
    >>> bmap = identify(img, PSFBank.motion([1, 2, 3]), patch=(1, 10), cache=False)
    >>> len(overview_figure(img, bmap).axes)
    5
    """
    image = np.asarray(image, dtype=np.float64)
    aspect = image.shape[1] / image.shape[0]
    wide = aspect > 1.3
    panel = 4.2
    size = (panel * aspect + 1.6, 3 * panel + 0.8) if wide else (3 * (panel * aspect + 1.2),
                                                                 panel + 0.8)
    fig = Figure(figsize=(min(size[0], 16.0), min(size[1], 16.0)), layout="constrained")
    axes = fig.subplots(3, 1) if wide else fig.subplots(1, 3)
    axes[0].imshow(image, cmap="gray", interpolation="nearest")
    axes[0].set_title(title or "image")
    bank = bmap.bank
    if len(set(bank.families)) == 1 and len(np.unique(bank.values)) == len(bank):
        cmap = colormaps["viridis"].with_extremes(bad=NOT_ESTIMATED_GREY)
        shown = axes[1].imshow(bmap.to_pixels("value_refined"), cmap=cmap,
                               vmin=bank.values.min(), vmax=bank.values.max(),
                               interpolation="nearest")
        label = f"{bank.name or 'value'} ({bank.unit})" if bank.unit else (bank.name or "value")
        fig.colorbar(shown, ax=axes[1], shrink=0.9).set_label(label)
        axes[1].set_title("blur (refined values)")
    else:
        cmap, norm = _label_colormap(bank)
        shown = axes[1].imshow(_label_image(bmap), cmap=cmap, norm=norm,
                               interpolation="nearest")
        _colorbar(fig, shown, axes[1], bank)
        axes[1].set_title("blur (labels)")
    _show_confidence(fig, axes[2], bmap)
    axes[2].set_title("confidence" + (" (regularised)" if bmap.regularization else ""))
    for ax in axes:
        ax.set_axis_off()
    return fig


def confidence_figure(bmap, *, title=None):
    """The confidence (probability of the chosen PSF) at full resolution, from 1/K to 1.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> img = np.random.default_rng(0).random((20, 40))
    >>> fig = confidence_figure(identify(img, PSFBank.motion([1, 2]), patch=(1, 10),
    ...                                  cache=False))
    >>> len(fig.axes)
    2
    """
    fig = _figure_for(bmap.image_shape)
    ax = fig.add_subplot()
    _show_confidence(fig, ax, bmap)
    ax.set_title(title or "confidence (grey: not estimated)")
    ax.set_xlabel("column (px)")
    ax.set_ylabel("row (px)")
    return fig


def member_names(family):
    """What each member of a :class:`blurmap.engine.LocalSmoothness` is, in words.

    Examples
    --------
    >>> from blurmap.engine import LocalSmoothness
    >>> member_names(LocalSmoothness(0.0, exponents=(1.0,)))
    ['the prior', 'smoother along the columns, q = 1', 'smoother along the rows, q = 1']
    """
    along = {0: "the columns", 1: "the rows"}
    return ["the prior" if axis is None else f"smoother along {along[axis]}, q = {q:g}"
            for axis, q in zip(family.member_axes, family.member_exponents, strict=True)]


def smoothness_figure(bmap, *, title=None):
    """The member of the prior family each patch's label took (``bmap.prior_member``): where
    the scene was read as smoother than the prior along the rows or the columns.

    Raises
    ------
    ValueError
        A map not identified under local smoothness, or from a file that does not keep
        the members (version 8 and before).

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> img = np.random.default_rng(0).random((40, 40))
    >>> bmap = identify(img, PSFBank.motion([1, 3]), patch=15, step=5, local_smoothness=0.0,
    ...                 cache=False)
    >>> len(smoothness_figure(bmap).axes)
    2
    """
    family = bmap.scene_blur
    if bmap.scores.member is None:
        raise ValueError("the map keeps no member of a prior family: identify it with "
                         "local_smoothness (files of version 9 keep them)")
    ramps = {None: lambda share: "#f0e442", 1: colormaps["Greens"], 0: colormaps["Blues"]}
    top = max(family.member_exponents)
    colours = [ramps[axis](0.35 + 0.6 * q / top) for axis, q in
               zip(family.member_axes, family.member_exponents, strict=True)]
    n_members = len(colours)
    cmap = ListedColormap(colours).with_extremes(bad=NOT_ESTIMATED_GREY)
    member = bmap.prior_member.astype(np.float64)
    member[member < 0] = np.nan
    fig = _figure_for(bmap.image_shape, extra_width=3.2)
    ax = fig.add_subplot()
    shown = ax.imshow(bmap.grid.to_pixels(member), cmap=cmap, interpolation="nearest",
                      norm=BoundaryNorm(np.arange(-0.5, n_members), n_members))
    bar = fig.colorbar(shown, ax=ax, ticks=np.arange(n_members), shrink=0.85)
    bar.ax.set_yticklabels(member_names(family))
    bar.set_label("the scene's prior at the label")
    scored = bmap.prior_member[bmap.prior_member >= 0]
    smoother = np.mean(scored > 0) if scored.size else 0.0
    ax.set_title(title or f"local smoothness: {100 * smoother:.0f} % of the scored patches "
                          "smoother than the prior at their label (grey: none)")
    ax.set_xlabel("column (px)")
    ax.set_ylabel("row (px)")
    return fig


def before_after_figure(before, after, *, titles=("raw", "regularised")):
    """Two label maps of the same grid and bank side by side, in the same colours.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> img = np.random.default_rng(0).random((20, 40))
    >>> bmap = identify(img, PSFBank.motion([1, 2]), patch=(1, 10), cache=False)
    >>> len(before_after_figure(bmap, bmap).axes)
    3
    """
    aspect = before.image_shape[0] / before.image_shape[1]
    fig = Figure(figsize=(11, max(2.5, 4.6 * aspect)), layout="constrained")
    cmap, norm = _label_colormap(before.bank)
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    for ax, bmap, title in zip(axes, (before, after), titles, strict=True):
        shown = ax.imshow(_label_image(bmap), cmap=cmap, norm=norm, interpolation="nearest")
        estimated = int(bmap.estimated.sum())
        ax.set_title(f"{title}: {estimated}/{bmap.label.size} patches labelled")
        ax.set_xlabel("column (px)")
    axes[0].set_ylabel("row (px)")
    _colorbar(fig, shown, list(axes), before.bank)
    return fig


def reliability_figure(curves, *, title="reliability"):
    """Reliability diagrams: accuracy against confidence per bin, one line per curve.

    Parameters
    ----------
    curves : dict
        Name -> ``(confidence, accuracy, count)`` per bin, as
        :func:`blurmap.posterior.reliability` returns; the legend gives each ECE when the
        dict's values have a fourth item.

    Examples
    --------
    >>> curve = (np.array([0.3, 0.7]), np.array([0.25, 0.75]), np.array([10, 30]))
    >>> reliability_figure({"test": curve}).axes[0].get_xlabel()
    'confidence (probability of the chosen PSF)'
    """
    fig = Figure(figsize=(5.2, 5.0), layout="constrained")
    draw_reliability(fig.add_subplot(), curves, title=title)
    return fig


def draw_reliability(ax, curves, *, title="reliability"):
    """Draw the reliability diagrams of :func:`reliability_figure` on the axes ``ax``."""
    ax.plot([0, 1], [0, 1], color="0.6", linestyle="--", linewidth=1, label="calibrated")
    for name, curve in curves.items():
        confidence, accuracy, count = (np.asarray(v) for v in curve[:3])
        used = count > 0
        label = name if len(curve) < 4 else f"{name} (ECE {curve[3]:.3f})"
        ax.plot(confidence[used], accuracy[used], marker="o", markersize=3, label=label)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("confidence (probability of the chosen PSF)")
    ax.set_ylabel("share of correct labels")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left")


def patch_figure(bmap, image, row, col):
    """One patch (the one whose centre is nearest pixel ``(row, col)``): its pixels, the
    cost of every PSF with the chosen one marked, and its posterior.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> img = np.random.default_rng(0).random((20, 40))
    >>> bmap = identify(img, PSFBank.motion([1, 2, 3]), patch=(5, 10), cache=False)
    >>> len(patch_figure(bmap, img, 10, 20).axes)
    3
    """
    grid = bmap.grid
    i, j = grid.nearest_patch(row, col)
    r0, c0 = int(grid.rows[i]), int(grid.cols[j])
    pixels = np.asarray(image, dtype=np.float64)[r0:r0 + grid.patch[0], c0:c0 + grid.patch[1]]
    fig = Figure(figsize=(12, 3.6), layout="constrained")
    axes = fig.subplots(1, 3, width_ratios=(1, 2, 2))
    axes[0].imshow(pixels, cmap="gray", interpolation="nearest", aspect="auto")
    axes[0].set_title(f"patch ({i}, {j}) at pixel ({r0}, {c0})")
    axes[0].set_axis_off()
    k = np.arange(len(bmap.bank))
    names = [f"{n}: {d}" for n, d in zip(k, bmap.bank.descriptions, strict=True)]
    label = int(bmap.label[i, j])
    for ax, values, what in ((axes[1], bmap.cost[:, i, j], "min over alpha of log GL"),
                             (axes[2], bmap.posterior[:, i, j], "posterior probability")):
        bars = ax.bar(k, np.nan_to_num(values), color="0.65")
        if label >= 0:
            bars[label].set_color("C3")
        ax.set_xticks(k, names, rotation=60, ha="right", fontsize=7)
        ax.set_ylabel(what)
    chosen = f"chosen: {names[label]}" if label >= 0 else "not estimated"
    member = int(bmap.prior_member[i, j])
    if member >= 0:  # under local smoothness: the scene's prior at the label
        chosen += f"; prior {member_names(bmap.scene_blur)[member]}"
    axes[1].set_title(f"cost per PSF ({chosen})")
    axes[2].set_title("posterior" + (f" (confidence {bmap.confidence[i, j]:.2f})"
                                     if label >= 0 else ""))
    if np.isfinite(bmap.cost[:, i, j]).any():
        low, high = np.nanmin(bmap.cost[:, i, j]), np.nanmax(bmap.cost[:, i, j])
        axes[1].set_ylim(low - 0.05 * (high - low + 1e-12), high + 0.05 * (high - low + 1e-12))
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
