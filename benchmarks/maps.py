"""From costs to maps: regularised complete maps and sub-label values on simulated and real scenes.

(a) Coded-aperture depth stripes (the paper's Fig. 2 bank: Levin's aperture, 15 depths 2.4 to
    3.8 m; 21 x 21 patches, step 7, noise 0.01, Canny texture test): a natural scene in 15
    vertical stripes of increasing depth, for several scenes. Depth RMSE of the raw map over
    its estimated patches, of its sub-label values (``value_refined``), and of the
    regularised map over every patch inside one stripe (the textureless holes included).
    Target: regularised at most 0.6 times the raw RMSE.
(b) The Fig. 4 two-object scene (19 motion PSFs, 25 x 25 patches, step 5): each object's IoU
    (patches whose centre lies in the object, against the patches labelled with its
    direction) before (raw labels, estimated patches) and after regularisation (every patch).
(c) The smoothness sweep: on scenes of four kinds (coded depth stripes, Gaussian defocus
    stripes, 1-D horizontal motion with 1 x 45 patches, the two-object scene), the error of
    the regularised map for weights from 0 to 16 times the default, so that one can see that
    the default is near the best weight of each, with no per-image tuning.
(d) The real DFD photographs (``--data``/dfd_indoor_train, skipped when missing): Spearman
    of blurmap's raw, refined and regularised Gaussian-bank maps with ``|1/d - 1/d_focus|``
    (focus fitted per photograph, as in ``real_data.py``), next to HiFST's, on the estimated
    patches and on every patch with a depth.

Writes ``maps.md`` and ``maps.png`` (raw and regularised depth stripes, the two-object scene)
under ``--out`` (default benchmarks/results). ``--quick``: small scenes, 2 photographs.

Usage: python maps.py [--quick] [--out DIR] [--data DIR] [--images N]
"""

import time
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

import fig4_objects
import real_data
from blurmap import PSFBank, identify, regularize, simulate
from blurmap.plot import save_figure
from blurmap.regularize import DEFAULT_SMOOTHNESS
from blurmap.simulation import patch_truth
from common import (
    DEPTHS,
    NATURAL_SCENES,
    benchmark_parser,
    coded_aperture_bank,
    machine,
    markdown_table,
    mosaic,
)
from fig23_coded import natural_strip

NOISE = 0.01
SWEEP = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)  # times the default smoothness
FULL = {"stripe_width": 63, "height": 189, "step": 7, "scenes": 3, "fig4_shape": (225, 210),
        "fig4_patch": (25, 25), "fig4_step": 5, "depths": DEPTHS, "motion_shape": (150, 1800)}
QUICK = {"stripe_width": 42, "height": 63, "step": 7, "scenes": 1, "fig4_shape": (90, 84),
         "fig4_patch": (15, 15), "fig4_step": 3, "depths": DEPTHS[::4],
         "motion_shape": (30, 900)}


def rotated(scenes, start):
    return scenes[start:] + scenes[:start]


def rmse(found, true):
    return float(np.sqrt(np.mean((found - true) ** 2))) if found.size else np.nan


# -- scenes of each kind, with their patch settings ------------------------------------------

def coded_stripes(settings, index):
    bank = coded_aperture_bank(depths=settings["depths"])
    scene = natural_strip(settings["height"], settings["stripe_width"] * len(bank),
                          rotated(NATURAL_SCENES, 2 * index))
    image, truth = simulate(scene, bank, layout="cols", noise=NOISE, seed=10 + index)
    return image, truth, bank, {"patch": (21, 21), "step": settings["step"]}


def gaussian_stripes(settings, index):
    bank = PSFBank.gaussian(np.arange(0.5, 4.01, 0.5))
    width = settings["stripe_width"] * len(bank)
    scene = natural_strip(settings["height"], width, rotated(NATURAL_SCENES, 2 * index + 1))
    image, truth = simulate(scene, bank, layout="cols", noise=NOISE, seed=20 + index)
    return image, truth, bank, {"patch": (21, 21), "step": settings["step"]}


def motion_rows(settings, index):
    bank = PSFBank.motion(np.arange(1, 11))
    scene = mosaic(settings["motion_shape"], rotated(NATURAL_SCENES, index))
    image, truth = simulate(scene, bank, layout="cols", noise=NOISE, seed=30 + index)
    return image, truth, bank, {"patch": (1, 45), "step": (3, 15)}


def two_objects(settings, index):
    bank = PSFBank.from_spec(fig4_objects.BANK_SPEC)
    scene, labels, _ = fig4_objects.build_scene(settings["fig4_shape"], bank)
    image, truth = simulate(scene, bank, labels=labels, noise=NOISE, seed=40 + index)
    return image, truth, bank, {"patch": settings["fig4_patch"], "step": settings["fig4_step"]}


KINDS = {"coded depth stripes": coded_stripes, "Gaussian defocus stripes": gaussian_stripes,
         "1-D motion (1 x 45)": motion_rows, "two moving objects": two_objects}


def value_errors(bmap, truth_grid, *, every):
    """RMSE in the bank's unit of ``value`` and ``value_refined`` against the truth, over
    the patches inside one region (``every``: all of them; else the estimated ones)."""
    inside = truth_grid >= 0
    used = inside if every else inside & bmap.estimated
    true = bmap.bank.values[truth_grid[used]]
    return rmse(bmap.value[used], true), rmse(bmap.value_refined[used], true)


def label_error(bmap, truth_grid, *, every):
    """Share of wrong labels over the patches inside one region."""
    used = (truth_grid >= 0) & (True if every else bmap.estimated)
    return float(np.mean(bmap.label[used] != truth_grid[used])) if used.any() else np.nan


# -- (a) depth stripes ----------------------------------------------------------------------

def run_stripes(settings):
    rows, shown = [], None
    for index in range(settings["scenes"]):
        image, truth, bank, grid = coded_stripes(settings, index)
        started = time.perf_counter()
        raw = identify(image, bank, **grid)
        identify_s = time.perf_counter() - started
        started = time.perf_counter()
        smooth = regularize(raw, image=image)
        regularize_s = time.perf_counter() - started
        truth_grid = patch_truth(truth, raw.grid)
        raw_value, raw_refined = value_errors(raw, truth_grid, every=False)
        reg_value, reg_refined = value_errors(smooth, truth_grid, every=True)
        rows.append([index, int((truth_grid >= 0).sum()),
                     int(((truth_grid >= 0) & raw.estimated).sum()),
                     f"{100 * raw_value:.1f} cm", f"{100 * raw_refined:.1f} cm",
                     f"{100 * reg_value:.1f} cm", f"{100 * reg_refined:.1f} cm",
                     f"{reg_value / raw_value:.2f}, {reg_refined / raw_value:.2f}"
                     if raw_value else "-",
                     f"{identify_s:.2f} s",
                     f"{regularize_s:.2f} s"])
        shown = shown or (image, truth, raw, smooth)
    header = ["scene", "patches in one stripe", "estimated", "raw RMSE (estimated)",
              "raw refined", "regularised RMSE (every patch)", "regularised refined",
              "regularised / raw (value, refined)", "identify", "regularize"]
    return markdown_table(header, rows), shown


# -- (b) two objects ------------------------------------------------------------------------

def object_iou(bmap, masks, bank, *, every):
    """IoU per object: patches whose centre is in it, against those labelled with its
    direction (over the estimated patches unless ``every``)."""
    centre_r, centre_c = (np.rint(c).astype(int) for c in bmap.grid.centres())
    directions = fig4_objects.direction_of(bank)
    labelled = bmap.label >= 0 if not every else np.ones(bmap.grid.shape, bool)
    out = {}
    for obj in fig4_objects.OBJECTS:
        inside = masks[obj["name"]][np.ix_(centre_r, centre_c)]
        found = labelled & (directions[np.maximum(bmap.label, 0)] == obj["direction"])
        union = (inside | found).sum()
        out[obj["name"]] = float((inside & found).sum() / union) if union else np.nan
    return out


def run_objects(settings, seeds):
    bank = PSFBank.from_spec(fig4_objects.BANK_SPEC)
    scene, labels, masks = fig4_objects.build_scene(settings["fig4_shape"], bank)
    rows, shown = [], None
    for seed in range(seeds):
        image, _ = simulate(scene, bank, labels=labels, noise=NOISE, seed=seed)
        raw = identify(image, bank, patch=settings["fig4_patch"], step=settings["fig4_step"])
        smooth = regularize(raw, image=image)
        before = object_iou(raw, masks, bank, every=False)
        after = object_iou(smooth, masks, bank, every=True)
        rows.append([seed] + [f"{before[o['name']]:.2f} -> {after[o['name']]:.2f}"
                              for o in fig4_objects.OBJECTS])
        shown = shown or (image, raw, smooth)
    header = ["seed"] + [f"{o['name']} ({o['direction']} {o['length']} px) IoU raw -> "
                         "regularised" for o in fig4_objects.OBJECTS]
    return markdown_table(header, rows), shown


# -- (c) smoothness sweep -------------------------------------------------------------------

def run_sweep(settings):
    rows = []
    for kind, make in KINDS.items():
        image, truth, bank, grid = make(settings, 0)
        raw = identify(image, bank, **grid)
        truth_grid = patch_truth(truth, raw.grid)
        ordered = kind != "two moving objects"
        errors = []
        for factor in SWEEP:
            smooth = regularize(raw, smoothness=factor * DEFAULT_SMOOTHNESS, image=image)
            errors.append(value_errors(smooth, truth_grid, every=True)[0] if ordered
                          else label_error(smooth, truth_grid, every=True))
        best = int(np.nanargmin(errors))
        unit = bank.unit or "px"
        shown = [f"{e:.3f}" + (" *" if i == best else "") for i, e in enumerate(errors)]
        raw_error = (value_errors(raw, truth_grid, every=False)[0] if ordered
                     else label_error(raw, truth_grid, every=False))
        rows.append([kind, f"RMSE ({unit})" if ordered else "wrong labels",
                     f"{raw_error:.3f}"] + shown)
    header = ["scene", "error", "raw (estimated)"] + [f"x{f:g}" for f in SWEEP]
    return markdown_table(header, rows)


STEP_FACTORS = (1, 2, 3)  # times each ordered kind's own step
WEIGHTS = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)  # nats


def run_step_sweep(settings):
    """The ordered kinds at 1, 2 and 3 times their step, over absolute weights: the error
    at each weight over that at the case's best, and the worst such ratio of each weight
    (the default is the weight of least worst ratio)."""
    rows, ratios = [], []
    for kind, make in KINDS.items():
        if kind == "two moving objects":
            continue
        image, truth, bank, grid = make(settings, 0)
        for factor in STEP_FACTORS:
            step = tuple(factor * s for s in np.broadcast_to(grid["step"], 2))
            raw = identify(image, bank, patch=grid["patch"], step=step)
            truth_grid = patch_truth(truth, raw.grid)
            errors = np.array([value_errors(regularize(raw, smoothness=w, image=image),
                                            truth_grid, every=True)[0] for w in WEIGHTS])
            ratios.append((errors + 1e-9) / (np.nanmin(errors) + 1e-9))  # 0 / 0 is 1
            rows.append([kind, f"{step[0]} x {step[1]}"]
                        + [f"{e:.3f} ({r:.2f})" for e, r in zip(errors, ratios[-1],
                                                                 strict=True)])
    worst = np.nanmax(ratios, axis=0)
    rows.append(["worst ratio to the case's best", ""]
                + [f"{w:.2f}" + (" *" if i == int(np.argmin(worst)) else "")
                   for i, w in enumerate(worst)])
    header = ["scene", "step"] + [f"{w:g} nats" for w in WEIGHTS]
    return markdown_table(header, rows)


# -- (d) real defocus -----------------------------------------------------------------------

def run_real(args, settings_quick):
    folder = args.data / "dfd_indoor_train"
    if not folder.is_dir():
        print(f"no real defocus data at {folder} (give --data): part (d) skipped")
        return None
    available = sorted(int(p.name[:3]) for p in folder.glob("*_f2.8.jpg"))
    count = args.images if args.images is not None else (2 if settings_quick else
                                                         len(available))
    indices = available[:count]
    hifst = real_data.load_hifst()
    bank = PSFBank.from_spec(real_data.DFD_BANKS["blurmap Gaussian"])
    patch, step = real_data.DFD_PATCH, real_data.DFD_STEP
    results = {"estimated": [], "every patch with a depth": []}
    started = time.perf_counter()
    for index in indices:
        photo, depth_mm = real_data.read_photo(folder, index, 2 if settings_quick else 1)
        raw = identify(photo, bank, patch=patch, step=step, channel_axis=-1)
        grey = real_data.color.rgb2gray(photo)
        smooth = regularize(raw, image=grey)
        depth = real_data.patch_depths(depth_mm, raw.rows, raw.cols, patch)
        blur = {"raw value": raw.value, "refined value": raw.value_refined,
                "regularised": smooth.value_refined}
        if hifst is not None:
            sharp = real_data.hifst_sharpness(hifst, grey)
            blur["HiFST"] = -real_data.patch_windows(sharp, raw.rows, raw.cols,
                                                      patch).mean(axis=(2, 3))
        for part, used in (("estimated", np.isfinite(depth) & raw.estimated),
                           ("every patch with a depth", np.isfinite(depth))):
            fits = {}
            for name, b in blur.items():
                ok = used & np.isfinite(b)
                fits[name] = real_data.fit_focus(b[ok], depth[ok])[1] if ok.sum() > 10 \
                    else np.nan
            results[part].append(fits)
        print(f"photo {index:03d}: " + ", ".join(
            f"{k} {v:.2f}" for k, v in results["estimated"][-1].items()), flush=True)
    seconds = time.perf_counter() - started
    rows = []
    for part, fits in results.items():
        for name in fits[0]:
            rho = np.array([f[name] for f in fits])
            if part != "estimated" and name in ("raw value", "refined value"):
                continue  # the raw map has no value outside the estimated patches
            rows.append([part, name, f"{np.nanmean(rho):.3f}", f"{np.nanmedian(rho):.3f}",
                         int(np.isfinite(rho).sum())])
    text = (f"Photographs {indices[0]:03d}..{indices[-1]:03d} ({len(indices)}), Gaussian bank "
            f"`{real_data.DFD_BANKS['blurmap Gaussian']}`, {patch[0]} x {patch[1]} patches, "
            f"step {step[0]}, focus fitted per photograph and method; {seconds:.0f} s.\n\n")
    return text + markdown_table(["patches", "method", "mean Spearman", "median", "photos"],
                                 rows)


# -- picture --------------------------------------------------------------------------------

def figure(stripes, objects):
    image, truth, raw, smooth = stripes
    fig = Figure(figsize=(12, 8.5), layout="constrained")
    axes = fig.subplots(3, 2)
    bank = raw.bank
    norm = {"vmin": bank.values.min(), "vmax": bank.values.max(), "cmap": "turbo",
            "interpolation": "nearest"}
    axes[0, 0].imshow(image, cmap="gray")
    axes[0, 0].set_title("coded-aperture depth stripes (2.4 m left to 3.8 m right)")
    axes[0, 1].imshow(bank.values[truth], **norm)
    axes[0, 1].set_title("true depth")
    axes[1, 0].imshow(raw.to_pixels("value"), **norm)
    axes[1, 0].set_title(f"raw depth ({int(raw.estimated.sum())}/{raw.label.size} "
                         "patches estimated; white: not)")
    shown = axes[1, 1].imshow(smooth.to_pixels("value_refined", kind="linear"), **norm)
    axes[1, 1].set_title("regularised, sub-label values, linear between centres")
    fig.colorbar(shown, ax=axes[:2, 1], shrink=0.8).set_label("depth (m)")
    image, raw, smooth = objects
    labels = fig4_objects.label_cmap(raw.bank)
    for ax, bmap, title in ((axes[2, 0], raw, "two objects: raw labels"),
                            (axes[2, 1], smooth, "regularised")):
        ax.imshow(image, cmap="gray")
        ax.imshow(bmap.to_pixels("label").astype(float), cmap=labels[0], norm=labels[1],
                  alpha=0.6, interpolation="nearest")
        ax.set_title(title)
    for ax in axes.ravel():
        ax.set_axis_off()
    return fig


def main():
    parser = benchmark_parser(__doc__, "small scenes, 2 photographs")
    parser.add_argument("--data", type=Path, default=real_data.DATA,
                        help="folder holding dfd_indoor_train (part d)")
    parser.add_argument("--images", type=int, default=None,
                        help="photographs in (d); default all (2 with --quick)")
    args = parser.parse_args()
    settings = QUICK if args.quick else FULL
    args.out.mkdir(parents=True, exist_ok=True)
    computer = machine()
    stripes_table, stripes = run_stripes(settings)
    print(stripes_table, flush=True)
    objects_table, objects = run_objects(settings, 2 if args.quick else 5)
    print(objects_table, flush=True)
    sweep_table = run_sweep(settings)
    print(sweep_table, flush=True)
    step_table = run_step_sweep(settings)
    print(step_table, flush=True)
    real = run_real(args, args.quick)
    text = (f"# From costs to maps: regularised maps and sub-label values\n\nMachine: "
            f"{computer}\n\nDefault smoothness {DEFAULT_SMOOTHNESS:g} (nats of log "
            f"posterior per unit of the pairwise cost), contrast weights from the image, "
            f"default solver.\n\n## (a) Coded-aperture depth stripes\n\n{stripes_table}\n\n"
            f"## (b) Two moving objects (Fig. 4)\n\n{objects_table}\n\n"
            f"## (c) Smoothness sweep (error of the regularised map over every patch inside "
            f"one region; * the best weight)\n\n{sweep_table}\n\n"
            f"Over steps (1, 2 and 3 times each kind's own) and absolute weights: error "
            f"(ratio to the case's best weight); the last row gives each weight's worst "
            f"ratio, * the least (DEFAULT_SMOOTHNESS is chosen so):\n\n{step_table}\n")
    if real is not None:
        text += f"\n## (d) Real defocus (DFD indoor)\n\n{real}\n"
    (args.out / "maps.md").write_text(text)
    save_figure(figure(stripes, objects), args.out / "maps.png")
    print(text)


if __name__ == "__main__":
    main()
