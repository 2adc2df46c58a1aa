"""Run times next to the paper's MATLAB times, for the same image sizes and settings.

The paper (section 3.2) reports, for its MATLAB implementation on an unstated 2012 machine:
- 900 x 600, 1 x 61 patches, 30 % overlap, 8 box PSFs (the jogger, Fig. 4a): 4 min;
- 225 x 210, 25 x 25 patches, 19 binary motion PSFs (two moving objects, Fig. 4c): 1 min
  (its figure is a dense map: here step 1, every patch position);
- 1170 x 1760, 25 x 25 patches, 50 % overlap, 15 coded-aperture PSFs (Fig. 5): 3 min.
Scenes here are a mosaic of scikit-image's natural images blurred in vertical stripes (noise
0.01), the real photographs of the paper not being redistributable. Cold: an empty
decomposition cache (every decomposition computed); warm: from the cache (best of 3). The
paper's criterion alone: ``aperture=False`` (the profile scores of the patches with one
dominant orientation, on by default with motion banks, are timed in ``aperture.md``).

Writes ``benchmarks/results/timing.md``.

Usage: python benchmarks/timing.py [--quick] [--out DIR]
"""

import tempfile
import time

from blurmap import PSFBank, identify, simulate
from blurmap.cache import DecompositionCache
from common import (
    benchmark_parser,
    best_time,
    coded_aperture_bank,
    machine,
    markdown_table,
    mosaic,
)

CASES = [
    {"name": "jogger (Fig. 4a)", "shape": (900, 600), "patch": (1, 61),
     "grid": {"overlap": 0.3}, "bank": "box:1-8", "paper_s": 240},
    {"name": "two moving objects (Fig. 4c)", "shape": (225, 210), "patch": (25, 25),
     "grid": {"step": 1}, "bank": "box:1-10+box:2-10@90", "paper_s": 60},
    {"name": "coded aperture (Fig. 5)", "shape": (1170, 1760), "patch": (25, 25),
     "grid": {"overlap": 0.5}, "bank": "coded", "paper_s": 180},
]
QUICK = [((90, 120), (1, 31)), ((40, 40), (9, 9)), ((80, 100), (11, 11))]


def bank_for(spec):
    return coded_aperture_bank() if spec == "coded" else PSFBank.from_spec(spec)


def time_case(case, shape, patch):
    bank = bank_for(case["bank"])
    image, _ = simulate(mosaic(shape), bank, layout="cols", noise=0.01, seed=0)
    settings = {"patch": patch, **case["grid"], "aperture": False}  # the paper's criterion
    with tempfile.TemporaryDirectory() as tmp:
        cache = DecompositionCache(tmp)
        started = time.perf_counter()
        cold = identify(image, bank, cache=cache, **settings)
        cold_s = time.perf_counter() - started
        warm_s, warm = best_time(lambda: identify(image, bank, cache=cache, **settings))
    grid = f"{warm.step[0]} x {warm.step[1]}"
    return [case["name"], f"{shape[0]} x {shape[1]}",
            f"{patch[0]} x {patch[1]}", grid, len(bank),
            f"{warm.label.size} ({int(warm.estimated.sum())})",
            f"{case['paper_s'] / 60:g} min", f"{cold_s:.2f} s "
            f"(decomp. {cold.timings['decompose_s']:.2f} s)", f"{warm_s:.2f} s",
            f"x{case['paper_s'] / cold_s:.0f}"]


def main():
    parser = benchmark_parser(__doc__, "small images, seconds")
    args = parser.parse_args()
    sizes = QUICK if args.quick else [(case["shape"], case["patch"]) for case in CASES]
    rows = [time_case(case, shape, patch)
            for case, (shape, patch) in zip(CASES, sizes, strict=True)]
    header = ["experiment", "image", "patch", "step", "K", "patches (estimated)",
              "paper (MATLAB)", "blurmap cold", "blurmap warm", "paper / blurmap cold"]
    text = (f"# Run times against the paper's\n\nMachine: {machine()}\n\n"
            + markdown_table(header, rows) + "\n\nThe paper's times are from its MATLAB "
            "implementation on a machine it does not state; compare orders of magnitude.\n")
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "timing.md").write_text(text)


if __name__ == "__main__":
    main()
