"""Shared pieces of the benchmarks: scenes, banks of the paper's experiments, the machine."""

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
from skimage import color, data, transform

from blurmap import PSFBank, thin_lens_blur_diameter
from blurmap.datasets import levin_coded_aperture

RESULTS = Path(__file__).parent / "results"
NATURAL_SCENES = ("astronaut", "camera", "coffee", "chelsea", "rocket", "immunohistochemistry")
DEPTHS = np.round(np.arange(2.4, 3.81, 0.1), 2)
LENS = {"focal_length": 0.035, "f_number": 3.2, "focus_distance": 1.9, "pixel_pitch": 5e-6}


def grey(name):
    """A scikit-image scene as a float image in [0, 1]."""
    image = getattr(data, name)()
    return color.rgb2gray(image) if image.ndim == 3 else image / 255.0


def mosaic(shape, scenes=NATURAL_SCENES):
    """Natural scenes side by side, each resized to a tile, filling ``shape``."""
    tiles = int(np.ceil(np.sqrt(len(scenes))))
    tile = (int(np.ceil(shape[0] / tiles)), int(np.ceil(shape[1] / tiles)))
    out = np.zeros((tile[0] * tiles, tile[1] * tiles))
    for i in range(tiles * tiles):
        r, c = divmod(i, tiles)
        scene = transform.resize(grey(scenes[i % len(scenes)]), tile, anti_aliasing=True)
        out[r * tile[0]:(r + 1) * tile[0], c * tile[1]:(c + 1) * tile[1]] = scene
    return out[:shape[0], :shape[1]]


def coded_aperture_bank(size=21, depths=DEPTHS):
    """The paper's depth-indexed bank (Fig. 2, 3): Levin's calibrated aperture, thin lens.

    f = 35 mm, focus at 1.9 m, f/3.2, 5 um pixels: blur diameters 8.6 px (2.4 m) to
    20.5 px (3.8 m), so the largest fills the 21 x 21 support.
    """
    _, aperture = levin_coded_aperture()
    diameters = thin_lens_blur_diameter(depths, **LENS)
    return PSFBank.coded_aperture(aperture, diameters, size=size, values=depths, unit="m")


def machine():
    """CPU model, cores and BLAS (from threadpoolctl), in one line."""
    from threadpoolctl import threadpool_info

    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    blas = sorted({f"{i['internal_api']} {i.get('version', '')} ({i['num_threads']} threads)"
                   for i in threadpool_info() if i["user_api"] == "blas"})
    return f"{model}, {os.cpu_count()} cores, BLAS: {', '.join(blas)}"


def best_time(func, repeat=3):
    """Smallest wall time of ``repeat`` calls, and the last result."""
    best, result = np.inf, None
    for _ in range(repeat):
        started = time.perf_counter()
        result = func()
        best = min(best, time.perf_counter() - started)
    return best, result


def markdown_table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def value_colours(values, cmap="turbo"):
    """A discrete colour map and norm, one colour per bank value, grey where NaN
    (blurmap's "not estimated"): for ``imshow`` of ``bmap.to_pixels("value")``."""
    from matplotlib import colormaps
    from matplotlib.colors import BoundaryNorm

    from blurmap.plot import NOT_ESTIMATED_GREY

    values = np.asarray(values, dtype=np.float64)
    mids = (values[1:] + values[:-1]) / 2
    first = values[0] - (mids[0] - values[0] if len(mids) else 0.5)
    last = values[-1] + (values[-1] - mids[-1] if len(mids) else 0.5)
    colours = colormaps[cmap].resampled(len(values)).with_extremes(bad=NOT_ESTIMATED_GREY)
    return colours, BoundaryNorm(np.concatenate([[first], mids, [last]]), len(values))


def benchmark_parser(doc, quick_help="small images, seconds"):
    """The options every benchmark takes: ``--quick`` (the smoke test's) and ``--out``."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--out", type=Path, default=RESULTS, help="folder for the results")
    return parser
