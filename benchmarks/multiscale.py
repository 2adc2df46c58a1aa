"""Large blurs and JPEG (issue 10, requirements 4 and 1): one scale against ``scales="auto"``.

Each natural scene (scikit-image, grey, own size) is blurred uniformly by a Gaussian of sigma
0.5 to 8 px or a disk of radius 1 to 12 px, white noise of sigma 0.003 is added, and the
image is quantised to 8 bits and written and read back as PNG or JPEG (qualities 90, 75 and
50; ``jpeg.codec``). Banks: Gaussians 0.5 .. 8 px by 0.5, disks 1 .. 12 px by 1; 21 x 21
patches, step 10, the texture test of each scale. ``identify`` at full resolution only
(``scales=1``) against ``scales="auto"`` (``blurmap.multiscale``: 2 x 2 and 4 x 4 block means
as the bank needs, coarsest first), and that with ``scene_blur="auto"`` too (the prior's
scene blur fitted to each scale's image, ``blurmap.prior``), and ``scales="auto"`` with a
white noise floor of 0.006 or 0.015 added after the texture test (``dither``,
``blurmap.eight_bit``: for disks on the full-resolution image, so every scale reads it
averaged down; for Gaussians on the full-resolution reading only. The 8-bit defaults are
0.015 for disk banks, chosen on the tuning scenes brick, grass and coins, not these, and
0.006 for Gaussian banks, chosen on DFD photographs). Cells: the share of the
estimated patches whose value is within one bank step of the truth, all scenes pooled (and,
for the time, the median ratio of the seconds per image to one scale's, with the ratio of the
patches each estimated).

Writes ``multiscale.md`` and ``multiscale.png`` (share within one step against the blur, per
format and way) to ``--out``. ``--quick``: one scene (its top left 224 x 224), two blurs
of each family, JPEG 75, three ways (seconds).

Usage: python multiscale.py [--quick] [--out DIR]
"""

import time

import numpy as np
from matplotlib.figure import Figure

from blurmap import DecompositionCache, PSFBank, identify
from blurmap.bank import disk_psf, gaussian_psf
from blurmap.plot import save_figure
from blurmap.simulation import blur
from common import NATURAL_SCENES, benchmark_parser, grey, machine, markdown_table
from jpeg import codec

NOISE = 0.003
PATCH, STEP = 21, 10
FAMILIES = {
    "gaussian": {"bank": PSFBank.gaussian(np.arange(0.5, 8.01, 0.5)), "psf": gaussian_psf,
                 "blurs": (0.5, 1, 2, 4, 6, 8), "step": 0.5, "name": "sigma"},
    "disk": {"bank": PSFBank.disk(np.arange(1.0, 12.01)), "psf": disk_psf,
             "blurs": (1, 2, 4, 6, 8, 10, 12), "step": 1.0, "name": "radius"},
}
FORMATS = ("PNG", 90, 75, 50)
WAYS = {"one scale": {"scales": 1, "dither": 0}, "scales auto": {"scales": "auto", "dither": 0},
        "scales and scene blur auto": {"scales": "auto", "scene_blur": "auto", "dither": 0},
        "scales auto, dither 0.006": {"scales": "auto", "dither": 0.006},
        "scales auto, dither 0.015": {"scales": "auto", "dither": 0.015}}
"""How each way reads the images (float images: no 8-bit default applies). An 8-bit image
gets "scales auto, dither 0.006" with a Gaussian bank and "scales auto, dither 0.015" with a
disk bank by default (:mod:`blurmap.eight_bit`)."""
QUICK = {"scenes": ("camera",), "formats": (75,),
         "blurs": {"gaussian": (1, 6), "disk": (2, 10)}, "crop": 224,
         "ways": ("one scale", "scales auto", "scales auto, dither 0.015")}


def run(scenes, formats, blurs, ways, crop=None):
    """shares[(family, fmt, way, blur)] = (within one step, patches); seconds[(way)] lists."""
    cache = DecompositionCache(disk=False)
    found, seconds, patches = {}, {w: [] for w in ways}, {w: [] for w in ways}
    for i, name in enumerate(scenes):
        scene = grey(name)[:crop, :crop] if crop else grey(name)
        for family, spec in FAMILIES.items():
            for j, size in enumerate(blurs[family]):
                noise = np.random.default_rng([i, j]).standard_normal(scene.shape)
                blurred = blur(scene, spec["psf"](size)) + NOISE * noise
                for fmt in formats:
                    image = codec(blurred, fmt)
                    for way in ways:
                        options = WAYS[way]
                        started = time.perf_counter()
                        bmap = identify(image, spec["bank"], patch=PATCH, step=STEP,
                                        cache=cache, **options)
                        seconds[way].append(time.perf_counter() - started)
                        values = bmap.value[bmap.estimated]
                        patches[way].append(values.size)
                        found.setdefault((family, fmt, way, size), []).append(values)
        print(f"{name} done", flush=True)
    return {k: np.concatenate(v) for k, v in found.items()}, seconds, patches


def within(values, truth, step):
    return float(np.mean(np.abs(values - truth) <= step + 1e-9)) if values.size else np.nan


def table(found, family, formats, blurs, ways):
    spec = FAMILIES[family]
    rows = []
    for fmt in formats:
        for way in ways:
            shares = [within(found[family, fmt, way, b], b, spec["step"])
                      for b in blurs[family]]
            cells = [f"{100 * s:.0f} % ({np.median(found[family, fmt, way, b]):.3g})"
                     for s, b in zip(shares, blurs[family], strict=True)]
            rows.append([fmt if isinstance(fmt, str) else f"JPEG {fmt}", way, *cells,
                         f"{100 * np.nanmin(shares):.0f} %"])
    header = ["format", "way", *(f"{spec['name']} {b:g}" for b in blurs[family]), "worst"]
    return markdown_table(header, rows)


def timing_line(seconds, patches):
    lines = []
    for way in list(seconds)[1:]:
        ratio = np.array(seconds[way]) / np.array(seconds["one scale"])
        more = np.array(patches[way]) / np.maximum(np.array(patches["one scale"]), 1)
        lines.append(f"{way}: {np.median(seconds[way]):.2f} s per image against "
                     f"{np.median(seconds['one scale']):.2f}, ratio per image median "
                     f"{np.median(ratio):.2f} (quartiles {np.quantile(ratio, 0.25):.2f} .. "
                     f"{np.quantile(ratio, 0.75):.2f}), estimating {np.median(more):.2f} "
                     "times as many patches (median per image).")
    return " ".join(lines) + (" Decompositions cached in memory; the first image of each "
                              "bank, which computes them, counts too.")


STYLES = ("--", "-", ":", "-.", (0, (1, 3)))  # one per way


def figure(found, formats, blurs, ways):
    fig = Figure(figsize=(10, 4.8), layout="constrained")
    axes = fig.subplots(1, len(FAMILIES))
    for ax, (family, spec) in zip(axes, FAMILIES.items(), strict=True):
        for colour, fmt in enumerate(formats):
            for way, style in zip(ways, STYLES, strict=False):
                shares = [100 * within(found[family, fmt, way, b], b, spec["step"])
                          for b in blurs[family]]
                ax.plot(blurs[family], shares, linestyle=style, marker="o", color=f"C{colour}",
                        label=f"{fmt if isinstance(fmt, str) else f'JPEG {fmt}'}, {way}")
        ax.set_xlabel(f"true {spec['name']} (px)")
        ax.set_ylabel("within one bank step (%)")
        ax.set_ylim(0, 102)
        ax.set_title(f"{family} bank, 21 x 21 patches")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(formats), fontsize=7)
    return fig


def main():
    args = benchmark_parser(__doc__, "one scene, two blurs per family, seconds").parse_args()
    scenes = QUICK["scenes"] if args.quick else NATURAL_SCENES
    formats = QUICK["formats"] if args.quick else FORMATS
    blurs = QUICK["blurs"] if args.quick else {f: s["blurs"] for f, s in FAMILIES.items()}
    ways = QUICK["ways"] if args.quick else tuple(WAYS)
    started = time.perf_counter()
    found, seconds, patches = run(scenes, formats, blurs, ways,
                                  crop=QUICK["crop"] if args.quick else None)
    text = "\n".join([
        "# Large blurs and JPEG: one scale against several", "", f"Machine: {machine()}", "",
        f"Scenes: {', '.join(scenes)} (grey, own size), uniformly blurred, noise {NOISE}, "
        "8-bit, written and read back; 21 x 21 patches, step 10. Cells: share of the "
        "estimated patches within one bank step of the truth (median value in px).", "",
        "## Gaussian bank (0.5 .. 8 px by 0.5)", "",
        table(found, "gaussian", formats, blurs, ways),
        "", "## Disk bank (1 .. 12 px by 1)", "", table(found, "disk", formats, blurs, ways), "",
        timing_line(seconds, patches), "",
        f"Total time {time.perf_counter() - started:.0f} s.",
    ]) + "\n"
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "multiscale.md").write_text(text)
    save_figure(figure(found, formats, blurs, ways), args.out / "multiscale.png")


if __name__ == "__main__":
    main()
