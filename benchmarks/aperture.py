"""The aperture problem: mixed motion over oriented textures, with and without profile scores.

Scenes: the layout of Fig. 4 (``fig4_objects.py``: a static background, a lower object moving
8 px horizontally, an upper one moving 4 px vertically; bank ``box:1-10+box:2-10@90``, patches
25 x 25, step 5, noise 0.01) with oriented textures: *boards* (stripes of random widths and
grey levels with sharp edges, one orientation per cell of 45 px, horizontal or vertical, or
at a random angle for the "oblique" scenes), alone or in cells among natural textures of
scikit-image (50 px cells of the background, 40 px cells of the objects), and *gratings*
(sinusoids of random frequency and angle per cell). Each region is cut from the whole scene
blurred by its own PSF.

Per scene: the share of patches with one dominant orientation scored on their profile
(``bmap.ambiguous``), and the share of patches whose label has the right direction (no
motion or 2 px either way on the background, as in Fig. 4; the objects' direction), raw
over the estimated patches and after ``regularize`` (default smoothness, contrast weights)
over every patch, with ``identify(aperture=False)`` (before) and the default (after); and
regularised with the scene's spectrum measured on its sharp patches and a label prior
(``scene_blur="sharpest"``, ``regularize(..., label_prior=0.5)``), and with a fitted label
prior and the outlines refined (``fitted_label_prior``, ``refine_outlines``), the fitted
prior weighed by each region's appearance too (``refine_with_appearance``), and that on a
map with local smoothness (``identify(..., local_smoothness=True)``): the options for
moving objects over a static scene, see ``prior.py`` (e).

Writes ``aperture.md`` and ``aperture.png`` (the boards everywhere: image, truth,
regularised labels before and after, ambiguous patches) under ``--out``. ``--quick``: two
small scenes.

Usage: python aperture.py [--quick] [--out DIR]
"""

import time

import numpy as np
from matplotlib.figure import Figure
from skimage.transform import downscale_local_mean

from blurmap import PSFBank, identify, regularize, simulate
from blurmap.appearance import refine_with_appearance
from blurmap.defocus import defocus_map
from blurmap.outlines import refine_outlines
from blurmap.plot import save_figure
from blurmap.posterior import fitted_label_prior
from blurmap.simulation import patch_truth
from common import benchmark_parser, machine, markdown_table
from fig4_objects import (
    BACKGROUND,
    BANK_SPEC,
    OBJECTS,
    direction_of,
    label_cmap,
    label_of,
    superellipse,
    texture,
)
from prior import DEFOCUS, FITTED_NO_BLUR

SHAPE, PATCH, STEP, NOISE = (225, 210), (25, 25), 5, 0.01
QUICK = {"shape": (90, 84), "patch": (15, 15), "step": 5}
SUPERSAMPLE = 4  # of the oblique boards, for edges without staircases


def boards(shape, seed, *, cell=45, oblique=False):
    """Boards of 3 to 8 px, one orientation per cell: horizontal or vertical, or any angle."""
    rng = np.random.default_rng(seed)
    out = np.zeros(shape)
    for top in range(0, shape[0], cell):
        for left in range(0, shape[1], cell):
            size = (min(cell, shape[0] - top), min(cell, shape[1] - left))
            angle = rng.uniform(0, np.pi) if oblique else rng.choice([0, np.pi / 2])
            out[top:top + size[0], left:left + size[1]] = _board_cell(size, angle, rng)
    return out


def _board_cell(size, angle, rng):
    fine = tuple(n * SUPERSAMPLE for n in size)
    rows, cols = np.indices(fine) / SUPERSAMPLE
    t = rows * np.cos(angle) + cols * np.sin(angle)
    t -= t.min()
    edges = rng.integers(3, 9, size=int(t.max()) + 2).cumsum()
    levels = rng.uniform(0.2, 0.8, size=len(edges) + 1)
    return downscale_local_mean(levels[np.searchsorted(edges, t)], SUPERSAMPLE)


def gratings(shape, seed, *, cell=40):
    """Sinusoids of random angle, frequency and phase, one per cell."""
    rng = np.random.default_rng(seed)
    rows, cols = np.indices(shape)
    out = np.zeros(shape)
    for top in range(0, shape[0], cell):
        for left in range(0, shape[1], cell):
            angle, frequency = rng.uniform(0, np.pi), rng.uniform(0.08, 0.25)
            block = (slice(top, top + cell), slice(left, left + cell))
            t = np.cos(angle) * rows[block] + np.sin(angle) * cols[block]
            out[block] = 0.5 + 0.35 * np.sin(2 * np.pi * frequency * t + rng.uniform(0, 6.3))
    return out


def in_cells(natural, oriented, seed, cell):
    """Half of the cells (at random) of ``natural`` replaced by ``oriented``."""
    rng = np.random.default_rng(seed)
    out = natural.copy()
    for top in range(0, natural.shape[0], cell):
        for left in range(0, natural.shape[1], cell):
            if rng.random() < 0.5:
                block = (slice(top, top + cell), slice(left, left + cell))
                out[block] = oriented[block]
    return out


def scenes(shape, quick):
    """Name -> (background, lower object, upper object), grey in [0, 1]."""
    out = {}
    natural = [("gravel", "grass", "chelsea"), ("brick", "grass", "coffee"),
               ("grass", "rocket", "chelsea"), ("coffee", "gravel", "astronaut")]
    for k, (back, lower, upper) in enumerate(natural[:1] if quick else natural):
        for oblique in (True,) if quick else (False, True):
            kind = "oblique boards" if oblique else "boards"
            out[f"{back} / {lower} / {upper}, in cells with {kind}"] = (
                in_cells(texture(back, shape), boards(shape, 10 + k, oblique=oblique), k, 50),
                in_cells(texture(lower, shape, (100, 100)), boards(shape, 20 + k,
                                                                  oblique=oblique), k + 5, 40),
                in_cells(texture(upper, shape, (20, 100)), boards(shape, 30 + k,
                                                                 oblique=oblique), k + 9, 40))
    out["boards / grass / chelsea"] = (boards(shape, 1), texture("grass", shape, (150, 200)),
                                       texture("chelsea", shape, (20, 170)))
    if quick:
        return out
    out["gravel / boards / boards"] = (texture("gravel", shape), boards(shape, 2),
                                       boards(shape, 3))
    out["boards / boards / boards"] = tuple(boards(shape, s) for s in (4, 5, 6))
    out["oblique boards everywhere"] = tuple(boards(shape, s, oblique=True) for s in (7, 8, 9))
    out["gratings everywhere"] = tuple(gratings(shape, s) for s in (1, 2, 3))
    return out


def compose(shape, bank, textures):
    background, *objects = textures
    image = background.copy()
    labels = np.full(shape, label_of(bank, "none", 1), dtype=np.int64)
    masks = {}
    for obj, tex in zip(OBJECTS, objects, strict=True):
        mask = superellipse(shape, obj["centre"], obj["half"])
        image[mask] = tex[mask]
        labels[mask] = label_of(bank, obj["direction"], obj["length"])
        masks[obj["name"]] = mask
    return image, labels, masks


def right_direction(labels, truth, bank):
    """Per patch: the label's direction is the truth's (the background: no motion or 2 px)."""
    directions = direction_of(bank)
    found, true = directions[np.maximum(labels, 0)], directions[np.maximum(truth, 0)]
    still = (true == BACKGROUND["direction"]) & (bank.values[np.maximum(labels, 0)] <= 2)
    return (found == true) | still


def run_scene(textures, bank, settings):
    image, labels, masks = compose(settings["shape"], bank, textures)
    blurred, truth = simulate(image, bank, labels=labels, noise=NOISE, seed=0)
    maps, seconds = {}, {}
    for name, aperture in (("before", False), ("after", "auto")):
        started = time.perf_counter()
        maps[name] = identify(blurred, bank, patch=settings["patch"], step=settings["step"],
                              aperture=aperture)
        seconds[name] = time.perf_counter() - started
        maps[f"{name} regularised"] = regularize(maps[name], image=blurred)
    sharpest = identify(blurred, bank, patch=settings["patch"], step=settings["step"],
                        scene_blur="sharpest")
    maps["sharpest regularised"] = regularize(sharpest, image=blurred, label_prior=0.5)
    fitted = fitted_label_prior(sharpest.posterior, bank, no_blur=FITTED_NO_BLUR,
                                where=sharpest.estimated)
    maps["fitted regularised"] = regularize(sharpest, image=blurred, label_prior=fitted)
    maps["fitted outlines regularised"] = refine_outlines(sharpest, blurred, label_prior=fitted)
    maps["appearance outlines regularised"] = refine_with_appearance(
        sharpest, blurred, label_prior=fitted, defocus=defocus_map(sharpest, blurred, DEFOCUS))
    smooth = identify(blurred, bank, patch=settings["patch"], step=settings["step"],
                      scene_blur="sharpest", local_smoothness=True)
    maps["local smoothness regularised"] = refine_with_appearance(
        smooth, blurred, label_prior=fitted_label_prior(smooth.posterior, bank,
                                                        no_blur=FITTED_NO_BLUR,
                                                        where=smooth.estimated),
        defocus=defocus_map(smooth, blurred, DEFOCUS))
    grid_truth = patch_truth(truth, maps["before"].grid)
    inside = grid_truth >= 0
    estimated = maps["before"].estimated
    row = {"ambiguous": float(maps["after"].ambiguous[estimated].mean()),
           "seconds": seconds}
    for region, where in (("background", grid_truth == 0), ("objects", grid_truth > 0)):
        for name, bmap in maps.items():
            over = where & (inside if "regularised" in name else estimated)
            right = right_direction(bmap.label, grid_truth, bank)
            row[region, name] = float(right[over].mean()) if over.any() else np.nan
        row[region, "ambiguous share"] = float(maps["after"].ambiguous[where & estimated].mean())
    return row, (blurred, truth, maps, masks)


def percent(share):
    return "-" if np.isnan(share) else f"{100 * share:.1f} %"


def report(rows, settings):
    header = ["scene (background / lower / upper)", "region", "ambiguous",
              "raw before", "raw after", "regularised before", "regularised after",
              "regularised, sharpest + P(no blur) = 0.5", "sharpest + fitted prior",
              "sharpest + fitted prior, outlines refined",
              "sharpest + fitted prior, appearance, outlines refined",
              "the same, local smoothness"]
    columns = ("before", "after", "before regularised", "after regularised",
               "sharpest regularised", "fitted regularised", "fitted outlines regularised",
               "appearance outlines regularised", "local smoothness regularised")
    lines, totals = [], {}
    for scene, row in rows.items():
        for region in ("background", "objects"):
            values = [row[region, n] for n in columns]
            for key, value in zip(columns, values, strict=True):
                totals.setdefault((region, key), []).append(value)
            lines.append([scene, region, percent(row[region, "ambiguous share"]),
                          *map(percent, values)])
    for region in ("background", "objects"):
        means = [np.nanmean(totals[region, k]) for k in columns]
        lines.append(["**mean over the scenes**", region, "", *map(percent, means)])
    ratio = np.mean([r["seconds"]["after"] / r["seconds"]["before"] for r in rows.values()])
    shape, patch, step = settings["shape"], settings["patch"], settings["step"]
    return "\n".join([
        "# The aperture problem: mixed motion over oriented textures", "",
        f"Machine: {machine()}", "",
        f"Scenes {shape[0]} x {shape[1]} in the layout of Fig. 4: static background, lower "
        "object moving 8 px horizontally, upper object 4 px vertically; bank "
        f"{BANK_SPEC}; patches {patch[0]} x {patch[1]}, step {step}; noise {NOISE}. "
        "Share of patches whose label has the right direction (background: no motion or "
        "2 px either way), raw over the estimated patches, regularised (default smoothness, "
        "contrast weights) over every patch; 'before': identify(aperture=False), 'after': "
        "the default (the ambiguous patches scored on their profile). 'ambiguous': share of "
        "the estimated patches of the region scored on their profile. Last columns: "
        "identify(scene_blur=\"sharpest\") regularised with label_prior=0.5, with a "
        f"fitted label prior (fitted_label_prior, P(no blur) = {FITTED_NO_BLUR}), and with "
        "it and the outlines refined (refine_outlines), and with the fitted prior weighed by "
        "each region's appearance too (refine_with_appearance, its outlines placed by "
        "windows read as split by a straight outline, the static regions it "
        "prunes possibly out of focus: defocus=, prior.DEFOCUS), and the same on a map whose "
        "patches may take a smoother scene along one axis (identify(..., "
        "local_smoothness=True)): the options for moving objects over a static scene, "
        "prior.md (e).", "",
        markdown_table(header, lines), "",
        f"identify takes {ratio:.2f} times as long with the profile scores (mean over the "
        "scenes; the decompositions of the projected PSFs are cached).", "",
    ]) + "\n"


def figure(example, bank, title):
    blurred, truth, maps, masks = example
    cmap, norm = label_cmap(bank)
    fig = Figure(figsize=(16, 4.2), layout="constrained")
    axes = fig.subplots(1, 5)
    axes[0].imshow(blurred, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    axes[0].set_title("simulated image")
    panels = [(truth, "true labels"),
              (maps["before regularised"].to_pixels("label"), "regularised, before"),
              (maps["after regularised"].to_pixels("label"), "regularised, after")]
    for ax, (labels, name) in zip(axes[1:4], panels, strict=True):
        labels = labels.astype(np.float64)
        labels[labels < 0] = np.nan
        ax.imshow(labels, cmap=cmap, norm=norm, interpolation="nearest")
        ax.set_title(name)
    axes[4].imshow(blurred, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    axes[4].imshow(np.ma.masked_where(~maps["after"].to_pixels("ambiguous"),
                                      np.ones(blurred.shape)),
                   cmap="autumn", alpha=0.45, interpolation="nearest")
    axes[4].set_title("ambiguous: scored on their profile")
    for ax in axes:
        for mask in masks.values():
            ax.contour(mask, levels=[0.5], colors="white", linewidths=0.8)
        ax.set_axis_off()
    fig.suptitle(f"{title}: green horizontal, blue vertical (light: short), yellow no "
                 "motion; white: object outlines")
    return fig


def main():
    parser = benchmark_parser(__doc__, "two small scenes, seconds")
    args = parser.parse_args()
    settings = dict(QUICK) if args.quick else {"shape": SHAPE, "patch": PATCH, "step": STEP}
    bank = PSFBank.from_spec(BANK_SPEC)
    rows, examples = {}, {}
    for name, textures in scenes(settings["shape"], args.quick).items():
        rows[name], examples[name] = run_scene(textures, bank, settings)
    text = report(rows, settings)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "aperture.md").write_text(text)
    shown = "boards / boards / boards" if not args.quick else \
        next(iter(examples))
    save_figure(figure(examples[shown], bank, shown), args.out / "aperture.png")


if __name__ == "__main__":
    main()
