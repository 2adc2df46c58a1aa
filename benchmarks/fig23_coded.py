"""Depth from a coded aperture on simulated images: the paper's Fig. 2 and Fig. 3.

Bank (both figures): Levin et al.'s calibrated coded aperture through a thin lens, f = 35 mm,
focus at 1.9 m, f/3.2, 5 um pixels, depths 2.4 m to 3.8 m by 0.1 m (15 PSFs of 21 x 21; the
blur diameter grows from 8.6 px to 20.5 px, so the largest fills the support). Patches 21 x 21,
noise 0.01, fixed seeds.

Fig. 2: a stripe image, depth increasing from left to right, whose scene is white Gaussian
noise (upper half, clipped to [0, 1]) over a natural image (lower half). Depth maps from the
periodic (Fourier) model of the paper's comparison and from the exact model; share of correct
labels and mean |depth error| for each, over the patches inside one stripe, all of them
(a ``mask`` of every patch: blurred white noise has few Canny edges, so the paper's texture
test would drop most of the noise half) and the Canny-textured ones.

Fig. 3: natural scenes (scikit-image), each blurred uniformly by every PSF; mean and standard
deviation of the estimated depth over the textured patches (Canny test) against the true
depth, for the exact and the periodic model.

Writes ``fig2_coded_stripes.png``, ``fig2_coded_stripes.md``, ``fig3_depth_bias.png`` and
``fig3_depth_bias.md`` to ``--out`` (default benchmarks/results). ``--quick`` uses small
images and 4 of the 15 depths (seconds).

Usage: python fig23_coded.py [--quick] [--out DIR]
"""


import numpy as np
from matplotlib.figure import Figure
from skimage import transform

from blurmap import identify, simulate, thin_lens_blur_diameter
from blurmap.plot import save_figure
from blurmap.simulation import patch_truth
from common import (
    DEPTHS,
    LENS,
    NATURAL_SCENES,
    benchmark_parser,
    coded_aperture_bank,
    grey,
    machine,
    markdown_table,
    value_colours,
)

PATCH = (21, 21)
NOISE = 0.01
METHODS = ("fourier", "exact")
METHOD_NAMES = {"fourier": "periodic (Fourier)", "exact": "exact (no boundary assumption)"}
SHORT_NAMES = {"fourier": "periodic model (Fourier)", "exact": "exact model (GSVD)"}
FULL = {"stripe_width": 63, "height": 252, "step2": 7, "scene_side": 189, "step3": 12,
        "depths": DEPTHS, "scenes": NATURAL_SCENES}
QUICK = {"stripe_width": 30, "height": 84, "step2": 14, "scene_side": 63, "step3": 21,
         "depths": DEPTHS[::4], "scenes": NATURAL_SCENES[:2]}


# -- scenes ---------------------------------------------------------------------------------

def natural_strip(height, width, scenes=NATURAL_SCENES):
    """Natural scenes resized to ``height`` (aspect kept), side by side, cut to ``width``."""
    tiles, filled = [], 0
    while filled < width:
        image = grey(scenes[len(tiles) % len(scenes)])
        side = max(1, round(image.shape[1] * height / image.shape[0]))
        tiles.append(transform.resize(image, (height, side), anti_aliasing=True))
        filled += side
    return np.hstack(tiles)[:, :width]


def noise_over_natural(height, width, seed=0):
    """Upper half white Gaussian noise (mean 0.5, std 0.2, clipped to [0, 1]), lower half
    natural scenes, grey levels of the whole in [0, 1] (the paper's Fig. 2 scene)."""
    rng = np.random.default_rng(seed)
    top = np.clip(0.5 + 0.2 * rng.normal(size=(height // 2, width)), 0.0, 1.0)
    return np.vstack([top, natural_strip(height - height // 2, width)])


def square_scene(name, side):
    """The central square of a scikit-image scene resized to ``side`` x ``side``."""
    image = grey(name)
    n = min(image.shape)
    r0, c0 = (image.shape[0] - n) // 2, (image.shape[1] - n) // 2
    return transform.resize(image[r0:r0 + n, c0:c0 + n], (side, side), anti_aliasing=True)


# -- Fig. 2 ---------------------------------------------------------------------------------

def stripe_scores(bmap, truth, depths, use):
    """Share of correct labels and mean |depth error| (m) over the patches in ``use``."""
    true = patch_truth(truth, bmap.grid)
    compared = use & (true >= 0) & bmap.estimated
    err = np.abs(depths[bmap.label[compared]] - depths[true[compared]])
    return {"correct": float(np.mean(bmap.label[compared] == true[compared])),
            "error_m": float(err.mean()), "patches": int(compared.sum())}


def run_fig2(bank, settings):
    depths = bank.values
    width = settings["stripe_width"] * len(bank)
    scene = noise_over_natural(settings["height"], width)
    image, truth = simulate(scene, bank, layout="cols", noise=NOISE, seed=2)
    maps, rows = {}, []
    for method in METHODS:
        every = identify(image, bank, patch=PATCH, step=settings["step2"], method=method,
                         mask=np.ones(image.shape, bool))
        textured = identify(image, bank, patch=PATCH, step=settings["step2"],
                            method=method).estimated
        maps[method] = every
        in_noise = (every.rows + PATCH[0] <= settings["height"] // 2)[:, None]
        in_noise = np.broadcast_to(in_noise, every.label.shape)
        for part, use in (("whole image", np.ones_like(in_noise)), ("noise half", in_noise),
                          ("natural half", ~in_noise), ("Canny-textured patches", textured)):
            s = stripe_scores(every, truth, depths, use)
            rows.append([METHOD_NAMES[method], part, s["patches"], f"{100 * s['correct']:.1f} %",
                         f"{100 * s['error_m']:.1f} cm"])
    return image, truth, maps, rows


def fig2_figure(image, truth, maps, depths, scores):
    panel = min(8.6 * image.shape[0] / image.shape[1], 3.0)
    fig = Figure(figsize=(10, 4 * (panel + 0.45) + 0.6), layout="constrained")
    axes = fig.subplots(4, 1)
    cmap, norm = value_colours(depths)
    axes[0].imshow(image, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    axes[0].set_title(f"(a) simulated image, noise {NOISE}: white noise over natural "
                      "scenes, depth growing left to right")
    shown = axes[1].imshow(depths[truth], cmap=cmap, norm=norm, interpolation="nearest")
    axes[1].set_title("true depth")
    for ax, method, letter in ((axes[2], "fourier", "b"), (axes[3], "exact", "c")):
        ax.imshow(maps[method].to_pixels("value"), cmap=cmap, norm=norm,
                  interpolation="nearest")
        ax.set_title(f"({letter}) {SHORT_NAMES[method]}: {scores[method]}")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    bar = fig.colorbar(shown, ax=axes, ticks=depths[::2] if len(depths) > 8 else depths,
                       shrink=0.9, aspect=40)
    bar.set_label("depth (m)")
    fig.suptitle(f"Fig. 2: coded-aperture depth maps, {PATCH[0]} x {PATCH[1]} patches, every "
                 "patch estimated (grey margins: no patch)")
    return fig


# -- Fig. 3 ---------------------------------------------------------------------------------

def estimated_depths(bank, settings, method):
    """For each true depth: the estimated depths of the textured patches over all scenes."""
    found = []
    for k in range(len(bank)):
        values = []
        for s, name in enumerate(settings["scenes"]):
            scene = square_scene(name, settings["scene_side"])
            image, _ = simulate(scene, bank, layout=f"uniform:{k}", noise=NOISE,
                                seed=100 * s + k)
            bmap = identify(image, bank, patch=PATCH, step=settings["step3"], method=method)
            values.append(bmap.value[bmap.estimated])
        found.append(np.concatenate(values))
    return found


def bias_rows(depths, found):
    rows = []
    for depth, values in zip(depths, found, strict=True):
        rows.append({"depth": depth, "mean": values.mean(), "std": values.std(),
                     "bias": values.mean() - depth, "correct": np.mean(np.isclose(values, depth)),
                     "patches": values.size})
    return rows


def fig3_table(depths, stats):
    header = ["true depth (m)"]
    for method in METHODS:
        name = "exact" if method == "exact" else "periodic"
        header += [f"{name}: mean (m)", f"{name}: std (cm)", f"{name}: bias (cm)"]
    header.append("patches per depth (exact)")
    rows = []
    for i, depth in enumerate(depths):
        row = [f"{depth:.1f}"]
        for method in METHODS:
            r = stats[method][i]
            row += [f"{r['mean']:.3f}", f"{100 * r['std']:.1f}", f"{100 * r['bias']:+.1f}"]
        row.append(stats["exact"][i]["patches"])
        rows.append(row)
    return markdown_table(header, rows)


def fig3_summary(stats):
    lines = []
    for method in METHODS:
        rows = stats[method]
        bias = np.mean([abs(r["bias"]) for r in rows])
        std = [r["std"] for r in rows]
        correct = np.mean([r["correct"] for r in rows])
        lines.append(f"- {METHOD_NAMES[method]}: mean |bias| over depths "
                     f"{100 * bias:.1f} cm, std {100 * min(std):.1f} to {100 * max(std):.1f} cm "
                     f"(median {100 * np.median(std):.1f} cm), correct labels "
                     f"{100 * correct:.1f} %")
    lines.append("- The paper reports means very close to the truth and standard deviations "
                 "of 10 to 20 cm (exact model).")
    return "\n".join(lines)


def fig3_figure(depths, stats, n_scenes):
    fig = Figure(figsize=(6.4, 5.6), layout="constrained")
    ax = fig.add_subplot()
    span = [depths[0] - 0.1, depths[-1] + 0.1]
    ax.plot(span, span, color="0.5", lw=1, ls="--", label="identity (no bias)")
    shift = {"fourier": -0.012, "exact": 0.012}
    colours = {"fourier": "tab:orange", "exact": "tab:blue"}
    for method in METHODS:
        mean = np.array([r["mean"] for r in stats[method]])
        std = np.array([r["std"] for r in stats[method]])
        ax.errorbar(depths + shift[method], mean, yerr=std, fmt="o", ms=4, capsize=3,
                    color=colours[method], label=f"{METHOD_NAMES[method]}: mean +/- std")
    ax.set_xlim(span)
    ax.set_ylim(span)
    ax.set_aspect("equal")
    ax.set_xlabel("true depth (m)")
    ax.set_ylabel("estimated depth (m)")
    ax.set_title(f"Fig. 3: estimated vs true depth\n{n_scenes} natural scenes, textured "
                 f"{PATCH[0]} x {PATCH[1]} patches, noise {NOISE}")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    return fig


# -- main -----------------------------------------------------------------------------------

def bank_line(bank):
    diameters = np.array([max(p.shape) for p in bank.psfs])
    blur = thin_lens_blur_diameter(bank.values, **LENS)
    return (f"Bank: Levin's calibrated coded aperture, thin lens f = 35 mm, focus 1.9 m, "
            f"f/3.2, 5 um pixels; depths {bank.values[0]:.1f} to {bank.values[-1]:.1f} m "
            f"({len(bank)} PSFs of {diameters[0]} x {diameters[0]}); blur diameter "
            f"{blur[0]:.1f} px to {blur[-1]:.1f} px, so the largest fills the support. "
            f"Patches {PATCH[0]} x {PATCH[1]}, noise std {NOISE}.")


def main():
    parser = benchmark_parser(__doc__, "small images, 4 depths")
    args = parser.parse_args()
    settings = QUICK if args.quick else FULL
    bank = coded_aperture_bank(depths=settings["depths"])
    args.out.mkdir(parents=True, exist_ok=True)
    header = f"Machine: {machine()}\n\n{bank_line(bank)}\n"

    image, truth, maps, rows = run_fig2(bank, settings)
    scores = {m: next(f"{r[3]} correct, mean |error| {r[4]}" for r in rows
                      if r[0] == METHOD_NAMES[m] and r[1] == "whole image") for m in METHODS}
    save_figure(fig2_figure(image, truth, maps, bank.values, scores),
                args.out / "fig2_coded_stripes.png")
    text2 = (f"# Fig. 2: coded-aperture stripes, periodic vs exact model\n\n{header}\n"
             f"Image {image.shape[0]} x {image.shape[1]} ({settings['stripe_width']} px per "
             f"depth stripe), step {settings['step2']}; patches that straddle two stripes are "
             "not compared.\n\n"
             + markdown_table(["model", "which patches", "compared", "correct labels",
                               "mean abs. depth error"], rows) + "\n")
    (args.out / "fig2_coded_stripes.md").write_text(text2)
    print(text2)

    found = {m: estimated_depths(bank, settings, m) for m in METHODS}
    stats = {m: bias_rows(bank.values, found[m]) for m in METHODS}
    save_figure(fig3_figure(bank.values, stats, len(settings["scenes"])),
                args.out / "fig3_depth_bias.png")
    text3 = (f"# Fig. 3: estimated vs true depth, uniform blur\n\n{header}\n"
             f"Scenes: {', '.join(settings['scenes'])} (central square, "
             f"{settings['scene_side']} x {settings['scene_side']} px), each blurred by every "
             f"PSF; grid step {settings['step3']}; Canny-textured patches only.\n\n"
             + fig3_table(bank.values, stats) + "\n\n" + fig3_summary(stats) + "\n")
    (args.out / "fig3_depth_bias.md").write_text(text3)
    print(text3)


if __name__ == "__main__":
    main()
