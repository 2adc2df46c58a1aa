"""Ablations a reviewer asks for: patch size, noise level, texture test, alpha search.

Two simulated experiments of the paper, each varied one setting at a time around its default:
- motion: horizontal boxes of 1..10 px, scikit-image's camera blurred row band by row band
  (Fig. 1), 1 x 45 patches, noise 0.01;
- coded aperture: the paper's depth bank (15 PSFs of 21 x 21, 2.4..3.8 m), a mosaic of natural
  scenes blurred in 15 blocks, 21 x 21 patches at a step of half the patch, noise 0.01.
Settings varied: patch size (1 x 25 .. 1 x 85; 15, 21, 31), noise (0.001 .. 0.05), the Canny
rejection (on: textured patches; off: every patch) and the alpha search (grid of 2 points per
decade only, versus refined to 1e-9 in log alpha). Reported: share of correct labels, mean
absolute error in the bank's unit, and the patches compared (those inside one region).

Writes ``benchmarks/results/ablations.md``.

Usage: python benchmarks/ablations.py [--quick] [--out DIR]
"""

import tempfile

import numpy as np
from skimage import transform

from blurmap import PSFBank, identify, simulate
from blurmap.cache import DecompositionCache
from blurmap.simulation import patch_truth
from common import benchmark_parser, coded_aperture_bank, grey, machine, markdown_table, mosaic

NOISES = (0.001, 0.005, 0.01, 0.02, 0.05)


def experiments(quick):
    """Per experiment: bank, scene, layout, default patch and the patch sizes to try."""
    motion_scene, coded_shape, coded_patches = grey("camera"), (480, 480), [15, 21, 31]
    if quick:
        motion_scene = transform.resize(motion_scene, (60, 180), anti_aliasing=True)
        coded_shape, coded_patches = (150, 150), [15, 21]
    return {
        "motion": {"bank": PSFBank.motion(range(1, 11)), "scene": motion_scene,
                   "layout": "rows", "patch": (1, 45), "half_step": False,
                   "patches": [(1, 25), (1, 45), (1, 65), (1, 85)]},
        "coded aperture": {"bank": coded_aperture_bank(), "scene": mosaic(coded_shape),
                           "layout": "blocks", "patch": (21, 21), "half_step": True,
                           "patches": [(p, p) for p in coded_patches]},
    }


def score(image, truth, bank, cache, *, patch, half_step=False, **options):
    """Share correct, mean absolute error (bank unit) and count over patches in one region."""
    step = tuple(max(1, n // 2) for n in patch) if half_step else None
    bmap = identify(image, bank, patch=patch, step=step, cache=cache, **options)
    grid = patch_truth(truth, bmap.grid)
    compared = (grid >= 0) & bmap.estimated
    if not compared.any():
        return np.nan, np.nan, 0
    est, true = bmap.label[compared], grid[compared]
    error = np.abs(bank.values[est] - bank.values[true])
    return float(np.mean(est == true)), float(np.mean(error)), int(compared.sum())


def ablation_rows(name, spec, cache, quick):
    bank, patch = spec["bank"], spec["patch"]
    noises = NOISES[1::2] if quick else NOISES
    image, truth = simulate(spec["scene"], bank, layout=spec["layout"], noise=0.01, seed=0)
    variants = [(f"patch {p[0]} x {p[1]}", image, truth, {"patch": p})
                for p in spec["patches"]]
    for noise in noises:
        noisy, noisy_truth = simulate(spec["scene"], bank, layout=spec["layout"],
                                      noise=noise, seed=0)
        variants.append((f"noise {noise:g}", noisy, noisy_truth, {"patch": patch}))
    variants += [("Canny rejection on", image, truth, {"patch": patch}),
                 ("Canny rejection off", image, truth,
                  {"patch": patch, "mask": np.ones(image.shape, bool)}),
                 ("alpha: grid only", image, truth, {"patch": patch, "refine_alpha": False}),
                 ("alpha: grid + refined", image, truth, {"patch": patch})]
    rows = []
    for label, img, tru, options in variants:
        correct, error, count = score(img, tru, bank, cache, half_step=spec["half_step"],
                                      **options)
        rows.append([name, label, f"{100 * correct:.1f} %", f"{error:.3f} {bank.unit}", count])
    return rows


def main():
    parser = benchmark_parser(__doc__, "small images, seconds")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cache = DecompositionCache(tmp)
        for name, spec in experiments(args.quick).items():
            rows += ablation_rows(name, spec, cache, args.quick)
    header = ["experiment", "setting", "correct", "mean abs. error", "patches compared"]
    text = (f"# Ablations\n\nMachine: {machine()}\n\nDefaults: motion 1 x 45, coded aperture "
            "21 x 21, noise 0.01, Canny rejection on, alpha refined. Each line changes one "
            "setting.\n\n" + markdown_table(header, rows) + "\n")
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ablations.md").write_text(text)


if __name__ == "__main__":
    main()
