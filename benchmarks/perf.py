"""blurmap against the bare matrix products of the same shapes, in one process.

For each case: identify's time with a warm decomposition cache, the time of the bare matrix
products of the same shapes and dtype on random data (the projections ``Y @ U_k`` of the
projected patches for every PSF, and the alpha-grid products ``Z^2 @ W_k``), their ratio, the
cold time (decompositions computed), the peak memory of identify (tracemalloc; numpy reports
its buffers to it), the float32 option's speed-up and label agreement, one thread against the
default threads, and the machine.

Beside them, the floor of an exact implementation in numpy: the bare products plus what no
such implementation can skip, each timed bare on the same shapes (squaring the projections,
grouping them by alpha bracket and one more 12-column product over them for the
refinement's coefficients, two Newton steps per patch and PSF, copying the patches out of
the image, and the Canny test as identify runs it).

Cases (scenes: a mosaic of scikit-image's natural images, blurred by the bank in vertical
stripes, noise 0.01):
  a  1170 x 1760, 25 x 25 patches, step 12, 15 coded-aperture PSFs of 21 x 21
  b  900 x 600, 1 x 61 patches, 30 % overlap along the row, every row, 8 box PSFs
  c  225 x 210, 25 x 25 patches, step 1 (dense), 19 PSFs (box 1..10 horizontal, 2..10
     vertical); both projection routes (GEMM and FFT) timed
  d  6000 x 6000 (the blurred image of a, tiled), settings of a

identify runs the paper's criterion alone (``aperture=False``: the profile scores of the
patches with one dominant orientation, on by default in case c, are timed in
``aperture.md``).

Writes ``benchmarks/results/perf.md``. ``--quick`` runs small versions of a to c (seconds).

Usage: python benchmarks/perf.py [--quick] [--cases abcd] [--out DIR]
"""

import tempfile
import time
import tracemalloc

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from blurmap import PSFBank, identify, simulate
from blurmap.cache import DecompositionCache
from blurmap.engine import CHEBYSHEV_DEGREE, alpha_search
from blurmap.execution import Execution
from blurmap.scoring import DEFAULT_ALPHA_PER_DECADE, DEFAULT_ALPHA_RANGE, PASS_ROWS
from blurmap.texture import edge_map
from common import (
    benchmark_parser,
    best_time,
    coded_aperture_bank,
    machine,
    markdown_table,
    mosaic,
)

CASES = {
    "a": {"shape": (1170, 1760), "patch": (25, 25), "step": (12, 12), "bank": "coded"},
    "b": {"shape": (900, 600), "patch": (1, 61), "step": (1, 43), "bank": "box:1-8"},
    "c": {"shape": (225, 210), "patch": (25, 25), "step": (1, 1),
          "bank": "box:1-10+box:2-10@90"},
    "d": {"shape": (6000, 6000), "patch": (25, 25), "step": (12, 12), "bank": "coded"},
}
QUICK_SHAPES = {"a": (150, 200), "b": (60, 200), "c": (40, 45)}


def make_bank(spec):
    return coded_aperture_bank() if spec == "coded" else PSFBank.from_spec(spec)


def make_image(case, shape, bank, cache_of_images):
    if case == "d":  # tile the blurred image of case a: real texture at 36 Mpx, cheaply
        base = cache_of_images.get("a")
        if base is None:
            base = make_image("a", CASES["a"]["shape"], bank, cache_of_images)
        reps = (int(np.ceil(shape[0] / base.shape[0])), int(np.ceil(shape[1] / base.shape[1])))
        return np.tile(base, reps)[:shape[0], :shape[1]]
    blurred, _ = simulate(mosaic(shape), bank, layout="cols", noise=0.01, seed=0)
    cache_of_images[case] = blurred
    return blurred


def bare_products(n_patches, n_pixels, n_psfs, dtype, chunk, names=None):
    """Seconds of the bare operations of the method's shapes, on random data, for K PSFs.

    ``projections``: ``(P, N) @ (N, N - 1)``; ``grid``: the alpha-grid products
    ``Z^2 @ W``. Beyond these two, an exact implementation in numpy must also square the
    projections (``squares``), read them once more for the refinement's coefficients
    (``brackets``: one product with 12 columns) after gathering the patches of each bracket
    (``grouping``: one copy of the squares in another order), and evaluate the Chebyshev
    series of S and of its derivatives at least twice per patch and PSF (``newton``: two
    Newton steps); all are timed in passes of ``PASS_ROWS`` patches, as identify runs them.
    ``names`` picks some of them (default all).
    """
    rng = np.random.default_rng(0)
    rows = max(1, min(chunk, n_patches))
    block = rng.random((rows, n_pixels)).astype(dtype)
    basis = rng.random((n_pixels, n_pixels - 1)).astype(dtype)
    lo, hi = DEFAULT_ALPHA_RANGE
    n_alpha = int(np.ceil(np.log10(hi / lo) * DEFAULT_ALPHA_PER_DECADE)) + 1
    weights = rng.random((n_pixels - 1, n_alpha))
    bracket = rng.random((n_pixels - 1, CHEBYSHEV_DEGREE))
    z = rng.random((min(PASS_ROWS, rows), n_pixels - 1))
    squares = z * z
    shuffled = rng.permutation(len(squares))
    series = rng.random((6, CHEBYSHEV_DEGREE, rows))
    x = rng.uniform(-1, 1, rows)

    def repeated(operation, size):
        def run():
            full, rest = divmod(n_patches, size)
            for _ in range(n_psfs):
                for _ in range(full):
                    operation(size)
                if rest:
                    operation(rest)
        return run

    operations = {
        "projections": repeated(lambda n: block[:n] @ basis, rows),
        "grid": repeated(lambda n: squares[:n] @ weights, len(squares)),
        "squares": repeated(lambda n: np.square(z[:n]), len(z)),
        "brackets": repeated(lambda n: squares[:n] @ bracket, len(squares)),
        "grouping": repeated(lambda n: squares[shuffled[:n]], len(squares)),
        "newton": repeated(
            lambda n: [alpha_search._evaluate(series[:, :, :n], x[:n]) for _ in range(2)], rows),
    }
    return {name: best_time(run)[0] for name, run in operations.items()
            if names is None or name in names}


def patch_copies(image, bmap):
    """The estimated patches of ``bmap`` copied out of ``image`` and centred, as identify
    does once per chunk."""
    windows = sliding_window_view(image, bmap.patch)[::bmap.step[0], ::bmap.step[1]]
    block = windows[bmap.estimated].reshape(int(bmap.estimated.sum()), -1)
    return block - block.mean(axis=1, keepdims=True)


def interleaved_times(run, bare, repeat):
    """Best times of ``run`` and of each bare operation, measured in turn ``repeat`` times,
    so that a slow spell of a shared machine cannot fall on one side of the ratio only."""
    runs, bares = [], []
    for _ in range(repeat):
        seconds, result = best_time(run, 1)
        runs.append(seconds)
        bares.append(bare())
    return min(runs), result, {name: min(b[name] for b in bares) for name in bares[0]}


def peak_memory(func):
    tracemalloc.start()
    result = func()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak, result


def run_case(case, shape, images, quick):
    spec = CASES[case]
    bank = make_bank(spec["bank"])
    image = make_image(case, shape, bank, images)
    settings = {"patch": spec["patch"], "step": spec["step"], "aperture": False}
    with tempfile.TemporaryDirectory() as tmp:
        cache = DecompositionCache(tmp)
        started = time.perf_counter()
        cold = identify(image, bank, cache=cache, **settings)
        cold_s = time.perf_counter() - started
        repeat = 1 if quick else {"a": 5, "b": 5, "c": 3, "d": 2}[case]
        n_pixels = spec["patch"][0] * spec["patch"][1]
        projected = int(cold.estimated.sum())
        warm_s, warm, bare = interleaved_times(
            lambda: identify(image, bank, cache=cache, **settings),
            lambda: {**bare_products(projected, n_pixels, len(bank), np.float64, 4096),
                     "copies": best_time(lambda: patch_copies(image, cold))[0],
                     "canny": best_time(lambda: edge_map(image))[0]},
            repeat)
        proj_s, grid_s = bare["projections"], bare["grid"]
        single_s, single = best_time(
            lambda: identify(image, bank, cache=cache, dtype="float32", **settings), repeat)
        one_thread_s = best_time(
            lambda: identify(image, bank, cache=cache, workers=1, **settings), repeat)[0]
        routes = {}
        if spec["step"] == (1, 1):
            for route in ("gemm", "fft"):
                routes[route] = best_time(lambda r=route: identify(
                    image, bank, cache=cache, projection=r, **settings), repeat)[0]
        peak, _ = peak_memory(lambda: identify(image, bank, cache=cache, **settings))
    proj32_s = bare_products(projected, n_pixels, len(bank), np.float32, 4096,
                             names=("projections",))["projections"]
    est = warm.estimated
    agreement = float(np.mean(single.label[est] == warm.label[est])) if est.any() else np.nan
    both = np.isfinite(single.cost) & np.isfinite(warm.cost)
    cost_change = float(np.max(np.abs(single.cost[both] - warm.cost[both]))) if both.any() else 0.0
    return {
        "case": case, "image": f"{shape[0]} x {shape[1]}",
        "patch": f"{spec['patch'][0]} x {spec['patch'][1]}",
        "step": f"{spec['step'][0]} x {spec['step'][1]}", "K": len(bank),
        "patches": warm.label.size, "projected": projected,
        "warm_s": warm_s, "bare_projections_s": proj_s, "bare_grid_s": grid_s,
        "ratio": warm_s / proj_s, "ratio_with_grid": warm_s / (proj_s + grid_s),
        "cold_s": cold_s, "decompose_s": cold.timings["decompose_s"],
        "peak_gib": peak / 2**30, "image_gib": image.nbytes / 2**30,
        "float32_s": single_s, "float32_speedup": warm_s / single_s,
        "float32_bare_speedup": proj_s / proj32_s, "float32_agreement": agreement,
        "float32_cost_change": cost_change,
        "one_thread_s": one_thread_s, "bare": bare,
        "threads": Execution().workers_for(spec["patch"]),
        "route": warm.timings["projection"], "routes": routes,
        "stages": warm.timings,
    }


def report(results):
    header = ["case", "image", "patch", "step", "K", "patches (projected)", "warm identify",
              "bare GEMM (proj. + grid)", "ratio (to proj. + grid)", "cold", "peak memory",
              "float32 (speed-up, labels equal, largest change of log GL)", "workers=1"]
    rows = []
    for r in results:
        rows.append([
            r["case"], r["image"], r["patch"], r["step"], r["K"],
            f"{r['patches']} ({r['projected']})", f"{r['warm_s']:.2f} s",
            f"{r['bare_projections_s']:.2f} + {r['bare_grid_s']:.2f} s",
            f"{r['ratio']:.2f} ({r['ratio_with_grid']:.2f})",
            f"{r['cold_s']:.2f} s (decomp. {r['decompose_s']:.2f} s)",
            f"{r['peak_gib']:.2f} GiB", f"{r['float32_s']:.2f} s "
            f"(x{r['float32_speedup']:.2f}, {100 * r['float32_agreement']:.2f} %, "
            f"{r['float32_cost_change']:.0e})",
            f"{r['one_thread_s']:.2f} s"])
    table = markdown_table(header, rows)
    extra = [f"- case {r['case']}: dense grid, GEMM route {r['routes']['gemm']:.2f} s, FFT "
             f"route {r['routes']['fft']:.2f} s; 'auto' chose {r['route']}"
             for r in results if r["routes"]]
    extra += ["- float32 bare GEMM speed-up: " + ", ".join(
        f"{r['case']} x{r['float32_bare_speedup']:.2f}" for r in results)]
    return (table + "\n\n" + "\n".join(extra) + "\n\n" + floor(results) + "\n\n"
            + profile(results))


FLOOR_PARTS = {"projections": "projections", "grid": "grid", "squares": "squares",
               "brackets": "brackets", "grouping": "grouping", "newton": "Newton (2 steps)",
               "copies": "patch copies", "canny": "Canny"}


def floor(results):
    """The bare work of an exact implementation in numpy, against identify."""
    header = ["case", *FLOOR_PARTS.values(), "floor", "floor / (proj. + grid)",
              "identify / floor"]
    rows = []
    for r in results:
        b = r["bare"]
        total = sum(b[name] for name in FLOOR_PARTS)
        rows.append([r["case"]] + [f"{b[name]:.3f} s" for name in FLOOR_PARTS] + [
            f"{total:.3f} s", f"{total / (b['projections'] + b['grid']):.2f}",
            f"{r['warm_s'] / total:.2f}"])
    return ("The floor of an exact implementation in numpy (bare operations of the same "
            "shapes, measured beside identify: products on the BLAS threads, the rest on one "
            "core; Canny: scikit-image's, in bands on every core, as identify runs it):\n\n"
            + markdown_table(header, rows))


def profile(results):
    """Where the warm time goes, stage by stage (identify's own timings of the last run)."""
    header = ["case", "threads", "Canny test", "cache reads", "projections *",
              "alpha search *", "scoring (wall)", "rest", "total"]
    rows = []
    for r in results:
        t = r["stages"]
        rest = t["total_s"] - t["texture_s"] - t["decompose_s"] - t["score_s"]
        rows.append([r["case"], r["threads"]] + [f"{v:.3f} s" for v in (
            t["texture_s"], t["decompose_s"], t["projection_s"], t["search_s"], t["score_s"],
            rest, t["total_s"])])
    return ("Where the warm time goes (* summed over the threads, which run at once; "
            "scoring also copies and centres the patches):\n\n" + markdown_table(header, rows))


def main():
    parser = benchmark_parser(__doc__, "small images, seconds")
    parser.add_argument("--cases", default="abcd", help="which cases, e.g. abc")
    args = parser.parse_args()
    cases = [c for c in args.cases if c in CASES and not (args.quick and c == "d")]
    images, results = {}, []
    for case in cases:
        shape = QUICK_SHAPES[case] if args.quick else CASES[case]["shape"]
        results.append(run_case(case, shape, images, args.quick))
        print(f"case {case} done: ratio {results[-1]['ratio']:.2f}", flush=True)
    text = (f"# blurmap against the bare matrix products\n\nMachine: {machine()}\n\n"
            + report(results) + "\n")
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "perf.md").write_text(text)


if __name__ == "__main__":
    main()
