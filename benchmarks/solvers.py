"""The MRF's two minimisers on the same problems: the energy each reaches and its time.

``regularize`` minimises ``sum_p -log P_p(x_p) + smoothness * sum_{p~q} w_pq V(x_p, x_q)``
over the patch grid (4-connected). Compared, on each problem, in one process:

- TRW-S in numpy (blurmap's default, ``solver="trws"``), ``DEFAULT_ITERATIONS`` iterations;
- alpha-expansion graph cuts through PyMaxflow (``solver="expansion"``), to convergence.

Problems: maps of simulated scenes (a mosaic of scikit-image's natural images blurred in
vertical stripes, noise 0.01), regularised with Potts and truncated linear pairwise costs,
with and without the contrast weights of the image:
  a  perf.py's case a: 1170 x 1760, 25 x 25 patches, step 12 (98 x 146 patches), 15
     coded-aperture PSFs; the time of the identify that made the map beside them
  b  600 x 900, 1 x 45 patches, step (1, 30), 10 horizontal box PSFs
  c  600 x 900, 25 x 25 patches, step 12, 8 Gaussians sigma 0.5 .. 4
and a synthetic one, s: noisy unaries of a two-region labelling, 98 x 146, K = 15.
Also: the TRW-S energy against its number of iterations on case a at the default smoothness
and at 8 times it (figure), both solvers over a range of smoothness, and the share of correct
labels (raw, TRW-S, expansion) against the simulation's truth.

The gap is ``(E_trws - E_expansion) / E_expansion``: negative where TRW-S gets lower.
Writes ``benchmarks/results/solvers.md`` and ``solvers.png``. ``--quick``: small images.

Usage: python benchmarks/solvers.py [--quick] [--out DIR]
"""

import os
import time

import numpy as np

from blurmap import PSFBank, identify, simulate
from blurmap.regularize import (
    DEFAULT_ITERATIONS,
    DEFAULT_SMOOTHNESS,
    grid_weights,
    minimise_energy,
    pairwise_matrix,
    regularize,
    unary_from_posterior,
)
from blurmap.simulation import patch_truth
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
    "b": {"shape": (600, 900), "patch": (1, 45), "step": (1, 30), "bank": "box:1-10"},
    "c": {"shape": (600, 900), "patch": (25, 25), "step": (12, 12),
          "bank": "gaussian:0.5-4:0.5"},
}
QUICK_SHAPES = {"a": (150, 220), "b": (60, 240), "c": (120, 160)}
SYNTHETIC = {"shape": (98, 146), "labels": 15, "noise": 1.0}
QUICK_SYNTHETIC = {"shape": (20, 30), "labels": 6, "noise": 1.0}
ITERATIONS = (1, 2, 3, 4, 6, 8, 12, 20)
SMOOTHNESS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)


def make_bank(spec):
    return coded_aperture_bank() if spec == "coded" else PSFBank.from_spec(spec)


def map_of_case(case, shape):
    """The raw map of a simulated scene, the image, the truth per patch and identify's time."""
    settings = CASES[case]
    bank = make_bank(settings["bank"])
    image, truth = simulate(mosaic(shape), bank, layout="cols", noise=0.01, seed=0)
    options = {"patch": settings["patch"], "step": settings["step"]}
    identify(image, bank, **options)  # the decompositions into the cache
    identify_s, bmap = best_time(lambda: identify(image, bank, **options), repeat=1)
    return bmap, image, patch_truth(truth, bmap.grid), identify_s


def accuracy(labels, truth, where=True):
    """Share of right labels over the patches inside one region of the truth (and ``where``),
    as text."""
    inside = (truth >= 0) & where
    return f"{np.mean(labels[inside] == truth[inside]):.3f}" if inside.any() else "-"


def compare_on_map(name, bmap, image, truth, repeat):
    """One row per pairwise cost and contrast setting: energies, times, accuracies."""
    rows = []
    raw = bmap.label
    for pairwise in ("linear", "potts"):
        for contrast in (False, True):
            options = {"pairwise": pairwise, "image": image if contrast else None}
            trws_s, trws = best_time(lambda o=options: regularize(bmap, solver="trws", **o),
                                     repeat)
            cut_s, cut = best_time(lambda o=options: regularize(bmap, solver="expansion", **o),
                                   repeat)
            e_trws, e_cut = trws.regularization["energy"], cut.regularization["energy"]
            estimated = raw >= 0
            rows.append([
                name, f"{bmap.grid.shape[0]} x {bmap.grid.shape[1]}", len(bmap.bank), pairwise,
                "yes" if contrast else "no", f"{e_trws:.1f}", f"{trws_s:.3f} s",
                f"{e_cut:.1f}", f"{cut_s:.3f} s", f"{100 * (e_trws - e_cut) / e_cut:+.2f} %",
                f"{trws.regularization['iterations']} / {cut.regularization['iterations']}",
                accuracy(raw, truth, estimated), accuracy(trws.label, truth),
                accuracy(cut.label, truth),
            ])
    return rows


def synthetic_problem(shape, n_labels, noise, seed=0):
    """Unaries of a left/right two-region labelling with Gaussian noise, linear pairwise."""
    rng = np.random.default_rng(seed)
    truth = np.broadcast_to(np.where(np.arange(shape[1]) < shape[1] // 2, 2, n_labels - 3),
                            shape)
    unary = 0.5 * np.abs(np.arange(n_labels)[:, None, None] - truth[None])
    unary = unary + noise * rng.normal(size=unary.shape)
    unary -= unary.min(axis=0)
    pairwise = pairwise_matrix(PSFBank.from_arrays([np.ones((1, 1))] * n_labels,
                                                   values=np.arange(n_labels)))
    weights = DEFAULT_SMOOTHNESS * np.stack([np.ones(shape), np.ones(shape)])
    weights[0][:, -1] = 0
    weights[1][-1] = 0
    return unary, pairwise, weights, truth


def compare_on_synthetic(settings, repeat):
    unary, pairwise, weights, truth = synthetic_problem(
        settings["shape"], settings["labels"], settings["noise"])
    trws_s, trws = best_time(lambda: minimise_energy(unary, pairwise, weights), repeat)
    cut_s, cut = best_time(lambda: minimise_energy(unary, pairwise, weights,
                                                   solver="expansion"), repeat)
    shape = settings["shape"]
    return [["s (synthetic)", f"{shape[0]} x {shape[1]}", settings["labels"], "linear", "no",
             f"{trws.energy:.1f}", f"{trws_s:.3f} s", f"{cut.energy:.1f}", f"{cut_s:.3f} s",
             f"{100 * (trws.energy - cut.energy) / cut.energy:+.2f} %",
             f"{trws.iterations} / {cut.iterations}",
             accuracy(np.argmin(unary, axis=0), truth), accuracy(trws.labels, truth),
             accuracy(cut.labels, truth)]]


def energy_by_iterations(bmap, smoothness):
    """TRW-S energy above the graph cut and time for each number of iterations."""
    unary = unary_from_posterior(bmap.posterior, where=bmap.label >= 0)
    pairwise = pairwise_matrix(bmap.bank)
    weights = smoothness * grid_weights(bmap.grid)
    cut = minimise_energy(unary, pairwise, weights, solver="expansion").energy
    curve = []
    for n in ITERATIONS:
        started = time.perf_counter()
        found = minimise_energy(unary, pairwise, weights, iterations=n)
        curve.append((n, 100 * (found.energy - cut) / cut, time.perf_counter() - started))
    return curve


def energy_by_smoothness(bmap, image):
    """Gap and times of both solvers over a range of smoothness (linear cost, contrast)."""
    rows = []
    for smoothness in SMOOTHNESS:
        trws_s, trws = best_time(lambda s=smoothness: regularize(
            bmap, smoothness=s, image=image, solver="trws"), 1)
        cut_s, cut = best_time(lambda s=smoothness: regularize(
            bmap, smoothness=s, image=image, solver="expansion"), 1)
        e_trws, e_cut = trws.regularization["energy"], cut.regularization["energy"]
        rows.append([smoothness, f"{e_trws:.1f}", f"{trws_s:.3f} s", f"{e_cut:.1f}",
                     f"{cut_s:.3f} s", f"{100 * (e_trws - e_cut) / e_cut:+.2f} %"])
    return rows


def figure(curves, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    for smoothness, curve in curves.items():
        n, gaps, _ = zip(*curve, strict=True)
        ax.plot(n, gaps, "o-", label=f"TRW-S, smoothness {smoothness:g}")
    ax.axhline(0, color="k", lw=0.8, label="alpha-expansion")
    ax.axvline(DEFAULT_ITERATIONS, color="grey", ls=":", label="default iterations")
    ax.set_xlabel("TRW-S iterations")
    ax.set_ylabel("energy above the graph cut (%)")
    ax.legend(frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main():
    args = benchmark_parser(__doc__).parse_args()
    load = os.getloadavg()
    repeat = 1 if args.quick else 3
    header = ["problem", "grid", "K", "pairwise", "contrast", "E TRW-S", "TRW-S",
              "E expansion", "expansion", "gap", "iterations / cycles", "correct raw",
              "correct TRW-S", "correct expansion"]
    rows, identify_times, curves = [], {}, {}
    for case in CASES:
        shape = QUICK_SHAPES[case] if args.quick else CASES[case]["shape"]
        bmap, image, truth, identify_times[case] = map_of_case(case, shape)
        rows += compare_on_map(f"{case} {shape[0]} x {shape[1]}", bmap, image, truth, repeat)
        if case == "a":
            curves = {s: energy_by_iterations(bmap, s)
                      for s in (DEFAULT_SMOOTHNESS, 8 * DEFAULT_SMOOTHNESS)}
            sweep = energy_by_smoothness(bmap, image)
            started = time.perf_counter()
            regularize(bmap)
            regularize_s = time.perf_counter() - started
    rows += compare_on_synthetic(QUICK_SYNTHETIC if args.quick else SYNTHETIC, repeat)

    low, high = curves.values()
    curve_rows = [[n, f"{gap:+.2f} %", f"{seconds:.3f} s", f"{gap_high:+.2f} %",
                   f"{seconds_high:.3f} s"]
                  for (n, gap, seconds), (_, gap_high, seconds_high) in zip(low, high,
                                                                              strict=True)]
    text = (
        "# The MRF's minimisers: TRW-S (numpy, the default) against alpha-expansion "
        "(PyMaxflow)\n\n"
        f"Machine: {machine()}; load average {load[0]:.1f} at the start, {os.getloadavg()[0]:.1f} "
        "at the end (a shared machine: the times grow with it).\n\n"
        f"Smoothness {DEFAULT_SMOOTHNESS} (the default), 4-connected grid, TRW-S "
        f"{DEFAULT_ITERATIONS} iterations, expansion until a cycle lowers the energy no "
        "more. Times: best of "
        f"{repeat}, the whole `regularize` call (unaries, weights, solver, the new map). "
        "Gap: (E TRW-S - E expansion) / E expansion. Correct: share of the patches inside one "
        "region of the truth whose label is right (raw: over the estimated ones). The unary "
        "terms are the maps' own posteriors (`bmap.posterior`).\n\n"
        + markdown_table(header, rows) + "\n\n"
        f"Case a: `identify` took {identify_times['a']:.2f} s (warm cache), `regularize` with "
        f"its defaults {regularize_s:.3f} s ({regularize_s / identify_times['a']:.2f} of "
        "identify).\n\n"
        "## TRW-S against its iterations (case a, linear pairwise, no contrast): energy "
        "above the graph cut's\n\n"
        + markdown_table(["iterations", f"smoothness {DEFAULT_SMOOTHNESS:g}",
                          "time (solver)", f"smoothness {8 * DEFAULT_SMOOTHNESS:g}",
                          "time (solver)"], curve_rows) + "\n\n"
        "## Both solvers against the smoothness (case a, linear pairwise, contrast)\n\n"
        + markdown_table(["smoothness", "E TRW-S", "TRW-S", "E expansion", "expansion",
                          "gap"], sweep) + "\n")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "solvers.md").write_text(text)
    figure(curves, args.out / "solvers.png")
    print(text)


if __name__ == "__main__":
    main()
