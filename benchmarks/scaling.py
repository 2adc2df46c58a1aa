"""Time of ``identify`` against the number of patches and against the bank size K.

The method costs about ``K P N^2`` multiply-adds (P patches of N pixels, K PSFs): its time
should grow linearly in P and in K. Warm decomposition cache, 25 x 25 patches, step 12, every
patch scored (a mask of every patch, so P is the whole grid), scene: a mosaic of scikit-image's
natural images, noise 0.01. Sizes: images of 1 to 16 times 250 x 400 pixels with K = 8; and
K = 2 .. 16 box PSFs on a 500 x 800 image. A straight line fitted to each series gives the
fixed cost, the time per patch and per PSF, and the largest departure from linearity.

Writes ``benchmarks/results/scaling.png`` and ``scaling.md``.

Usage: python benchmarks/scaling.py [--quick] [--out DIR]
"""

import tempfile

import numpy as np
from matplotlib.figure import Figure

from blurmap import PSFBank, identify
from blurmap.cache import DecompositionCache
from blurmap.plot import save_figure
from common import benchmark_parser, best_time, machine, markdown_table, mosaic

PATCH, STEP = (25, 25), (12, 12)
BASE_SHAPE = (250, 400)


def timed_identify(image, bank, cache, repeat):
    every = np.ones(image.shape, bool)
    identify(image, bank, patch=PATCH, step=STEP, mask=every, cache=cache)  # warm the cache
    seconds, bmap = best_time(lambda: identify(image, bank, patch=PATCH, step=STEP,
                                               mask=every, cache=cache), repeat)
    return seconds, bmap.label.size


def against_patches(scales, n_psfs, cache, repeat):
    bank = PSFBank.motion(np.arange(1, n_psfs + 1))
    points = []
    for scale in scales:
        shape = (int(BASE_SHAPE[0] * np.sqrt(scale)), int(BASE_SHAPE[1] * np.sqrt(scale)))
        image = mosaic(shape) + np.random.default_rng(0).normal(0, 0.01, shape)
        seconds, patches = timed_identify(image, bank, cache, repeat)
        points.append((patches, seconds))
    return points


def against_psfs(counts, shape, cache, repeat):
    image = mosaic(shape) + np.random.default_rng(0).normal(0, 0.01, shape)
    points = []
    for k in counts:
        seconds, _ = timed_identify(image, PSFBank.motion(np.arange(1, k + 1)), cache, repeat)
        points.append((k, seconds))
    return points


def line_fit(points):
    """Least-squares ``t = fixed + slope x``: fixed cost, slope, largest relative residual."""
    x, t = np.array(points, dtype=float).T
    slope, fixed = np.polyfit(x, t, 1)
    return float(fixed), float(slope), float(np.max(np.abs(t - fixed - slope * x) / t))


def figure(patch_points, psf_points):
    fig = Figure(figsize=(10, 4), layout="constrained")
    panels = [(patch_points, "patches scored", "K = 8 box PSFs, growing image"),
              (psf_points, "PSFs in the bank (K)", "500 x 800 image, growing bank")]
    for ax, (points, xlabel, title) in zip(fig.subplots(1, 2), panels, strict=True):
        x, t = np.array(points, dtype=float).T
        fixed, slope, _ = line_fit(points)
        ax.plot(x, t, "o", label="measured (warm cache)")
        grid = np.linspace(0, x.max() * 1.05, 50)
        ax.plot(grid, fixed + slope * grid, "-", lw=1,
                label=f"{1e3 * fixed:.0f} ms + {1e3 * slope:.3g} ms per unit")
        ax.set(xlabel=xlabel, ylabel="identify time (s)", title=title, xlim=(0, None),
               ylim=(0, None))
        ax.legend(loc="upper left")
    fig.suptitle("blurmap time grows linearly in patches and PSFs (25 x 25 patches)")
    return fig


def report(patch_points, psf_points):
    rows = [["patches", p, f"{t:.3f} s", f"{1e6 * t / p:.1f} us per patch"]
            for p, t in patch_points]
    rows += [["K", k, f"{t:.3f} s", f"{1e3 * t / k:.1f} ms per PSF"] for k, t in psf_points]
    fits = [f"- {name}: {1e3 * f:.0f} ms fixed + {1e3 * s:.4g} ms per unit, largest "
            f"departure from the line {100 * r:.1f} %" for name, (f, s, r) in
            (("against patches", line_fit(patch_points)), ("against K", line_fit(psf_points)))]
    return (f"# Scaling of identify\n\nMachine: {machine()}\n\n"
            + markdown_table(["series", "size", "time", "per unit"], rows) + "\n\n"
            + "\n".join(fits) + "\n")


def main():
    parser = benchmark_parser(__doc__, "small images, seconds")
    args = parser.parse_args()
    scales, counts, shape, repeat = ([1, 4, 9, 16], [2, 4, 8, 12, 16], (500, 800), 3)
    if args.quick:
        scales, counts, shape, repeat = ([0.25, 0.5], [2, 4], (120, 200), 1)
    with tempfile.TemporaryDirectory() as tmp:
        cache = DecompositionCache(tmp)
        patch_points = against_patches(scales, 8, cache, repeat)
        psf_points = against_psfs(counts, shape, cache, repeat)
    text = report(patch_points, psf_points)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scaling.md").write_text(text)
    save_figure(figure(patch_points, psf_points), args.out / "scaling.png")


if __name__ == "__main__":
    main()
