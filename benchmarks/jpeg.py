"""JPEG: Gaussian blur identification on JPEG-compressed scenes, and cheap ways to survive it.

Each scene (scikit-image's bundled natural images, grey in [0, 1], at their own size) is
blurred uniformly by a Gaussian PSF of sigma 1, 2, 4, 6 or 8 px (``blurmap.simulation.blur``,
``gaussian_psf``), white Gaussian noise of sigma 0.003 is added, the image is quantised to
8 bits and written and read back as an 8-bit PNG or as a JPEG of quality 95, 75 or 50
(imageio / Pillow, 4:2:0 irrelevant: grey). Bank: ``PSFBank.gaussian(0.5 .. 8 by 0.5)``;
21 x 21 patches, step 10, the Canny texture test. Metric: the share of estimated patches
whose value is within one bank step (0.5 px) of the true sigma, all scenes pooled, and the
median value.

Options compared, none of which changes the library (preprocessing or other arguments):

- ``plain``: ``identify`` as it is (the issue's measurement);
- ``alpha floor``: ``alpha_range=(1e-2, 1e4)``;
- ``pre-filter``: a Gaussian pre-filter of sigma 1 px, the bank re-expressed as
  sqrt(sigma^2 + 1);
- ``dither``: white Gaussian noise of sigma 0.005 added before scoring (the model's white
  noise then dominates the block-quantisation error);
- ``down 2`` / ``down 4`` / ``down 8``: scoring on 2 x 2 / 4 x 4 / 8 x 8 block means
  (``skimage.transform.downscale_local_mean``; 8 x 8 are JPEG's blocks, whose means carry
  only the quantisation of the DC coefficient) with the bank sigma / 2 (/ 4, / 8), patches
  21 x 21 and step 10 of the small image, values in full-resolution px;
- ``cascade 4/2``: three scales merged on the full-resolution grid, coarsest first: at each
  full-resolution patch centre the value of the 4 x 4 scale where it reads at least 6 px,
  else that of the 2 x 2 scale where it reads at least 3 px, else the full-resolution value
  (thresholds set by eye on camera, which is in the evaluation set);
- ``cascade 8/4/2``: the same with four scales, 8 x 8 where it reads >= 7 px, 4 x 4 where
  >= 4 px, 2 x 2 where >= 2 px (thresholds chosen on brick, grass and coins, the tuning
  scenes, reported apart);
- ``cascade 8/4/2 + dither``: the same on the dithered image.

Writes ``jpeg.md`` (and ``jpeg.png``: share within one step against sigma, per option, at
JPEG 75 and PNG) under ``--out`` (default ``benchmarks/results``). ``--quick``: one scene,
sigma 2 and 6, JPEG 75 and PNG, two options (seconds).

Usage: python jpeg.py [--quick] [--out DIR] [--scenes camera,astronaut]
"""

import time

import imageio.v3 as iio
import numpy as np
from matplotlib.figure import Figure
from scipy import ndimage
from skimage.transform import downscale_local_mean

import blurmap
from blurmap.bank import gaussian_psf
from blurmap.cache import DecompositionCache
from blurmap.plot import save_figure
from blurmap.simulation import blur
from common import NATURAL_SCENES, benchmark_parser, grey, machine, markdown_table

BANK_SIGMAS = np.arange(0.5, 8.01, 0.5)
STEP_PX = 0.5
SIGMAS = (1, 2, 4, 6, 8)
FORMATS = ("PNG", 95, 75, 50)
NOISE = 0.003
PATCH, STEP = 21, 10
PREFILTER = 1.0
DITHER = 0.005
FLOOR = 1e-2
# (factor, minimum): the scale ``factor`` trusted where it reads at least ``minimum`` px
CASCADES = {"cascade 4/2": ((4, 6.0), (2, 3.0)),
            "cascade 8/4/2": ((8, 7.0), (4, 4.0), (2, 2.0))}
OPTIONS = ("plain", "alpha floor", "pre-filter", "dither", "down 2", "down 4", "down 8",
           "cascade 4/2", "cascade 8/4/2", "cascade 8/4/2 + dither")
TUNING_SCENES = ("brick", "grass", "coins")  # where the cascade 8/4/2 thresholds were chosen
TUNING_FORMATS = ("PNG", 75)
QUICK = {"scenes": ("camera",), "sigmas": (2, 6), "formats": ("PNG", 75),
         "options": ("plain", "cascade 8/4/2")}


def codec(image, fmt):
    """``image`` quantised to 8 bits, written and read back as PNG or JPEG of quality ``fmt``."""
    u8 = np.clip(np.round(image * 255), 0, 255).astype(np.uint8)
    if fmt == "PNG":
        data = iio.imwrite("<bytes>", u8, extension=".png")
        return iio.imread(data, extension=".png") / 255.0
    data = iio.imwrite("<bytes>", u8, extension=".jpg", quality=int(fmt))
    return iio.imread(data, extension=".jpg") / 255.0


class Scorer:
    """The identify calls of the options, one shared decomposition cache, timed.

    ``new_image`` forgets the maps of the previous image; the maps of one image at each
    scale are computed once and shared by the options that use them (the times of the
    options that share them are each counted as if computed alone: see ``run``)."""

    def __init__(self):
        self.cache = DecompositionCache(disk=False)
        self.banks = {}
        self.maps = {}

    def new_image(self):
        self.maps = {}

    def bank(self, sigmas):
        key = tuple(np.round(sigmas, 9))
        if key not in self.banks:
            self.banks[key] = blurmap.PSFBank.gaussian(sigmas)
        return self.banks[key]

    def identify(self, image, sigmas, **kwargs):
        return blurmap.identify(image, self.bank(sigmas), patch=PATCH, step=STEP,
                                cache=self.cache, **kwargs)

    def at_scale(self, image, factor, key):
        """The map of the ``factor``-downsampled image (block means, bank sigma / factor) and
        its value per pixel of that image (full-resolution px), with its seconds."""
        if (key, factor) not in self.maps:
            started = time.perf_counter()
            small = downscale_local_mean(image, (factor, factor)) if factor > 1 else image
            bmap = self.identify(small, BANK_SIGMAS / factor)
            pixels = bmap.to_pixels("value") * factor
            self.maps[key, factor] = bmap, pixels, time.perf_counter() - started
        return self.maps[key, factor]


def estimated_values(bmap, scale=1.0):
    return bmap.value[bmap.estimated] * scale


def cascade(image, scorer, rules, key):
    """Scales merged at the full-resolution patch centres, coarsest first: the value of scale
    ``factor`` where it reads at least ``minimum`` px, else the next; full resolution last."""
    full, _, seconds = scorer.at_scale(image, 1, key)
    rows, cols = full.grid.centres()
    rows, cols = np.round(rows).astype(int), np.round(cols).astype(int)
    merged = np.where(full.estimated, full.value, np.nan)
    decided = np.zeros(merged.shape, bool)
    for factor, minimum in rules:
        _, pixels, spent = scorer.at_scale(image, factor, key)
        seconds += spent
        r = np.minimum(rows // factor, pixels.shape[0] - 1)
        c = np.minimum(cols // factor, pixels.shape[1] - 1)
        coarse = pixels[np.ix_(r, c)]
        take = ~decided & np.isfinite(coarse) & (coarse >= minimum)
        merged[take] = coarse[take]
        decided |= take
    return merged[np.isfinite(merged)], seconds


def dithered(image, seed):
    return image + DITHER * np.random.default_rng(seed).standard_normal(image.shape)


def run_option(option, image, scorer, seed):
    """Estimated values (full-resolution px) of ``option`` on ``image``, and seconds."""
    started = time.perf_counter()
    if option == "plain":
        values = estimated_values(scorer.identify(image, BANK_SIGMAS))
    elif option == "alpha floor":
        values = estimated_values(scorer.identify(image, BANK_SIGMAS,
                                                  alpha_range=(FLOOR, 1e4)))
    elif option == "pre-filter":
        smooth = ndimage.gaussian_filter(image, PREFILTER, mode="reflect")
        values = estimated_values(scorer.identify(smooth, np.hypot(BANK_SIGMAS, PREFILTER)))
        values = np.sqrt(np.maximum(values ** 2 - PREFILTER ** 2, 0))
    elif option == "dither":
        values = estimated_values(scorer.identify(dithered(image, seed), BANK_SIGMAS))
    elif option.startswith("down "):
        factor = int(option.split()[1])
        bmap, _, seconds = scorer.at_scale(image, factor, "raw")
        return estimated_values(bmap, factor), seconds
    elif option.startswith("cascade"):
        dither = option.endswith("+ dither")
        source = dithered(image, seed) if dither else image
        return cascade(source, scorer, CASCADES[option.removesuffix(" + dither")],
                       "dithered" if dither else "raw")
    else:
        raise ValueError(option)
    return values, time.perf_counter() - started


def run(scenes, sigmas, formats, options, seed):
    """values[(option, fmt, sigma)]: pooled estimates; seconds[(option, fmt)]: per image."""
    scorer = Scorer()
    values, seconds = {}, {}
    for i, name in enumerate(scenes):
        scene = grey(name)
        for j, sigma in enumerate(sigmas):
            noise = np.random.default_rng([seed, i, j]).standard_normal(scene.shape)
            blurred = blur(scene, gaussian_psf(sigma)) + NOISE * noise
            for fmt in formats:
                image = codec(blurred, fmt)
                scorer.new_image()
                for option in options:
                    found, spent = run_option(option, image, scorer, seed + 1000 * i + j)
                    seconds.setdefault((option, fmt), []).append(spent)
                    values.setdefault((option, fmt, sigma), []).append(found)
        print(f"{name} done", flush=True)
    values = {key: np.concatenate(v) for key, v in values.items()}
    return values, {key: float(np.median(s)) for key, s in seconds.items()}


def within(values, sigma):
    return float(np.mean(np.abs(values - sigma) <= STEP_PX + 1e-9)) if values.size else np.nan


def fmt_name(fmt):
    return "PNG" if fmt == "PNG" else f"JPEG {fmt}"


def percent(share):
    return "-" if np.isnan(share) else f"{100 * share:.0f} %"


def cell(values, sigma):
    if not values.size:
        return "-"
    return f"{percent(within(values, sigma))} ({np.median(values):g})"


def format_table(values, option, sigmas, formats):
    header = ["format"] + [f"sigma {s:g}" for s in sigmas] + ["patches"]
    rows = [[fmt_name(f)] + [cell(values[option, f, s], s) for s in sigmas]
            + [sum(values[option, f, s].size for s in sigmas)] for f in formats]
    return markdown_table(header, rows)


def option_table(values, seconds, fmt, sigmas, options):
    header = (["option"] + [f"sigma {s:g}" for s in sigmas]
              + ["worst sigma", "mean", "s / image"])
    rows = []
    for option in options:
        shares = [within(values[option, fmt, s], s) for s in sigmas]
        rows.append([option] + [cell(values[option, fmt, s], s) for s in sigmas]
                    + [percent(min(shares)), percent(np.mean(shares)),
                       f"{seconds[option, fmt]:.2f}"])
    return markdown_table(header, rows)


def best_option(values, fmt, sigmas, options):
    return max(options, key=lambda o: min(within(values[o, fmt, s], s) for s in sigmas))


def report(values, seconds, scenes, sigmas, formats, options, seed, tuning=None):
    target_fmt = 75 if 75 in formats else formats[-1]
    best = best_option(values, target_fmt, sigmas, options)
    worst = min(within(values[best, target_fmt, s], s) for s in sigmas)
    lines = [
        "# JPEG: Gaussian blur on JPEG-compressed scenes", "",
        f"Machine: {machine()}", "",
        f"Scenes: {', '.join(scenes)} (grey, own size), each blurred uniformly by a Gaussian "
        f"PSF, noise sigma {NOISE} (seed {seed}), 8-bit, written and read back as PNG or JPEG "
        f"(imageio / Pillow). Bank: Gaussians sigma {BANK_SIGMAS[0]:g} .. {BANK_SIGMAS[-1]:g} "
        f"by {STEP_PX:g} px; {PATCH} x {PATCH} patches, step {STEP}, Canny texture test. Cells: "
        "share of the estimated patches within one bank step (0.5 px) of the true sigma, all "
        "scenes pooled (median value in px). Time: median seconds per image (identify "
        "calls and preprocessing; decompositions cached).", "",
        "## The issue's measurement (``plain``)", "",
        format_table(values, "plain", sigmas, formats), "",
    ]
    for fmt in ([target_fmt] + [f for f in formats if f != target_fmt]):
        lines += [f"## Options, {fmt_name(fmt)}", "",
                  option_table(values, seconds, fmt, sigmas, options), ""]
    if tuning is not None:
        t_values, t_seconds = tuning
        lines += [f"## The tuning scenes ({', '.join(TUNING_SCENES)}: textures, not in the "
                  "set above)", ""]
        for fmt in TUNING_FORMATS:
            lines += [f"{fmt_name(fmt)}:", "",
                      option_table(t_values, t_seconds, fmt, sigmas, options), ""]
    lines += [
        f"Best option at {fmt_name(target_fmt)} (largest worst-sigma share): **{best}**, "
        f"worst sigma {percent(worst)}; target (>= 80 % for every sigma 1 to 8 px at JPEG "
        f"75): {'met' if worst >= 0.8 else 'not met'} with it.", "",
        "Options: " + "; ".join(OPTION_NOTES[o] for o in options) + ".", "",
        "Notes. Sigma 8 is the top of the bank: no reading can lie above it, so its share is "
        "flattered; sigma 6 is the hardest case inside the bank. The cascade thresholds "
        "depend on the scenes: those of cascade 4/2 were set on camera, those of cascade "
        "8/4/2 on the tuning scenes (compare the two sets at sigma 6). The pre-filter also "
        "smooths the white noise, which the model then explains as scene detail under a "
        "narrower PSF, so the smallest PSFs win even on PNG; the alpha floor forces a noise "
        "level that the smallest PSFs explain best. Dithering: the noise is drawn once per "
        "image (seeded), so its shares move by a few % with the seed.",
    ]
    return "\n".join(lines) + "\n"


OPTION_NOTES = {
    "plain": "plain: identify as it is",
    "alpha floor": f"alpha floor: alpha_range=({FLOOR:g}, 1e4)",
    "pre-filter": f"pre-filter: Gaussian of {PREFILTER:g} px, bank sqrt(sigma^2 + "
                  f"{PREFILTER:g}^2)",
    "dither": f"dither: white noise {DITHER:g} added",
    "down 2": "down 2: 2 x 2 block means, bank sigma / 2",
    "down 4": "down 4: 4 x 4 block means, bank sigma / 4",
    "down 8": "down 8: 8 x 8 block means (JPEG's blocks), bank sigma / 8",
    "cascade 4/2": "cascade 4/2: 4 x 4 where it reads >= 6 px, else 2 x 2 where >= 3 px, "
                   "else full resolution",
    "cascade 8/4/2": "cascade 8/4/2: 8 x 8 where it reads >= 7 px, else 4 x 4 where >= 4 px, "
                     "else 2 x 2 where >= 2 px, else full resolution",
    "cascade 8/4/2 + dither": "cascade 8/4/2 + dither: the same on the dithered image",
}


def figure(values, sigmas, formats, options):
    shown = [f for f in (75, "PNG") if f in formats]
    fig = Figure(figsize=(5 * len(shown), 3.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(shown), sharey=True))
    for ax, fmt in zip(axes, shown, strict=True):
        for option in options:
            ax.plot(sigmas, [100 * within(values[option, fmt, s], s) for s in sigmas],
                    marker="o", label=option)
        ax.axhline(80, color="grey", linestyle=":", linewidth=1)
        ax.set_title(fmt_name(fmt))
        ax.set_xlabel("true Gaussian sigma (px)")
        ax.set_ylim(0, 100)
    axes[0].set_ylabel("within one bank step (% of estimated patches)")
    axes[-1].legend(fontsize=8, loc="lower left")
    return fig


def main():
    parser = benchmark_parser(__doc__, "one scene, sigma 2 and 6, JPEG 75 and PNG, seconds")
    parser.add_argument("--scenes", default=None, help="comma-separated scikit-image names")
    parser.add_argument("--seed", type=int, default=0, help="noise seed")
    args = parser.parse_args()
    if args.quick:
        scenes, sigmas, formats, options = (QUICK[k] for k in
                                            ("scenes", "sigmas", "formats", "options"))
    else:
        scenes, sigmas, formats, options = NATURAL_SCENES, SIGMAS, FORMATS, OPTIONS
    if args.scenes:
        scenes = tuple(args.scenes.split(","))
    values, seconds = run(scenes, sigmas, formats, options, args.seed)
    tuning = None if args.quick else run(TUNING_SCENES, sigmas, TUNING_FORMATS, options,
                                         args.seed)
    text = report(values, seconds, scenes, sigmas, formats, options, args.seed, tuning)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "jpeg.md").write_text(text)
    save_figure(figure(values, sigmas, formats, options), args.out / "jpeg.png")


if __name__ == "__main__":
    main()
