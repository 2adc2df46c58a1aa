"""Real defocus (issue 10, requirement 8): each option of identify on the DFD photographs.

The 81 f/2.8 photographs of the ONERA DFD indoor training split (``../shared/data``, read only
by this benchmark; skipped when absent) with their registered depth maps, at their stored
size. Gaussian bank ``gaussian:0.2-2.5:0.1``, 21 x 21 patches, step 10, colour photographs.
Per photograph: the Spearman correlation between the patch blur and ``|1/d - 1/d_focus|``,
the focus fitted per photograph and method (``real_data.fit_focus``), over

- the estimated patches: the raw map's refined values, and the regularised map's;
- every patch with a depth (the peers' setting): the regularised map (``regularize(...,
  image=grey)``),

for each row of ``OPTIONS``: the paper's settings (one scale, no floor, regularize at the
defaults for float images: 4 nats, 4 neighbours), scales auto alone (requirements 1 and 4),
the defaults on these 8-bit photographs (scales auto, a white floor of 0.006, regularize at
8 nats on 8 neighbours: ``blurmap.eight_bit``), and those with ``channels="joint"``
(requirement 3), ``scene_blur="auto"`` (requirement 2), a fixed scene blur of 0.3 px
(about a camera pixel's own box, seen through the paper's prior) or
``local_smoothness=True`` (the scene allowed smoother along the rows or the columns, made
for motion scenes; ``scene_blur="sharpest"`` needs a no-blur PSF, which this bank lacks);
beside HiFST and the edge-based
peer of ``edge_peer.py`` (after Zhuo and Sim 2011 and Karaali and Jung 2018, simplified: see
there) on the same patches (those the first map estimated) and on every patch with a depth.

The defaults for photographs were chosen on every fourth photograph (000, 004, ..., 080:
``TUNING``); the report gives the other 60 apart (the held-out figure), then the tuning
ones and all 81.

Writes ``real_options.md`` and ``real_photo.png`` (two held-out photographs, at the median
and the lower quartile of the defaults' Spearman: the photo, the truth, the map before and
after, the confidence) to ``--out``. ``--quick``: two photographs at half size.
``--every K``: every K-th photograph (default all).

Usage: python real_options.py [--quick] [--every K] [--out DIR] [--data DIR]
"""

import time
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from skimage import color

import real_data
from blurmap import DecompositionCache, PSFBank, identify, regularize
from blurmap.plot import NOT_ESTIMATED_GREY, save_figure
from common import benchmark_parser, machine, markdown_table
from edge_peer import edge_blur_map

PAPER = "the paper's: one scale, no floor; regularize 4 nats, 4 neighbours"
DEFAULTS = "the defaults on 8-bit photographs"
OPTIONS = {PAPER: ({"scales": 1, "dither": 0}, {"smoothness": 4.0, "connectivity": 4}),
           "scales auto only (no floor; regularize 4 nats, 4 neighbours)": (
               {"dither": 0}, {"smoothness": 4.0, "connectivity": 4}),
           DEFAULTS: ({}, {}),
           "defaults, channels joint": ({"channels": "joint"}, {}),
           "defaults, scene blur auto": ({"scene_blur": "auto", "scales": 1}, {}),
           "defaults, scene blur 0.3 px (a camera pixel's box)": ({"scene_blur": 0.3}, {}),
           "defaults, local smoothness": ({"local_smoothness": True}, {})}
"""(identify's options, regularize's) of each row; the defaults on these 8-bit photographs:
scales auto and a floor of ``eight_bit.GAUSSIAN_DITHER`` in identify, 8 nats on 8 neighbours
in regularize (``eight_bit.PHOTO_SMOOTHNESS``, ``PHOTO_CONNECTIVITY``)."""
TUNING = range(0, 81, 4)
"""The photographs the defaults for photographs were chosen on (000, 004, ..., 080); the
others are the held-out figure."""


def score_photo(photo, depth_mm, bank, hifst, cache):
    grey = color.rgb2gray(photo)
    patch, step = real_data.DFD_PATCH, real_data.DFD_STEP
    found, seconds, used = {}, {}, None
    for name, (options, smoothing) in OPTIONS.items():
        started = time.perf_counter()
        raw = identify(photo, bank, patch=patch, step=step, channel_axis=-1, cache=cache,
                       **options)
        seconds[name] = time.perf_counter() - started
        depth = real_data.patch_depths(depth_mm, raw.rows, raw.cols, patch)
        if used is None:
            used = np.isfinite(depth) & raw.estimated
            rows, cols = raw.rows, raw.cols
        every = np.isfinite(depth)
        estimated = every & raw.estimated
        found[name, "estimated"] = _rho(raw.value_refined, depth, estimated)
        smooth = regularize(raw, image=grey, **smoothing)
        found[name, "every"] = _rho(smooth.value_refined, depth, every)
        found[name, "estimated, regularised"] = _rho(smooth.value_refined, depth, estimated)
    peers = {"edge-based peer (ours)": lambda: edge_blur_map(grey)}
    if hifst is not None:
        peers["HiFST"] = lambda: -real_data.hifst_sharpness(hifst, grey)
    for name, blur_map in peers.items():
        started = time.perf_counter()
        blur = real_data.patch_windows(blur_map(), rows, cols, patch).mean(axis=(2, 3))
        seconds[name] = time.perf_counter() - started
        found[name, "estimated"] = _rho(blur, depth, used)
        found[name, "estimated, regularised"] = found[name, "estimated"]
        found[name, "every"] = _rho(blur, depth, np.isfinite(depth))
    return found, seconds


def option_table(results, times):
    rows = []
    for name in [*OPTIONS, "edge-based peer (ours)", "HiFST"]:
        row = [name]
        for part in ("estimated", "estimated, regularised", "every"):
            rho = np.array([r.get((name, part), np.nan) for r in results])
            row.append(f"{np.nanmean(rho):.3f} ({np.nanmedian(rho):.3f})")
        spent = [t[name] for t in times if name in t]
        row.append(f"{np.median(spent):.2f}" if spent else "")
        rows.append(row)
    return markdown_table(["method", "estimated patches: raw refined values (HiFST: same "
                           "patches)", "estimated patches: regularised",
                           "every patch with a depth: regularised",
                           "seconds per photo (median)"], rows)


def figure_picks(indices, results):
    """The held-out photographs (all, if none) at the median and the lower quartile of the
    defaults' Spearman over every patch: typical ones, not the best."""
    pool = [i for i, index in enumerate(indices) if index not in TUNING] or range(len(indices))
    rho = np.array([results[i][DEFAULTS, "every"] for i in pool])
    order = [pool[j] for j in np.argsort(rho)]
    chosen = {order[len(order) // 2], order[len(order) // 4]}
    return [indices[i] for i in sorted(chosen)]


def before_after_figure(folder, picks, bank, cache, downsample):
    """Per photograph: the photo, the truth, the paper's regularised map, the defaults' raw
    and regularised maps (refined values, px) and the regularised map's confidence."""
    fig = Figure(figsize=(19, 2.9 * len(picks) + 0.4), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(picks), 6))
    magma = colormaps["magma"].with_extremes(bad=NOT_ESTIMATED_GREY)
    for row, index in zip(axes, picks, strict=True):
        photo, depth_mm = real_data.read_photo(folder, index, downsample)
        grey = color.rgb2gray(photo)
        maps = {}
        for name in (PAPER, DEFAULTS):
            options, smoothing = OPTIONS[name]
            raw = identify(photo, bank, patch=real_data.DFD_PATCH, step=real_data.DFD_STEP,
                           channel_axis=-1, cache=cache, **options)
            maps[name] = raw, regularize(raw, image=grey, **smoothing)
        raw, smooth = maps[DEFAULTS]
        depth = real_data.patch_depths(depth_mm, raw.rows, raw.cols, real_data.DFD_PATCH)
        focus, rho = real_data.fit_focus(smooth.value_refined[np.isfinite(depth)],
                                         depth[np.isfinite(depth)])
        paper_rho = _rho(maps[PAPER][1].value_refined, depth, np.isfinite(depth))
        metres = np.where(depth_mm > 0, depth_mm / 1000.0, np.nan)
        row[0].imshow(photo)
        row[0].set_title(f"photo {index:03d} (f/2.8, JPEG)", fontsize=9)
        defocus = np.abs(1 / metres - 1 / focus)
        shown = row[1].imshow(defocus, cmap=magma, vmin=0,
                              vmax=np.nanpercentile(defocus, 99))
        fig.colorbar(shown, ax=row[1], shrink=0.8).set_label("|1/d - 1/d_f| (1/m)")
        row[1].set_title(f"truth: defocus, fitted d_f = {focus:.2f} m", fontsize=9)
        panels = [(maps[PAPER][1], f"before: paper's settings, regularised ({paper_rho:.2f})"),
                  (raw, "defaults, raw (grey: not estimated)"),
                  (smooth, f"after: defaults, regularised ({rho:.2f})")]
        vmin, vmax = np.nanpercentile(np.concatenate(
            [b.value_refined.ravel() for b, _ in panels]), [1, 99])
        for ax, (bmap, title) in zip(row[2:5], panels, strict=True):
            shown = ax.imshow(bmap.to_pixels("value_refined"), cmap=magma, vmin=vmin,
                              vmax=vmax, interpolation="nearest")
            ax.set_title(title, fontsize=9)
        fig.colorbar(shown, ax=row[2:5].tolist(), shrink=0.8).set_label(
            "Gaussian sigma (px)")
        shown = row[5].imshow(smooth.to_pixels("confidence"), cmap="viridis", vmin=0, vmax=1,
                              interpolation="nearest")
        fig.colorbar(shown, ax=row[5], shrink=0.8).set_label("confidence")
        row[5].set_title("confidence of the regularised label", fontsize=9)
        for ax in row:
            ax.set_axis_off()
    fig.suptitle("Real defocus before and after the defaults for photographs (Spearman "
                 "against the truth over every patch with a depth, in brackets)", fontsize=10)
    return fig


def _rho(blur, depth, used):
    used = used & np.isfinite(blur)
    return real_data.fit_focus(blur[used], depth[used])[1] if used.sum() > 10 else np.nan


def main():
    parser = benchmark_parser(__doc__, "two photographs at half size")
    parser.add_argument("--every", type=int, default=1, help="every K-th photograph")
    parser.add_argument("--data", type=Path, default=real_data.DATA)
    args = parser.parse_args()
    folder = args.data / "dfd_indoor_train"
    args.out.mkdir(parents=True, exist_ok=True)
    if not folder.is_dir():
        print(f"no real defocus data at {folder} (give --data): nothing measured")
        (args.out / "real_options.md").write_text(
            f"# Options on real defocus\n\nMachine: {machine()}\n\n| data |\n|---|\n"
            f"| none at {folder} |\n")
        return
    indices = sorted(int(p.name[:3]) for p in folder.glob("*_f2.8.jpg"))
    indices = indices[:2] if args.quick else indices[::args.every]
    bank = PSFBank.from_spec(real_data.DFD_BANKS["blurmap Gaussian"])
    hifst = real_data.load_hifst()
    cache = DecompositionCache()
    started = time.perf_counter()
    results, times = [], []
    for index in indices:
        photo, depth_mm = real_data.read_photo(folder, index, 2 if args.quick else 1)
        found, seconds = score_photo(photo, depth_mm, bank, hifst, cache)
        results.append(found)
        times.append(seconds)
        print(f"photo {index:03d}: " + ", ".join(f"{k[0]} {k[1]} {v:.2f}"
                                                 for k, v in found.items()), flush=True)
    held_out = [i for i, index in enumerate(indices) if index not in TUNING]
    tuning = [i for i, index in enumerate(indices) if index in TUNING]
    parts = []
    for title, chosen in ((f"Held out: the {len(held_out)} photographs the defaults for "
                           "photographs were not chosen on", held_out),
                          (f"Tuning: the {len(tuning)} photographs they were chosen on "
                           "(every fourth, 000 to 080)", tuning),
                          (f"All {len(indices)}", range(len(indices)))):
        if chosen:
            parts += [f"## {title}", "", option_table([results[i] for i in chosen],
                                                      [times[i] for i in chosen]), ""]
    text = "\n".join([
        "# Options of identify on real defocus (DFD indoor photographs)", "",
        f"Machine: {machine()}", "",
        f"Photographs {', '.join(f'{i:03d}' for i in indices)} ({len(indices)}); Gaussian bank "
        f"`{real_data.DFD_BANKS['blurmap Gaussian']}`, 21 x 21 patches, step 10; Spearman "
        "against |1/d - 1/d_focus|, focus fitted per photograph and method: mean (median). "
        "The peers' maps are not regularised (their columns repeat their own map).", "",
        *parts, f"Total time {time.perf_counter() - started:.0f} s.",
    ]) + "\n"
    print(text)
    (args.out / "real_options.md").write_text(text)
    picks = figure_picks(indices, results)
    save_figure(before_after_figure(folder, picks, bank, cache, 2 if args.quick else 1),
                args.out / "real_photo.png")


if __name__ == "__main__":
    main()
