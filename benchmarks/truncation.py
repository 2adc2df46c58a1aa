"""Projecting only the modes that matter: speed-up and error of ``mode_tol``.

For smooth PSFs most modes have a tiny ``g_i``: their weight ``alpha / (alpha + g_i)`` is 1 to
within ``g_i / alpha_min`` over the searched alpha range, so their share of the numerator is the
patch's energy minus that of the projected modes, and log GL changes by at most ``mode_tol``
when the modes with ``g_i <= mode_tol * alpha_min`` are not projected (the determinant term
keeps every mode). This measures, against ``mode_tol=0`` (every mode projected) in the same
process: the modes projected, the warm identify time and speed-up, the largest change of the
min-over-alpha log GL over all patches and PSFs, and the share of labels that change. Banks:
Gaussians sigma 1.5 .. 3.5 px and disks of radius 4 .. 8 px, 25 x 25 patches, step 12, on a
mosaic of natural images blurred in blocks (noise 0.01); the default alpha range
(1e-12 .. 1e4) and a range narrowed to the noise levels of such data (1e-8 .. 1e4).

Writes ``benchmarks/results/truncation.md``.

Usage: python benchmarks/truncation.py [--quick] [--out DIR]
"""

import tempfile

import numpy as np

from blurmap import PSFBank, identify, simulate
from blurmap.cache import DecompositionCache
from common import benchmark_parser, best_time, machine, markdown_table, mosaic

BANKS = {"gaussian sigma 1.5..3.5": "gaussian:1.5-3.5:0.25", "disk radius 4..8": "disk:4-8:0.5"}
SETTINGS = [((1e-12, 1e4), 1e-7), ((1e-8, 1e4), 1e-7), ((1e-8, 1e4), 1e-5)]


def compare(image, bank, cache, alpha_range, mode_tol, repeat):
    """Timings and differences of ``mode_tol`` against every mode, same alpha range."""
    settings = {"patch": (25, 25), "step": (12, 12), "cache": cache, "alpha_range": alpha_range}
    full_s, full = best_time(lambda: identify(image, bank, mode_tol=0.0, **settings), repeat)
    cut_s, cut = best_time(lambda: identify(image, bank, mode_tol=mode_tol, **settings), repeat)
    both = np.isfinite(full.cost) & np.isfinite(cut.cost)
    est = full.estimated
    return {"projected": cut.timings["modes_projected"], "total": cut.timings["modes_total"],
            "full_s": full_s, "cut_s": cut_s,
            "max_change": float(np.max(np.abs(full.cost[both] - cut.cost[both]))),
            "labels_changed": float(np.mean(full.label[est] != cut.label[est])),
            "patches": int(est.sum())}


def run(shape, repeat):
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cache = DecompositionCache(tmp)
        for name, spec in BANKS.items():
            bank = PSFBank.from_spec(spec)
            image, _ = simulate(mosaic(shape), bank, layout="blocks", noise=0.01, seed=0)
            identify(image, bank, patch=(25, 25), step=(12, 12), cache=cache)  # warm the cache
            for alpha_range, mode_tol in SETTINGS:
                r = compare(image, bank, cache, alpha_range, mode_tol, repeat)
                rows.append([
                    name, f"{alpha_range[0]:g} .. {alpha_range[1]:g}", f"{mode_tol:g}",
                    f"{r['projected']} / {r['total']} "
                    f"({100 * r['projected'] / r['total']:.0f} %)",
                    f"{r['full_s']:.2f} s", f"{r['cut_s']:.2f} s",
                    f"x{r['full_s'] / r['cut_s']:.2f}", f"{r['max_change']:.1e}",
                    f"{100 * r['labels_changed']:.2f} % of {r['patches']}"])
    return rows


def main():
    parser = benchmark_parser(__doc__, "small images, seconds")
    args = parser.parse_args()
    shape, repeat = ((120, 160), 1) if args.quick else ((1170, 1760), 3)
    header = ["bank", "alpha range", "mode_tol", "modes projected", "time, every mode",
              "time, mode_tol", "speed-up", "largest change of log GL", "labels changed"]
    text = (f"# Projecting only the modes that matter\n\nMachine: {machine()}\n\n"
            f"Image {shape[0]} x {shape[1]}, 25 x 25 patches, step 12, warm cache; times are "
            "the best of {repeat}. The bound on the change of log GL is mode_tol.\n\n"
            .replace("{repeat}", str(repeat))
            + markdown_table(header, run(shape, repeat)) + "\n")
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "truncation.md").write_text(text)


if __name__ == "__main__":
    main()
