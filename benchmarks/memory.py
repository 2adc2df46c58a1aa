"""Peak memory and time of identify on a large image (core issue, requirement 7).

Case: a 6000 x 6000 image, 25 x 25 patches, step 12, 15 Gaussian PSFs of 21 x 21 or less
(``--quick``: 1500 x 1500). Peak memory is measured with tracemalloc (numpy reports its
buffers to it) around ``identify`` only, the input image excluded; the process's peak RSS is
given too. Writes ``benchmarks/results/memory.md``.

Usage: python benchmarks/memory.py [--quick]
"""

import argparse
import os
import platform
import resource
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from skimage import data

from blurmap import PSFBank, identify
from blurmap.cache import DecompositionCache

RESULTS = Path(__file__).parent / "results"


def large_image(side, seed=0):
    tile = data.camera() / 255.0
    reps = int(np.ceil(side / tile.shape[0]))
    image = np.tile(tile, (reps, reps))[:side, :side]
    return image + 0.01 * np.random.default_rng(seed).normal(size=image.shape)


def machine():
    from threadpoolctl import threadpool_info

    blas = ", ".join(f"{i['internal_api']} {i.get('version', '')} ({i['num_threads']} threads)"
                     for i in threadpool_info() if i["user_api"] == "blas")
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, {blas}"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1500 x 1500 instead of 6000")
    args = parser.parse_args()
    side = 1500 if args.quick else 6000
    bank = PSFBank.gaussian(np.linspace(0.5, 2.5, 15), truncate=4.0)
    image = large_image(side)
    with tempfile.TemporaryDirectory() as tmp:
        cache = DecompositionCache(tmp)
        identify(image[:200, :200], bank, patch=25, step=12, cache=cache)  # warm the cache
        tracemalloc.start()
        started = time.perf_counter()
        bmap = identify(image, bank, patch=25, step=12, cache=cache, progress=True)
        seconds = time.perf_counter() - started
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    rows = [
        ("image", f"{side} x {side}"),
        ("patches x PSFs", f"{bmap.label.size} x {len(bank)}"),
        ("identify time (warm cache)", f"{seconds:.1f} s"),
        ("peak memory in identify (tracemalloc)", f"{peak / 1024**3:.2f} GiB"),
        ("input image", f"{image.nbytes / 1024**3:.2f} GiB"),
        ("process peak RSS (image included)", f"{rss:.2f} GiB"),
        ("machine", machine()),
    ]
    table = "| what | value |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)
    print(table)
    if not args.quick:
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / "memory.md").write_text(
            "# Peak memory of identify, 25 x 25 patches, step 12, 15 PSFs\n\n" + table + "\n")


if __name__ == "__main__":
    main()
