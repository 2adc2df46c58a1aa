"""The recipe of ``prior.py`` (e) on colour scenes: the luminance against joint channels.

Scene: the Fig. 4 layout of ``fig4_objects.py`` (225 x 210; a tall object moving 8 px
horizontally, a wide one moving 4 px vertically; bank ``box:1-10+box:2-10@90``; 25 x 25
patches, step 5) in colour: the background and the upper object (chelsea's fur) cut from
scikit-image's colour photographs, the lower object (grass, a grey texture) in three equal
channels. Each channel is blurred by its region's PSF and takes its own white noise of sigma
0.01. Backgrounds: the colour ones of ``prior.py`` (e), rocket, coffee and chelsea, and
astronaut, held out there.

Every setting identifies with the recipe, ``identify(..., scene_blur="sharpest",
local_smoothness=True)``, and regularises with ``refine_with_appearance`` under the fitted
label prior (P(no blur) = 0.7, the motions' shares by EM):

- *luminance, grey look*: the luminance scored, its brightness the appearance (the recipe of
  ``prior.md`` on the colour image's luminance);
- *luminance, colour look*: the same map, each channel's mean a feature of the look
  (``channel_axis``);
- *joint, colour look*: the channels scored as joint evidence (``channels="joint"``: one PSF
  and one member of the smoothness family per patch, the spectrum measured on every
  channel), the colour look.

Reported per background (mean over the seeds): the static background's share labelled "no
motion", each object's IoU (a patch counts as an object's when its label has the object's
direction), and the seconds of ``identify``. Writes ``colour_objects.md`` and
``colour_objects.png`` (the image and each setting's map, first seed) to ``--out``.
``--quick``: a 90 x 84 scene, 15 x 15 patches, a bank of the objects' motions and no
motion, one background, one seed (seconds).

Usage: python colour_objects.py [--quick] [--out DIR]
"""

import time

import numpy as np
from matplotlib.figure import Figure
from skimage import data

import fig4_objects
from blurmap import PSFBank, identify, simulate
from blurmap.appearance import refine_with_appearance
from blurmap.checks import as_float_image
from blurmap.defocus import defocus_map
from blurmap.plot import save_figure
from blurmap.posterior import fitted_label_prior
from blurmap.simulation import patch_truth
from common import benchmark_parser, machine, markdown_table
from maps import object_iou
from prior import DEFOCUS

NOISE = 0.01
FITTED_NO_BLUR = 0.7
FULL = {"backgrounds": ("rocket", "coffee", "chelsea", "astronaut"), "seeds": 2,
        "shape": fig4_objects.SHAPE, "patch": fig4_objects.PATCH, "step": fig4_objects.STEP,
        "bank": fig4_objects.BANK_SPEC}
QUICK = {"backgrounds": ("rocket",), "seeds": 1, "shape": (90, 84), "patch": (15, 15),
         "step": 5, "bank": "box:1,8+box:4@90"}  # the objects' motions and no motion
SETTINGS = {"luminance, grey look": ("luminance", False),
            "luminance, colour look": ("luminance", True),
            "joint, colour look": ("joint", True)}
"""Per setting: the channels identify scores, and whether the look reads the colours."""


def colour_texture(name, shape, offset=(0, 0)):
    """A crop of a scikit-image photograph as RGB floats in [0, 1] (a grey one repeated)."""
    image = getattr(data, name)() / 255.0
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=-1)
    top, left = offset
    crop = image[top:top + shape[0], left:left + shape[1], :3]
    if crop.shape[:2] != tuple(shape):
        raise ValueError(f"{name} is too small for a {shape} crop at {offset}")
    return crop


def colour_scene(background, shape, bank):
    """The Fig. 4 scene in colour: the sharp RGB scene, pixel labels, object masks."""
    scene = colour_texture(background, shape)
    labels = np.full(shape, fig4_objects.label_of(bank, "none", 1), dtype=np.int64)
    masks = {}
    for obj in fig4_objects.OBJECTS:
        mask = fig4_objects.superellipse(shape, obj["centre"], obj["half"])
        scene[mask] = colour_texture(obj["texture"], shape, obj["offset"])[mask]
        labels[mask] = fig4_objects.label_of(bank, obj["direction"], obj["length"])
        masks[obj["name"]] = mask
    return scene, labels, masks


def simulate_colour(scene, bank, labels, seed):
    """Each channel blurred by its regions' PSFs, with its own noise; and the pixel truth."""
    channels, truth = [], None
    for c in range(scene.shape[-1]):
        image, truth = simulate(scene[..., c], bank, labels=labels, noise=NOISE,
                                seed=3 * seed + c)
        channels.append(image)
    return np.stack(channels, axis=-1), truth


def regularised(raw, image, colour_look, channels):
    """The recipe's map of ``raw`` (identified on ``image`` with ``channels``), its look in
    colour or in luminance, its static regions possibly out of focus (``prior.DEFOCUS``)."""
    prior = fitted_label_prior(raw.posterior, raw.bank, no_blur=FITTED_NO_BLUR,
                               where=raw.estimated)
    defocus = defocus_map(raw, image, DEFOCUS, channel_axis=-1, channels=channels)
    if colour_look:
        return refine_with_appearance(raw, image, channel_axis=-1, label_prior=prior,
                                      defocus=defocus)
    return refine_with_appearance(raw, as_float_image(image, channel_axis=-1),
                                  label_prior=prior, defocus=defocus)


def background_rows(background, settings, bank):
    scene, labels, masks = colour_scene(background, settings["shape"], bank)
    found = {name: [] for name in SETTINGS}
    shown = {}
    for seed in range(settings["seeds"]):
        image, truth = simulate_colour(scene, bank, labels, seed)
        maps = {}
        for channels in dict.fromkeys(c for c, _ in SETTINGS.values()):  # luminance first
            started = time.perf_counter()
            maps[channels] = identify(image, bank, patch=settings["patch"],
                                      step=settings["step"], channel_axis=-1,
                                      channels=channels, scene_blur="sharpest",
                                      local_smoothness=True)
            maps[channels].timings["wall_s"] = time.perf_counter() - started
        static = patch_truth(truth, maps["luminance"].grid) == 0
        for name, (channels, colour_look) in SETTINGS.items():
            raw = maps[channels]
            smooth = regularised(raw, image, colour_look, channels)
            iou = object_iou(smooth, masks, bank, every=True)
            found[name].append([np.mean(smooth.label[static] == 0),
                                *(iou[o["name"]] for o in fig4_objects.OBJECTS),
                                raw.timings["wall_s"]])
            if seed == 0:
                shown[name] = smooth
        if seed == 0:
            shown["image"] = image
    rows = []
    for name, values in found.items():
        mean = np.mean(values, axis=0)
        rows.append([background, name, f"{100 * mean[0]:.0f} %", f"{mean[1]:.2f}",
                     f"{mean[2]:.2f}", f"{mean[3]:.1f}"])
    return rows, shown


def figure(shown, bank):
    code_of = np.array([{"none": 0.0, "horizontal": 1.0, "vertical": 2.0}[d]
                        for d in fig4_objects.direction_of(bank)])
    fig = Figure(figsize=(3.1 * (len(SETTINGS) + 1), 3.4 * len(shown)), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(shown), len(SETTINGS) + 1))
    for row, (background, maps) in zip(axes, shown.items(), strict=True):
        row[0].imshow(np.clip(maps["image"], 0, 1), interpolation="nearest")
        row[0].set_title(f"over {background}", fontsize=9)
        for ax, name in zip(row[1:], SETTINGS, strict=True):
            bmap = maps[name]
            pixels = bmap.grid.to_pixels(code_of[bmap.label], uncovered=np.nan)
            ax.imshow(pixels, cmap="viridis", vmin=0, vmax=2, interpolation="nearest")
            ax.set_title(name, fontsize=9)
    for ax in axes.ravel():
        ax.set_axis_off()
    fig.suptitle("Direction of the regularised label: none (dark), horizontal, vertical "
                 "(yellow)", fontsize=9)
    return fig


def main():
    args = benchmark_parser(__doc__).parse_args()
    settings = QUICK if args.quick else FULL
    bank = PSFBank.from_spec(settings["bank"])
    started = time.perf_counter()
    rows, shown = [], {}
    for background in settings["backgrounds"]:
        found, shown[background] = background_rows(background, settings, bank)
        rows += found
        print(markdown_table(["background", "setting", "bg", "lower", "upper", "s"], found),
              flush=True)
    table = markdown_table(
        ["background", "setting", "background: no motion", "IoU lower object",
         "IoU upper object", "identify s"], rows)
    text = "\n".join([
        "# The recipe on colour scenes: the luminance against joint channels", "",
        f"Machine: {machine()}", "",
        f"Fig. 4 scene {settings['shape'][0]} x {settings['shape'][1]} in colour, bank "
        f"`{settings['bank']}`, patches "
        f"{settings['patch'][0]} x {settings['patch'][1]}, step {settings['step']}, noise "
        f"{NOISE} per channel, mean of {settings['seeds']} seed(s); `identify(..., "
        "scene_blur=\"sharpest\", local_smoothness=True)`, then `refine_with_appearance` "
        f"under the fitted label prior (P(no blur) = {FITTED_NO_BLUR}), its outlines placed "
        "by windows read as split by a straight outline (`place_outlines`), the static "
        "regions it prunes possibly out of focus (`defocus=`, `prior.DEFOCUS`). See the "
        "script's "
        "docstring for the settings.", "",
        table, "",
        f"Total time {time.perf_counter() - started:.0f} s.",
    ]) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "colour_objects.md").write_text(text)
    save_figure(figure(shown, bank), args.out / "colour_objects.png")


if __name__ == "__main__":
    main()
