"""Chromatic depth from defocus (issue 10, requirement 3): a bank with one PSF per channel.

A lens left with longitudinal chromatic aberration focuses its red, green and blue at
different distances, as some depth-from-defocus cameras do on purpose (P. Trouvé, F.
Champagnat, G. Le Besnerais, J. Sabater, T. Avignon and J. Idier, "Passive depth estimation
using chromatic aberration and a depth from defocus approach", Applied Optics 52(29),
2013). A depth on either side of the green's focus then blurs the green alike but the red
and the blue not: the channels tell the two sides apart, which one channel (or the
luminance) cannot.

Simulated here. Thin lens f = 25 mm at f/4, 8 um pixels; the green in focus at 1.6 m, the red
at 2.0 m, the blue at 1.3 m (``FOCUS``). The PSF of a channel at depth d is a disk of radius
half its blur circle's diameter (at least 0.5 px: a pixel's own spread), so 0.5 to 6.2 px
over the bank's depths 1.0 to 2.8 m by 0.1 m (19 entries): ``PSFBank.chromatic`` of the
three channels' disk banks. The lens without chromatic aberration, for comparison, has every
channel in focus at 1.6 m (the green's PSFs in every channel).

Scenes: scikit-image's colour photographs (astronaut, coffee, chelsea, rocket), cropped to
288 x 384, each cut into 2 x 4 blocks at the depths ``LAYOUT`` (both sides of the focus);
each channel blurred by its PSF at its block's depth, with white noise of sigma 0.01 per
channel (``blurmap.simulate(..., channel_axis=-1)``). 25 x 25 patches, step 8; the patches
whose window lies in one block are scored against its depth (each block and the one below
it blur the green about alike: 1.2 and 2.4 m, 1.3 and 2.1 m, 1.4 and 1.9 m).

Settings:

- *chromatic lens, luminance*: the luminance identified with the bank's luminance PSFs (the
  channels' PSFs mixed by the luminance's weights), what a grey reading sees;
- *chromatic lens, channels joint*: each channel scored with its own PSFs, the default of
  ``identify`` for a chromatic bank and a colour image;
- *the same, calibrated bank*: the bank ``calibrate(..., channels="each")`` finds from one
  128 x 128 photograph of a colour noise chart at each depth (its sharp image known), 13 x
  13 PSFs;
- *lens without chromatic aberration, channels joint*: the usual camera, its channels as
  joint evidence for one PSF.

Reported (mean over the scenes): the share of estimated patches at the true depth, within
one step (0.1 m), on the wrong side of the focus (true depth not 1.6 m, the estimate on the
other side of it or at it), the mean absolute depth error, raw and after ``regularize``
(every patch of a block), and the seconds of ``identify`` (the decompositions made).
Writes ``chromatic.md`` and ``chromatic.png`` (the first scene: the image, the truth, each
setting's regularised map) to ``--out``. ``--quick``: one 96 x 128 scene, 4 depths, a bank
step of 0.2 m (seconds).

Usage: python chromatic.py [--quick] [--out DIR]
"""

import time

import numpy as np
from matplotlib.figure import Figure
from skimage import color, data

from blurmap import PSFBank, identify, regularize, simulate
from blurmap.bank import centred, thin_lens_blur_diameter
from blurmap.cache import DecompositionCache
from blurmap.calibrate import calibrate
from blurmap.plot import save_figure
from blurmap.simulation import patch_truth
from common import benchmark_parser, machine, markdown_table

LENS = {"focal_length": 0.025, "f_number": 4.0, "pixel_pitch": 8e-6}
FOCUS = {"red": 2.0, "green": 1.6, "blue": 1.3}
"""The distance each channel is in focus at (m)."""
DEPTHS = np.round(np.arange(1.0, 2.81, 0.1), 2)
LAYOUT = ((1.0, 1.2, 1.3, 1.4), (2.8, 2.4, 2.1, 1.9))
"""The depths of the scene's 2 x 4 blocks (m): each upper one and the one below it blur the
green about alike (1.2 and 2.4 m exactly: 1 / d - 1 / 1.6 = -+ 0.21 dioptres)."""
SCENES = ("astronaut", "coffee", "chelsea", "rocket")
NOISE = 0.01
PATCH, STEP = 25, 8
FULL = {"scenes": SCENES, "shape": (288, 384), "layout": LAYOUT, "depths": DEPTHS,
        "target": 128}
QUICK = {"scenes": SCENES[:1], "shape": (96, 128), "layout": ((1.2, 1.4), (2.4, 1.8)),
         "depths": np.round(np.arange(1.0, 2.81, 0.2), 2), "target": 48}
SETTINGS = ("chromatic lens, luminance", "chromatic lens, channels joint",
            "chromatic lens, channels joint, calibrated bank",
            "lens without chromatic aberration, channels joint")
CALIBRATED_SIZE = 13
"""Side of the calibrated PSFs (the lens's widest disk is 11 px across)."""


def channel_bank(depths, focus):
    """The disk PSFs of one channel in focus at ``focus`` (m), one per depth."""
    diameters = thin_lens_blur_diameter(depths, focus_distance=focus, **LENS)
    return PSFBank.disk(np.maximum(diameters / 2, 0.5))


def lens_banks(depths):
    """The chromatic lens's bank, and that of the lens without chromatic aberration."""
    def bank(focus):
        return PSFBank.chromatic([channel_bank(depths, focus[c]) for c in FOCUS],
                                 values=depths, unit="m")
    return bank(FOCUS), bank(dict.fromkeys(FOCUS, FOCUS["green"]))


def calibrated_bank(lens, depths, size):
    """The chromatic lens's bank as ``calibrate(..., channels="each")`` finds it from one
    photograph of a colour noise chart at each depth (its sharp image known), noise as the
    scenes'; bins between the depths, so that their centres are the depths."""
    rng = np.random.default_rng(99)
    sharp, blurred, depth = [], [], []
    for k, d in enumerate(depths):
        chart = rng.random((size, size, 3))
        labels = np.full((size, size), k)
        sharp.append(chart)
        blurred.append(through(chart, lens, labels, seed=50 + k))
        depth.append(np.full((size, size), d))
    edges = np.concatenate([[1.5 * depths[0] - 0.5 * depths[1]],
                            (depths[1:] + depths[:-1]) / 2,
                            [1.5 * depths[-1] - 0.5 * depths[-2]]])
    return calibrate(sharp, blurred, depth=depth, bins=edges, size=CALIBRATED_SIZE,
                     channel_axis=-1, channels="each")


def depth_labels(shape, layout, depths):
    """The pixel map of the blocks' depth labels (indices into ``depths``)."""
    rows, cols = np.indices(shape)
    block_rows, block_cols = len(layout), len(layout[0])
    grid = np.array(layout)[rows * block_rows // shape[0], cols * block_cols // shape[1]]
    return np.searchsorted(depths, grid - 1e-9)


def through(scene, bank, labels, seed):
    """The colour scene through the lens: each channel blurred by its PSFs."""
    return simulate(scene, bank, labels=labels, noise=NOISE, seed=seed, channel_axis=-1)[0]


def colour_scene(name, shape):
    image = getattr(data, name)()[..., :3] / 255.0
    top, left = (np.array(image.shape[:2]) - shape) // 2
    return image[top:top + shape[0], left:left + shape[1]]


def scores(label, truth, depths, where):
    """Shares at the depth, within one step, on the wrong side, and the mean |error| (m)."""
    where = where & (truth >= 0) & (label >= 0)
    found, true = depths[label[where]], depths[truth[where]]
    focus = FOCUS["green"]
    off = ~np.isclose(true, focus)
    wrong = np.sign(found[off] - focus) != np.sign(true[off] - focus)
    return [np.mean(label[where] == truth[where]),
            np.mean(np.abs(label[where] - truth[where]) <= 1),
            np.mean(wrong) if off.any() else np.nan, np.mean(np.abs(found - true))]


def run_scene(name, settings, banks, cache, seed):
    chromatic, calibrated, plain = banks
    scene = colour_scene(name, settings["shape"])
    labels = depth_labels(settings["shape"], settings["layout"], settings["depths"])
    images = {"chromatic": through(scene, chromatic, labels, seed),
              "plain": through(scene, plain, labels, seed)}
    out, maps = {}, {}
    for setting, (lens, bank, channels) in zip(SETTINGS, (
            ("chromatic", chromatic, "luminance"), ("chromatic", chromatic, "joint"),
            ("chromatic", calibrated, "joint"), ("plain", plain, "joint")), strict=True):
        image = images[lens]
        options = {"patch": PATCH, "step": STEP, "channel_axis": -1, "channels": channels}
        identify(image, bank, cache=cache, **options)  # the decompositions, once
        started = time.perf_counter()
        raw = identify(image, bank, cache=cache, **options)
        seconds = time.perf_counter() - started
        smooth = regularize(raw, image=color.rgb2gray(image))
        truth = patch_truth(labels, raw.grid)
        out[setting] = [*scores(raw.label, truth, settings["depths"], raw.estimated),
                        *scores(smooth.label, truth, settings["depths"],
                                np.ones(truth.shape, bool)), seconds]
        maps[setting] = smooth
    return out, (images, labels, maps)


def table(results):
    header = ["setting", "raw: at the depth", "within one step", "wrong side of the focus",
              "mean error", "regularised: at the depth", "within one step",
              "wrong side of the focus", "mean error", "identify s"]
    rows = []
    for setting in SETTINGS:
        mean = np.nanmean([r[setting] for r in results], axis=0)
        rows.append([setting, *(f"{100 * v:.1f} %" for v in mean[:3]), f"{mean[3]:.2f} m",
                     *(f"{100 * v:.1f} %" for v in mean[4:7]), f"{mean[7]:.2f} m",
                     f"{mean[8]:.2f}"])
    return markdown_table(header, rows)


def per_scene_table(names, results):
    header = ["scene", *(f"{s}: within one step, regularised" for s in SETTINGS)]
    return markdown_table(header, [[name, *(f"{100 * r[s][5]:.1f} %" for s in SETTINGS)]
                                   for name, r in zip(names, results, strict=True)])


def _psf_error(calibrated, lens):
    """The largest pixel difference between a calibrated channel PSF and the lens's, over
    the lens PSF's peak."""
    worst = 0.0
    for mine, true in zip(calibrated.channel_psfs, lens.channel_psfs, strict=True):
        for a, b in zip(mine, true, strict=True):
            shape = np.maximum(a.shape, b.shape)
            worst = max(worst, np.abs(centred(a, shape) - centred(b, shape)).max() / b.max())
    return worst


def figure(shown, depths):
    images, labels, maps = shown
    fig = Figure(figsize=(3.2 * (2 + len(maps)), 3.4), layout="constrained")
    axes = fig.subplots(1, 2 + len(maps))
    axes[0].imshow(np.clip(images["chromatic"], 0, 1))
    axes[0].set_title("through the chromatic lens", fontsize=9)
    shown_image = None
    for ax, (title, values) in zip(axes[1:], [("truth (m)", depths[labels])] + [
            (name, bmap.to_pixels("value")) for name, bmap in maps.items()], strict=True):
        shown_image = ax.imshow(values, cmap="viridis", vmin=depths[0], vmax=depths[-1])
        ax.set_title(title.replace(", ", ",\n"), fontsize=9)
    for ax in axes:
        ax.set_axis_off()
    fig.colorbar(shown_image, ax=axes, shrink=0.8, label="depth (m)")
    return fig


def main():
    parser = benchmark_parser(__doc__, "one small scene, seconds")
    args = parser.parse_args()
    settings = QUICK if args.quick else FULL
    chromatic, plain = lens_banks(settings["depths"])
    started = time.perf_counter()
    calibrated = calibrated_bank(chromatic, settings["depths"], settings["target"])
    calibration_s = time.perf_counter() - started
    if not np.allclose(calibrated.values, settings["depths"]):
        raise RuntimeError("the calibration left out a depth")
    banks = (chromatic, calibrated, plain)
    cache = DecompositionCache()
    results, shown = [], None
    for seed, name in enumerate(settings["scenes"]):
        found, maps = run_scene(name, settings, banks, cache, seed)
        results.append(found)
        shown = shown or maps
        print(name, {k: np.round(v, 3).tolist() for k, v in found.items()}, flush=True)
    radii = {c: thin_lens_blur_diameter(settings["depths"], focus_distance=f, **LENS) / 2
             for c, f in FOCUS.items()}
    text = "\n".join([
        "# Chromatic depth from defocus: a PSF per colour channel", "",
        f"Machine: {machine()}", "",
        f"Thin lens f = {1000 * LENS['focal_length']:g} mm, f/{LENS['f_number']:g}, "
        f"{1e6 * LENS['pixel_pitch']:g} um pixels; in focus at "
        + ", ".join(f"{f} m ({c})" for c, f in FOCUS.items())
        + f"; disk PSFs of radius 0.5 to {max(r.max() for r in radii.values()):.1f} px over "
        f"the depths "
        f"{settings['depths'][0]} to {settings['depths'][-1]} m ({len(settings['depths'])} "
        f"entries). Scenes {', '.join(settings['scenes'])} ({settings['shape'][0]} x "
        f"{settings['shape'][1]}), in blocks at depths {settings['layout']} m, noise "
        f"{NOISE} per channel; {PATCH} x {PATCH} patches, step {STEP}; mean over the scenes. "
        "Wrong side: the estimate on the other side of the green's focus (1.6 m), or at it, "
        "where the truth is not. identify s: with the decompositions made (cached). "
        f"Calibrated bank: `calibrate(..., channels=\"each\")` on one {settings['target']} x "
        f"{settings['target']} photograph of a colour noise chart at each depth (noise "
        f"{NOISE}), {CALIBRATED_SIZE} x {CALIBRATED_SIZE} PSFs, in {calibration_s:.0f} s; "
        f"its PSFs differ from the lens's by {100 * _psf_error(calibrated, chromatic):.0f} % "
        "of their peak at most (largest pixel difference over the peak).", "",
        table(results), "",
        "Per scene:", "",
        per_scene_table(settings["scenes"], results), "",
        f"Total time {time.perf_counter() - started:.0f} s.",
    ]) + "\n"
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "chromatic.md").write_text(text)
    save_figure(figure(shown, settings["depths"]), args.out / "chromatic.png")


if __name__ == "__main__":
    main()
