"""Paper Fig. 1: 1-D horizontal motion blur identification, exact (valid) GL against periodic.

Bank: horizontal box PSFs of length 1 .. 10 px. Each scene (scikit-image's bundled natural
images, grey in [0, 1], at their own size) is cut into 10 horizontal bands, the blur length
growing from 1 px at the bottom to 10 px at the top (``simulate(layout="rows")``), plus white
Gaussian noise of sigma 0.01. Patches of 1 x 45 px, side by side along each row, on every row;
Canny texture test on. For every scene and both methods (``method="exact"``: valid
convolution, no boundary assumption; ``method="fourier"``: the same criterion under a periodic
model of the patch, the paper's comparison) the table gives the share of textured patches
whose length is exactly right and the share within +-1 px, then the mean over scenes, the
same means with the scenes shrunk to 1/2 and 1/4 (denser texture per patch), and the share of
correct labels per true length (all scenes' patches pooled).

Writes ``fig1_motion.md`` and ``fig1_motion.png`` (one scene: simulated image, true lengths,
exact map, periodic map) under ``--out`` (default ``benchmarks/results``). ``--quick`` runs two
scenes at 1/4 size (seconds).

Usage: python fig1_motion.py [--quick] [--out DIR] [--scenes camera,astronaut]
"""


import numpy as np
from matplotlib import colormaps
from matplotlib.colors import BoundaryNorm
from matplotlib.figure import Figure
from skimage import transform

from blurmap import PSFBank, identify, simulate
from blurmap.plot import NOT_ESTIMATED_GREY, save_figure
from blurmap.simulation import accuracy, patch_truth
from common import NATURAL_SCENES, benchmark_parser, grey, machine, markdown_table

LENGTHS = range(1, 11)
PATCH = (1, 45)
STEP = (1, 45)  # side by side along the row, every row
NOISE = 0.01
METHODS = {"exact": "exact GL", "fourier": "periodic GL"}
PAPER = {"exact": 0.65, "fourier": 0.44}
FIGURE_SCENE = "camera"
QUICK_SCENES = ("camera", "astronaut")
SCALES = (1.0, 0.5, 0.25)  # scene sizes tried: the same texture, denser per patch
QUICK_SCALES = (0.25,)


def scene_image(name, scale):
    """The grey scene resized by ``scale`` (anti-aliased), at least one patch wide."""
    scene = grey(name)
    if scale != 1:
        shape = (max(10, round(scene.shape[0] * scale)),
                 max(PATCH[1], round(scene.shape[1] * scale)))
        scene = transform.resize(scene, shape, anti_aliasing=True)
    return scene


def identify_both(blurred, bank):
    return {method: identify(blurred, bank, patch=PATCH, step=STEP,
                             method=method) for method in METHODS}


def per_length_counts(bmap, truth, n_labels):
    """(correct, compared) per true label over the estimated patches inside one band."""
    grid = patch_truth(truth, bmap.grid)
    compared = (grid >= 0) & bmap.estimated
    true, found = grid[compared], bmap.label[compared]
    total = np.bincount(true, minlength=n_labels)
    correct = np.bincount(true[found == true], minlength=n_labels)
    return correct, total


def run_scene(name, bank, seed, scale):
    scene = scene_image(name, scale)
    blurred, truth = simulate(scene, bank, layout="rows", noise=NOISE, seed=seed)
    maps = identify_both(blurred, bank)
    scores = {method: accuracy(bmap, truth) for method, bmap in maps.items()}
    counts = {method: per_length_counts(bmap, truth, len(bank)) for method, bmap in maps.items()}
    seconds = {method: bmap.timings["total_s"] for method, bmap in maps.items()}
    return {"name": name, "scale": scale, "shape": scene.shape, "blurred": blurred, "truth": truth,
            "maps": maps, "scores": scores, "counts": counts, "seconds": seconds}


def percent(share):
    return "-" if np.isnan(share) else f"{100 * share:.1f} %"


def scene_table(results):
    header = ["scene", "size", "textured patches (of all)", "exact: correct",
              "exact: within +-1 px", "periodic: correct", "periodic: within +-1 px",
              "exact / periodic correct"]
    rows = []
    for r in results:
        exact, periodic = r["scores"]["exact"], r["scores"]["fourier"]
        rows.append([r["name"], f"{r['shape'][0]} x {r['shape'][1]}",
                     f"{exact['patches']} ({r['maps']['exact'].label.size})",
                     percent(exact["correct"]), percent(exact["within_one"]),
                     percent(periodic["correct"]), percent(periodic["within_one"]),
                     f"{exact['correct'] / periodic['correct']:.2f}"])
    mean = {m: {k: np.mean([r["scores"][m][k] for r in results]) for k in
                ("correct", "within_one")} for m in METHODS}
    rows.append(["**mean over scenes**", "", "", percent(mean["exact"]["correct"]),
                 percent(mean["exact"]["within_one"]), percent(mean["fourier"]["correct"]),
                 percent(mean["fourier"]["within_one"]),
                 f"{mean['exact']['correct'] / mean['fourier']['correct']:.2f}"])
    return markdown_table(header, rows), mean


def scale_table(results):
    header = ["scene scale", "mean size", "exact: correct", "exact: within +-1 px",
              "periodic: correct", "periodic: within +-1 px"]
    rows = []
    for scale in sorted({r["scale"] for r in results}, reverse=True):
        chosen = [r for r in results if r["scale"] == scale]
        size = np.mean([r["shape"] for r in chosen], axis=0)
        shares = [percent(np.mean([r["scores"][m][k] for r in chosen]))
                  for m in METHODS for k in ("correct", "within_one")]
        rows.append([f"{scale:g}", f"{size[0]:.0f} x {size[1]:.0f}"] + shares)
    return markdown_table(header, rows)


def length_table(results, bank):
    header = ["true length (px)"] + [f"{v:g}" for v in bank.values]
    rows = []
    for method, label in METHODS.items():
        correct = sum(r["counts"][method][0] for r in results)
        total = sum(r["counts"][method][1] for r in results)
        with np.errstate(invalid="ignore", divide="ignore"):
            shares = correct / total
        rows.append([f"{label}: correct"] + [percent(s) for s in shares])
    total = sum(r["counts"]["exact"][1] for r in results)
    rows.append(["textured patches"] + [str(int(n)) for n in total])
    return markdown_table(header, rows)


def report(all_results, bank, seed):
    first = max(r["scale"] for r in all_results)
    results = [r for r in all_results if r["scale"] == first]
    scenes, mean = scene_table(results)
    seconds = {m: sum(r["seconds"][m] for r in all_results) for m in METHODS}
    return "\n".join([
        "# Fig. 1: horizontal motion blur, exact GL against the periodic model", "",
        f"Machine: {machine()}", "",
        f"Bank: horizontal box PSFs of {LENGTHS.start} .. {LENGTHS.stop - 1} px; 10 bands per "
        f"scene, length growing from bottom to top; noise sigma {NOISE} (seed {seed}); "
        f"patches {PATCH[0]} x {PATCH[1]}, step {STEP[0]} x {STEP[1]}; Canny texture test. "
        "Shares over the textured (estimated) patches, each inside one band.", "",
        f"Scenes at scale {first:g} (1: their own size):", "",
        scenes, "",
        f"The paper reports {100 * PAPER['exact']:.0f} % correct (exact GL, GSVD) against "
        f"{100 * PAPER['fourier']:.0f} % (periodic-model ML of the paper's ref. [2]) on its own "
        f"scene. Here: {percent(mean['exact']['correct'])} against "
        f"{percent(mean['fourier']['correct'])}, mean over {len(results)} scenes; the periodic "
        "variant is the GL under a periodic patch model, not the exact ML of that paper.", "",
        "The same scenes shrunk (anti-aliased resize, same seeds): denser texture per 1 x 45 "
        "patch, mean over scenes:", "",
        scale_table(all_results), "",
        f"Correct share per true length, all scenes pooled (scale {first:g}):", "",
        length_table(results, bank), "",
        "A 1 px box (no blur) is rarely chosen, by construction of the criterion: in 1-D, "
        "with the noise and the gradient variance both fitted, the image model of the 2 px box "
        "contains that of the 1 px box (both give tridiagonal covariances of the row "
        "increments, the 2 px box over a wider range), so the 2 px box scores at least as "
        "well; the 1 px box wins only ties lost to rounding.", "",
        f"Identify time, all scenes: exact {seconds['exact']:.1f} s, periodic "
        f"{seconds['fourier']:.1f} s.",
    ]) + "\n"


def length_axes(ax, image, norm, cmap, title):
    shown = ax.imshow(image, cmap=cmap, norm=norm, interpolation="nearest")
    ax.set_title(title, fontsize=10)
    ax.set_axis_off()
    return shown


def figure(result, bank):
    """Simulated image, true lengths, exact and periodic maps, one colour bar in px."""
    values = bank.values
    cmap = colormaps["viridis"].resampled(len(bank)).with_extremes(bad=NOT_ESTIMATED_GREY)
    edges = np.concatenate([values - 0.5, [values[-1] + 0.5]])
    norm = BoundaryNorm(edges, cmap.N)
    height, width = result["shape"]
    fig = Figure(figsize=(13, 1.0 + 13 / 4.6 * height / width), layout="constrained")
    axes = fig.subplots(1, 4)
    axes[0].imshow(result["blurred"], cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    axes[0].set_title("(a) simulated image\n ", fontsize=10)
    axes[0].set_axis_off()
    length_axes(axes[1], values[result["truth"]], norm, cmap, "true length\n ")
    shown = None
    for ax, method, letter in zip(axes[2:], METHODS, "bc", strict=True):
        bmap, score = result["maps"][method], result["scores"][method]
        title = (f"({letter}) {METHODS[method]}\n{percent(score['correct'])} correct, "
                 f"{percent(score['within_one'])} +-1 px")
        shown = length_axes(ax, bmap.to_pixels("value"), norm, cmap, title)
    bar = fig.colorbar(shown, ax=axes, ticks=values, shrink=0.9, pad=0.01)
    bar.set_label("motion length (px)")
    fig.suptitle(f"Fig. 1 on {result['name']}: horizontal box blur 1 (bottom) to 10 px (top), "
                 f"noise {NOISE}, patches {PATCH[0]} x {PATCH[1]}; grey: not estimated "
                 "(no texture, or no patch fits)")
    return fig


def main():
    parser = benchmark_parser(__doc__, "two small scenes, seconds")
    parser.add_argument("--scenes", default=None, help="comma-separated scikit-image names")
    parser.add_argument("--seed", type=int, default=0, help="noise seed (scene i: seed + i)")
    args = parser.parse_args()
    names = (args.scenes.split(",") if args.scenes
             else QUICK_SCENES if args.quick else NATURAL_SCENES)
    bank = PSFBank.motion(LENGTHS)
    results = []
    for scale in QUICK_SCALES if args.quick else SCALES:
        for i, name in enumerate(names):
            results.append(run_scene(name, bank, args.seed + i, scale))
            scores = results[-1]["scores"]
            print(f"{name} at {scale:g}: exact {percent(scores['exact']['correct'])}, "
                  f"periodic {percent(scores['fourier']['correct'])}", flush=True)
    text = report(results, bank, args.seed)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fig1_motion.md").write_text(text)
    first = [r for r in results if r["scale"] == results[0]["scale"]]
    shown = next((r for r in first if r["name"] == FIGURE_SCENE), first[0])
    save_figure(figure(shown, bank), args.out / "fig1_motion.png")


if __name__ == "__main__":
    main()
