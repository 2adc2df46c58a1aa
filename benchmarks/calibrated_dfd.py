"""A PSF bank calibrated on real photographs (issue 10, requirement 6), tried on others.

The DFD indoor photographs (``../shared/data/dfd_indoor_train``, read only by this benchmark;
skipped when absent): each scene at f/8 (the near-sharp reference) and f/2.8, with a depth map
(mm). ``blurmap.calibrate`` estimates one PSF per depth bin from the f/8 -> f/2.8 pairs of one
half of the photographs (even indices, then odd: the halves swap), grey levels, 11 x 11 PSFs;
the other half is identified with that bank (21 x 21 patches, step 10), whose values are
depths. Per photograph of the identified half, over the estimated patches with a depth:

- the Spearman correlation of the estimated depth with the true depth, and the median
  absolute depth error (m), raw and after ``regularize`` (every patch with a depth);
- the Spearman of the chosen PSF's spread (its blur size) with ``|1/d - 1/d_focus|``, the
  focus fitted per photograph (``real_data.fit_focus``), beside the Gaussian bank's refined
  values on the same patches: does a calibrated bank rank the blur better than a model?

The two sides of the focus plane are told apart only by the shapes of the calibrated PSFs
(at f/2.8 the blur grows on both sides); the report gives the share of the patches whose
estimated depth is on the true side of the focus depth (the bin of the least spread PSF).

Two smoothness weights of the PSFs: blurmap's default and ten times it (no other setting
was tried on these photographs); and at the default, one PSF per bin and colour channel
(``calibrate(..., channels="each")``: a chromatic bank, its channels read jointly, which
tells the two sides of the focus apart where the lens's channels focus apart). Writes
``calibrated_dfd.md`` and ``calibrated_dfd.png`` (the bank of the even half at the default)
to ``--out``.
``--quick``: 4 photographs at half size, the default weight only.

Usage: python calibrated_dfd.py [--quick] [--out DIR] [--data DIR]
"""

import time
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from scipy import stats
from skimage import color, io

import real_data
from blurmap import DecompositionCache, PSFBank, calibrate, identify, regularize
from blurmap.multiscale import psf_spread
from blurmap.plot import save_figure
from common import benchmark_parser, machine, markdown_table

BINS = np.r_[np.arange(1.0, 4.01, 0.25), 4.5, 5.0, 6.0, 7.0, 8.5]
SIZE = 11
SMOOTHNESS = (0.01, 0.1)  # blurmap's default, and ten times it: how much the choice matters
RUNS = [(s, "luminance") for s in SMOOTHNESS] + [(SMOOTHNESS[0], "each")]
"""(smoothness, channels) of each calibration: the luminance at both weights, and each colour
channel at the default (a chromatic bank, the channels read jointly)."""


def read_pair(folder, index, downsample, *, colour=False):
    """The f/8 and f/2.8 photographs (grey, or float colour) and the depth (m)."""
    def read(name):
        image = io.imread(folder / name) / 255.0
        return image if colour else color.rgb2gray(image)

    sharp, blurred = read(f"{index:03d}_f8.jpg"), read(f"{index:03d}_f2.8.jpg")
    depth = io.imread(folder / f"{index:03d}_depth_mm.png") / 1000.0
    step = slice(None, None, downsample)
    return sharp[step, step], blurred[step, step], depth[step, step]


def evaluate(bank, photos, gaussian, cache):
    """Per photograph of ``photos``, the scores of the map under ``bank`` (a chromatic one
    reads the colour photographs' channels jointly, the others their luminance)."""
    spread = np.array([psf_spread(p) for p in bank])
    focus_depth = bank.values[np.argmin(spread)]
    rows = []
    for index, (_, photo, depth_m) in photos.items():
        colour = photo.ndim == 3
        blurred = color.rgb2gray(photo) if colour else photo
        bmap = identify(photo, bank, patch=real_data.DFD_PATCH, step=real_data.DFD_STEP,
                        channel_axis=-1 if colour else None, cache=cache)
        smooth = regularize(bmap, image=blurred)
        depth = real_data.patch_depths(depth_m * 1000.0, bmap.rows, bmap.cols,
                                       real_data.DFD_PATCH)
        used = np.isfinite(depth) & bmap.estimated
        every = np.isfinite(depth)
        if used.sum() < 10:
            continue
        found, truth = bmap.value[used], depth[used]
        model = identify(blurred, gaussian, patch=real_data.DFD_PATCH,
                         step=real_data.DFD_STEP, mask=bmap.mask, cache=cache)
        rows.append({
            "index": index,
            "depth rho": stats.spearmanr(found, truth)[0],
            "error": float(np.median(np.abs(found - truth))),
            "regularised rho": stats.spearmanr(smooth.value[every], depth[every])[0],
            "regularised error": float(np.median(np.abs(smooth.value[every] - depth[every]))),
            "blur rho": real_data.fit_focus(spread[bmap.label[used]], truth)[1],
            "gaussian rho": real_data.fit_focus(model.value_refined[used], truth)[1],
            "right side": float(np.mean((found >= focus_depth) == (truth >= focus_depth))),
        })
    return rows, focus_depth


def summary_row(name, rows, focus_depth, bank):
    def stat(key):
        values = np.array([r[key] for r in rows])
        return f"{np.nanmean(values):.3f} ({np.nanmedian(values):.3f})"

    return [name, len(bank), f"{focus_depth:.2f}", len(rows), stat("depth rho"),
            stat("error"), stat("regularised rho"), stat("regularised error"),
            stat("blur rho"), stat("gaussian rho"), stat("right side")]


def channel_foci(bank):
    """Per colour channel of a chromatic bank: the depth of its least spread PSF, and that
    spread."""
    parts = []
    for name, psfs in zip(("red", "green", "blue"), bank.channel_psfs, strict=True):
        spread = np.array([psf_spread(p) for p in psfs])
        best = int(np.argmin(spread))
        parts.append(f"{name} {bank.values[best]:.3g} m ({spread[best]:.2f})")
    return ", ".join(parts)


def bank_figure(bank):
    fig = Figure(figsize=(1.2 * len(bank), 1.8), layout="constrained")
    axes = fig.subplots(1, len(bank))
    for ax, psf, value in zip(np.atleast_1d(axes), bank, bank.values, strict=True):
        ax.imshow(psf, cmap="magma")
        ax.set_title(f"{value:.2f} m", fontsize=8)
        ax.set_axis_off()
    return fig


def main():
    parser = benchmark_parser(__doc__, "4 photographs at half size")
    parser.add_argument("--data", type=Path, default=real_data.DATA)
    args = parser.parse_args()
    folder = args.data / "dfd_indoor_train"
    args.out.mkdir(parents=True, exist_ok=True)
    header = ["calibrated on", "PSFs", "focus (m)", "photos", "Spearman depth", "median "
              "|error| (m)", "regularised Spearman", "regularised |error| (m)",
              "Spearman blur (spread)", "Gaussian bank, same patches", "right side of focus"]
    if not folder.is_dir():
        print(f"no real defocus data at {folder} (give --data): nothing measured")
        (args.out / "calibrated_dfd.md").write_text(
            f"# Calibrated bank\n\nMachine: {machine()}\n\n" + markdown_table(
                header, [["(no data)"] + [""] * (len(header) - 1)]) + "\n")
        return
    indices = sorted(int(p.name[:3]) for p in folder.glob("*_f8.jpg"))
    indices = indices[:4] if args.quick else indices
    downsample = 2 if args.quick else 1
    photos = {i: read_pair(folder, i, downsample, colour=True) for i in indices}
    grey = {i: (color.rgb2gray(x), color.rgb2gray(y), d) for i, (x, y, d) in photos.items()}
    gaussian = PSFBank.from_spec(real_data.DFD_BANKS["blurmap Gaussian"])
    cache = DecompositionCache(disk=False)
    started = time.perf_counter()
    table, banks, foci = [], {}, []
    for smoothness, channels in RUNS[::2] if args.quick else RUNS:  # quick: the default
        for name, parity in (("even photographs", 0), ("odd photographs", 1)):
            pairs = photos if channels == "each" else grey
            train = {i: p for i, p in pairs.items() if i % 2 == parity}
            test = {i: p for i, p in pairs.items() if i % 2 != parity}
            t0 = time.perf_counter()
            bank = calibrate([p[0] for p in train.values()], [p[1] for p in train.values()],
                             depth=[p[2] for p in train.values()], bins=BINS, size=SIZE,
                             smoothness=smoothness, channels=channels,
                             channel_axis=-1 if channels == "each" else None)
            calibrate_s = time.perf_counter() - t0
            banks.setdefault(name, bank)
            rows, focus = evaluate(bank, test, gaussian, cache)
            title = f"{name}, smoothness {smoothness:g}" + (
                ", each channel (joint)" if channels == "each" else "")
            table.append(summary_row(title, rows, focus, bank))
            if bank.channel_psfs is not None:
                foci.append(f"{name}: " + channel_foci(bank))
            print(f"{title}: {len(bank)} PSFs in {calibrate_s:.1f} s", flush=True)
    text = "\n".join([
        "# A PSF bank calibrated on real photographs, identified on others", "",
        f"Machine: {machine()}", "",
        f"Photographs {indices[0]:03d}..{indices[-1]:03d} ({len(indices)}), grey (or each "
        "colour channel), "
        f"{'half size' if downsample > 1 else 'stored size'}; f/8 -> f/2.8 PSFs of "
        f"{SIZE} x {SIZE} per depth bin (edges {', '.join(f'{b:g}' for b in BINS)} m) "
        "calibrated on one half, identified on the other (21 x 21 patches, step 10). "
        "Mean (median) over the photographs of the identified half. 'focus' is the depth of "
        "the calibrated PSF of least spread; 'right side' the share of patches whose "
        "estimated depth is on the side of it where the true depth is.", "",
        markdown_table(header, table), "",
        "Where each colour channel's calibrated PSFs are least spread (the depth, and the "
        "spread there, px):", "", *(f"- {line}" for line in foci), "",
        f"Total time {time.perf_counter() - started:.0f} s.",
    ]) + "\n"
    print(text)
    (args.out / "calibrated_dfd.md").write_text(text)
    save_figure(bank_figure(banks["even photographs"]), args.out / "calibrated_dfd.png")


if __name__ == "__main__":
    main()
