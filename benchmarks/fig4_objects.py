"""Paper Fig. 4 (right): several moving objects, horizontal and vertical motion in one image.

Scene (225 x 210, grey in [0, 1]): a static background (gravel) and two objects cut from other
natural textures, rounded (superellipse) shapes: a tall object in the lower left moving
horizontally by ``LOWER["length"]`` px and a wide object in the upper right moving vertically
by the smaller ``UPPER["length"]`` px. Each region is cut from the whole scene blurred by its
own PSF (``simulate(labels=...)``), plus white Gaussian noise of sigma 0.01: an honest but
simple model, where every patch inside a region follows ``y = H_k x + n`` exactly, and no
object smears over the background (no occlusion, no mixing at the outlines).

Bank: the paper's 19 binary PSFs, ``box:1-10+box:2-10@90``: label 0 = 1 x 1 (no motion),
1..9 horizontal 2..10 px, 10..18 vertical 2..10 px. Patches 25 x 25, step ``STEP``, exact
method, Canny texture test. Reported over the textured patches lying inside one region: the
share of correct labels per region, the share of each object's patches labelled with its
direction (and within +-1 px), the median estimated length per object against its truth,
whether the slower object is found slower, and the spread of these over noise seeds.

Writes ``fig4_objects.md`` and ``fig4_objects.png`` (image, true labels, estimated labels)
under ``--out`` (default ``benchmarks/results``). ``--quick`` runs a 90 x 84 version with
patches 15 x 15 (seconds).

Usage: python fig4_objects.py [--quick] [--out DIR] [--step 5] [--seeds 5]
"""


import numpy as np
from matplotlib import colormaps
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from blurmap import PSFBank, identify, simulate
from blurmap.plot import NOT_ESTIMATED_GREY, save_figure
from blurmap.simulation import patch_truth
from common import benchmark_parser, grey, machine, markdown_table

BANK_SPEC = "box:1-10+box:2-10@90"
SHAPE = (225, 210)
PATCH = (25, 25)
STEP = 5
NOISE = 0.01
SEED = 0
BACKGROUND = {"name": "background", "texture": "gravel", "direction": "none", "length": 1}
# Objects: centre and half-sizes as shares of the image, texture, motion (label in the bank).
LOWER = {"name": "lower object", "texture": "grass", "direction": "horizontal", "length": 8,
         "centre": (0.70, 0.28), "half": (0.28, 0.20), "offset": (150, 200)}
UPPER = {"name": "upper object", "texture": "chelsea", "direction": "vertical", "length": 4,
         "centre": (0.25, 0.69), "half": (0.21, 0.27), "offset": (20, 170)}
OBJECTS = (LOWER, UPPER)
QUICK = {"shape": (90, 84), "patch": (15, 15), "step": 3}
DIRECTION_COLOURS = {"none": "#f0e442", "horizontal": "#009e73", "vertical": "#0072b2"}


def direction_of(bank):
    """'none', 'horizontal' or 'vertical' for each PSF of the bank (from its support)."""
    out = []
    for psf in bank:
        rows, cols = psf.shape
        out.append("none" if rows == cols == 1 else "horizontal" if rows == 1 else "vertical")
    return np.array(out)


def label_of(bank, direction, length):
    """Index of the PSF moving ``length`` px in ``direction`` ('none' for no motion)."""
    found = np.flatnonzero((direction_of(bank) == direction) & (bank.values == length))
    if len(found) != 1:
        raise ValueError(f"no single {direction} PSF of {length} px in the bank")
    return int(found[0])


def superellipse(shape, centre, half, power=4):
    """Boolean mask of ``|dy / a|^p + |dx / b|^p <= 1``, centre and half-sizes as shares."""
    rows, cols = np.mgrid[:shape[0], :shape[1]]
    dy = (rows - centre[0] * shape[0]) / (half[0] * shape[0])
    dx = (cols - centre[1] * shape[1]) / (half[1] * shape[1])
    return np.abs(dy) ** power + np.abs(dx) ** power <= 1


def texture(name, shape, offset=(0, 0)):
    """A crop of a scikit-image scene, grey in [0, 1]."""
    image = grey(name)
    top, left = offset
    crop = image[top:top + shape[0], left:left + shape[1]]
    if crop.shape != tuple(shape):
        raise ValueError(f"{name} is too small for a {shape} crop at {offset}")
    return crop


def build_scene(shape, bank):
    """The sharp scene, the pixel label map, and the mask of each object."""
    scene = texture(BACKGROUND["texture"], shape)
    labels = np.full(shape, label_of(bank, "none", 1), dtype=np.int64)
    masks = {}
    for obj in OBJECTS:
        mask = superellipse(shape, obj["centre"], obj["half"])
        scene[mask] = texture(obj["texture"], shape, obj["offset"])[mask]
        labels[mask] = label_of(bank, obj["direction"], obj["length"])
        masks[obj["name"]] = mask
    return scene, labels, masks


def region_report(bmap, truth_grid, region, bank):
    """Correct share, direction share and median length over one region's textured patches."""
    true_label = label_of(bank, region["direction"], region["length"])
    inside = (truth_grid == true_label) & bmap.estimated
    found = bmap.label[inside]
    directions = direction_of(bank)
    if region["direction"] == "none":
        right_direction = bank.values[found] <= 2  # no motion, or 2 px either way
        near = right_direction
    else:
        right_direction = directions[found] == region["direction"]
        near = right_direction & (np.abs(bank.values[found] - region["length"]) <= 1)
    return {"name": region["name"], "texture": region["texture"],
            "truth": f"{region['direction']} {region['length']} px" if region["length"] > 1
            else "no motion", "length": region["length"],
            "patches": int(inside.sum()), "all": int((truth_grid == true_label).sum()),
            "correct": float(np.mean(found == true_label)) if found.size else np.nan,
            "direction": float(np.mean(right_direction)) if found.size else np.nan,
            "near": float(np.mean(near)) if found.size else np.nan,
            "median_length": float(np.median(bank.values[found])) if found.size else np.nan,
            "median_right_direction": (float(np.median(bank.values[found[right_direction]]))
                                       if right_direction.any() else np.nan)}


def percent(share):
    return "-" if np.isnan(share) else f"{100 * share:.1f} %"


def table(regions):
    header = ["region (texture)", "true motion", "textured patches inside (all inside)",
              "correct label", "right direction (background: <= 2 px)",
              "right direction, +-1 px", "median length (all / right direction)"]
    rows = [[f"{r['name']} ({r['texture']})", r["truth"], f"{r['patches']} ({r['all']})",
             percent(r["correct"]), percent(r["direction"]), percent(r["near"]),
             f"{r['median_length']:g} / {r['median_right_direction']:g} px"] for r in regions]
    return markdown_table(header, rows)


def seed_table(runs):
    """Correct and right-direction shares per region: mean (min .. max) over noise seeds."""
    header = ["region", "correct label", "right direction", "median length, right direction"]
    rows = []
    for i, region in enumerate(runs[0]):
        def spread(key, fmt, runs=runs, i=i):
            values = np.array([run[i][key] for run in runs])
            return f"{fmt(values.mean())} ({fmt(values.min())} .. {fmt(values.max())})"
        rows.append([region["name"], spread("correct", percent), spread("direction", percent),
                     spread("median_right_direction", lambda v: f"{v:g} px")])
    return markdown_table(header, rows)


def report(regions, bmap, settings, runs):
    lower, upper = (next(r for r in regions if r["name"] == o["name"]) for o in OBJECTS)
    slower = upper["median_right_direction"] < lower["median_right_direction"]
    inside = sum(r["patches"] for r in regions)
    correct = sum(r["patches"] * r["correct"] for r in regions if r["patches"]) / inside
    moving = [r for r in regions if r["length"] > 1]
    in_objects = sum(r["patches"] for r in moving)
    correct_objects = sum(r["patches"] * r["correct"] for r in moving if r["patches"])
    shape, patch, step = settings["shape"], settings["patch"], settings["step"]
    return "\n".join([
        "# Fig. 4 (right): two moving objects, horizontal and vertical motion", "",
        f"Machine: {machine()}", "",
        f"Scene {shape[0]} x {shape[1]}: static {BACKGROUND['texture']} background, objects "
        f"cut from {LOWER['texture']} (lower, tall) and {UPPER['texture']} (upper, wide); each "
        f"region cut from the whole scene blurred by its PSF, noise sigma {NOISE} (seed "
        f"{SEED}); no occlusion or mixing at the outlines. Bank {BANK_SPEC} (19 PSFs: no "
        f"motion, horizontal and vertical 2..10 px). Patches {patch[0]} x {patch[1]}, step "
        f"{step} x {step} ({bmap.label.size} patches, {int(bmap.estimated.sum())} textured), "
        "exact method, Canny texture test. Shares over the textured patches inside one region.",
        "", table(regions), "",
        f"- all regions: {percent(correct)} correct labels over {inside} patches; the two "
        f"objects: {percent(correct_objects / in_objects)} over {in_objects} patches",
        f"- the slower object (upper, {upper['length']} px) is found slower than the lower "
        f"one ({lower['length']} px): {'yes' if slower else 'NO'} (median length along the "
        f"right direction {upper['median_right_direction']:g} px against "
        f"{lower['median_right_direction']:g} px)",
        "- background: 'right direction' counts no motion or a 2 px motion either way. The "
        "gravel photo is smoother at the pixel scale than the criterion's Gaussian gradient "
        "prior (camera optics, processing), so a 2 px box with a larger fitted noise fits "
        "its unblurred patches better than no blur, and no motion is rarely chosen",
        f"- identify: {bmap.timings['total_s']:.1f} s (decompositions "
        f"{bmap.timings['decompose_s']:.1f} s, cache hits {bmap.timings['cache_hits']})",
        "", f"The same scene with {len(runs)} noise seeds ({SEED} .. {SEED + len(runs) - 1}): "
        "mean (min .. max)", "", seed_table(runs),
    ]) + "\n"


def label_cmap(bank):
    """One colour family per direction: light to dark with the length, grey = not estimated."""
    directions = direction_of(bank)
    families = {"horizontal": colormaps["Greens"], "vertical": colormaps["Blues"]}
    colours = []
    for direction, length in zip(directions, bank.values, strict=True):
        if direction == "none":
            colours.append(DIRECTION_COLOURS["none"])
        else:
            colours.append(families[direction](0.3 + 0.7 * (length - 2) / 8))
    cmap = ListedColormap(colours).with_extremes(bad=NOT_ESTIMATED_GREY)
    return cmap, BoundaryNorm(np.arange(-0.5, len(bank)), len(bank))


def figure(blurred, truth, bmap, bank, masks):
    cmap, norm = label_cmap(bank)
    fig = Figure(figsize=(13, 5.0), layout="constrained")
    axes = fig.subplots(1, 3)
    axes[0].imshow(blurred, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    axes[0].set_title("(c) simulated image")
    estimated = bmap.to_pixels("label").astype(np.float64)
    estimated[estimated < 0] = np.nan
    for ax, image, title in ((axes[1], truth, "true labels"),
                             (axes[2], estimated, f"(d) GL labels, patches {bmap.patch[0]} x "
                              f"{bmap.patch[1]}, step {bmap.step[0]}")):
        shown = ax.imshow(image, cmap=cmap, norm=norm, interpolation="nearest")
        ax.set_title(title)
    for ax in axes:
        for mask in masks.values():
            ax.contour(mask, levels=[0.5], colors="white", linewidths=0.8)
        ax.set_axis_off()
    bar = fig.colorbar(shown, ax=axes, ticks=np.arange(len(bank)), shrink=0.95, pad=0.01)
    bar.ax.set_yticklabels([f"{k}: none" if d == "none" else f"{k}: {d[0].upper()} {v:g}"
                            for k, (d, v) in enumerate(zip(direction_of(bank), bank.values,
                                                           strict=True))], fontsize=7)
    bar.set_label("label: direction (H horizontal, V vertical), length (px)")
    legend = [Patch(color=DIRECTION_COLOURS["none"], label="no motion"),
              Patch(color=colormaps["Greens"](0.7), label="horizontal (light: short)"),
              Patch(color=colormaps["Blues"](0.7), label="vertical (light: short)"),
              Patch(color=NOT_ESTIMATED_GREY, label="not estimated")]
    fig.legend(handles=legend, loc="outside lower center", ncols=4, fontsize=9)
    fig.suptitle(f"Fig. 4 (right): lower object {LOWER['direction']} {LOWER['length']} px, "
                 f"upper object {UPPER['direction']} {UPPER['length']} px, static background; "
                 "white: object outlines")
    return fig


def run_seed(scene, labels, bank, settings, seed):
    """Simulate with one noise seed, identify, and score each region."""
    blurred, truth = simulate(scene, bank, labels=labels, noise=NOISE, seed=seed)
    bmap = identify(blurred, bank, patch=settings["patch"], step=settings["step"],
                    method="exact")
    grid = patch_truth(truth, bmap.grid)
    regions = [region_report(bmap, grid, region, bank) for region in (BACKGROUND, *OBJECTS)]
    return blurred, truth, bmap, regions


def main():
    parser = benchmark_parser(__doc__, "small scene, seconds")
    parser.add_argument("--step", type=int, default=None, help=f"grid step (default {STEP})")
    parser.add_argument("--seeds", type=int, default=None,
                        help="noise seeds for the spread table (default 5, --quick 2)")
    args = parser.parse_args()
    settings = dict(QUICK) if args.quick else {"shape": SHAPE, "patch": PATCH, "step": STEP}
    if args.step:
        settings["step"] = args.step
    bank = PSFBank.from_spec(BANK_SPEC)
    scene, labels, masks = build_scene(settings["shape"], bank)
    seeds = args.seeds or (2 if args.quick else 5)
    runs = [run_seed(scene, labels, bank, settings, SEED + i) for i in range(seeds)]
    blurred, truth, bmap, regions = runs[0]
    text = report(regions, bmap, settings, [run[3] for run in runs])
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fig4_objects.md").write_text(text)
    save_figure(figure(blurred, truth, bmap, bank, masks), args.out / "fig4_objects.png")


if __name__ == "__main__":
    main()
