"""Restoration: deblurring with the identified map against the blurred image, the best global
PSF, and the same restoration with the true map.

Scenes (grey, in [0, 1]) cut from three scikit-image photographs (camera, astronaut, coffee),
noise 0.003, 0.01 and 0.03:

- *motion stripes*: four vertical stripes moving horizontally by 2, 4, 6 and 8 px; bank
  horizontal motion 1..10 px; patches 21 x 21, step 10;
- *moving objects*: the layout of Fig. 4 (``fig4_objects.py``), the background cut from the
  photograph, objects from grass and chelsea, moving 8 px horizontally and 4 px vertically;
  bank ``box:1-10+box:2-10@90``; patches 25 x 25, step 5;
- *defocus stripes*: four stripes of Gaussian defocus sigma 1, 2, 3 and 3.5 px; bank sigma
  1..3.5 by 0.5; patches 21 x 21, step 10.

Each image is identified (default options), regularised (default), and restored with
``deblur`` (``method="gaussian"``, and ``"sparse"``), with the identified map and with the true
map (the true label on every patch that lies in one region, the regularised label on the
others: the bound); and, for comparison, with the median of the alpha fitted by the
identification on each label's patches (``alpha="fitted"``) instead of the default choice.
The best single global PSF: ``skimage.restoration.wiener`` (balance 1e-3 to 1e-1) and
``richardson_lucy`` (10, 20 or 40 iterations) with every PSF of the bank, the best PSNR
against the truth kept. PSNR and SSIM over the whole image (borders included: the global
methods assume periodic or reflected borders, ``deblur`` none). Time of ``deblur`` per
megapixel.

Writes ``restoration.md`` and ``restoration.png`` (one scene of each kind, before and
after), and
``restoration_real.png``: Levin's coded-aperture photograph shipped with blurmap restored with
its regularised map over its calibrated PSF rescaled to apertures of 7 to 23 px (the chart is
planar: one depth; ``method="sparse"``), and, where
``../shared/data`` is there (a benchmark may read it), the DFD indoor photograph 000 at f/2.8
restored with its regularised Gaussian map, beside the f/8 photograph of the same scene.
``--quick``: one small scene of each kind, one noise level.

Usage: python restoration.py [--quick] [--out DIR]
"""

import dataclasses
import time
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from skimage import color, io
from skimage import restoration as skimage_restoration
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from blurmap import PSFBank, identify, regularize, simulate
from blurmap.datasets import levin_coded_aperture
from blurmap.plot import save_figure
from blurmap.restoration import deblur
from blurmap.simulation import patch_truth
from common import benchmark_parser, grey, machine, markdown_table
from fig4_objects import OBJECTS, label_of, superellipse, texture

PHOTOS = ("camera", "astronaut", "coffee")
NOISES = (0.003, 0.01, 0.03)
SHAPE = (240, 240)
QUICK = {"shape": (72, 72), "photos": ("camera",), "noises": (0.01,)}
BALANCES = (1e-3, 3e-3, 1e-2, 3e-2, 1e-1)
RL_ITERATIONS = (10, 20, 40)
LEVIN_DIAMETERS = np.arange(7.0, 23.5, 1.0)  # the calibrated PSF rescaled, as in real_data.py
DATA = Path(__file__).parents[2] / "shared" / "data"  # a clone without it skips the DFD photo


def stripes(shape, n):
    """Pixel labels 0..n-1 in vertical stripes."""
    return np.repeat(np.arange(shape[1]) * n // shape[1], shape[0]).reshape(shape[::-1]).T


def motion_stripes(photo, shape):
    bank = PSFBank.motion(range(1, 11))
    labels = np.array([1, 3, 5, 7])[stripes(shape, 4)]
    return photo, bank, labels, {"patch": 21, "step": 10}


def moving_objects(photo, shape):
    bank = PSFBank.from_spec("box:1-10+box:2-10@90")
    scene = photo.copy()
    labels = np.full(shape, label_of(bank, "none", 1), dtype=np.int64)
    for obj, name in zip(OBJECTS, ("grass", "chelsea"), strict=True):
        mask = superellipse(shape, obj["centre"], obj["half"])
        scene[mask] = texture(name, shape, obj["offset"])[mask]
        labels[mask] = label_of(bank, obj["direction"], obj["length"])
    return scene, bank, labels, {"patch": 25, "step": 5}


def defocus_stripes(photo, shape):
    bank = PSFBank.gaussian(np.arange(1.0, 3.51, 0.5))
    labels = np.array([0, 2, 4, 5])[stripes(shape, 4)]
    return photo, bank, labels, {"patch": 21, "step": 10}


KINDS = {"motion stripes": motion_stripes, "moving objects": moving_objects,
         "defocus stripes": defocus_stripes}


def scores(truth, image):
    image = np.clip(image, 0, 1)
    return (peak_signal_noise_ratio(truth, image, data_range=1.0),
            structural_similarity(truth, image, data_range=1.0))


def best_global(blurred, scene, bank):
    """The best PSNR of Wiener and Richardson-Lucy with one PSF of the bank for the image."""
    best = {"wiener": (-np.inf, None), "richardson_lucy": (-np.inf, None)}
    for psf in bank:
        for balance in BALANCES:
            restored = skimage_restoration.wiener(blurred, psf, balance)
            best["wiener"] = max(best["wiener"], (scores(scene, restored)[0], restored),
                                 key=lambda t: t[0])
        for iterations in RL_ITERATIONS:
            restored = skimage_restoration.richardson_lucy(np.clip(blurred, 0, None), psf,
                                                           num_iter=iterations, clip=False)
            best["richardson_lucy"] = max(best["richardson_lucy"],
                                          (scores(scene, restored)[0], restored),
                                          key=lambda t: t[0])
    return {name: restored for name, (_, restored) in best.items()}


def true_map(bmap, truth):
    labels = patch_truth(truth, bmap.grid)
    return dataclasses.replace(bmap, label=np.where(labels >= 0, labels, bmap.label))


def run_case(kind, photo_name, noise, shape):
    whole = grey(photo_name)
    top, left = ((n - m) // 2 for n, m in zip(whole.shape, shape, strict=True))
    photo = whole[top:top + shape[0], left:left + shape[1]]  # the centre: the subject
    scene, bank, labels, grid = KINDS[kind](photo, shape)
    blurred, truth = simulate(scene, bank, labels=labels, noise=noise, seed=0)
    smooth = regularize(identify(blurred, bank, **grid), image=blurred)
    started = time.perf_counter()
    restored = {"deblur gaussian, identified map": deblur(blurred, smooth, method="gaussian")}
    seconds = time.perf_counter() - started
    started = time.perf_counter()
    restored["deblur sparse, identified map"] = deblur(blurred, smooth, method="sparse")
    sparse_seconds = time.perf_counter() - started
    restored["deblur gaussian, identified map, fitted alpha"] = deblur(blurred, smooth,
                                                              method="gaussian", alpha="fitted")
    exact = true_map(smooth, truth)
    restored["deblur gaussian, true map"] = deblur(blurred, exact, method="gaussian")
    restored["deblur sparse, true map"] = deblur(blurred, exact, method="sparse")
    restored.update({f"best global, {k}": v for k, v in
                     best_global(blurred, scene, bank).items()})
    row = {"blurred": scores(scene, blurred)}
    row.update({name: scores(scene, image) for name, image in restored.items()})
    megapixels = blurred.size / 1e6
    return row, {"gaussian": seconds / megapixels, "sparse": sparse_seconds / megapixels}, \
        (scene, blurred, restored)


def report(rows, timings, settings):
    methods = list(next(iter(rows.values())).keys())
    header = ["scene", "noise", *methods]
    lines = []
    for (kind, photo, noise), row in rows.items():
        lines.append([f"{kind}, {photo}", f"{noise:g}",
                      *(f"{row[m][0]:.2f} / {row[m][1]:.3f}" for m in methods)])
    means = {m: np.mean([row[m][0] for row in rows.values()]) for m in methods}
    kinds = sorted({key[0] for key in rows})
    per_kind = []
    for kind in kinds:
        chosen = [row for key, row in rows.items() if key[0] == kind]
        per_kind.append([kind, *(f"{np.mean([r[m][0] for r in chosen]):.2f}" for m in methods)])
    per_kind.append(["**all**", *(f"{means[m]:.2f}" for m in methods)])
    best_global_db = np.mean([max(row["best global, wiener"][0],
                                  row["best global, richardson_lucy"][0])
                              for row in rows.values()])
    gains = [
        f"- deblur (sparse, the default) with the identified map, over the blurred image: "
        f"{means['deblur sparse, identified map'] - means['blurred']:+.2f} dB (target +1); "
        f"gaussian {means['deblur gaussian, identified map'] - means['blurred']:+.2f} dB",
        f"- over the best global PSF (the better of Wiener and Richardson-Lucy per image, "
        f"{best_global_db:.2f} dB): sparse "
        f"{means['deblur sparse, identified map'] - best_global_db:+.2f} dB (target +0.5); "
        f"gaussian {means['deblur gaussian, identified map'] - best_global_db:+.2f} dB",
        f"- against the true map (the bound): sparse "
        f"{means['deblur sparse, identified map'] - means['deblur sparse, true map']:+.2f} dB "
        f"(target within 1 dB); gaussian "
        f"{means['deblur gaussian, identified map'] - means['deblur gaussian, true map']:+.2f}"
        " dB",
        f"- time of deblur per megapixel (median over the cases): sparse "
        f"{np.median([t['sparse'] for t in timings]):.1f} s, gaussian "
        f"{np.median([t['gaussian'] for t in timings]):.1f} s",
    ]
    return "\n".join([
        "# Restoration: deblurring with the identified map", "",
        f"Machine: {machine()}", "",
        f"Scenes {settings['shape'][0]} x {settings['shape'][1]} cut from "
        f"{', '.join(settings['photos'])}; see the script's notes. PSNR (dB) / SSIM over the "
        "whole image, borders included; 'true map': the true label on every patch inside "
        "one region; 'best global': one PSF of the bank and its parameter chosen with the "
        "truth.", "",
        markdown_table(header, lines), "",
        "Mean PSNR per kind of scene:", "",
        markdown_table(["kind", *methods], per_kind), "",
        *gains, "",
    ]) + "\n"


def crops_figure(examples):
    """One row per (title, example): the sharp scene, the blurred one and the restorations."""
    fig = Figure(figsize=(15, 3.4 * len(examples)), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(examples), 5))
    for row, (title, (scene, blurred, restored)) in zip(axes, examples, strict=True):
        shown = [("sharp", scene), ("blurred", blurred),
                 ("deblur sparse (default)", restored["deblur sparse, identified map"]),
                 ("deblur gaussian", restored["deblur gaussian, identified map"]),
                 ("best global PSF (Wiener)", restored["best global, wiener"])]
        for ax, (name, image) in zip(row, shown, strict=True):
            ax.imshow(np.clip(image, 0, 1), cmap="gray", vmin=0, vmax=1,
                      interpolation="nearest")
            psnr = "" if name == "sharp" else f" ({scores(scene, image)[0]:.1f} dB)"
            ax.set_title(f"{title}: {name}{psnr}" if name == "sharp" else name + psnr,
                         fontsize=9)
            ax.set_axis_off()
    return fig


def levin_restoration():
    """Levin's photograph, its regularised depth-index map and its all-in-focus restoration."""
    image, psf = levin_coded_aperture()
    bank = PSFBank.coded_aperture(psf, LEVIN_DIAMETERS, size=int(LEVIN_DIAMETERS[-1]))
    smooth = regularize(identify(image, bank, patch=21, step=10), image=image)
    started = time.perf_counter()
    restored = deblur(image, smooth, method="sparse")
    return image, smooth, restored, time.perf_counter() - started


def dfd_restoration(folder, index=0):
    """A DFD photograph at f/2.8, its regularised defocus map, the restoration, the f/8 one."""
    photo = io.imread(folder / f"{index:03d}_f2.8.jpg")
    reference = io.imread(folder / f"{index:03d}_f8.jpg")
    bank = PSFBank.from_spec("gaussian:0.2-2.5:0.1")
    raw = identify(photo, bank, patch=21, step=10, channel_axis=-1)
    smooth = regularize(raw, image=color.rgb2gray(photo))
    started = time.perf_counter()
    restored = deblur(photo, smooth, channel_axis=-1, method="sparse")
    return photo, smooth, restored, reference, time.perf_counter() - started


def real_figure(levin, dfd):
    rows = 1 if dfd is None else 2
    fig = Figure(figsize=(16, 4.6 * rows), layout="constrained")
    axes = np.atleast_2d(fig.subplots(rows, 4))
    image, smooth, restored, seconds = levin
    axes[0, 0].imshow(image, cmap="gray", vmin=0, vmax=0.5)
    axes[0, 0].set_title("Levin et al.'s coded-aperture photograph")
    shown = axes[0, 1].imshow(smooth.to_pixels("value"), cmap="turbo")
    axes[0, 1].set_title("regularised map: aperture diameter (px)")
    fig.colorbar(shown, ax=axes[0, 1], shrink=0.7)
    axes[0, 2].imshow(np.clip(restored, 0, 0.5), cmap="gray", vmin=0, vmax=0.5)
    axes[0, 2].set_title(f"all in focus: deblur(method='sparse'), {seconds:.0f} s")
    crop = (slice(60, 160), slice(120, 260))
    axes[0, 3].imshow(np.hstack([image[crop], np.clip(restored[crop], 0, 0.5)]), cmap="gray",
                      vmin=0, vmax=0.5)
    axes[0, 3].set_title("crop: before | after")
    if dfd is not None:
        photo, smooth, restored, reference, seconds = dfd
        axes[1, 0].imshow(photo)
        axes[1, 0].set_title("DFD indoor 000, f/2.8 (defocused)")
        shown = axes[1, 1].imshow(smooth.to_pixels("value_refined", kind="linear"),
                                  cmap="turbo")
        axes[1, 1].set_title("regularised defocus sigma (px)")
        fig.colorbar(shown, ax=axes[1, 1], shrink=0.7)
        axes[1, 2].imshow(np.clip(restored, 0, 1))
        axes[1, 2].set_title(f"deblur(method='sparse'), per channel, {seconds:.0f} s")
        crop = (slice(140, 330), slice(290, 420))  # the grid poster and the chair
        axes[1, 3].imshow(np.hstack([photo[crop] / 255.0, np.clip(restored[crop], 0, 1),
                                     reference[crop] / 255.0]))
        axes[1, 3].set_title("crop: f/2.8 | deblurred | f/8 (reference)")
    for ax in axes.ravel():
        ax.set_axis_off()
    return fig


def main():
    parser = benchmark_parser(__doc__, "one small scene per kind, seconds")
    args = parser.parse_args()
    settings = dict(QUICK) if args.quick else {"shape": SHAPE, "photos": PHOTOS,
                                               "noises": NOISES}
    rows, timings, examples = {}, [], {}
    for kind in KINDS:
        for photo in settings["photos"]:
            for noise in settings["noises"]:
                rows[kind, photo, noise], seconds, examples[kind, photo, noise] = run_case(
                    kind, photo, noise, settings["shape"])
                timings.append(seconds)
    text = report(rows, timings, settings)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "restoration.md").write_text(text)
    noise = 0.01 if 0.01 in settings["noises"] else settings["noises"][0]
    shown = [(f"{kind}, {photo}, noise {noise:g}", examples[kind, photo, noise])
             for kind, photo in (("motion stripes", settings["photos"][-1]),
                                 ("moving objects", settings["photos"][0]),
                                 ("defocus stripes", settings["photos"][0]))]
    save_figure(crops_figure(shown), args.out / "restoration.png")
    if not args.quick:
        folder = DATA / "dfd_indoor_train"
        dfd = dfd_restoration(folder) if folder.is_dir() else None
        save_figure(real_figure(levin_restoration(), dfd), args.out / "restoration_real.png")


if __name__ == "__main__":
    main()
