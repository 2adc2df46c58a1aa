"""blurmap on real photographs: a coded-aperture photo, calibrated kernel banks, real defocus.

(a) Levin et al.'s real coded-aperture photograph (bundled, ``blurmap.datasets``; a planar
    letter chart) with a bank made from its calibrated 15 x 15 PSF rescaled to blur diameters
    of 7 to 23 px (0.47x to 1.53x of the calibrated size, 1 px apart), 21 x 21 patches,
    step 10.
(b) The same photograph with the two bundled calibrated kernel banks, ``recover_kernel.mat``
    (8 kernels of growing size, no depths given: labelled 1..8) and ``FinalKernelResult.mat``
    (its first 8 kernels, depths 2.35 m to 3.05 m by 0.1 m). They were calibrated on another
    coded-aperture lens than Levin's, so this shows loading and running a calibration, not
    an accurate depth.
(c) Real defocus with depth truth: the ONERA indoor depth-from-defocus photographs, read from
    ``--data``/dfd_indoor_train (NNN_f2.8.jpg and NNN_depth_mm.png; the only part that reads
    ``--data``, skipped with a message when the folder is missing). Thin-lens blur grows with
    ``|1/d - 1/d_focus|``; the focus distance is unknown, so for every method it is fitted per
    image by maximising Spearman's rank correlation between the method's blur and that
    quantity over 60 log-spaced focus distances from 0.5 m to 10 m. Methods, all oriented as
    "more blur = larger" and compared on the same patches (blurmap's Canny-textured grid with
    at least half of the patch's depth valid, depth = median of the valid pixels):
    blurmap with a Gaussian bank and with a disk bank (luminance), HiFST (PyPI
    ``blur-detector``, optional: skipped with a message when not installed; its map is a
    sharpness in [0, 1], so its blur is minus the patch mean), a local-gradient baseline
    (minus the mean gradient magnitude over the patch's standard deviation), and a random
    score (the optimism of fitting the focus: what Spearman reaches with no information).

Writes ``real_levin.png``, ``real_kernels.png``, ``real_levin.md``, ``real_dfd.md`` and
``real_dfd.png`` to ``--out`` (default benchmarks/results). ``--quick``: 2 photographs
downsampled by 2 in (c) (seconds).

Usage: python real_data.py [--quick] [--out DIR] [--data DIR] [--images N]
"""

import time
import warnings
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from numpy.lib.stride_tricks import sliding_window_view
from scipy import ndimage, stats
from skimage import color, io

from blurmap import PSFBank, identify
from blurmap.datasets import coded_aperture_kernels_path, levin_coded_aperture
from blurmap.plot import save_figure
from common import benchmark_parser, machine, markdown_table, value_colours

DATA = Path(__file__).parents[2] / "shared" / "data"
LEVIN_DIAMETERS = np.arange(7.0, 23.5, 1.0)
LEVIN_QUICK_DIAMETERS = np.arange(7.0, 23.5, 4.0)
LEVIN_PATCH, LEVIN_STEP = (21, 21), (10, 10)
FINAL_KERNEL_DEPTHS = np.round(np.arange(2.35, 3.06, 0.1), 2)
DFD_BANKS = {"blurmap Gaussian": "gaussian:0.2-2.5:0.1", "blurmap disk": "disk:0.5-6:0.5"}
DFD_PATCH, DFD_STEP = (21, 21), (10, 10)
MIN_VALID_DEPTH = 0.5
FOCUS_GRID = np.geomspace(0.5, 10.0, 60)


# -- shared drawing -------------------------------------------------------------------------

def show_values(fig, ax, bmap, label, title):
    """The value map of ``bmap`` (grey: not estimated) with its colour bar."""
    cmap, norm = value_colours(bmap.bank.values)
    shown = ax.imshow(bmap.to_pixels("value"), cmap=cmap, norm=norm, interpolation="nearest")
    values = bmap.bank.values
    bar = fig.colorbar(shown, ax=ax, ticks=values[::2] if len(values) > 9 else values,
                       shrink=0.8)
    bar.set_label(label)
    ax.set_title(title)
    ax.set_axis_off()
    return shown


def share_text(bmap):
    return f"{int(bmap.estimated.sum())}/{bmap.label.size} patches estimated (grey: not)"


# -- (a) and (b): the coded-aperture photograph -----------------------------------------------

def levin_scale_bank(psf, diameters):
    return PSFBank.coded_aperture(psf, diameters, size=int(diameters[-1]))


def kernel_banks():
    recover = PSFBank.load(coded_aperture_kernels_path("recover_kernel.mat"))
    recover = PSFBank.from_arrays(recover.psfs, values=np.arange(1, len(recover) + 1),
                                  unit="index", name="recover_kernel.mat")
    final = PSFBank.load(coded_aperture_kernels_path("FinalKernelResult.mat"))
    final = PSFBank.from_arrays(final.psfs[:8], values=FINAL_KERNEL_DEPTHS, unit="m",
                                name="FinalKernelResult.mat (first 8)")
    return recover, final


def levin_figure(image, bmap):
    diameters = bmap.bank.values
    fig = Figure(figsize=(15, 4.2), layout="constrained")
    axes = fig.subplots(1, 3)
    axes[0].imshow(image, cmap="gray", interpolation="nearest")
    axes[0].set_title("Levin et al.'s coded-aperture photograph")
    axes[0].set_axis_off()
    show_values(fig, axes[1], bmap, "blur diameter (px; calibrated PSF = 15)",
                f"scale map: {share_text(bmap)}")
    axes[2].imshow(image, cmap="gray", interpolation="nearest")
    cmap, norm = value_colours(bmap.bank.values)
    axes[2].imshow(bmap.to_pixels("value"), cmap=cmap.with_extremes(bad=(0, 0, 0, 0)),
                   norm=norm, alpha=0.55, interpolation="nearest")
    axes[2].set_title("scale map over the photograph")
    axes[2].set_axis_off()
    fig.suptitle(f"(a) real coded aperture: calibrated 15 x 15 PSF rescaled to "
                 f"{diameters[0]:g}..{diameters[-1]:g} px, "
                 f"patches {LEVIN_PATCH[0]} x {LEVIN_PATCH[1]}, step {LEVIN_STEP[0]}")
    return fig


def kernels_figure(image, maps):
    fig = Figure(figsize=(15, 5.2), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=[4, 1.3])
    axes = top.subplots(1, 3)
    axes[0].imshow(image, cmap="gray", interpolation="nearest")
    axes[0].set_title("Levin et al.'s coded-aperture photograph")
    axes[0].set_axis_off()
    for ax, (label, bmap) in zip(axes[1:], maps.items(), strict=True):
        unit = "depth (m)" if bmap.bank.unit == "m" else "kernel index (1 = smallest)"
        show_values(top, ax, bmap, unit, f"{label}: {share_text(bmap)}")
    psfs = [p for bmap in maps.values() for p in bmap.bank.psfs]
    names = [f"{name[:5]} {v:g}" for name, bmap in maps.items() for v in bmap.bank.values]
    strip = bottom.subplots(1, len(psfs))
    for ax, psf, name in zip(strip, psfs, names, strict=True):
        ax.imshow(psf, cmap="magma", interpolation="nearest")
        ax.set_title(name, fontsize=7)
        ax.set_axis_off()
    fig.suptitle("(b) calibrated kernel banks (another coded-aperture lens) on Levin's "
                 "photograph; below, the kernels")
    return fig


def value_row(name, bmap):
    """Bank, patches estimated, median value and the most chosen value with its share."""
    values = bmap.value[bmap.estimated]
    counts = np.array([np.sum(values == v) for v in bmap.bank.values])
    top = int(np.argmax(counts))
    unit = bmap.bank.unit
    return [name, len(bmap.bank), f"{int(bmap.estimated.sum())} / {bmap.label.size}",
            f"{np.median(values):g} {unit}",
            f"{bmap.bank.values[top]:g} {unit} ({100 * counts[top] / len(values):.0f} %)"]


def run_levin(out, quick):
    image, psf = levin_coded_aperture()
    diameters = LEVIN_QUICK_DIAMETERS if quick else LEVIN_DIAMETERS
    bank = levin_scale_bank(psf, diameters)
    bmap = identify(image, bank, patch=LEVIN_PATCH, step=LEVIN_STEP)
    save_figure(levin_figure(image, bmap), out / "real_levin.png")
    recover, final = kernel_banks()
    maps = {name: identify(image, b, patch=LEVIN_PATCH, step=LEVIN_STEP)
            for name, b in (("recover_kernel.mat", recover),
                            ("FinalKernelResult.mat", final))}
    save_figure(kernels_figure(image, maps), out / "real_kernels.png")
    rows = [value_row(f"(a) calibrated 15 x 15 PSF rescaled to {diameters[0]:g}.."
                      f"{diameters[-1]:g} px ({diameters[0] / 15:.2f}x to "
                      f"{diameters[-1] / 15:.2f}x)", bmap)]
    rows += [value_row(f"(b) {name}, kernels of {m.bank.psfs[0].shape[0]} x "
                       f"{m.bank.psfs[0].shape[1]}", m) for name, m in maps.items()]
    header = ["bank", "PSFs", "patches estimated", "median", "most chosen (share)"]
    return (f"Photograph {image.shape[0]} x {image.shape[1]}, patches {LEVIN_PATCH[0]} x "
            f"{LEVIN_PATCH[1]}, step {LEVIN_STEP[0]}. No ground truth: the chart is planar, "
            "so one value should dominate.\n\n" + markdown_table(header, rows))


# -- (c) real defocus -----------------------------------------------------------------------

def load_hifst():
    try:
        import blur_detector
    except ImportError:
        print("blur-detector is not installed (pip install blur-detector): HiFST skipped")
        return None
    return blur_detector


def hifst_sharpness(blur_detector, grey):
    """HiFST's map (Golestaneh and Karam 2017): sharpness in [0, 1], 1 = sharpest."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its scikit-image deprecation and uint8 warnings
        return blur_detector.detectBlur(grey * 255.0, downsampling_factor=4, num_scales=4,
                                        scale_start=2, show_progress=False)


def patch_windows(array, rows, cols, patch):
    return sliding_window_view(array, patch)[np.ix_(rows, cols)]


def patch_depths(depth_mm, rows, cols, patch):
    """Median valid depth (m) per patch; NaN where under MIN_VALID_DEPTH of it is valid."""
    depth = np.where(depth_mm > 0, depth_mm / 1000.0, np.nan)
    windows = patch_windows(depth, rows, cols, patch).reshape(len(rows), len(cols), -1)
    valid = np.mean(np.isfinite(windows), axis=-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN patches
        median = np.nanmedian(windows, axis=-1)
    return np.where(valid >= MIN_VALID_DEPTH, median, np.nan)


def gradient_blur(grey, rows, cols, patch):
    """Minus the mean gradient magnitude of each patch over its standard deviation."""
    magnitude = np.hypot(ndimage.sobel(grey, axis=0), ndimage.sobel(grey, axis=1)) / 8
    mean_gradient = patch_windows(magnitude, rows, cols, patch).mean(axis=(2, 3))
    contrast = patch_windows(grey, rows, cols, patch).std(axis=(2, 3))
    return -mean_gradient / np.maximum(contrast, 1e-6)


def fit_focus(blur, depth):
    """Focus distance maximising Spearman(blur, |1/d - 1/d_focus|), and that Spearman."""
    defocus = np.abs(1.0 / depth[None, :] - 1.0 / FOCUS_GRID[:, None])
    ranks = stats.rankdata(defocus, axis=1)
    blur_ranks = stats.rankdata(blur)
    if np.ptp(blur_ranks) == 0:
        return np.nan, np.nan
    rho = np.array([np.corrcoef(blur_ranks, r)[0, 1] for r in ranks])
    best = int(np.nanargmax(rho))
    return FOCUS_GRID[best], rho[best]


def read_photo(folder, index, downsample):
    photo = io.imread(folder / f"{index:03d}_f2.8.jpg")
    depth = io.imread(folder / f"{index:03d}_depth_mm.png")
    if downsample > 1:
        photo = photo[::downsample, ::downsample]
        depth = depth[::downsample, ::downsample]
    return photo, depth


def score_photo(photo, depth_mm, banks, hifst, seed):
    """Blur per compared patch for every method, the patch depths, and the maps."""
    grey = color.rgb2gray(photo)
    maps = {name: identify(photo, bank, patch=DFD_PATCH, step=DFD_STEP, channel_axis=-1)
            for name, bank in banks.items()}
    first = next(iter(maps.values()))
    rows, cols = first.rows, first.cols
    depth = patch_depths(depth_mm, rows, cols, DFD_PATCH)
    used = np.isfinite(depth) & np.logical_and.reduce([m.estimated for m in maps.values()])
    blur = {name: m.value for name, m in maps.items()}
    sharpness = None
    if hifst is not None:
        sharpness = hifst_sharpness(hifst, grey)
        blur["HiFST"] = -patch_windows(sharpness, rows, cols, DFD_PATCH).mean(axis=(2, 3))
    blur["local gradient"] = gradient_blur(grey, rows, cols, DFD_PATCH)
    blur["random"] = np.random.default_rng(seed).random(depth.shape)
    return {name: b[used] for name, b in blur.items()}, depth[used], maps, sharpness, used


def run_dfd(folder, indices, downsample, hifst):
    banks = {name: PSFBank.from_spec(spec) for name, spec in DFD_BANKS.items()}
    results = []
    for index in indices:
        started = time.perf_counter()
        photo, depth_mm = read_photo(folder, index, downsample)
        blur, depth, _, _, _ = score_photo(photo, depth_mm, banks, hifst, seed=index)
        fits = {name: fit_focus(b, depth) for name, b in blur.items()}
        results.append({"index": index, "patches": depth.size, "fits": fits,
                        "seconds": time.perf_counter() - started})
        print(f"image {index:03d}: {depth.size} patches, " + ", ".join(
            f"{name} {rho:.2f}" for name, (_, rho) in fits.items()), flush=True)
    return banks, results


def spearman_table(results):
    methods = list(results[0]["fits"])
    rows = []
    for name in methods:
        rho = np.array([r["fits"][name][1] for r in results])
        focus = np.array([r["fits"][name][0] for r in results])
        q1, med, q3 = np.nanpercentile(rho, [25, 50, 75])
        wins = np.mean([r["fits"][name][1] > r["fits"]["HiFST"][1] for r in results]) \
            if "HiFST" in methods and name != "HiFST" else np.nan
        rows.append([name, f"{med:.3f}", f"{q1:.3f} .. {q3:.3f}", int(np.sum(np.isfinite(rho))),
                     f"{np.nanmedian(focus):.2f}",
                     "" if np.isnan(wins) else f"{100 * wins:.0f} %"])
    return markdown_table(["method", "median Spearman", "quartiles", "images",
                           "median fitted focus (m)", "images above HiFST"], rows)


def per_image_table(results):
    """Spearman (and the fitted focus) of every method on every photograph."""
    methods = list(results[0]["fits"])
    rows = [[f"{r['index']:03d}", r["patches"]]
            + [f"{r['fits'][m][1]:.2f} ({r['fits'][m][0]:.2f} m)" for m in methods]
            for r in results]
    return markdown_table(["image", "patches"] + [f"{m} (focus)" for m in methods], rows)


def representative_images(results, method="blurmap Gaussian"):
    """The images at the quartiles and median of ``method``'s Spearman."""
    order = sorted(results, key=lambda r: r["fits"][method][1])
    picks = [order[int(round(q * (len(order) - 1)))]["index"] for q in (0.75, 0.5, 0.25)]
    return list(dict.fromkeys(picks))


def dfd_figure(folder, picks, results, downsample, banks, hifst):
    by_index = {r["index"]: r for r in results}
    columns = 5 if hifst is not None else 4
    fig = Figure(figsize=(3.3 * columns, 2.35 * len(picks) + 3.6), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=[2.35 * len(picks), 3.6])
    axes = np.atleast_2d(top.subplots(len(picks), columns))
    gaussian = {"blurmap Gaussian": banks["blurmap Gaussian"]}
    for row, index in zip(axes, picks, strict=True):
        photo, depth_mm = read_photo(folder, index, downsample)
        _, _, maps, sharpness, _ = score_photo(photo, depth_mm, gaussian, hifst, seed=index)
        focus, rho = by_index[index]["fits"]["blurmap Gaussian"]
        depth = np.where(depth_mm > 0, depth_mm / 1000.0, np.nan)
        row[0].imshow(photo)
        row[0].set_title(f"photo {index:03d} (f/2.8)", fontsize=9)
        shown = row[1].imshow(depth, cmap="viridis")
        top.colorbar(shown, ax=row[1], shrink=0.8).set_label("depth (m)")
        row[1].set_title("depth truth (white: missing)", fontsize=9)
        defocus = np.abs(1 / depth - 1 / focus)
        shown = row[2].imshow(defocus, cmap="magma", vmin=0,
                              vmax=np.nanpercentile(defocus, 99))
        top.colorbar(shown, ax=row[2], shrink=0.8).set_label("|1/d - 1/d_f| (1/m)")
        row[2].set_title(f"defocus, fitted d_f = {focus:.2f} m", fontsize=9)
        cmap, norm = value_colours(maps["blurmap Gaussian"].bank.values, cmap="magma")
        shown = row[3].imshow(maps["blurmap Gaussian"].to_pixels("value"), cmap=cmap,
                              norm=norm, interpolation="nearest")
        values = maps["blurmap Gaussian"].bank.values
        top.colorbar(shown, ax=row[3], shrink=0.8, ticks=values[::4]).set_label(
            "Gaussian sigma (px)")
        row[3].set_title(f"blurmap Gaussian (Spearman {rho:.2f})", fontsize=9)
        if sharpness is not None:
            shown = row[4].imshow(1 - sharpness, cmap="magma", vmin=0, vmax=1)
            top.colorbar(shown, ax=row[4], shrink=0.8).set_label("1 - sharpness")
            row[4].set_title(f"HiFST blur (Spearman {by_index[index]['fits']['HiFST'][1]:.2f})",
                             fontsize=9)
        for ax in row:
            ax.set_axis_off()
    ax = bottom.subplots()
    methods = list(results[0]["fits"])
    rho = [[r["fits"][name][1] for r in results] for name in methods]
    ax.boxplot([np.array(v)[np.isfinite(v)] for v in rho], tick_labels=methods)
    ax.axhline(0, color="0.6", lw=0.8)
    ax.set_ylabel("Spearman(blur, |1/d - 1/d_f|)")
    ax.set_title(f"per-image Spearman over {len(results)} photographs (focus fitted per image "
                 "and method; grey maps: patches not estimated)")
    ax.grid(axis="y", alpha=0.3)
    return fig


def run_real_defocus(args, out):
    folder = args.data / "dfd_indoor_train"
    if not folder.is_dir():
        print(f"no real defocus data at {folder} (give --data): part (c) skipped")
        return None
    available = sorted(int(p.name[:3]) for p in folder.glob("*_f2.8.jpg"))
    count = args.images if args.images is not None else (2 if args.quick else len(available))
    indices = available[:count]
    downsample = 2 if args.quick else 1
    hifst = load_hifst()
    started = time.perf_counter()
    banks, results = run_dfd(folder, indices, downsample, hifst)
    seconds = time.perf_counter() - started
    picks = representative_images(results)
    save_figure(dfd_figure(folder, picks, results, downsample, banks, hifst),
                out / "real_dfd.png")
    settings = (f"Photographs {folder.name} {indices[0]:03d}..{indices[-1]:03d} "
                f"({len(indices)}), f/2.8 JPEG, luminance"
                f"{', downsampled by 2' if downsample > 1 else ''}; patches {DFD_PATCH[0]} x "
                f"{DFD_PATCH[1]}, step {DFD_STEP[0]}; banks "
                + ", ".join(f"{k} `{v}`" for k, v in DFD_BANKS.items())
                + f"; patches compared: Canny-textured with at least {MIN_VALID_DEPTH:.0%} valid "
                f"depth (median {int(np.median([r['patches'] for r in results]))} per image); "
                f"focus grid {FOCUS_GRID[0]:g}..{FOCUS_GRID[-1]:g} m, {len(FOCUS_GRID)} "
                f"log-spaced, fitted per image and method. {seconds:.0f} s in all "
                f"({seconds / len(indices):.1f} s per image, all methods)."
                + ("" if hifst is not None else " HiFST skipped: blur-detector not installed."))
    return (settings + "\n\n" + spearman_table(results) + "\n\nPer photograph: Spearman "
            "(fitted focus distance).\n\n" + per_image_table(results))


def main():
    parser = benchmark_parser(__doc__, "2 downsampled photos in (c)")
    parser.add_argument("--data", type=Path, default=DATA,
                        help="folder holding dfd_indoor_train (part c)")
    parser.add_argument("--images", type=int, default=None,
                        help="number of photographs in (c); default all (2 with --quick)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    computer = machine()  # before cv2 (HiFST) loads its own BLAS
    text = (f"# blurmap on a real coded-aperture photograph\n\nMachine: {computer}\n\n"
            + run_levin(args.out, args.quick) + "\n")
    (args.out / "real_levin.md").write_text(text)
    print(text)
    dfd = run_real_defocus(args, args.out)
    if dfd is not None:
        text = (f"# Real defocus: blur against |1/d - 1/d_focus|\n\nMachine: {computer}\n\n"
                + dfd + "\n")
        (args.out / "real_dfd.md").write_text(text)
        print(text)


if __name__ == "__main__":
    main()
