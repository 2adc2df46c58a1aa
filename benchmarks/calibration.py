"""Calibration of the posterior over the bank, and values between its PSFs (issue 9, 1 and 2).

Simulated scenes: natural images of scikit-image (grey, [0, 1]) cut into square tiles in a
seeded order, blurred in vertical stripes, one PSF of the bank per stripe
(``simulate(..., layout="cols")``), white Gaussian noise; identified with the paper's texture
test. Only the estimated patches that lie inside one stripe count.

Calibration. Five banks: horizontal motion (1 x n patches), Gaussian, disk, the paper's
coded aperture and horizontal and vertical motion (n x n patches; the whole-patch scores,
``aperture=False``); noise 0.003, 0.01 and 0.03; patch sizes 15 to 61 (1-D) and
15 to 31 (2-D). The constants of :func:`blurmap.posterior.effective_pixels` (one set for
1-D patches, one per family of 2-D PSFs, one for any other 2-D bank) minimise the log loss
of the confidence over the TRAIN scenes (each bank, noise and patch size weighing the same);
the report gives the expected calibration error (ECE, 10
equal-width bins of the confidence ``max_k p_k``) on the TEST scenes, other images, for the
untempered posterior (``n_eff = N - 1``, blurmap 0.1's confidence) and the calibrated one.

Sub-label values. Banks at coarse values (Gaussian sigma 1..4 px, disk radius 1..5 px,
motion 1..10 px, coded aperture depths 2.4..3.8 m by 0.2 m), images simulated with PSFs
between them and on them (TEST scenes); RMSE of the bank value of the label, of the
vertex of the parabola through the costs of the label and its two family neighbours, and
of :func:`blurmap.posterior.refined_value` (the posterior mean over the family of the label).

Writes ``calibration.md`` and ``calibration.png`` (reliability diagrams) to ``--out``.
``--quick``: small images, one noise and patch size per bank (seconds). ``--fit`` prints the
constants fitted on the TRAIN scenes, to be hard-coded in ``blurmap/posterior.py``.

Usage: python calibration.py [--quick] [--fit] [--out DIR]
"""

import collections
import functools
import time

import numpy as np
from matplotlib.figure import Figure
from scipy import optimize

from blurmap import DecompositionCache, PSFBank, identify, simulate
from blurmap.plot import draw_reliability, save_figure
from blurmap.posterior import (
    EFFECTIVE_PIXELS,
    LOG_ALPHA_RANGE,
    expected_calibration_error,
    posterior,
    reliability,
)
from blurmap.simulation import patch_truth
from common import DEPTHS, benchmark_parser, coded_aperture_bank, grey, machine, markdown_table

TRAIN_SCENES = ("camera", "coffee", "rocket", "brick", "grass", "moon", "page")
TEST_SCENES = ("astronaut", "chelsea", "immunohistochemistry", "coins", "gravel", "text")
NOISES = (0.003, 0.01, 0.03)
FULL = {"noises": NOISES, "stripe": 128, "tile": 64, "height_1d": 256, "height_2d": 448,
        "patches_1d": ((1, 15), (1, 31), (1, 45), (1, 61)),
        "patches_2d": ((15, 15), (21, 21), (31, 31)), "refine_height": 256}
QUICK = {"noises": (0.01,), "stripe": 48, "tile": 48, "height_1d": 48, "height_2d": 48,
         "patches_1d": ((1, 31),), "patches_2d": ((15, 15),), "refine_height": 48}
BINS = 10
TEST_SEED, REPLICA_SEED = 1000, 2000


@functools.cache
def calibration_banks():
    """The four banks of the calibration study, by family name."""
    return {"motion": PSFBank.motion(range(1, 11)),
            "gaussian": PSFBank.gaussian(np.arange(1.0, 3.51, 0.5)),
            "disk": PSFBank.disk(np.arange(1.0, 6.01)),
            "coded aperture": coded_aperture_bank(),
            "motion 2-D": PSFBank.from_spec("box:1-10+box:2-10@90")}


# -- scenes ---------------------------------------------------------------------------------

def sharp(name):
    """A scikit-image scene, grey, halved by 2 x 2 block means.

    At their own scale the photographs carry a blur of their own, about a Gaussian of 0.5
    to 0.7 px (the criterion picks that on the unblurred scenes), which would make the
    smallest PSFs of a bank look like their neighbours; halving them leaves about half.
    """
    image = grey(name)
    rows, cols = image.shape[0] // 2 * 2, image.shape[1] // 2 * 2
    return image[:rows, :cols].reshape(rows // 2, 2, cols // 2, 2).mean(axis=(1, 3))


def tiled_scene(shape, names, *, tile, seed):
    """Square tiles of the named scenes (random crops of :func:`sharp`), seeded order."""
    rng = np.random.default_rng(seed)
    images = [sharp(name) for name in names]
    rows, cols = -(-shape[0] // tile), -(-shape[1] // tile)
    out = np.zeros((rows * tile, cols * tile))
    order = rng.permutation(rows * cols) % len(images)
    for i, which in enumerate(order):
        image = images[which]
        r0 = rng.integers(0, image.shape[0] - tile + 1)
        c0 = rng.integers(0, image.shape[1] - tile + 1)
        r, c = divmod(i, cols)
        out[r * tile:(r + 1) * tile, c * tile:(c + 1) * tile] = \
            image[r0:r0 + tile, c0:c0 + tile]
    return out[:shape[0], :shape[1]]


def step_of(patch):
    return tuple(max(1, n // 2) for n in patch)


# -- calibration data -----------------------------------------------------------------------

def calibration_cell(family, bank, scenes, noise, patch, settings, *, seed, cache):
    """Identify one simulated image; the costs and true labels of the patches that count."""
    height = settings["height_1d" if min(patch) == 1 else "height_2d"]
    shape = (height, settings["stripe"] * len(bank))
    scene = tiled_scene(shape, scenes, tile=settings["tile"], seed=seed)
    image, truth = simulate(scene, bank, layout="cols", noise=noise, seed=seed)
    # the whole-patch posterior (the profiles of the aperture problem have their own)
    bmap = identify(image, bank, patch=patch, step=step_of(patch), cache=cache,
                    aperture=False)
    true = patch_truth(truth, bmap.grid)
    used = bmap.estimated & (true >= 0)
    return {"family": family, "noise": noise, "patch": patch,
            "cost": bmap.cost[:, used].T, "true": true[used],
            "log_alpha": np.take_along_axis(bmap.log_alpha, bmap.label[None], 0)[0][used]}


def calibration_data(scenes, settings, *, seed, cache):
    """Every (bank, noise, patch size) cell on ``scenes``."""
    cells = []
    for f, (family, bank) in enumerate(calibration_banks().items()):
        patches = settings["patches_1d" if family == "motion" else "patches_2d"]
        for n, noise in enumerate(settings["noises"]):
            for p, patch in enumerate(patches):
                cells.append(calibration_cell(family, bank, scenes, noise, patch, settings,
                                              seed=seed + 100 * f + 10 * n + p, cache=cache))
    return cells


def scored(cell, constants=None):
    """Confidence (max posterior), correctness of the label and posterior of the true PSF
    of each patch of a cell: calibrated with ``constants`` (default blurmap's), or
    untempered with ``"untempered"``."""
    cost = cell["cost"].T
    if constants == "untempered":
        prob = posterior(cost, cell["patch"], n_eff=untempered(cell["patch"]), shape=np.inf)
    elif constants is None:
        prob = posterior(cost, cell["patch"], bank=calibration_banks()[cell["family"]],
                         log_alpha=cell["log_alpha"])
    else:
        log_alpha = np.clip(cell["log_alpha"], *LOG_ALPHA_RANGE)
        n_eff = (constants["C"] * untempered(cell["patch"]) ** constants["GAMMA"]
                 * np.exp(constants["BETA"] * log_alpha))
        prob = posterior(cost, cell["patch"], n_eff=n_eff, shape=constants["SHAPE"])
    label = np.argmin(cell["cost"], axis=1)
    return prob.max(axis=0), label == cell["true"], prob[cell["true"], np.arange(len(label))]


def untempered(patch):
    return np.float64(patch[0] * patch[1] - 1)


# -- fitting --------------------------------------------------------------------------------

def mean_nll(cells, constants):
    """Mean over cells of the mean negative log posterior of the true label."""
    return float(np.mean([-np.mean(np.log(np.maximum(scored(cell, constants)[2], 1e-300)))
                          for cell in cells]))


def confidence_loss(cells, constants):
    """Mean over cells of the log loss of the confidence: ``-log p`` of the chosen label
    where it is the true one, ``-log(1 - p)`` where it is not."""
    losses = []
    for cell in cells:
        confidence, right, _ = scored(cell, constants)
        confidence = np.clip(confidence, 1e-12, 1 - 1e-12)
        losses.append(-np.mean(np.where(right, np.log(confidence), np.log1p(-confidence))))
    return float(np.mean(losses))


OBJECTIVES = {"nll": mean_nll, "confidence": confidence_loss}
Variant = collections.namedtuple("Variant", "with_alpha mixed per_family objective")
VARIANTS = {  # BETA fitted on 2-D patches (else 0), SHAPE fitted (else infinite), constants
    # per family of 2-D PSFs (else one set per geometry), the objective minimised
    "tempered, n_eff = C (N - 1)^GAMMA": Variant(False, False, False, "nll"),
    "tempered, n_eff = C (N - 1)^GAMMA alpha^BETA": Variant(True, False, False, "nll"),
    "Gamma-mixed, n_eff = C (N - 1)^GAMMA": Variant(False, True, False, "nll"),
    "Gamma-mixed, n_eff = C (N - 1)^GAMMA alpha^BETA": Variant(True, True, False, "nll"),
    "the same, fitted on the confidence's log loss": Variant(True, True, False, "confidence"),
    "the same, one set per family of 2-D PSFs (blurmap's, hard-coded)":
        Variant(True, True, True, "confidence"),
}
ADOPTED = "the same, one set per family of 2-D PSFs (blurmap's, hard-coded)"


def as_constants(theta, geometry, variant=ADOPTED):
    """The constants from the fitted parameters: log C, GAMMA[, BETA][, log SHAPE]."""
    with_alpha, mixed = VARIANTS[variant][:2]
    theta = list(theta)
    constants = {"C": float(np.exp(theta.pop(0))), "GAMMA": float(theta.pop(0))}
    # the fit of BETA on 1-D patches gave about 0: left out there
    constants["BETA"] = float(theta.pop(0)) if with_alpha and geometry == "2-D" else 0.0
    constants["SHAPE"] = float(np.exp(theta.pop(0))) if mixed else np.inf
    return constants


def starting_point(constants, geometry, variant):
    """The parameters of :func:`as_constants` at the given constants: the fit's start."""
    with_alpha, mixed = VARIANTS[variant][:2]
    return ([np.log(constants["C"]), constants["GAMMA"]]
            + [constants["BETA"]] * (with_alpha and geometry == "2-D")
            + [np.log(min(constants["SHAPE"], 1e3))] * mixed)  # a finite start


def model_groups(cells, variant):
    """The keys of :data:`blurmap.posterior.EFFECTIVE_PIXELS` that ``variant`` fits, each
    with its cells: one per geometry, and with ``per_family`` one per family of 2-D PSFs."""
    groups = {geometry: [c for c in cells if geometry_of(c) == geometry]
              for geometry in ("1-D", "2-D")}
    if VARIANTS[variant].per_family:
        for family in dict.fromkeys(c["family"] for c in groups["2-D"]):
            groups[family] = [c for c in groups["2-D"] if c["family"] == family]
    return {key: mine for key, mine in groups.items() if mine}


def fit_constants(cells, variant=ADOPTED):
    """The constants of :data:`blurmap.posterior.EFFECTIVE_PIXELS` of each model key,
    minimising the objective of ``variant`` over its cells."""
    with_alpha, mixed, _, objective = VARIANTS[variant]
    loss = OBJECTIVES[objective]
    fitted = {}
    for key, mine in model_groups(cells, variant).items():
        geometry = geometry_of(mine[0])
        start = starting_point(EFFECTIVE_PIXELS[key], geometry, variant)
        result = optimize.minimize(
            lambda t, m=mine, g=geometry: loss(m, as_constants(t, g, variant)), x0=start,
            method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-7, "maxiter": 4000})
        fitted[key] = as_constants(result.x, geometry, variant)
    return fitted


def constants_of(cell, fitted):
    """The fitted constants that hold for a cell: its family's, else its geometry's."""
    geometry = geometry_of(cell)
    return fitted.get(cell["family"], fitted[geometry]) if geometry == "2-D" \
        else fitted[geometry]


def worst_slice(cells, constants_for):
    """The largest ECE of one noise level or one patch size (scenes pooled)."""
    worst = 0.0
    for key in ("noise", "patch"):
        for value in dict.fromkeys(c[key] for c in cells):
            conf, right = zip(*[scored(c, constants_for(c))[:2] for c in cells
                                if c[key] == value], strict=True)
            worst = max(worst, expected_calibration_error(
                np.concatenate(conf), np.concatenate(right), bins=BINS))
    return worst


def variants_table(train, test):
    """Each form of the posterior fitted on ``train`` (blurmap's: its hard-coded constants):
    ECE per bank on ``test``, losses over its cells."""
    families = list(dict.fromkeys(c["family"] for c in test))
    rows = []
    for variant in VARIANTS:
        if variant == ADOPTED:
            def constants_for(cell):
                return None
        else:
            fitted = fit_constants(train, variant)

            def constants_for(cell, fitted=fitted):
                return constants_of(cell, fitted)
        row = [variant]
        for family in families:
            mine = [c for c in test if c["family"] == family]
            conf, right = zip(*[scored(c, constants_for(c))[:2] for c in mine], strict=True)
            pooled = expected_calibration_error(np.concatenate(conf), np.concatenate(right),
                                                bins=BINS)
            cell = max(expected_calibration_error(*scored(c, constants_for(c))[:2],
                                                  bins=BINS) for c in mine)
            row.append(f"{pooled:.3f} / {worst_slice(mine, constants_for):.3f} / {cell:.3f}")
        row.append(f"{np.mean([mean_nll([c], constants_for(c)) for c in test]):.4f}")
        row.append(f"{np.mean([confidence_loss([c], constants_for(c)) for c in test]):.4f}")
        rows.append(row)
    return markdown_table(["posterior"] + families + ["test NLL", "test confidence loss"],
                          rows)


def geometry_of(cell):
    return "1-D" if min(cell["patch"]) == 1 else "2-D"


# -- calibration report ---------------------------------------------------------------------

def ece_rows(cells, key):
    """One row per value of ``key`` (cells pooled): counts, accuracy, confidence and ECE."""
    rows = []
    for value in dict.fromkeys(key(c) for c in cells):
        mine = [c for c in cells if key(c) == value]
        row = list(value) if isinstance(value, tuple) else [value]
        stats = {}
        for name, constants in (("before", "untempered"), ("after", None)):
            conf, right = zip(*[scored(c, constants)[:2] for c in mine], strict=True)
            conf, right = np.concatenate(conf), np.concatenate(right)
            stats[name] = (conf.mean(), expected_calibration_error(conf, right, bins=BINS))
        count = sum(len(c["true"]) for c in mine)
        accuracy = np.mean(np.concatenate([scored(c)[1] for c in mine]))
        row += [count, f"{100 * accuracy:.1f} %",
                f"{stats['before'][0]:.2f}", f"{stats['before'][1]:.3f}",
                f"{stats['after'][0]:.2f}", f"{stats['after'][1]:.3f}",
                f"{sampling_floor(conf):.3f}"]
        rows.append(row)
    return rows


def sampling_floor(confidence, *, draws=20, seed=0):
    """The mean ECE of a calibrated confidence on as many patches: the correctness drawn
    from the confidences themselves. An ECE measured on few patches is not below it."""
    rng = np.random.default_rng(seed)
    return float(np.mean([expected_calibration_error(
        confidence, rng.random(confidence.shape) < confidence, bins=BINS)
        for _ in range(draws)]))


ECE_HEADER = ["patches", "correct", "confidence before", "ECE before", "confidence after",
              "ECE after", "ECE of a calibrated confidence"]


def describe_patch(patch):
    return f"{patch[0]} x {patch[1]}"


def calibration_tables(cells):
    by_family = ece_rows(cells, lambda c: c["family"])
    by_noise = ece_rows(cells, lambda c: (c["family"], c["noise"]))
    by_patch = ece_rows(cells, lambda c: (c["family"], describe_patch(c["patch"])))
    by_cell = ece_rows(cells, lambda c: (c["family"], c["noise"], describe_patch(c["patch"])))
    return {
        "family": markdown_table(["bank"] + ECE_HEADER, by_family),
        "noise": markdown_table(["bank", "noise"] + ECE_HEADER, by_noise),
        "patch": markdown_table(["bank", "patch"] + ECE_HEADER, by_patch),
        "cell": markdown_table(["bank", "noise", "patch"] + ECE_HEADER, by_cell),
    }


def reliability_figure(cells):
    families = list(dict.fromkeys(c["family"] for c in cells))
    fig = Figure(figsize=(3.4 * len(families), 3.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(families)))
    for ax, family in zip(axes, families, strict=True):
        mine = [c for c in cells if c["family"] == family]
        curves = {}
        for name, constants in (("before (eq. 3)", "untempered"), ("after (calibrated)", None)):
            conf, right = zip(*[scored(c, constants)[:2] for c in mine], strict=True)
            conf, right = np.concatenate(conf), np.concatenate(right)
            table = reliability(conf, right, bins=BINS)
            curves[name] = (table.confidence, table.accuracy, table.count,
                            expected_calibration_error(conf, right, bins=BINS))
        draw_reliability(ax, curves, title=f"{family} (held-out scenes)")
    return fig


# -- sub-label values -----------------------------------------------------------------------

def refinement_cases(quick):
    """(name, bank, truth values between, truth PSF builder, patch) of each experiment."""
    sigmas = np.arange(1.0, 4.01)
    radii = np.arange(1.0, 5.01)
    lengths = np.arange(1.0, 10.01)
    depths = DEPTHS[::2]
    cases = [
        ("gaussian", PSFBank.gaussian(sigmas), PSFBank.gaussian, sigmas,
         np.array([1.25, 1.5, 1.75, 2.25, 2.5, 2.75, 3.25, 3.5]), (21, 21)),
        ("disk", PSFBank.disk(radii), PSFBank.disk, radii,
         np.array([1.5, 2.5, 3.5, 4.5]), (21, 21)),
        ("motion", PSFBank.motion(lengths), PSFBank.motion, lengths,
         lengths[:-1] + 0.5, (1, 45)),
        ("coded aperture", coded_aperture_bank(depths=depths),
         lambda d: coded_aperture_bank(depths=d), depths,
         np.round(depths[:-1] + 0.1, 2), (21, 21)),
    ]
    if quick:
        cases = [(n, b, m, on[:3], between[:2], p) for n, b, m, on, between, p in cases[:2]]
    return cases


def family_neighbours(bank):
    """The PSF below and above each one by value in its family (-1 where none)."""
    family, rank = bank.family_ranks()
    below, above = np.full(len(bank), -1), np.full(len(bank), -1)
    for k in range(len(bank)):
        for offset, out in ((-1, below), (1, above)):
            match = np.flatnonzero((family == family[k]) & (rank == rank[k] + offset))
            out[k] = match[0] if match.size else -1
    return below, above


def parabola_vertex(cost, label, bank):
    """The vertex of the parabola through the costs of the label and its two family
    neighbours, in the coordinate of the values (the alternative to the posterior mean);
    the bank value at a family end. ``cost`` (K, P), ``label`` (P,), all estimated."""
    below, above = family_neighbours(bank)
    low, high = below[label], above[label]
    end = (low < 0) | (high < 0)
    low, high = np.where(end, label, low), np.where(end, label, high)
    patches = np.arange(len(label))
    c0 = cost[label, patches]
    d_minus, d_plus = cost[low, patches] - c0, cost[high, patches] - c0
    v = bank.values
    h_minus, h_plus = v[label] - v[low], v[high] - v[label]
    denominator = 2 * (h_minus * d_plus + h_plus * d_minus)
    flat = end | ~(denominator > 0)
    shift = -(h_minus**2 * d_plus - h_plus**2 * d_minus) / np.where(flat, 1.0, denominator)
    return v[label] + np.where(flat, 0.0, np.clip(shift, -h_minus, h_plus))


def refinement_errors(bank, truth_bank, truth_values, patch, settings, *, seed, cache):
    """Errors of the bank value, the parabola vertex and the family posterior mean."""
    shape = (settings["refine_height"], settings["stripe"] * len(truth_bank))
    scene = tiled_scene(shape, TEST_SCENES, tile=settings["tile"], seed=seed)
    image, truth = simulate(scene, truth_bank, layout="cols", noise=0.01, seed=seed)
    bmap = identify(image, bank, patch=patch, step=step_of(patch), cache=cache)
    true = patch_truth(truth, bmap.grid)
    used = bmap.estimated & (true >= 0)
    target = truth_values[true[used]]
    vertex = parabola_vertex(bmap.cost[:, used], bmap.label[used], bank)
    mean = bmap.value_refined[used]
    return {"value": bmap.value[used] - target, "vertex": vertex - target,
            "posterior mean": mean - target}


def refinement_table(cases, settings, *, cache):
    rows = []
    for i, (name, bank, make, on, between, patch) in enumerate(cases):
        for where, values in (("between bank values", between), ("on bank values", on)):
            errors = refinement_errors(bank, make(values), values, patch, settings,
                                       seed=500 + 10 * i + len(rows), cache=cache)
            rmse = {k: float(np.sqrt(np.mean(e**2))) for k, e in errors.items()}
            rows.append([name, describe_patch(patch), where, len(errors["value"]),
                         f"{rmse['value']:.3g}", f"{rmse['vertex']:.3g}",
                         f"{rmse['posterior mean']:.3g}",
                         f"{rmse['vertex'] / rmse['value']:.2f}",
                         f"{rmse['posterior mean'] / rmse['value']:.2f}"])
    return markdown_table(["bank", "patch", "truth", "patches", "RMSE value",
                           "RMSE parabola vertex", "RMSE refined_value (posterior mean)",
                           "vertex / value", "mean / value"], rows)


# -- the report -----------------------------------------------------------------------------

def constants_line(constants):
    return "; ".join(g + ": " + ", ".join(f"{k} = {v:.4g}" for k, v in c.items())
                     for g, c in constants.items())


def slice_table(train, test):
    """The worst ECE of a noise level or patch size of each bank, on the held-out scenes
    and on the train scenes the constants were fitted on (in-sample)."""
    rows = []
    for family in dict.fromkeys(c["family"] for c in test):
        row = [family]
        for cells in (test, train):
            mine = [c for c in cells if c["family"] == family]
            for key in (lambda c: c["noise"], lambda c: describe_patch(c["patch"])):
                ece, where = max((float(r[-2]), r[0]) for r in ece_rows(mine, key))
                row.append(f"{ece:.3f} ({where})")
        rows.append(row)
    return markdown_table(["bank", "held-out: worst noise", "held-out: worst patch",
                           "train: worst noise", "train: worst patch"], rows)


def report(tables, fitted, variants, refine, settings, seconds, replica=None, slices=None):
    return "\n".join([
        "# Calibrated posterior and sub-label values", "",
        f"Machine: {machine()}", "",
        f"Train scenes: {', '.join(TRAIN_SCENES)}. Held-out test scenes: "
        f"{', '.join(TEST_SCENES)} (scikit-image, grey). Tiles of {settings['tile']} px, "
        f"one stripe of {settings['stripe']} px per PSF; step half the patch; noise "
        f"{', '.join(f'{n:g}' for n in settings['noises'])}; banks: motion 1..10 px "
        "(horizontal), Gaussian sigma 1..3.5 px by 0.5, disk radius 1..6 px, the paper's "
        "coded aperture (15 depths 2.4..3.8 m) and, on 2-D patches, motion (horizontal "
        "1..10 px and vertical 2..10 px, the bank of Fig. 4; whole-patch scores, "
        "``aperture=False``).", "",
        "The scenes are halved (2 x 2 block means) first: at their own scale the "
        "photographs carry a blur of their own, about a Gaussian of 0.5 to 0.7 px (the "
        "criterion picks that on the unblurred scenes), so that the label that made a patch "
        "is not its blur and the smallest PSFs of a bank pass for their neighbours; no "
        "posterior can be calibrated against such a truth (with Gaussians from 0.5 px on the "
        "scenes at their own scale, even the best temperature per bank, noise and patch size "
        "left ECEs of 0.05 to 0.25). The Gaussian bank starts at 1 px for the same reason.",
        "",
        "Posterior (blurmap.posterior.posterior): ``p_k ~ (1 + n_eff d_k / (2 SHAPE))^-SHAPE``"
        " with ``d_k = cost_k - min_j cost_j`` (a tempered likelihood ``exp(-t d_k / 2)`` "
        "whose exponent ``t`` follows a Gamma law of mean ``n_eff`` and shape SHAPE) and "
        "``n_eff = C (N - 1)^GAMMA alpha^BETA`` (blurmap.posterior.effective_pixels, alpha "
        "the fitted ``sigma_b^2 / sigma_x^2`` of the chosen PSF). One set of constants for "
        "1-D patches (fitted on motion), one per family of PSFs on 2-D patches, and one for "
        "any other 2-D bank (fitted on the 2-D families pooled; "
        "blurmap.posterior.calibration_model says which holds). They minimise, over the "
        "train scenes, the log loss of the confidence (``-log p`` of the chosen PSF where it "
        "is the true one, ``-log(1 - p)`` where not: the proper scoring rule of the "
        "probability that the label is right), each cell weighing the same. Hard-coded: "
        f"{constants_line(EFFECTIVE_PIXELS)}. Fitted on the train scenes by this run: "
        f"{constants_line(fitted)}. 'before' is the untempered ``n_eff = N - 1``.", "",
        "ECE (10 equal-width bins of the confidence, max posterior) on the held-out scenes, "
        "per bank. The last column is the ECE that a calibrated confidence would show on "
        "as many patches (its correctness drawn from the confidences, mean of 20 draws): "
        "the sampling floor below which no ECE on those patches can be read.", "",
        tables["family"], "",
        *([f"The same on a second draw of the held-out scenes (other tiles and noise, seed "
           f"{REPLICA_SEED}): how much an ECE moves from one draw to the next:", "",
           replica, ""] if replica else []),
        "Per bank and noise:", "",
        tables["noise"], "",
        "Per bank and patch size:", "",
        tables["patch"], "",
        "Per cell:", "",
        tables["cell"], "",
        *(["The worst slice (one noise level or one patch size, scenes pooled) of each "
           "bank, on the held-out scenes and on the train scenes the constants were fitted "
           "on (in-sample): the requirement is an ECE of at most 0.05 on every one of them.",
           "",
           slices, ""] if slices else []),
        "Forms of the posterior tried, each fitted on the train scenes (the first four on "
        "the mean negative log-likelihood of the true label, the last two on the "
        "confidence's log loss): ECE on the held-out scenes per bank, pooled / worst slice "
        "(one noise level or patch size) / worst cell (one noise level and patch size, "
        "1000 to 30000 patches); the mean over the cells of the negative log-likelihood of "
        "the true label (the whole posterior: what regularize's unary terms use) and of the "
        "confidence's log loss. The per-geometry fits trade the families against one "
        "another (the disks are under-confident where the Gaussians are over-confident); "
        "per family, the constants follow how each family's evidence lies in the spectrum "
        "(blurmap.posterior.effective_pixels):",
        "", variants, "",
        "Sub-label values (noise 0.01, held-out scenes): RMSE against the true value of the "
        "PSF that made each patch, in the bank's unit:", "",
        refine, "",
        f"Total time {seconds:.0f} s.",
    ]) + "\n"


def main():
    parser = benchmark_parser(__doc__, "small images, one noise and patch size, seconds")
    parser.add_argument("--fit", action="store_true",
                        help="print the constants fitted on the train scenes")
    args = parser.parse_args()
    settings = QUICK if args.quick else FULL
    started = time.perf_counter()
    cache = DecompositionCache(disk=False)
    train = calibration_data(TRAIN_SCENES, settings, seed=0, cache=cache)
    fitted = fit_constants(train)
    print("fitted on the train scenes:", constants_line(fitted), flush=True)
    if args.fit:
        return
    test = calibration_data(TEST_SCENES, settings, seed=TEST_SEED, cache=cache)
    tables = calibration_tables(test)
    replica = None if args.quick else calibration_tables(
        calibration_data(TEST_SCENES, settings, seed=REPLICA_SEED, cache=cache))["family"]
    variants = variants_table(train, test)
    slices = slice_table(train, test)
    refine = refinement_table(refinement_cases(args.quick), settings, cache=cache)
    text = report(tables, fitted, variants, refine, settings, time.perf_counter() - started,
                  replica, slices)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "calibration.md").write_text(text)
    save_figure(reliability_figure(test), args.out / "calibration.png")


if __name__ == "__main__":
    main()
