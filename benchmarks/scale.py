"""Scale-out: a batch of frames on local worker processes, a large image read from Zarr, and
the overhead of the dask path.

(a) Batch: frames cut from scikit-image's photographs (512 x 512 from camera, astronaut,
brick, grass, gravel, moon in turn), blurred by
horizontal motion in vertical stripes (noise 0.01); bank box:1-10, patches 1 x 45, every row.
One job per frame: identify, then the map's file and a summary. Throughput in estimated
patches per second of wall time: the jobs in a loop in this process, then
``blurmap.scale_out.run_batch`` with 1 and 2 local worker processes and with threads (the
decompositions computed once and scattered; the cluster's start counted).

(b) Large image: a Zarr store of float32 pixels written tile by tile (a mosaic of the blurred
frames plus fresh noise per tile), identified through ``dask.array.from_zarr`` without
being loaded: 25 x 25 patches, step 100, bank box:1-10+box:2-10@90 (19 PSFs), threads. Peak
memory of the identification by tracemalloc (numpy's buffers report to it), against the
image's size.

(c) Overhead: the same 2048 x 2048 image identified in memory and as a dask array of
512 x 512 chunks, same settings as (b) but step 25; the ratio of the wall times.

(d) The same for what a dask array gets beyond one scoring pass: the image rounded to 8 bits
with a Gaussian bank (the defaults for photographs: several scales, the noise floor), and
the float image under ``scene_blur="sharpest"`` (a fit, a pilot map, its sharp windows read
from the array, the map again); the labels and costs against the in-memory map's.

Writes ``scale.md`` under ``--out``. ``--quick``: 2 frames of 256 x 256 (else 24 of
512 x 512), a 1000 x 1000 store, a 512 x 512 overhead image.

Usage: python scale.py [--quick] [--out DIR] [--side 20000]
"""

import shutil
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from blurmap import PSFBank, identify, simulate
from blurmap.cache import DecompositionCache
from blurmap.scale_out import run_batch
from common import benchmark_parser, grey, machine, markdown_table

FRAME_BANK, FRAME_PATCH = "box:1-10", (1, 45)
LARGE_BANK, LARGE_PATCH, LARGE_STEP = "box:1-10+box:2-10@90", (25, 25), 100
TILE = 2000
SCENES = ("camera", "astronaut", "brick", "grass", "gravel", "moon")  # 512 x 512 or more


def frames(count, side):
    bank = PSFBank.from_spec(FRAME_BANK)
    out = []
    for i in range(count):
        scene = grey(SCENES[i % len(SCENES)])[:side, :side]
        image, _ = simulate(scene, bank, layout="cols", noise=0.01, seed=i)
        out.append(image.astype(np.float32))
    return out


def frame_job(path, options, out, cache):
    """One frame: identify, the map's file and a summary (no pictures)."""
    image = np.load(path)
    bmap = identify(image, PSFBank.from_spec(options["bank"]), patch=options["patch"],
                    cache=cache)
    out.mkdir(parents=True, exist_ok=True)
    bmap.save(out / "blurmap.npz")
    (out / "summary.json").write_text(f'{{"estimated": {int(bmap.estimated.sum())}}}')


def estimated(out, paths):
    import json

    return sum(json.loads((out / p.stem / "summary.json").read_text())["estimated"]
               for p in paths)


def run_throughput(count, side, folder):
    paths = []
    for i, image in enumerate(frames(count, side)):
        paths.append(folder / f"frame{i:02d}.npy")
        np.save(paths[-1], image)
    options = {"bank": FRAME_BANK, "patch": FRAME_PATCH}
    bank = PSFBank.from_spec(FRAME_BANK)
    cache = DecompositionCache(disk=False)
    cache.get_many(bank.psfs, FRAME_PATCH, "exact")
    rows = []
    out = folder / "loop"
    started = time.perf_counter()
    for path in paths:
        frame_job(path, options, out / path.stem, cache)
    loop_s = time.perf_counter() - started
    patches = estimated(out, paths)
    rows.append(["identify in a loop (this process)", f"{loop_s:.1f}",
                 f"{patches / loop_s:,.0f}", "1.00"])
    for name, scheduler, workers in (("1 worker process", "processes", 1),
                                     ("2 worker processes", "processes", 2),
                                     ("threads (2)", "threads", 2)):
        out = folder / name.replace(" ", "_")
        started = time.perf_counter()
        report = run_batch(paths, frame_job, options, out=out, cache=cache,
                           scheduler=scheduler, workers=workers, progress=False)
        seconds = time.perf_counter() - started
        if report.failed:
            raise RuntimeError(f"batch failed: {report.failed}")
        rows.append([f"run_batch, {name}", f"{seconds:.1f}",
                     f"{estimated(out, paths) / seconds:,.0f}", f"{loop_s / seconds:.2f}"])
    header = ["way", "wall s", "estimated patches / s", "speed-up over the loop"]
    return (f"{count} frames of {side} x {side}, {patches:,} estimated patches in all; bank "
            f"{FRAME_BANK}, patches {FRAME_PATCH[0]} x {FRAME_PATCH[1]}.\n\n"
            + markdown_table(header, rows))


def write_store(path, side, scenes):
    """A side x side float32 Zarr store, tile by tile: the frames tiled, fresh noise."""
    import zarr

    store = zarr.create_array(str(path), shape=(side, side), chunks=(500, 500),
                              dtype="float32")
    mosaic = np.block([[scenes[(i + j) % len(scenes)] for j in range(2)] for i in range(2)])
    rng = np.random.default_rng(0)
    for top in range(0, side, TILE):
        for left in range(0, side, TILE):
            rows, cols = min(TILE, side - top), min(TILE, side - left)
            reps = (int(np.ceil(rows / mosaic.shape[0])), int(np.ceil(cols / mosaic.shape[1])))
            tile = np.tile(mosaic, reps)[:rows, :cols]
            store[top:top + rows, left:left + cols] = (
                tile + 0.005 * rng.standard_normal(tile.shape)).astype(np.float32)


def run_large(side, folder, scenes):
    import dask.array as da

    path = folder / "large.zarr"
    started = time.perf_counter()
    write_store(path, side, scenes)
    write_s = time.perf_counter() - started
    bank = PSFBank.from_spec(LARGE_BANK)
    lazy = da.from_zarr(str(path))
    tracemalloc.start()
    started = time.perf_counter()
    bmap = identify(lazy, bank, patch=LARGE_PATCH, step=LARGE_STEP, cache=False)
    seconds = time.perf_counter() - started
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    image_bytes = side * side * 4
    rows = [[f"{side} x {side}", f"{image_bytes / 2**30:.2f} GiB", f"{write_s:.0f}",
             f"{seconds:.0f}", f"{bmap.label.size:,} ({int(bmap.estimated.sum()):,})",
             f"{peak / 2**20:,.0f} MiB", f"{peak / image_bytes:.3f}"]]
    header = ["image", "float32 size", "store written (s)", "identify (s)",
              "patches (estimated)", "peak memory of identify", "peak / image size"]
    return (f"Zarr store of 500 x 500 chunks; bank {LARGE_BANK}, patches {LARGE_PATCH[0]} x "
            f"{LARGE_PATCH[1]}, step {LARGE_STEP}, the default threads; timings "
            f"{bmap.timings['texture_s']:.0f} s texture, {bmap.timings['score_s']:.0f} s "
            f"scores in {bmap.timings['blocks']} blocks.\n\n" + markdown_table(header, rows))


def run_overhead(side, scenes):
    import dask.array as da

    image = np.block([[scenes[(i + j) % len(scenes)] for j in range(4)] for i in range(4)])
    image = image[:side, :side]
    bank = PSFBank.from_spec(LARGE_BANK)
    cache = DecompositionCache(disk=False)
    identify(image[:100, :100], bank, patch=LARGE_PATCH, cache=cache)  # warm the cache
    times = {}
    for name, data in (("in memory", image), ("dask, 512 x 512 chunks",
                                              da.from_array(image, chunks=512))):
        best = np.inf
        for _ in range(2):
            started = time.perf_counter()
            bmap = identify(data, bank, patch=LARGE_PATCH, step=25, cache=cache,
                            aperture=False)
            best = min(best, time.perf_counter() - started)
        times[name] = (best, bmap)
    memory, lazy = times["in memory"], times["dask, 512 x 512 chunks"]
    same = bool(np.array_equal(memory[1].label, lazy[1].label))
    rows = [[name, f"{seconds:.2f}", f"{seconds / memory[0]:.2f}"]
            for name, (seconds, _) in times.items()]
    return (f"{side} x {side}, {memory[1].label.size:,} patches (step 25), bank "
            f"{LARGE_BANK}, warm cache, best of 2; labels identical: {same}.\n\n"
            + markdown_table(["input", "identify (s)", "ratio to in memory"], rows))


DEFAULTS_SETTINGS = {
    "8-bit, gaussian:0.5-4:0.5 (several scales, noise floor)":
        ("gaussian:0.5-4:0.5", {"patch": 21, "step": 10}, True),
    "float, box:1-10+box:2-10@90, scene_blur='sharpest'":
        (LARGE_BANK, {"patch": LARGE_PATCH, "step": 25, "scene_blur": "sharpest"}, False),
}
"""The settings of (d): bank, options of ``identify``, whether the image is 8-bit."""
QUICK_DEFAULTS_SETTINGS = {
    "8-bit, gaussian:1-4:1 (several scales, noise floor)":
        ("gaussian:1-4:1", {"patch": 21, "step": 10}, True),
    "float, box:1-3+box:2-3@90, scene_blur='sharpest'":
        ("box:1-3+box:2-3@90", {"patch": 15, "step": 15, "scene_blur": "sharpest"}, False),
}
"""Those of ``--quick``: small banks, whose decompositions take no time."""


def run_defaults_overhead(side, scenes, settings=DEFAULTS_SETTINGS):
    """The 8-bit defaults and a fitted scene prior in memory and as a dask array."""
    import dask.array as da

    image = np.block([[scenes[(i + j) % len(scenes)] for j in range(4)] for i in range(4)])
    image = image[:side, :side]
    photo = np.clip(np.round(image * 255), 0, 255).astype(np.uint8)
    rows = []
    for name, (spec, options, eight_bit) in settings.items():
        bank, data = PSFBank.from_spec(spec), photo if eight_bit else image
        found = {}
        for way, source in (("in memory", data), ("dask, 512 x 512 chunks",
                                                  da.from_array(data, chunks=512))):
            # each way its own cache, warmed with the bank's decompositions: the measured
            # spectrum's it makes itself, as a fresh image would
            cache = DecompositionCache(disk=False)
            identify(data[:200, :200], bank, cache=cache, **options)
            started = time.perf_counter()
            found[way] = (identify(source, bank, cache=cache, **options),
                          time.perf_counter() - started)
        (memory, memory_s), (lazy, lazy_s) = found.values()
        same = bool(np.array_equal(memory.label, lazy.label))
        cost = float(np.nanmax(np.abs(memory.cost - lazy.cost)))
        rows.append([name, f"{memory_s:.2f}", f"{lazy_s:.2f}", f"{lazy_s / memory_s:.2f}",
                     str(same), f"{cost:.1e}", str(lazy.settings["scales"])])
    return (f"{side} x {side} (the image of (c); as 8 bits where said), a cache warmed on "
            "a 200 x 200 crop for each, one run each.\n\n" + markdown_table(
                ["setting", "in memory (s)", "dask (s)", "ratio", "labels identical",
                 "largest cost difference", "scales"], rows))


def main():
    parser = benchmark_parser(__doc__, "small sizes, seconds")
    parser.add_argument("--side", type=int, default=None,
                        help="side of the Zarr image (default 20000, --quick 1000)")
    args = parser.parse_args()
    count, side = (2, 256) if args.quick else (24, 512)
    large = args.side or (1000 if args.quick else 20000)
    overhead = 512 if args.quick else 2048
    folder = Path(tempfile.mkdtemp(prefix="blurmap_scale_"))
    try:
        scenes = frames(4, 512)
        parts = ["# Scale-out: batches, a large image from Zarr, the dask overhead", "",
                 f"Machine: {machine()}", "",
                 "## (a) A batch of frames", "", run_throughput(count, side, folder), "",
                 "## (b) A large image read from Zarr", "", run_large(large, folder, scenes),
                 "", "## (c) The overhead of the dask path", "", run_overhead(overhead, scenes),
                 "", "## (d) The defaults for 8-bit images and a fitted prior on dask", "",
                 run_defaults_overhead(overhead, scenes, QUICK_DEFAULTS_SETTINGS
                                       if args.quick else DEFAULTS_SETTINGS), ""]
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    text = "\n".join(parts) + "\n"
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scale.md").write_text(text)


if __name__ == "__main__":
    main()
