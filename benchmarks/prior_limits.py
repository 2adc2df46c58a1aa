"""What holds back the moving objects of issue 10's requirement 2 where the recipe misses them.

The Fig. 4 scene of ``prior.py`` (e) (a tall object moving 8 px horizontally and a wide one
4 px vertically over a static background, the paper's 19-PSF bank, 25 x 25 patches, step 5,
noise 0.01), on the backgrounds where the recommended recipe left the upper object's IoU
under 0.8 (coffee, until the aperture profiles' soft edges; astronaut; brick, on its first
draw since them) and on one where it did not (gravel), every noise draw. Each
is identified as the recipe says (``identify(..., scene_blur="sharpest",
local_smoothness=True)``), then regularised three ways:

- the recipe: :func:`blurmap.appearance.refine_with_appearance` under
  :func:`blurmap.posterior.fitted_label_prior` (P(no blur) = ``prior.FITTED_NO_BLUR``),
  the regions it prunes static and possibly out of focus (``defocus=``, ``prior.DEFOCUS``);
- without the look: :func:`blurmap.outlines.refine_outlines` under the same prior;
- the look of the true regions (an oracle no image offers): :func:`appearance_prior` fitted
  to the true label of every patch's centre (``labels=``, one round), the outlines refined
  under it (``band_no_blur=None``), as each refinement of the recipe does.

If the oracle misses the object too, the look of its regions is not what is missing: its
parts look like the background, and the blur's evidence there is too weak to hold them.
The second table counts that evidence on the raw map: the background's patches whose
posterior favours some motion over no motion by more than ``STRONG`` nats (false evidence
a prior must overcome), and the upper object's patches favouring its direction (vertical,
any length) by less than ``WEAK`` nats (true evidence too weak to hold against the prior).
The third asks whether the recipe misses because it stops at a poor labelling of its own
model or because its model prefers that labelling: the energy that
:func:`blurmap.regularize` minimises (the raw evidence, the fitted label prior weighed by the
look and regions of the labels themselves, the pairwise costs) of the recipe's labels,
against the same labels corrected where the truth is beyond doubt (patches more than
``MARGIN`` grid steps inside an object given its label where the recipe gave another
direction; patches more than ``MARGIN`` steps from every object given no motion where the
recipe gave a motion). A correction that raises the energy is one no better search of
this model would make.

Writes ``prior_limits.md`` to ``--out``; ``--quick``: a small scene, gravel, one draw.

Usage: python prior_limits.py [--quick] [--out DIR]
"""

import time

import numpy as np
from scipy import ndimage

import fig4_objects
from blurmap import PSFBank, identify, simulate
from blurmap.appearance import (
    DEFAULT_WEIGHT,
    REGION_WEIGHT,
    appearance_prior,
    label_log_densities,
    labels_energy,
    patch_features,
    refine_with_appearance,
    region_log_densities,
)
from blurmap.defocus import defocus_map
from blurmap.outlines import refine_outlines
from blurmap.posterior import fitted_label_prior
from blurmap.regularize import energy, energy_problem, unary_from_posterior
from blurmap.simulation import patch_truth
from common import benchmark_parser, machine, markdown_table
from maps import object_iou
from prior import DEFOCUS, FITTED_NO_BLUR, NOISE, object_shares, objects_scene

FULL = {"backgrounds": ("coffee", "astronaut", "brick", "gravel"), "seeds": 3,
        "shape": fig4_objects.SHAPE, "patch": fig4_objects.PATCH, "step": fig4_objects.STEP}
QUICK = {"backgrounds": ("gravel",), "seeds": 1, "shape": (120, 112), "patch": (15, 15),
         "step": 5}
STRONG = 3.0
"""Nats of raw evidence for a motion over no motion that count as strong."""
WEAK = 2.0
"""Nats of raw evidence for the object's direction under which it counts as weak."""
RECIPE = "recipe (appearance, outlines refined)"
CORRECTIONS = ("object cores filled", "far background cleared", "both")
TERMS = ("evidence", "label prior", "look", "regions", "normaliser", "pairwise")
MARGIN = 3
"""Grid steps from an object's outline beyond which a patch's window lies wholly on one side
of it (3 steps of 5 px against half a 25-px patch)."""


def at_centres(pixels, grid):
    """``pixels`` (an image's shape) at every patch's centre pixel, (rows, cols)."""
    rows, cols = (np.rint(c).astype(int) for c in grid.centres())
    return pixels[np.ix_(rows, cols)]


def evidence_counts(raw, truth, masks):
    """Shares of the background's patches with strong false evidence and of the upper
    object's with weak true evidence (log posterior ratios of the raw map)."""
    directions = fig4_objects.direction_of(raw.bank)
    prob = np.where(raw.estimated, raw.posterior, np.nan)
    none = np.log(prob[directions == "none"].sum(axis=0))
    moving = np.log(prob[directions != "none"].sum(axis=0)) - none
    vertical = np.log(prob[directions == "vertical"].sum(axis=0)) - none
    static = (patch_truth(truth, raw.grid) == 0) & raw.estimated
    upper = at_centres(masks[fig4_objects.UPPER["name"]], raw.grid) & raw.estimated
    return np.mean(moving[static] > STRONG), np.mean(vertical[upper] < WEAK)


def energy_parts(raw, image, labels, prior):
    """The terms of :func:`blurmap.appearance.labels_energy`: the raw evidence, the label
    prior, the look and the regions (each times its power in :func:`appearance_prior`), the
    log of the per-patch normaliser of the weighed prior, and the pairwise costs. Their sum
    is the energy, but for the floor of 1e-12 on the weighed prior."""
    n_labels = len(raw.bank)
    look = label_log_densities(patch_features(image, raw.grid), labels, n_labels)
    regions = region_log_densities(labels, n_labels)
    base = -np.log(prior)[:, None, None]
    logits = -base + DEFAULT_WEIGHT * (look + REGION_WEIGHT * regions)
    problem = energy_problem(raw, image=image, label_prior=prior)

    def taken(terms):
        return float(np.take_along_axis(terms, labels[None], axis=0).sum())

    return {"evidence": taken(unary_from_posterior(raw.posterior, where=raw.estimated)),
            "label prior": taken(base), "look": -DEFAULT_WEIGHT * taken(look),
            "regions": -DEFAULT_WEIGHT * REGION_WEIGHT * taken(regions),
            "normaliser": float(np.logaddexp.reduce(logits, axis=0).sum()),
            "pairwise": energy(labels, np.zeros_like(problem.unary), problem.pairwise,
                               problem.weights)}


def corrections(labels, truth, bank):
    """``labels`` with the objects' cores given their true labels where another direction was
    found, with the far background given no motion where a motion was, and both; with the
    count of patches each changes."""
    directions = fig4_objects.direction_of(bank)
    still = fig4_objects.label_of(bank, "none", 1)
    filled, cleared = labels.copy(), labels.copy()
    for obj in fig4_objects.OBJECTS:
        true = fig4_objects.label_of(bank, obj["direction"], obj["length"])
        core = ndimage.binary_erosion(truth == true, iterations=MARGIN)
        wrong = core & (directions[labels] != obj["direction"])
        filled[wrong] = true
    far = ~ndimage.binary_dilation(truth != still, iterations=MARGIN)
    cleared[far & (labels != still)] = still
    both = np.where(filled != labels, filled, cleared)
    return dict(zip(CORRECTIONS, (filled, cleared, both), strict=True))


def energy_changes(raw, image, truth, recipe, prior):
    """The patches each correction of the recipe's labels changes and the energy it adds;
    the terms that both corrections together add."""
    corrected = corrections(recipe.label, at_centres(truth, raw.grid), raw.bank)
    own = labels_energy(raw, image, recipe.label, label_prior=prior)
    added = []
    for labels in corrected.values():
        changed = int(np.count_nonzero(labels != recipe.label))
        more = labels_energy(raw, image, labels, label_prior=prior) - own if changed else 0.0
        added.append(f"{changed}: {more:+.0f}")
    before = energy_parts(raw, image, recipe.label, prior)
    after = energy_parts(raw, image, corrected["both"], prior)
    return added, [f"{after[term] - before[term]:+.0f}" for term in before]


def regularised_maps(raw, image, truth, prior):
    """The three regularised maps of one raw map under the fitted label prior, with their
    seconds."""
    out = {}
    started = time.perf_counter()
    out[RECIPE] = refine_with_appearance(
        raw, image, label_prior=prior, defocus=defocus_map(raw, image, DEFOCUS))
    out["without the look (outlines refined)"] = refine_outlines(raw, image,
                                                                 label_prior=prior)
    looks = appearance_prior(raw, image, labels=at_centres(truth, raw.grid), rounds=1,
                             label_prior=prior).prior
    out["the look of the true regions (oracle)"] = refine_outlines(
        raw, image, label_prior=looks, band_no_blur=None)
    return out, time.perf_counter() - started


def rows_of(background, settings, bank):
    """The rows of both tables for one background, a row per noise draw (and map)."""
    scene, labels, masks = objects_scene(background, settings["shape"], bank)
    maps_rows, evidence_rows, energy_rows, terms_rows = [], [], [], []
    for seed in range(settings["seeds"]):
        image, truth = simulate(scene, bank, labels=labels, noise=NOISE, seed=seed)
        raw = identify(image, bank, patch=settings["patch"], step=settings["step"],
                       scene_blur="sharpest", local_smoothness=True)
        prior = fitted_label_prior(raw.posterior, raw.bank, no_blur=FITTED_NO_BLUR,
                                   where=raw.estimated)
        found, seconds = regularised_maps(raw, image, truth, prior)
        static = patch_truth(truth, raw.grid) == 0
        for name, smooth in found.items():
            iou = object_iou(smooth, masks, bank, every=True)
            inside, precision = object_shares(smooth, masks, bank)[fig4_objects.UPPER["name"]]
            maps_rows.append([background, seed, name,
                              *(f"{iou[o['name']]:.2f}" for o in fig4_objects.OBJECTS),
                              f"{100 * inside:.0f} / {100 * precision:.0f} %",
                              f"{100 * np.mean(smooth.label[static] == 0):.0f} %"])
        strong, weak = evidence_counts(raw, truth, masks)
        evidence_rows.append([background, seed, f"{100 * strong:.0f} %", f"{100 * weak:.0f} %",
                              f"{raw.timings['total_s']:.1f}", f"{seconds:.1f}"])
        added, terms = energy_changes(raw, image, truth, found[RECIPE], prior)
        energy_rows.append([background, seed, *added])
        terms_rows.append([background, seed, *terms])
    return maps_rows, evidence_rows, energy_rows, terms_rows


def main():
    args = benchmark_parser(__doc__).parse_args()
    settings = QUICK if args.quick else FULL
    bank = PSFBank.from_spec(fig4_objects.BANK_SPEC)
    started = time.perf_counter()
    maps_rows, evidence_rows, energy_rows, terms_rows = [], [], [], []
    for background in settings["backgrounds"]:
        found, evidence, energies, terms = rows_of(background, settings, bank)
        maps_rows += found
        evidence_rows += evidence
        energy_rows += energies
        terms_rows += terms
    maps_table = markdown_table(
        ["background", "seed", "map", *(f"IoU {o['name']}" for o in fig4_objects.OBJECTS),
         "upper object: inside / precision", "background 'no motion'"], maps_rows)
    evidence_table = markdown_table(
        ["background", "seed", f"background patches favouring a motion by > {STRONG:g} nats",
         f"upper object's patches favouring vertical by < {WEAK:g} nats", "identify s",
         "the three maps s"], evidence_rows)
    energy_table = markdown_table(
        ["background", "seed", *(f"{name}: patches changed, energy added (nats)"
                                 for name in CORRECTIONS)], energy_rows)
    terms_table = markdown_table(["background", "seed", *TERMS], terms_rows)
    print(maps_table, evidence_table, energy_table, terms_table, sep="\n\n", flush=True)
    text = "\n".join([
        "# What holds back the moving objects where the recipe misses them", "",
        f"Machine: {machine()}", "",
        "The Fig. 4 scene of `prior.py` (e), identified with `scene_blur=\"sharpest\", "
        "local_smoothness=True`; regularised by the recipe (`refine_with_appearance` under "
        f"the fitted label prior, P(no blur) = {FITTED_NO_BLUR}, its outlines placed by "
        "windows read as split by a straight outline, the static regions it "
        "prunes possibly out of focus by a Gaussian of `prior.DEFOCUS`), by "
        "`refine_outlines` under "
        "the same prior (no look), and by `refine_outlines` under the appearance prior "
        "fitted to the true label of every patch's centre (an oracle). Inside: the upper "
        "object's patches labelled vertical; precision: the vertical patches that lie in "
        "it.", "", maps_table, "",
        "The raw map's evidence (log posterior ratios, estimated patches):", "",
        evidence_table, "",
        "Does the model prefer the recipe's labels to the truth? The energy that "
        "`regularize` minimises (the raw evidence; the fitted label prior weighed by the "
        "look and regions of the labels themselves, `appearance_prior(labels=..., "
        "rounds=1)`; the pairwise costs), added by correcting the recipe's labels where "
        f"the truth is beyond doubt: the patches more than {MARGIN} grid steps inside an "
        "object, labelled with another direction, given the object's label; the patches "
        f"more than {MARGIN} steps from every object, labelled with a motion, given no "
        "motion; both. A positive figure is a correction that this model rejects: no "
        "better optimiser would make it.", "",
        energy_table, "",
        "The terms that both corrections add (nats; `energy_parts`): the raw evidence, the "
        f"fitted label prior, the look and the regions (times {DEFAULT_WEIGHT:g} and "
        f"{DEFAULT_WEIGHT * REGION_WEIGHT:g}, their powers in `appearance_prior`), the "
        "log of each patch's normaliser of the weighed prior, the pairwise costs:", "",
        terms_table, "",
        f"Total time {time.perf_counter() - started:.0f} s.",
    ]) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "prior_limits.md").write_text(text)


if __name__ == "__main__":
    main()
