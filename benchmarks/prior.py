"""The scene prior fitted per image (issue 10, requirement 2): ``scene_blur="auto"`` against 0.

The prior of eq. (3) with a scene blur ``s`` (``blurmap.prior``): the scene's spectrum
``exp(-s^2 omega^2) / lambda`` instead of the paper's ``1 / lambda``, ``s`` fitted per image
by maximum likelihood over its textured patches (``identify(..., scene_blur="auto")``).
Each part compares the paper's prior (``s = 0``) with the fitted one on the same images.

(a) Moving objects over natural backgrounds: the Fig. 4 scene (``fig4_objects``: a tall
    object moving 8 px horizontally, a wide one 4 px vertically, the paper's 19-PSF bank,
    25 x 25 patches, step 5, noise 0.01) with the static background cut from each of several
    scikit-image photographs. Reported: the fitted ``s``; the share of the background's
    estimated patches labelled "no motion" (raw) and of all its patches after
    ``regularize(..., image=)`` (default smoothness); each object's IoU after it (patches of
    its direction against those whose centre lies in it).
(b) The paper's figures: Fig. 1 (1-D motion 1..10 px, 1 x 45 patches, the camera scene in
    rows, noise 0.01: share of correct labels), Fig. 2 (coded aperture, 15 depths 2.4..3.8 m,
    21 x 21 patches, natural scenes in stripes: correct labels and mean depth error) and
    Gaussian defocus stripes (sigma 1..3.5 px by 0.5, 21 x 21: correct and within one step).
(c) Real defocus (``../shared/data/dfd_indoor_train``, read only by this benchmark, skipped
    when absent): every fourth photograph, the Gaussian bank of ``real_data.py``; Spearman
    of the refined raw values (estimated patches) and of the regularised map (every patch
    with a depth), the focus fitted per photograph.
(d) What a fit of the scene blur can do on the backgrounds of (a): per image, per patch, on
    the true background (an oracle), with a label prior fitted by EM.
(e) The scene's whole spectrum measured on its sharp patches (``scene_blur="sharpest"``)
    and a label prior (``regularize(..., label_prior=0.5)``: the no-blur PSF as likely as
    all the motions together) or a fitted one (``fitted_label_prior``: P(no blur) fixed,
    the motions' shares fitted by EM), against the fitted scene blur, on the scenes of (a),
    every seed, with and without the outlines refined by smaller windows
    (``refine_outlines``) and with the label prior weighed by each region's appearance
    (``appearance_prior``; with the outlines, ``refine_with_appearance``); besides the
    IoU, the share of each object's patches labelled with its direction (inside) and the
    share of the patches of its direction that lie in it (precision); the same on eight
    backgrounds the settings were not chosen on (``HELD_OUT``, and ``HELD_OUT_LATER``, first
    run after the settings were fixed); the same recipe with each
    patch's scene allowed to be smoother along one axis (``local_smoothness=True``). Also
    Fig. 1 regularised with and without the label priors (the paper's own bank has a
    no-blur PSF, motion 1 px). Writes ``prior_spectrum.png``: three
    backgrounds, the regularised maps of the fitted scene blur, of the spectrum with
    P(no blur) = 0.5, of the fitted prior with the outlines refined, and of the recommended
    setting (fitted prior, appearance, outlines refined), without and with local smoothness.

Writes ``prior.md`` (and ``prior.png``: the Fig. 4 scene on one background, raw and
regularised labels for both priors) to ``--out``. ``--quick``: small images, one background,
part (c) on two photographs at half size (seconds).

Usage: python prior.py [--quick] [--out DIR] [--data DIR]
"""

import dataclasses
import time
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from skimage import color

import fig1_motion
import fig4_objects
import real_data
from blurmap import PSFBank, identify, regularize, simulate
from blurmap.appearance import DEFAULT_REFINEMENTS, appearance_prior, refine_with_appearance
from blurmap.defocus import defocus_map
from blurmap.engine import SMOOTHNESS_EXPONENTS, SMOOTHNESS_KNEE, SMOOTHNESS_PRICE
from blurmap.grid import PatchGrid
from blurmap.outlines import DEFAULT_REACH, refine_outlines
from blurmap.plot import save_figure
from blurmap.posterior import fitted_label_prior
from blurmap.prior import fit_scene_blur, measured_spectrum
from blurmap.simulation import accuracy, patch_truth
from common import benchmark_parser, coded_aperture_bank, machine, markdown_table
from fig23_coded import natural_strip
from maps import object_iou

BACKGROUNDS = ("gravel", "brick", "grass", "rocket", "coffee", "chelsea")
HELD_OUT = ("camera", "astronaut", "moon", "coins")
"""Backgrounds (e) was not tuned on: the fitted prior's share, the band, the windows and the
rounds were chosen on ``BACKGROUNDS``."""
HELD_OUT_LATER = ("hubble_deep_field", "immunohistochemistry", "cell")
"""scikit-image's other bundled photographs large enough for the scene, first run on it on
2026-12-24, after every setting of (e) was fixed: nothing was chosen on them since."""
MOVING_BACKGROUNDS = ("clock",)
"""Bundled photographs that are no static background: scikit-image's clock was "taken
while moving the camera in an approximately horizontal direction" (its docstring), so its
face is blurred along the lower object's motion. Reported apart, not counted as static."""
PRIORS = {"paper (s = 0)": 0.0, "fitted (auto)": "auto"}
FIGURE_PRIORS = {**{name: {"scene_blur": prior} for name, prior in PRIORS.items()},
                 "fitted (auto), local smoothness": {"scene_blur": "auto",
                                                     "local_smoothness": True}}
"""The priors of (b): the options of :func:`blurmap.identify`."""
NOISE = 0.01
FULL = {"backgrounds": BACKGROUNDS, "held_out": HELD_OUT + HELD_OUT_LATER,
        "moving": MOVING_BACKGROUNDS,
        "shape": fig4_objects.SHAPE, "patch": fig4_objects.PATCH, "step": fig4_objects.STEP,
        "seeds": 2, "fig1_scale": 0.5, "stripe": 63, "height": 189, "step2": 7,
        "photos_every": 4, "downsample": 1, "per_patch_every": 1}
QUICK = {"backgrounds": ("gravel",), "held_out": (), "moving": (), "shape": (120, 112),
         "patch": (15, 15), "step": 5, "seeds": 1, "fig1_scale": 0.25, "stripe": 30,
         "height": 63, "step2": 14, "photos_every": 40, "downsample": 2, "per_patch_every": 4}


# -- (a) moving objects over natural backgrounds --------------------------------------------

def objects_scene(background, shape, bank):
    """The Fig. 4 scene over ``background``: the sharp scene, pixel labels, object masks."""
    scene = fig4_objects.texture(background, shape)
    labels = np.full(shape, fig4_objects.label_of(bank, "none", 1), dtype=np.int64)
    masks = {}
    for obj in fig4_objects.OBJECTS:
        mask = fig4_objects.superellipse(shape, obj["centre"], obj["half"])
        scene[mask] = fig4_objects.texture(obj["texture"], shape, obj["offset"])[mask]
        labels[mask] = fig4_objects.label_of(bank, obj["direction"], obj["length"])
        masks[obj["name"]] = mask
    return scene, labels, masks


def objects_row(image, truth, masks, bank, settings, prior):
    bmap = identify(image, bank, patch=settings["patch"], step=settings["step"],
                    scene_blur=prior)
    smooth = regularize(bmap, image=image)
    true = patch_truth(truth, bmap.grid)
    static = true == fig4_objects.label_of(bank, "none", 1)
    iou = object_iou(smooth, masks, bank, every=True)
    return {"s": bmap.scene_blur, "none raw": np.mean(bmap.label[static & bmap.estimated] == 0),
            "none regularised": np.mean(smooth.label[static] == 0),
            **{name: value for name, value in iou.items()},
            "seconds": bmap.timings["total_s"], "maps": (bmap, smooth)}


def run_objects(settings):
    bank = PSFBank.from_spec(fig4_objects.BANK_SPEC)
    rows, shown = [], None
    for background in settings["backgrounds"]:
        scene, labels, masks = objects_scene(background, settings["shape"], bank)
        for seed in range(settings["seeds"]):
            image, truth = simulate(scene, bank, labels=labels, noise=NOISE, seed=seed)
            found = {name: objects_row(image, truth, masks, bank, settings, prior)
                     for name, prior in PRIORS.items()}
            for name, r in found.items():
                rows.append([background, seed, name, f"{r['s']:.1f}",
                             f"{100 * r['none raw']:.0f} %",
                             f"{100 * r['none regularised']:.0f} %",
                             *(f"{r[o['name']]:.2f}" for o in fig4_objects.OBJECTS),
                             f"{r['seconds']:.2f}"])
            if shown is None:
                shown = (background, image, {n: r["maps"] for n, r in found.items()})
    header = ["background", "seed", "prior", "s (px)", "background 'no motion' raw",
              "background 'no motion' regularised",
              *(f"IoU {o['name']} ({o['direction']} {o['length']} px)"
                for o in fig4_objects.OBJECTS), "identify s"]
    return markdown_table(header, rows), shown


# -- (d) what a prior can do on the backgrounds ---------------------------------------------

PER_PATCH = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
"""The scene blurs among which each patch picks its own (with its PSF and alpha)."""


def label_prior_em(posterior, iterations=50):
    """The label frequencies that make the patches' posteriors most likely (EM)."""
    prior = np.full(len(posterior), 1.0 / len(posterior))
    for _ in range(iterations):
        weights = posterior * prior[:, None]
        prior = (weights / weights.sum(axis=0, keepdims=True)).mean(axis=1)
    return prior


def with_posterior(bmap, posterior):
    """The raw map relabelled by ``posterior`` (its mode on the estimated patches)."""
    posterior = np.where(bmap.estimated[None], posterior, bmap.posterior)
    label = np.where(bmap.estimated, np.argmax(np.nan_to_num(posterior, nan=-1.0), axis=0), -1)
    return dataclasses.replace(bmap, posterior=posterior, label=label)


def limits_rows(background, settings, bank):
    """The background's "no motion" share for each way of fitting a prior: per image (the
    default), per patch, on the true background (an oracle), and a label prior fitted by EM
    over the per-image map's posteriors."""
    scene, labels, masks = objects_scene(background, settings["shape"], bank)
    image, truth = simulate(scene, bank, labels=labels, noise=NOISE, seed=0)
    grid = {"patch": settings["patch"], "step": settings["step"]}
    fitted = identify(image, bank, scene_blur="auto", **grid)
    static = patch_truth(truth, fitted.grid) == fig4_objects.label_of(bank, "none", 1)
    per_s = [identify(image, bank, scene_blur=s, **grid)
             for s in PER_PATCH[::settings["per_patch_every"]]]
    cost = np.nanmin(np.stack([m.cost for m in per_s]), axis=0)
    best = np.argmin(np.where(np.isnan(cost), np.inf, cost), axis=0)
    per_patch = dataclasses.replace(fitted, label=np.where(fitted.estimated, best, -1))
    none = fig4_objects.label_of(bank, "none", 1)
    oracle_s = fit_scene_blur(image, PSFBank.from_spec("box:1"), patch=settings["patch"],
                              mask=truth == none).scene_blur
    oracle = identify(image, bank, scene_blur=oracle_s, **grid)
    sharp = fig4_objects.texture(background, settings["shape"])  # the background, unblurred
    windows = PatchGrid.for_image(sharp.shape, settings["patch"], step=settings["step"]
                                  ).windows(sharp)[static]
    spectral = identify(image, bank, scene_blur=measured_spectrum(windows), **grid)
    prior = label_prior_em(fitted.posterior[:, fitted.estimated])
    em = fitted.posterior * prior[:, None, None]
    em = with_posterior(fitted, em / em.sum(axis=0, keepdims=True))
    rows = []
    for name, bmap, smooth in (
            (f"per image (auto), s = {fitted.scene_blur:.1f}", fitted, True),
            (f"per patch, s in {PER_PATCH[0]:g}..{PER_PATCH[-1]:g}", per_patch, False),
            (f"fitted on the true background (oracle), s = {oracle_s:.1f}", oracle, True),
            ("2-D spectrum of the sharp background (oracle)", spectral, True),
            (f"per image + label prior by EM (P(none) = {prior[0]:.2f})", em, True)):
        regularised = regularize(bmap, image=image) if smooth else None
        iou = object_iou(regularised, masks, bank, every=True) if smooth else {}
        rows.append([background, name,
                     f"{100 * np.mean(bmap.label[static & bmap.estimated] == 0):.0f} %",
                     f"{100 * np.mean(regularised.label[static] == 0):.0f} %" if smooth else "",
                     *(f"{iou[o['name']]:.2f}" if smooth else "" for o in fig4_objects.OBJECTS)])
    return rows


def run_limits(settings):
    bank = PSFBank.from_spec(fig4_objects.BANK_SPEC)
    rows = [row for background in settings["backgrounds"]
            for row in limits_rows(background, settings, bank)]
    return markdown_table(["background", "prior", "background 'no motion' raw",
                           "regularised", *(f"IoU {o['name']}" for o in fig4_objects.OBJECTS)],
                          rows)


# -- (e) the scene's spectrum and a label prior -------------------------------------------------

SPECTRUM_SETTINGS = {
    "scene blur (auto)": ("auto", None),
    "scene blur (auto) + P(no blur) = 0.5": ("auto", 0.5),
    "spectrum (sharpest)": ("sharpest", None),
    "spectrum (sharpest) + P(no blur) = 0.5": ("sharpest", 0.5),
    "spectrum (sharpest) + P(no blur) = 0.5, outlines refined": ("sharpest", "outlines"),
    "spectrum (sharpest) + fitted prior": ("sharpest", "fitted"),
    "spectrum (sharpest) + fitted prior, outlines refined": ("sharpest", "fitted outlines"),
    "spectrum (sharpest) + fitted prior, appearance": ("sharpest", "fitted appearance"),
    "spectrum (sharpest) + fitted prior, appearance, outlines refined":
        ("sharpest", "fitted appearance outlines"),
    "spectrum (sharpest), local smoothness + fitted prior, appearance, outlines refined":
        ("sharpest, local smoothness", "fitted appearance outlines"),
}
IDENTIFY_PRIORS = {"auto": {"scene_blur": "auto"}, "sharpest": {"scene_blur": "sharpest"},
                   "sharpest, local smoothness": {"scene_blur": "sharpest",
                                                  "local_smoothness": True}}
"""The priors of ``SPECTRUM_SETTINGS``: the options of :func:`blurmap.identify`."""
DEFOCUS = PSFBank.gaussian([0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0])
"""The blurs a static region may take in the recipe's pruning (``refine_with_appearance(...,
defocus=defocus_map(raw, image, DEFOCUS))``), chosen once, not tuned."""
FITTED_NO_BLUR = 0.7
"""The no-blur share of the fitted label prior (``fitted_label_prior``): 0.6 and 0.8 trade
the upper object for coffee's and chelsea's backgrounds (scratch sweep, this scene)."""


def regularised(raw, image, label_prior):
    """The regularised map of one setting of ``SPECTRUM_SETTINGS``: a label prior (None, a
    no-blur probability, or "fitted"), weighed by the regions' appearance and outlines
    refined where the setting says so."""
    if isinstance(label_prior, str):
        prior = 0.5
        if label_prior.startswith("fitted"):
            prior = fitted_label_prior(raw.posterior, raw.bank, no_blur=FITTED_NO_BLUR,
                                       where=raw.estimated)
        if label_prior == "fitted appearance outlines":
            started = time.perf_counter()  # 1-D patches cannot tell defocus from motion
            defocus = defocus_map(raw, image, DEFOCUS) if min(raw.grid.patch) > 1 else None
            scored_s = time.perf_counter() - started
            smooth = refine_with_appearance(raw, image, label_prior=prior, defocus=defocus)
            smooth.timings["appearance_s"] += scored_s
            return smooth
        looks_s = np.nan
        if "appearance" in label_prior:  # fitted in rounds of regularize
            started = time.perf_counter()
            prior = appearance_prior(raw, image, label_prior=prior).prior
            looks_s = time.perf_counter() - started
        smooth = (refine_outlines(raw, image, label_prior=prior)
                  if label_prior.endswith("outlines")
                  else regularize(raw, image=image, label_prior=prior))
        return dataclasses.replace(smooth, timings={**smooth.timings, "appearance_s": looks_s})
    return regularize(raw, image=image, label_prior=label_prior)


SHOWN_BACKGROUNDS = ("brick", "rocket", "chelsea")


def object_shares(bmap, masks, bank):
    """Per object: the share of its patches (centre inside) labelled with its direction, and
    the share of the patches of its direction whose centre is inside."""
    centre_r, centre_c = (np.rint(c).astype(int) for c in bmap.grid.centres())
    directions = fig4_objects.direction_of(bank)[np.maximum(bmap.label, 0)]
    out = {}
    for obj in fig4_objects.OBJECTS:
        inside = masks[obj["name"]][np.ix_(centre_r, centre_c)]
        found = directions == obj["direction"]
        out[obj["name"]] = (np.mean(found[inside]), (inside & found).sum() / max(found.sum(), 1))
    return out


def still_share(labels):
    """The share of ``labels`` that are no motion; NaN where there is none (a background
    without a textured patch, such as cell's)."""
    return float(np.mean(labels == 0)) if labels.size else np.nan


def percent(share):
    return "-" if np.isnan(share) else f"{100 * share:.0f} %"


def spectrum_rows(background, settings, bank):
    scene, labels, masks = objects_scene(background, settings["shape"], bank)
    grid = {"patch": settings["patch"], "step": settings["step"]}
    found = {name: [] for name in SPECTRUM_SETTINGS}
    shown = {}
    for seed in range(settings["seeds"]):
        image, truth = simulate(scene, bank, labels=labels, noise=NOISE, seed=seed)
        maps = {prior: identify(image, bank, **IDENTIFY_PRIORS[prior], **grid)
                for prior in {p for p, _ in SPECTRUM_SETTINGS.values()}}
        static = patch_truth(truth, maps["auto"].grid) == fig4_objects.label_of(bank, "none", 1)
        for name, (prior, label_prior) in SPECTRUM_SETTINGS.items():
            raw = maps[prior]
            smooth = regularised(raw, image, label_prior)
            iou = object_iou(smooth, masks, bank, every=True)
            shares = object_shares(smooth, masks, bank)
            found[name].append([still_share(raw.label[static & raw.estimated]),
                                np.mean(smooth.label[static] == 0),
                                *(iou[o["name"]] for o in fig4_objects.OBJECTS),
                                *(v for o in fig4_objects.OBJECTS for v in shares[o["name"]]),
                                raw.timings["total_s"],
                                smooth.timings.get("appearance_s", np.nan),
                                smooth.timings.get("outlines_s", np.nan)])
            if seed == 0:
                shown[name] = smooth
    rows = []
    for name, values in found.items():
        mean = np.mean(values, axis=0)
        rows.append([background, name, *(percent(v) for v in mean[:2]),
                     *(f"{v:.2f}" for v in mean[2:4]),
                     *(f"{100 * v:.0f} / {100 * w:.0f} %" for v, w in zip(
                         mean[4:8:2], mean[5:8:2], strict=True)),
                     f"{mean[8]:.1f}",
                     *("" if np.isnan(v) else f"{v:.2f}" for v in mean[9:11])])
    return rows, (image, shown)


def fig1_regularised_rows(settings):
    bank = PSFBank.motion(range(1, 11))
    scene = fig1_motion.scene_image("camera", settings["fig1_scale"])
    image, truth = simulate(scene, bank, layout="rows", noise=NOISE, seed=0)
    maps = {local: identify(image, bank, patch=(1, 45), step=(1, 45), local_smoothness=local)
            for local in (False, True)}
    true = patch_truth(truth, maps[False].grid)
    rows = []
    for name, label_prior, local in (
            ("uniform", None, False), ("P(no blur) = 0.5", 0.5, False),
            (f"fitted (P(no blur) = {FITTED_NO_BLUR})", "fitted", False),
            ("fitted, outlines refined", "fitted outlines", False),
            ("fitted, appearance, outlines refined", "fitted appearance outlines", False),
            ("fitted, appearance, outlines refined; local smoothness",
             "fitted appearance outlines", True)):
        smooth = regularised(maps[local], image, label_prior)
        near = np.abs(smooth.label - true) <= 1
        rows.append([f"Fig. 1 regularised, label prior {name}",
                     f"{100 * np.mean(smooth.label == true):.1f} %",
                     f"{100 * np.mean(near):.1f} %",
                     f"{100 * np.mean(smooth.label[true == 0] == 0):.1f} %",
                     f"{100 * np.mean(smooth.label[true > 0] == 0):.1f} %"])
    return markdown_table(["map", "correct", "within one step", "1 px rows read as 1 px",
                           "moving rows read as 1 px"], rows)


COVER_BINS = (0.0, 1e-9, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0 + 1e-9)
"""Edges of the share of a patch's window that the lower object covers."""
COVER_NAMES = ("0", "< 0.1", "0.1 - 0.2", "0.2 - 0.3", "0.3 - 0.5", "0.5 - 0.7", ">= 0.7")


def cover_rows(settings, bank, background="gravel"):
    """Where the IoU is lost: the share of patches labelled with the lower object's
    direction, by how much of their window the object covers (seed 0)."""
    scene, labels, masks = objects_scene(background, settings["shape"], bank)
    image, _ = simulate(scene, bank, labels=labels, noise=NOISE, seed=0)
    raw = identify(image, bank, patch=settings["patch"], step=settings["step"],
                   scene_blur="sharpest")
    obj = fig4_objects.OBJECTS[0]
    label = fig4_objects.label_of(bank, obj["direction"], obj["length"])
    cover = (raw.grid.windows(labels) == label).mean(axis=(2, 3))
    directions = fig4_objects.direction_of(bank)
    maps = {"spectrum (sharpest), raw": raw,
            "+ P(no blur) = 0.5, regularised": regularize(raw, image=image, label_prior=0.5),
            "+ P(no blur) = 0.5, outlines refined": regularised(raw, image, "outlines"),
            "+ fitted prior, outlines refined": regularised(raw, image, "fitted outlines"),
            "+ fitted prior, appearance, outlines refined":
                regularised(raw, image, "fitted appearance outlines")}
    rows = []
    for name, bmap in maps.items():
        found = (directions[np.maximum(bmap.label, 0)] == obj["direction"]) & (bmap.label >= 0)
        cells = []
        for low, high in zip(COVER_BINS[:-1], COVER_BINS[1:], strict=True):
            where = (cover >= low) & (cover < high) & (bmap.label >= 0)
            cells.append(f"{100 * found[where].mean():.0f} % ({where.sum()})"
                         if where.any() else "-")
        rows.append([name, *cells])
    return markdown_table(["map", *COVER_NAMES], rows)


def run_spectrum(settings):
    bank = PSFBank.from_spec(fig4_objects.BANK_SPEC)
    rows, shown = [], {}
    for background in settings["backgrounds"]:
        found, maps = spectrum_rows(background, settings, bank)
        rows += found
        if background in SHOWN_BACKGROUNDS or len(settings["backgrounds"]) == 1:
            shown[background] = maps
    held_out, moving = ([row for background in settings[group]
                         for row in spectrum_rows(background, settings, bank)[0]]
                        for group in ("held_out", "moving"))
    header = ["background", "prior", "background 'no motion' raw", "regularised",
              *(f"IoU {o['name']}" for o in fig4_objects.OBJECTS),
              *(f"{o['name']}: inside / precision" for o in fig4_objects.OBJECTS),
              "identify s", "appearance s", "outlines s"]
    return (markdown_table(header, rows), markdown_table(header, held_out),
            markdown_table(header, moving) if moving else "",
            fig1_regularised_rows(settings), cover_rows(settings, bank), shown)


def spectrum_figure(shown):
    bank = PSFBank.from_spec(fig4_objects.BANK_SPEC)
    code_of = np.array([{"none": 0.0, "horizontal": 1.0, "vertical": 2.0}[d]
                        for d in fig4_objects.direction_of(bank)])
    names = {"scene blur (auto)": "scene blur (auto)",
             "spectrum (sharpest) + P(no blur) = 0.5": "spectrum + P(no blur) = 0.5",
             "spectrum (sharpest) + fitted prior, outlines refined":
                 "spectrum + fitted prior,\noutlines refined",
             "spectrum (sharpest) + fitted prior, appearance, outlines refined":
                 "spectrum + fitted prior, appearance,\noutlines refined",
             "spectrum (sharpest), local smoothness + fitted prior, appearance, outlines "
             "refined": "the same, local smoothness"}
    fig = Figure(figsize=(18, 3 * len(shown)), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(shown), len(names) + 1))
    for row, (background, (image, maps)) in zip(axes, shown.items(), strict=True):
        row[0].imshow(image, cmap="gray")
        row[0].set_title(f"over {background}", fontsize=9)
        for ax, (name, title) in zip(row[1:], names.items(), strict=True):
            pixels = maps[name].grid.to_pixels(code_of[maps[name].label], uncovered=np.nan)
            ax.imshow(pixels, cmap="viridis", vmin=0, vmax=2, interpolation="nearest")
            ax.set_title(title, fontsize=9)
    for ax in axes.ravel():
        ax.set_axis_off()
    fig.suptitle("Direction of the label: none (dark), horizontal, vertical (yellow)",
                 fontsize=9)
    return fig


# -- (b) the paper's figures ------------------------------------------------------------------

def fig1_rows(settings):
    bank = PSFBank.motion(range(1, 11))
    scene = fig1_motion.scene_image("camera", settings["fig1_scale"])
    image, truth = simulate(scene, bank, layout="rows", noise=NOISE, seed=0)
    rows = []
    for name, options in FIGURE_PRIORS.items():
        bmap = identify(image, bank, patch=(1, 45), step=(1, 45), **options)
        score = accuracy(bmap, truth)
        rows.append(["Fig. 1: motion 1..10 px, 1 x 45", name, scene_blur_text(bmap),
                     f"{100 * score['correct']:.1f} %", f"{100 * score['within_one']:.1f} %",
                     "", f"{bmap.timings['total_s']:.2f}"])
    return rows


def stripes_rows(title, bank, settings, *, depth):
    scene = natural_strip(settings["height"], settings["stripe"] * len(bank))
    image, truth = simulate(scene, bank, layout="cols", noise=NOISE, seed=2)
    rows = []
    for name, options in FIGURE_PRIORS.items():
        bmap = identify(image, bank, patch=(21, 21), step=settings["step2"], **options)
        score = accuracy(bmap, truth)
        true = patch_truth(truth, bmap.grid)
        used = (true >= 0) & bmap.estimated
        error = np.abs(bank.values[bmap.label[used]] - bank.values[true[used]]).mean()
        rows.append([title, name, scene_blur_text(bmap), f"{100 * score['correct']:.1f} %",
                     f"{100 * score['within_one']:.1f} %",
                     f"{100 * error:.1f} cm" if depth else f"{error:.2f} px",
                     f"{bmap.timings['total_s']:.2f}"])
    return rows


def scene_blur_text(bmap):
    """The scene blur of the map's prior (of its base, under local smoothness), px."""
    return f"{getattr(bmap.scene_blur, 'base', bmap.scene_blur):.1f}"


def run_figures(settings):
    rows = fig1_rows(settings)
    rows += stripes_rows("Fig. 2: coded aperture, 21 x 21", coded_aperture_bank(), settings,
                         depth=True)
    rows += stripes_rows("Gaussian sigma 1..3.5 px, 21 x 21",
                         PSFBank.gaussian(np.arange(1.0, 3.51, 0.5)), settings, depth=False)
    return markdown_table(["scene", "prior", "s (px)", "correct", "within one step",
                           "mean error", "identify s"], rows)


# -- (c) real defocus -----------------------------------------------------------------------

def run_real(settings, data):
    folder = data / "dfd_indoor_train"
    if not folder.is_dir():
        print(f"no real defocus data at {folder} (give --data): part (c) skipped")
        return None
    indices = sorted(int(p.name[:3]) for p in folder.glob("*_f2.8.jpg"))
    indices = indices[::settings["photos_every"]]
    bank = PSFBank.from_spec(real_data.DFD_BANKS["blurmap Gaussian"])
    patch, step = real_data.DFD_PATCH, real_data.DFD_STEP
    found = {name: {"raw": [], "regularised": [], "s": [], "seconds": []} for name in PRIORS}
    for index in indices:
        photo, depth_mm = real_data.read_photo(folder, index, settings["downsample"])
        grey = color.rgb2gray(photo)
        for name, prior in PRIORS.items():
            raw = identify(photo, bank, patch=patch, step=step, channel_axis=-1,
                           scene_blur=prior)
            smooth = regularize(raw, image=grey)
            depth = real_data.patch_depths(depth_mm, raw.rows, raw.cols, patch)
            known = np.isfinite(depth)
            for part, bmap, used in (("raw", raw, known & raw.estimated),
                                     ("regularised", smooth, known)):
                found[name][part].append(
                    real_data.fit_focus(bmap.value_refined[used], depth[used])[1])
            found[name]["s"].append(raw.scene_blur)
            found[name]["seconds"].append(raw.timings["total_s"])
    rows = [[name, f"{np.mean(f['s']):.2f} ({np.min(f['s']):.1f}..{np.max(f['s']):.1f})",
             f"{np.mean(f['raw']):.3f} ({np.median(f['raw']):.3f})",
             f"{np.mean(f['regularised']):.3f} ({np.median(f['regularised']):.3f})",
             f"{np.median(f['seconds']):.2f}"] for name, f in found.items()]
    return (f"Photographs {', '.join(f'{i:03d}' for i in indices)} ({len(indices)}).\n\n"
            + markdown_table(["prior", "s (px): mean (range)",
                              "Spearman, refined raw values: mean (median)",
                              "Spearman, regularised, every patch with a depth",
                              "identify s per photo"], rows))


# -- the report -----------------------------------------------------------------------------

def figure(shown):
    background, image, maps = shown
    bank = PSFBank.from_spec(fig4_objects.BANK_SPEC)
    directions = fig4_objects.direction_of(bank)
    code_of = np.array([{"none": 0.0, "horizontal": 1.0, "vertical": 2.0}[d]
                        for d in directions])
    fig = Figure(figsize=(12, 4.2), layout="constrained")
    axes = fig.subplots(1, 5)
    axes[0].imshow(image, cmap="gray")
    axes[0].set_title(f"Fig. 4 scene over {background}")
    panels = [(name, kind, m) for name, pair in maps.items()
              for kind, m in zip(("raw", "regularised"), pair, strict=True)]
    for ax, (name, kind, bmap) in zip(axes[1:], panels, strict=True):
        code = np.where(bmap.label >= 0, code_of[np.maximum(bmap.label, 0)], np.nan)
        pixels = bmap.grid.to_pixels(code, uncovered=np.nan)
        ax.imshow(pixels, cmap="viridis", vmin=0, vmax=2, interpolation="nearest")
        ax.set_title(f"{name}, {kind}\n(s = {bmap.scene_blur:.1f} px)", fontsize=9)
    for ax in axes:
        ax.set_axis_off()
    fig.suptitle("Direction of the label: none (dark), horizontal, vertical (yellow); "
                 "white: not estimated", fontsize=9)
    return fig


def main():
    parser = benchmark_parser(__doc__)
    parser.add_argument("--data", type=Path, default=real_data.DATA,
                        help="the shared data folder (part c)")
    args = parser.parse_args()
    settings = QUICK if args.quick else FULL
    started = time.perf_counter()
    objects, shown = run_objects(settings)
    print(objects, flush=True)
    figures = run_figures(settings)
    print(figures, flush=True)
    limits = run_limits(settings)
    print(limits, flush=True)
    spectrum, held_out, moving, fig1_regularised, covers, spectrum_shown = run_spectrum(
        settings)
    print(spectrum, held_out, moving, fig1_regularised, covers, sep="\n\n", flush=True)
    real = run_real(settings, args.data)
    text = "\n".join([
        "# The scene prior fitted per image", "", f"Machine: {machine()}", "",
        "Prior of eq. (3) with a scene blur s (spectrum exp(-s^2 omega^2) / lambda; s = 0 is "
        "the paper's), fitted per image by maximum likelihood over its textured patches "
        "(`identify(..., scene_blur=\"auto\")`, candidates 0..2 px by 0.1).", "",
        "## (a) Two moving objects over natural backgrounds (Fig. 4 scene)", "",
        objects, "",
        "## (b) The paper's figures and Gaussian defocus", "", figures, "",
        "## (c) Real defocus (DFD indoor photographs)", "",
        real or "skipped (no data).", "",
        "## (d) What a prior can do on these backgrounds (seed 0)", "",
        "The scene blur fitted per image (the default of `scene_blur=\"auto\"`), chosen per "
        "patch among a few (each PSF at its best one: the profile likelihood), fitted on the "
        "true static background with the PSF known (an oracle no image offers), the whole "
        "2-D spectrum measured on the background's own sharp crop (its patches' DCT power, "
        "`blurmap.prior.measured_spectrum`: another oracle), and the "
        "label frequencies fitted by EM on the per-image map's posteriors (an empirical "
        "label prior). Not defaults: the evidence that no fit of this prior family brings "
        "every background to 'no motion'.", "",
        limits, "",
        f"## (e) The scene's spectrum, measured on its sharp patches, and a label prior "
        f"(mean of {settings['seeds']} seeds)", "",
        "`identify(..., scene_blur=\"sharpest\")`: a pilot map under the fitted scene blur; "
        "its patches whose most probable PSF is 'no motion' under a prior of 0.5 for it give "
        "the scene's DCT spectrum (less the noise), and the image is identified again under "
        "it. `regularize(..., label_prior=0.5)`: the same prior in the regularised map. "
        "Inside: the object's patches labelled with its direction; precision: the patches "
        "of its direction that lie in it. 'Fitted prior': `blurmap.posterior."
        f"fitted_label_prior`, P(no blur) = {FITTED_NO_BLUR} and the motions' shares fitted "
        "by EM on the raw posterior. 'Outlines refined': `blurmap.outlines.refine_outlines`"
        f" (the patches within {DEFAULT_REACH} grid steps of an outline rescored with 13 x 13 "
        "windows at the same centres, each choosing between no motion and the motion across "
        "the outline, in rounds); 'outlines s' is its time (the first regularisation "
        "included). 'Appearance': `blurmap.appearance.appearance_prior` weighs the label "
        "prior of each patch by each label's Gaussian density at the patch's brightness, "
        "contrast and gradient energy, fitted to the regularised map's regions, in rounds "
        "until the labels settle; with the outlines (`blurmap.appearance."
        "refine_with_appearance`), to the regions of the refined map, which is then refined "
        "again under it, the patches near the outlines included (`band_no_blur=None`), "
        f"up to {DEFAULT_REFINEMENTS} times, then the blurred regions whose removal "
        "lowers the energy under their own look are removed (`prune_regions`), each "
        "region removed being static and either sharp or out of focus by one Gaussian of "
        f"sigma {', '.join(f'{v:g}' for v in DEFOCUS.values)} px, whichever costs less over "
        "the whole region (`blurmap.defocus`, the Gaussians scored on the same patches "
        "under the same prior; not on 1-D patches, where a Gaussian is a blur along the "
        "patch as a motion is), and last the outlines are moved by up to one grid "
        "step where the 13 x 13 windows on them read as split by a straight outline, sharp "
        "on one side and blurred on the other (`blurmap.outlines.place_outlines`: each "
        "window scored exactly as all sharp, all blurred or split at every offset, the "
        "split's normal among the 3 of 16 orientations nearest the map's outline's; "
        "P(no blur) = 0.5 there). 'appearance s' is its time (its "
        "regularisations included; with the outlines, what follows the first refinement, "
        "and the Gaussians' scoring), "
        "and 'outlines s' that of its last refinement. 'Local smoothness': "
        "`identify(..., local_smoothness=True)`, each PSF scored on each patch under the "
        "spectrum and under it made smoother along the rows or the columns (a power law of "
        f"exponent {' or '.join(map(str, SMOOTHNESS_EXPONENTS))} from {SMOOTHNESS_KNEE} "
        f"cycles per px), each at a price of {SMOOTHNESS_PRICE:.4f} nats per pixel "
        f"difference and unit of exponent ({SMOOTHNESS_PRICE * 624:.0f} nats on a 25 x 25 "
        "patch), keeping the best (`blurmap.engine.LocalSmoothness`); the smaller windows "
        "of the outlines are scored under it too, the aperture's profiles under the "
        "spectrum alone.", "",
        spectrum, "",
        f"The same on backgrounds the settings above were not chosen on "
        f"({', '.join(settings['held_out'])}; the last "
        f"{len(set(HELD_OUT_LATER) & set(settings['held_out']))} first run after every "
        "setting was fixed):", "",
        held_out, "",
        *([f"A background that moves ({', '.join(settings['moving'])}: scikit-image's "
           "photograph of a wall clock taken while moving the camera horizontally): its "
           "face carries a horizontal motion blur of its own, along the lower object's, so "
           "'no motion' there and the lower object's precision are no measures of error. "
           "First run among the held-out backgrounds, moved here once its docstring was "
           "read:", "", moving, ""] if moving else []),
        "Where the IoU is lost (gravel, seed 0): the share of patches labelled with the "
        "lower object's direction (count in brackets), by the share of their window that "
        "the object covers. A patch whose centre lies in the object has about half its "
        "window or more in it; a map labelling each patch with its window's majority would "
        "have IoUs near 0.98.", "",
        covers, "",
        "The paper's Fig. 1 (its bank starts at 1 px, no motion; 1-D patches, where no "
        "spectrum is measured), regularised:", "",
        fig1_regularised, "",
        f"Total time {time.perf_counter() - started:.0f} s.",
    ]) + "\n"
    print(real or "", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "prior.md").write_text(text)
    save_figure(figure(shown), args.out / "prior.png")
    save_figure(spectrum_figure(spectrum_shown), args.out / "prior_spectrum.png")


if __name__ == "__main__":
    main()
