"""The ``blurmap`` command line: identify, batch, regularize, deblur, inspect, bank, simulate,
demo.

Bad input ends with one line on stderr and exit code 2; outputs are written atomically.
"""

import argparse
import glob
import json
import sys
import time
from pathlib import Path

import numpy as np

from . import __version__, io, plot
from .bank import PSFBank
from .cache import DecompositionCache
from .channels import channel_mode, scored_psfs
from .checks import as_float_image
from .eight_bit import check_dither
from .engine import LocalSmoothness, SceneSpectrum
from .grid import PatchGrid, as_pair
from .identify import identify
from .maps import BlurMap
from .posterior import fitted_label_prior, no_blur_prior
from .prior import check_sharpest
from .restoration import METHODS, deblur
from .scoring import scored_priors
from .simulation import LAYOUTS, accuracy, simulate
from .texture import default_min_edges, texture_mask

SPEC_HELP = ("a bank file (.npz, .tif, .mat) or a spec: FAMILY:RANGE[@ANGLE] joined by '+', "
             "FAMILY in box, gaussian, disk; RANGE a, a,b,c or a-b[:step]; "
             "e.g. box:1-10, box:1-10@90, gaussian:0.5-3:0.5, box:1-10+box:2-10@90")
SKIMAGE_SCENES = ("astronaut", "brick", "camera", "cat", "chelsea", "clock", "coffee", "coins",
                  "grass", "gravel", "horse", "immunohistochemistry", "moon", "page", "rocket",
                  "text")
DEMO_SPEC = "box:1-9:2+box:3-9:2@90"
SCHEDULERS = ("threads", "processes", "distributed")


class CommandError(ValueError):
    """A user error reported on one line."""


def parse_pair(text):
    """``"25"`` -> 25, ``"1x20"`` -> (1, 20).

    Examples
    --------
    >>> parse_pair("25"), parse_pair("1x20")
    (25, (1, 20))
    """
    parts = text.lower().split("x")
    try:
        numbers = [int(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or ROWSxCOLS, got {text!r}") from None
    if len(numbers) == 1:
        return numbers[0]
    if len(numbers) == 2:
        return tuple(numbers)
    raise argparse.ArgumentTypeError(f"expected N or ROWSxCOLS, got {text!r}")


def parse_pixel(text):
    """``"120,45"`` -> (120, 45).

    Examples
    --------
    >>> parse_pixel("120,45")
    (120, 45)
    """
    parts = text.split(",")
    try:
        numbers = [int(p) for p in parts]
    except ValueError:
        numbers = []
    if len(numbers) != 2 or min(numbers) < 0:
        raise argparse.ArgumentTypeError(f"expected ROW,COL pixel coordinates, got {text!r}")
    return tuple(numbers)


def _identify_options(p):
    """The options of ``identify`` (and of ``batch``, which runs it per image)."""
    p.add_argument("--bank", required=True, help=SPEC_HELP)
    p.add_argument("--patch", required=True, type=parse_pair, help="N or ROWSxCOLS, e.g. 25x25")
    grid = p.add_mutually_exclusive_group()
    grid.add_argument("--step", type=parse_pair, help="grid step, N or ROWSxCOLS")
    grid.add_argument("--overlap", type=float, help="overlap share in [0, 1)")
    p.add_argument("--method", choices=("exact", "fourier"), default="exact")
    p.add_argument("--scene-blur", default="0", metavar="S|auto|sharpest",
                   help="blur of the sharp scene under the prior, px (default 0: the "
                        "paper's prior); 'auto' fits it to the image (photographs); "
                        "'sharpest' measures the scene's spectrum on the patches that read "
                        "as sharp (motion banks from 1 px; twice the time)")
    p.add_argument("--local-smoothness", action="store_true",
                   help="let each patch's scene be smoother than the prior along its rows or "
                        "its columns, at a price: static fur and grain then read as static "
                        "rather than as short motions (best with --scene-blur sharpest; "
                        "five scorings instead of one)")
    p.add_argument("--scales", default="default", metavar="auto|1|1,2,4",
                   help="read wide blurs (and JPEG) on images of block means: 'auto' as the "
                        "bank needs, the factors, or 1 (full resolution only); default "
                        "'auto' for an 8-bit image with a Gaussian or disk bank, else 1")
    p.add_argument("--channels", choices=("luminance", "joint"), default=None,
                   help="colour images: score the luminance, or every channel with a shared "
                        "PSF, or its own in a chromatic bank (joint evidence, three times "
                        "the scoring); default joint for a chromatic bank, else luminance")
    p.add_argument("--aperture", choices=("auto", "on", "off"), default="auto",
                   help="score the patches with one dominant orientation on their profile "
                        "across it, where the bank has PSFs it cannot tell apart (motion); "
                        "default auto: on 2-D patches")
    p.add_argument("--dither", type=float, metavar="SIGMA",
                   help="white noise of this standard deviation ([0, 1] units) added after "
                        "the texture test, before scoring: JPEG rounds away the noise the "
                        "model expects; default 0.015 for an 8-bit image with a disk bank, "
                        "0.006 with a Gaussian bank, else 0")
    p.add_argument("--texture", choices=("canny", "none"), default="canny")
    p.add_argument("--min-edges", type=int, help="edge pixels a patch needs (default 2 %%)")
    p.add_argument("--no-cache", action="store_true", help="do not use the disk cache")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--regularize", nargs="?", const="default", metavar="SMOOTHNESS",
                   help="also write a regularised map (every patch labelled, neighbours "
                        "agreeing); SMOOTHNESS in nats of log posterior, default the "
                        "calibrated one")
    p.add_argument("--no-blur-prior", type=float, metavar="P",
                   help="with --regularize: the prior probability of the bank's no-blur PSF "
                        "(e.g. 0.5: static regions of a motion scene), the other PSFs "
                        "sharing the rest; default a uniform prior")
    _refinement_options(p)
    p.add_argument("--deblur", nargs="?", const="sparse", choices=METHODS,
                   metavar="METHOD", help="also write the image restored with the map "
                   "(the regularised one with --regularize): deblurred.png and a float "
                   "deblurred.tif; METHOD sparse (default: total variation) or gaussian")


def _refinement_options(p):
    p.add_argument("--fitted-prior", action="store_true",
                   help="with --no-blur-prior: the blurs share the rest of the prior as the "
                        "map shows them (fitted by EM), not evenly")
    p.add_argument("--outlines", action="store_true",
                   help="place the outlines of blurred regions over sharp ones with windows "
                        "half the patch's size (needs a no-blur PSF in the bank and the "
                        "image; identify then reads one scale)")
    p.add_argument("--appearance", action="store_true",
                   help="weigh the label prior of each patch by how much it looks like "
                        "each label's regions (brightness of each colour channel, "
                        "contrast, gradient energy; needs the image; with --outlines, "
                        "fitted to the refined map's regions, which are refined again "
                        "under it: blurmap.appearance.refine_with_appearance)")
    p.add_argument("--no-prune", action="store_true",
                   help="with --appearance --outlines: keep the regions of blur that only "
                        "their own look and position hold (by default removed: "
                        "blurmap.appearance.prune_regions)")
    p.add_argument("--no-place", action="store_true",
                   help="with --appearance --outlines: leave the outlines where the "
                        "refinements put them (by default moved by up to one grid step where "
                        "the smaller windows read as split by a straight outline: "
                        "blurmap.outlines.place_outlines)")
    p.add_argument("--defocus", metavar="SPEC",
                   help="with --appearance --outlines: a region the pruning removes may be "
                        "static and out of focus by one PSF of this bank (e.g. "
                        "gaussian:0.5-4:0.5), scored on the same patches; by default "
                        "static means sharp (blurmap.defocus)")


def _parser():
    parser = argparse.ArgumentParser(
        prog="blurmap", description="Which blur affects each part of an image.")
    parser.add_argument("--version", action="version", version=f"blurmap {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("identify", help="identify the local blur of an image")
    p.add_argument("image", help="image file (PNG, JPEG, TIFF, .npy); colour -> luminance")
    _identify_options(p)
    p.add_argument("--out", required=True, type=Path, help="output directory")

    p = sub.add_parser("batch", help="identify every image of a pattern, on dask workers")
    p.add_argument("pattern", help="quoted glob pattern of image files, e.g. 'frames/*.png'")
    _identify_options(p)
    p.add_argument("--out", required=True, type=Path,
                   help="output directory: DIR/<image stem>/ holds what identify writes")
    p.add_argument("--scheduler", choices=SCHEDULERS, default="threads",
                   help="threads (one process), processes (a local cluster of worker "
                        "processes) or distributed (the cluster at --address)")
    p.add_argument("--address", help="HOST:PORT of a dask scheduler (--scheduler distributed)")
    p.add_argument("--workers", type=int, help="threads or worker processes (default: the "
                   "cores)")
    p.add_argument("--force", action="store_true", help="redo the images already done")

    p = sub.add_parser("deblur", help="restore an image with the map of a blurmap result")
    p.add_argument("image", help="the image the map was identified on (grey or colour)")
    p.add_argument("--map", required=True, type=Path,
                   help="blurmap.npz, or the directory blurmap identify wrote")
    p.add_argument("--method", choices=METHODS, default="sparse",
                   help="prior of the restoration: sparse (total variation, the default) "
                        "or gaussian (the criterion's, faster)")
    p.add_argument("--out", required=True, type=Path,
                   help="image to write: .tif/.tiff float, other formats 8-bit")

    p = sub.add_parser("regularize", help="regularise the map of a blurmap identify result")
    p.add_argument("dir", type=Path, help="directory written by blurmap identify")
    p.add_argument("--smoothness", type=float, help="weight of the pairwise terms "
                   "(nats of log posterior; default the calibrated one)")
    p.add_argument("--no-blur-prior", type=float, metavar="P",
                   help="the prior probability of the bank's no-blur PSF, the other PSFs "
                        "sharing the rest; default a uniform prior")
    _refinement_options(p)
    p.add_argument("--image", help="the image (default: the one named in summary.json); "
                   "its edges make label changes cheaper")
    p.add_argument("--no-contrast", action="store_true", help="ignore the image's edges")
    p.add_argument("--no-cache", action="store_true",
                   help="with --outlines: do not use the disk cache")
    p.add_argument("--out", type=Path, help="output directory (default: DIR)")

    p = sub.add_parser("inspect", help="draw one patch, its costs and its posterior")
    p.add_argument("dir", type=Path, help="directory written by blurmap identify")
    p.add_argument("--at", required=True, type=parse_pixel, help="pixel ROW,COL")
    p.add_argument("--image", help="the image (default: the one named in summary.json)")
    p.add_argument("--out", type=Path, help="PNG to write (default: DIR/inspect_ROW_COL.png)")

    p = sub.add_parser("bank", help="build a PSF bank and draw it")
    p.add_argument("spec", help=SPEC_HELP)
    p.add_argument("--out", required=True, type=Path, help="bank file to write (.npz)")
    p.add_argument("--show", type=Path, help="PNG picture of the bank")

    p = sub.add_parser("simulate", help="blur a scene with a spatially varying layout")
    p.add_argument("scene",
                   help=f"image file or a scikit-image scene: {', '.join(SKIMAGE_SCENES)}")
    p.add_argument("--bank", required=True, help=SPEC_HELP)
    p.add_argument("--layout", default="rows", help=f"one of {', '.join(LAYOUTS)}")
    p.add_argument("--noise", type=float, default=0.01, help="noise std on [0, 1] grey levels")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, type=Path, help="output directory")

    p = sub.add_parser("calibrate", help="estimate a PSF bank from sharp and blurred photos")
    p.add_argument("sharp", help="sharp image file, or a quoted glob pattern of them")
    p.add_argument("blurred", help="blurred image file(s), paired with SHARP in sorted order")
    p.add_argument("--depth", help="depth map file(s) paired the same way: integers are "
                                   "millimetres (0 = none), floats metres; one PSF per bin")
    p.add_argument("--bins", help="depth bin edges in metres, START-STOP:STEP (e.g. "
                                  "0.5-5:0.25) or a comma-separated list")
    p.add_argument("--size", type=int, default=21, help="PSF side, odd (default 21)")
    p.add_argument("--channels", choices=("luminance", "each"), default="luminance",
                   help="colour photos: one PSF per bin from the luminance, or one per bin "
                        "and channel (a chromatic bank)")
    p.add_argument("--out", required=True, type=Path, help="bank file to write (.npz)")
    p = sub.add_parser("demo", help="simulate, identify and score on a built-in scene")
    p.add_argument("--out", type=Path, default=Path("blurmap_demo"), help="output directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def _load_image(path_or_name):
    """The image as stored (grey or colour), and its channel axis (None if grey)."""
    if path_or_name in SKIMAGE_SCENES and not Path(path_or_name).exists():
        from skimage import data

        image = getattr(data, path_or_name)()
    else:
        image = io.read_image(path_or_name)
    return image, (-1 if image.ndim == 3 and image.shape[-1] in (3, 4) else None)


def _load_colour(path):
    image, channel_axis = _load_image(path)
    if channel_axis is None:
        raise CommandError(f"{path}: --channels each needs colour images")
    return image


def _load_grey(path_or_name):
    image, channel_axis = _load_image(path_or_name)
    return as_float_image(image, channel_axis=channel_axis)


def _summary(args_used, image_path, bmap, seconds):
    bank = bmap.bank
    counts = np.bincount(bmap.label[bmap.estimated], minlength=len(bank))
    return {
        "blurmap_version": __version__,
        "image": str(image_path),
        "image_shape": list(bmap.image_shape),
        "bank": {"name": bank.name, "unit": bank.unit, "K": len(bank),
                 "values": bank.values.tolist(), "descriptions": list(bank.descriptions)},
        "settings": args_used,
        "counts": {
            "patches": int(bmap.label.size),
            "estimated": int(bmap.estimated.sum()),
            "not_estimated": int((~bmap.estimated).sum()),
            "alpha_at_edge": int(bmap.alpha_at_edge.sum()),
            "ambiguous": int(bmap.ambiguous.sum()),
            "per_label": {f"{k}: {bank.descriptions[k]}": int(c) for k, c in enumerate(counts)},
            **_member_counts(bmap),
        },
        "median_noise_sigma": (float(np.nanmedian(bmap.noise_sigma))
                               if bmap.estimated.any() else None),
        "timings_s": {**{k: v for k, v in bmap.timings.items() if k.endswith("_s")},
                      "wall_s": seconds},
    }


def _member_counts(bmap):
    """Under local smoothness, the scored patches per member of the prior at their label
    (``per_prior_member``); nothing otherwise."""
    if bmap.scores.member is None:
        return {}
    member = bmap.prior_member
    counts = np.bincount(member[member >= 0], minlength=len(bmap.scene_blur.members))
    return {"per_prior_member": {f"{m}: {name}": int(c) for m, (name, c) in enumerate(
        zip(plot.member_names(bmap.scene_blur), counts, strict=True))}}


def write_results(out_dir, image, bmap, summary):
    """``blurmap.npz``, ``label.png``, ``confidence.png``, ``overlay.png``, ``overview.png``
    (image, map, confidence) and ``summary.json`` in ``out_dir``; under local smoothness
    ``smoothness.png`` (:func:`blurmap.plot.smoothness_figure`); for a regularised map also
    ``label_raw.png`` and ``before_after.png`` (``blurmap.npz`` holds both maps: the raw one
    is rebuilt from the scores it keeps, :meth:`BlurMap.raw`)."""
    out_dir = Path(out_dir)
    bmap.save(out_dir / "blurmap.npz")
    plot.save_figure(plot.map_figure(bmap), out_dir / "label.png")
    plot.save_figure(plot.confidence_figure(bmap), out_dir / "confidence.png")
    if bmap.scores.member is not None:
        plot.save_figure(plot.smoothness_figure(bmap), out_dir / "smoothness.png")
    if bmap.regularization is not None:
        raw = bmap.raw()
        plot.save_figure(plot.map_figure(raw, title="raw labels"), out_dir / "label_raw.png")
        plot.save_figure(plot.before_after_figure(raw, bmap), out_dir / "before_after.png")
    if image is not None:
        plot.save_figure(plot.overlay_figure(image, bmap), out_dir / "overlay.png")
        plot.save_figure(plot.overview_figure(image, bmap), out_dir / "overview.png")
    io.write_json(out_dir / "summary.json", summary)


def _non_negative(text, option, *, keywords):
    """``text`` as a finite number >= 0, or the value a keyword stands for."""
    if text in keywords:
        return keywords[text]
    try:
        value = float(text)
    except ValueError:
        value = np.nan
    if not (np.isfinite(value) and value >= 0):
        words = "".join(f" or {k!r}" for k in keywords if k is not None and k != "default")
        raise CommandError(f"{option} takes a number >= 0{words}, got {text!r}")
    return value


def _smoothness(text):
    return _non_negative(text, "--regularize", keywords={None: None, "default": None})


def _scene_blur(text):
    return _non_negative(text, "--scene-blur", keywords={"auto": "auto",
                                                         "sharpest": "sharpest"})


def _scene_blur_record(scene_blur):
    """The prior for summary.json: the scene blur (px), or the shape of a measured
    spectrum's table (the table itself is in blurmap.npz); of a local smoothness, its base's
    record and its parameters."""
    if isinstance(scene_blur, LocalSmoothness):
        return {"base": _scene_blur_record(scene_blur.base),
                "local smoothness": {"price": scene_blur.price, "knee": scene_blur.knee,
                                     "exponents": list(scene_blur.exponents)}}
    if isinstance(scene_blur, SceneSpectrum):
        return {"spectrum": list(scene_blur.ratio.shape)}
    return scene_blur


def _checked_prior_options(args, bank):
    """The label prior of ``--no-blur-prior``, and the needs of ``--scene-blur sharpest``,
    ``--fitted-prior``, ``--outlines`` and ``--appearance``, checked before any work (once
    for a whole batch)."""
    for option, given in (("--no-blur-prior", args.no_blur_prior is not None),
                          ("--fitted-prior", args.fitted_prior), ("--outlines", args.outlines),
                          ("--appearance", args.appearance)):
        if given and args.regularize is None:
            raise CommandError(f"{option} is an option of the regularised map: give "
                               "--regularize too")
    if args.scene_blur == "sharpest":
        check_sharpest(bank, args.patch)
    return _label_prior(args, bank)


def _label_prior(args, bank):
    """The label prior of ``--no-blur-prior`` for ``bank`` (the fitted one's no-blur share
    for ``--fitted-prior``), and the needs of ``--outlines``, checked before any work."""
    if args.fitted_prior and args.no_blur_prior is None:
        raise CommandError("--fitted-prior fits the blurs' shares beside a fixed no-blur "
                           "prior: give --no-blur-prior P too")
    if args.no_prune and not (args.appearance and args.outlines):
        raise CommandError("--no-prune keeps the regions that --appearance --outlines would "
                           "prune: give both")
    if args.no_place and not (args.appearance and args.outlines):
        raise CommandError("--no-place keeps the outlines that --appearance --outlines would "
                           "place: give both")
    if args.defocus is not None:
        if not (args.appearance and args.outlines) or args.no_prune:
            raise CommandError("--defocus weighs the regions that --appearance --outlines "
                               "prune: give both, and not --no-prune")
        PSFBank.from_spec(args.defocus)  # a bad spec before any work
    if args.outlines and not bank.no_blur():
        raise CommandError("--outlines places the outlines of blurred regions over sharp "
                           "ones: the bank needs a no-blur PSF (e.g. box:1-10)")
    if args.outlines and getattr(args, "scales", "default") not in ("default", "1"):
        raise CommandError("--outlines needs a map of one scale: give --scales 1 (or leave "
                           "--scales out)")
    return None if args.no_blur_prior is None else no_blur_prior(bank, args.no_blur_prior)


def _scales(text):
    """The scales of ``--scales``: None for the default, which :func:`blurmap.identify`
    decides from the image as stored."""
    if text == "default":
        return None
    if text == "auto":
        return text
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise CommandError(f"--scales takes 'auto' or factors such as 1,2,4, got {text!r}")\
            from None


def _regularized(bmap, image, smoothness, label_prior, args, *, cache=True, stored=None,
                 channels=None):
    """The regularised map of the options: ``label_prior`` (or the one fitted to the map
    with ``--fitted-prior``), weighed by the regions' appearance with ``--appearance`` (in
    colour where ``stored``, the image as read and its channel axis, is), outlines refined
    with ``--outlines``, static regions out of focus with ``--defocus`` (scored on
    ``stored`` with the ``channels`` mode ``bmap`` was identified with)."""
    from .appearance import DEFAULT_WEIGHT, appearance_prior, refine_with_appearance
    from .defocus import defocus_map
    from .outlines import refine_outlines
    from .regularize import _check_label_prior, label_prior_record, regularize

    fitted = None
    if args.fitted_prior:
        raw = bmap.raw()
        fitted = "even: no estimated patch to fit the blurs' shares on"
        if raw.estimated.any():
            fitted = "the blurs' shares fitted by EM"
            label_prior = fitted_label_prior(raw.posterior, bmap.bank,
                                             no_blur=args.no_blur_prior, where=raw.estimated)
    colour = stored is not None and stored[1] is not None
    looked = {"image": stored[0] if colour else image,
              "channel_axis": stored[1] if colour else None}
    if args.appearance and args.outlines:
        defocus = None
        if args.defocus is not None:
            defocus = defocus_map(bmap.raw(), stored[0], PSFBank.from_spec(args.defocus),
                                  channel_axis=stored[1], channels=channels,
                                  aperture=False, cache=cache)
        regularized = refine_with_appearance(bmap, looked["image"],
                                             channel_axis=looked["channel_axis"],
                                             label_prior=label_prior, smoothness=smoothness,
                                             prune=not args.no_prune, defocus=defocus,
                                             place=not args.no_place, cache=cache)
        regularized.regularization["appearance"]["fitted to"] = "the refined map"
    elif args.appearance:
        looks = appearance_prior(bmap, looked["image"], channel_axis=looked["channel_axis"],
                                 label_prior=label_prior, smoothness=smoothness)
        regularized = regularize(bmap, smoothness=smoothness, image=image,
                                 label_prior=looks.prior)
        regularized.regularization["appearance"] = {
            "weight": DEFAULT_WEIGHT, "colour": colour, "label_prior": label_prior_record(
                _check_label_prior(label_prior, bmap.bank, bmap.grid.shape)),
            "fitted to": "rounds of regularize", "rounds": looks.rounds,
            "settled": looks.settled}
    elif args.outlines:
        regularized = refine_outlines(bmap, image, smoothness=smoothness,
                                      label_prior=label_prior, cache=cache)
    else:
        regularized = regularize(bmap, smoothness=smoothness, image=image,
                                 label_prior=label_prior)
    if fitted is not None:
        regularized.regularization["label_prior_fit"] = fitted
    return regularized


def _with_regularization(summary, bmap):
    if bmap.regularization is not None:
        summary["regularization"] = bmap.regularization
        summary["counts"]["labelled_after_regularization"] = int(bmap.estimated.sum())
    return summary


def _cmd_identify(args):
    bmap = identify_to_directory(args.image, args, args.out, cache=not args.no_cache,
                                 progress=not args.quiet)
    print(f"{int(bmap.estimated.sum())}/{bmap.label.size} patches estimated; "
          f"results in {args.out}")


def identify_to_directory(image_path, args, out, *, cache, progress):
    """The job of ``blurmap identify`` (and of each image of ``blurmap batch``): the map
    and its files in ``out``, ``summary.json`` last (the mark of a complete result)."""
    started = time.perf_counter()
    smoothness = _smoothness(args.regularize)
    bank = PSFBank.from_spec(args.bank)
    label_prior = _checked_prior_options(args, bank)
    stored, stored_axis = _load_image(image_path)  # read once; identify gets it as stored
    image = as_float_image(stored, channel_axis=stored_axis)  # (its 8 bits set defaults)
    grid = PatchGrid.for_image(image.shape, args.patch, step=args.step, overlap=args.overlap)
    if args.regularize is not None and args.defocus is not None and min(grid.patch) < 2:
        raise CommandError("--defocus needs 2-D patches: on one row or column an isotropic "
                           "blur is a blur along it, as a motion is")
    if args.texture == "none":
        mask = np.ones(grid.shape, dtype=bool)
    else:
        mask = texture_mask(image, grid, min_edges=args.min_edges)
    scales = 1 if args.outlines else _scales(args.scales)  # the outlines need one scale
    channels = channel_mode(args.channels, bank, stored_axis)
    bmap = identify(stored, bank, patch=grid.patch, step=grid.step, mask=mask,
                    channel_axis=stored_axis, channels=channels,
                    method=args.method, scene_blur=_scene_blur(args.scene_blur),
                    local_smoothness=args.local_smoothness, scales=scales,
                    aperture={"auto": "auto", "on": True, "off": False}[args.aperture],
                    dither=args.dither,
                    cache=cache, progress=progress)
    settings = {"bank": args.bank, "patch": list(bmap.patch), "step": list(bmap.step),
                "method": args.method, "scene_blur": _scene_blur_record(bmap.scene_blur),
                "sharp_patches": bmap.timings.get("sharp_patches"),
                "scene_blur_option": args.scene_blur,
                "scales": bmap.settings["scales"], "scales_option": args.scales,
                "channels": channels, "aperture": args.aperture,
                "dither": bmap.settings["dither"],
                "texture": args.texture,
                "min_edges": (args.min_edges if args.min_edges is not None
                              else default_min_edges(bmap.patch))}
    summary = _summary(settings, image_path, bmap, time.perf_counter() - started)
    if args.regularize is not None:
        bmap = _regularized(bmap, image, smoothness, label_prior, args, cache=cache,
                            stored=(stored, stored_axis), channels=channels)
        summary = _with_regularization(summary, bmap)
    restored = None
    if args.deblur is not None:
        t0 = time.perf_counter()
        restored = deblur(stored, bmap, method=args.deblur, channel_axis=stored_axis)
        summary["deblur"] = {"method": args.deblur, "seconds": time.perf_counter() - t0,
                             "map": "regularised" if bmap.regularization else "raw"}
    out = Path(out)
    if restored is not None:
        out.mkdir(parents=True, exist_ok=True)
        io.write_image(out / "deblurred.png", restored)
        io.write_image(out / "deblurred.tif", restored.astype(np.float32))
    write_results(out, image, bmap, summary)
    return bmap


def _cmd_batch(args):
    from .scale_out import run_batch

    paths = sorted(Path(p) for p in glob.glob(args.pattern))
    if not paths:
        raise CommandError(f"no file matches {args.pattern!r}")
    bank = PSFBank.from_spec(args.bank)  # bad options are one error, not one per image
    _smoothness(args.regularize)
    _checked_prior_options(args, bank)
    _scales(args.scales)
    if args.dither is not None:
        check_dither(args.dither)
    scene_blur = _scene_blur(args.scene_blur)
    if args.scheduler == "distributed" and not args.address:
        raise CommandError("--scheduler distributed needs --address HOST:PORT")
    if args.workers is not None and args.workers < 1:
        raise CommandError(f"--workers must be at least 1, got {args.workers}")
    # the decompositions of the bank, computed once here and scattered to every worker
    cache = DecompositionCache(disk=not args.no_cache)
    fitted = isinstance(scene_blur, str)  # per image: only the paper's prior to warm
    prior = 0.0 if fitted else scene_blur
    if args.local_smoothness and not fitted:
        prior = LocalSmoothness(prior)
    patch = as_pair(args.patch, "--patch")
    psfs = scored_psfs(bank, joint=False)  # the luminance's, and a chromatic bank's channels'
    if bank.channel_psfs is not None and args.channels != "luminance":
        psfs += scored_psfs(bank, joint=True)
    for member in scored_priors(prior, patch):
        cache.get_many(psfs, patch, args.method, member)
    report = run_batch(paths, _batch_one, args, out=args.out, cache=cache,
                       scheduler=args.scheduler, address=args.address, workers=args.workers,
                       force=args.force, progress=not args.quiet)
    print(report.text)
    return 1 if report.failed else 0


def _batch_one(path, args, out, cache):
    """One image of a batch (run on a worker): its result directory."""
    identify_to_directory(str(path), args, out, cache=cache, progress=False)


def _result(directory):
    """The map and the summary in a directory written by ``blurmap identify``."""
    directory = Path(directory)
    if not (directory / "blurmap.npz").is_file():
        raise CommandError(f"{str(directory)!r} holds no blurmap.npz: not a blurmap result")
    bmap = BlurMap.load(directory / "blurmap.npz")
    summary_path = directory / "summary.json"
    try:
        summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise CommandError(f"{str(summary_path)!r} is not JSON") from None
    return bmap, summary if isinstance(summary, dict) else {}


def _result_image(given, summary, bmap, *, required, stored=False):
    """The image of a result: ``given``, else the file its summary names (when it is
    there), else None (an error when ``required``); grey, or with ``stored`` also the
    image as stored and its channel axis."""
    path = given or summary.get("image")
    if path is None or (given is None and not Path(str(path)).is_file()):
        if required:
            raise CommandError("the image is not known: pass it with --image")
        return (None, None) if stored else None
    as_stored = _load_image(str(path))
    image = as_float_image(as_stored[0], channel_axis=as_stored[1])
    if image.shape != bmap.image_shape:
        raise CommandError(f"image {str(path)!r} of shape {image.shape} is not the map's "
                           f"{bmap.image_shape}")
    return (image, as_stored) if stored else image


def _cmd_regularize(args):
    bmap, summary = _result(args.dir)
    image, stored = (None, None) if args.no_contrast else _result_image(
        args.image, summary, bmap, required=False, stored=True)
    label_prior = _label_prior(args, bmap.bank)
    for option, given in (("--outlines rescores", args.outlines),
                          ("--appearance reads", args.appearance)):
        if given and image is None:
            raise CommandError(f"{option} the image: give --image (and not "
                               "--no-contrast), or keep the image that summary.json names")
    if args.defocus is not None and stored is None:
        raise CommandError("--defocus scores the image: give --image (and not "
                           "--no-contrast), or keep the image that summary.json names")
    regularized = _regularized(bmap, image, args.smoothness, label_prior, args,
                               cache=not args.no_cache, stored=stored,
                               channels=summary.get("settings", {}).get("channels"))
    summary = {**summary, "counts": dict(summary.get("counts", {}))}
    write_results(args.out or args.dir, image, regularized,
                  _with_regularization(summary, regularized))
    print(f"regularised map of {regularized.label.size} patches written to "
          f"{args.out or args.dir}")


def _cmd_deblur(args):
    path = args.map / "blurmap.npz" if args.map.is_dir() else args.map
    if not path.is_file():
        raise CommandError(f"{str(args.map)!r} is neither a blurmap.npz nor a directory "
                           "holding one")
    bmap = BlurMap.load(path)
    stored, stored_axis = _load_image(args.image)
    restored = deblur(stored, bmap, method=args.method, channel_axis=stored_axis)
    io.write_image(args.out, restored.astype(np.float32) if args.out.suffix.lower() in
                   (".tif", ".tiff") else restored)
    print(f"restored image written to {args.out}")


def _cmd_inspect(args):
    bmap, summary = _result(args.dir)
    image = _result_image(args.image, summary, bmap, required=True)
    row, col = args.at
    out = args.out or Path(args.dir) / f"inspect_{row}_{col}.png"
    plot.save_figure(plot.patch_figure(bmap, image, row, col), out)
    i, j = bmap.grid.nearest_patch(row, col)
    label = int(bmap.label[i, j])
    what = (f"{bmap.bank.descriptions[label]} (confidence {bmap.confidence[i, j]:.2f})"
            if label >= 0 else "not estimated")
    print(f"patch ({i}, {j}): {what}; picture in {out}")


def _cmd_bank(args):
    bank = PSFBank.from_spec(args.spec)
    if args.out.suffix.lower() != ".npz":
        raise CommandError(f"--out must name a .npz file, got {str(args.out)!r}")
    bank.save(args.out)
    if args.show is not None:
        plot.save_figure(plot.bank_figure(bank), args.show)
    print(f"{len(bank)} PSFs ({bank.name}) written to {args.out}")


def _files(pattern):
    matches = sorted(glob.glob(pattern))
    if not matches:
        raise CommandError(f"no file matches {pattern!r}")
    return matches


def _bins(text):
    try:
        if "-" in text and ":" in text:
            span, step = text.split(":")
            start, stop = (float(v) for v in span.split("-"))
            return np.arange(start, stop + float(step) / 2, float(step))
        return np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise CommandError(f"--bins takes START-STOP:STEP or a list of depths, got "
                           f"{text!r}") from None


def _depth_metres(path):
    depth = io.read_image(path)
    if depth.ndim != 2:
        raise CommandError(f"{path}: a depth map must be one channel")
    return depth / 1000.0 if depth.dtype.kind in "ui" else depth.astype(np.float64)


def _cmd_calibrate(args):
    from .calibrate import calibrate

    if args.out.suffix.lower() != ".npz":
        raise CommandError(f"--out must name a .npz file, got {str(args.out)!r}")
    sharp, blurred = _files(args.sharp), _files(args.blurred)
    depth = [_depth_metres(p) for p in _files(args.depth)] if args.depth else None
    bins = _bins(args.bins) if args.bins else None
    if args.channels == "each":
        images = [[_load_colour(p) for p in paths] for paths in (sharp, blurred)]
        bank = calibrate(*images, depth=depth, bins=bins, size=args.size, channel_axis=-1,
                         channels="each")
    else:
        images = [[_load_grey(p) for p in paths] for paths in (sharp, blurred)]
        bank = calibrate(*images, depth=depth, bins=bins, size=args.size)
    bank.save(args.out)
    print(f"{len(bank)} PSFs from {len(sharp)} pairs written to {args.out}")


def _cmd_simulate(args):
    bank = PSFBank.from_spec(args.bank)
    scene = _load_grey(args.scene)
    blurred, truth = simulate(scene, bank, layout=args.layout, noise=args.noise, seed=args.seed)
    out = args.out
    io.write_image(out / "blurred.tif", blurred)
    io.write_image(out / "blurred.png", blurred)
    io.write_npz(out / "truth.npz", label=truth, value=bank.values[truth])
    bank.save(out / "bank.npz")
    plot.save_figure(plot.truth_figure(truth, bank), out / "truth.png")
    print(f"blurred image and truth written to {out}")


def _cmd_demo(args):
    from skimage import data

    bank = PSFBank.from_spec(DEMO_SPEC)
    scene = data.camera() / 255.0
    blurred, truth = simulate(scene, bank, layout="blocks", noise=0.01, seed=0)
    started = time.perf_counter()
    bmap = identify(blurred, bank, patch=25, step=12, progress=not args.quiet)
    score = accuracy(bmap, truth)
    settings = {"scene": "skimage.data.camera", "bank": DEMO_SPEC, "layout": "blocks",
                "noise": 0.01, "patch": [25, 25], "step": [12, 12], "method": "exact",
                "accuracy": score}
    write_results(args.out, blurred, bmap,
                  _summary(settings, "camera (simulated)", bmap, time.perf_counter() - started))
    plot.save_figure(plot.truth_figure(truth, bank), args.out / "truth.png")
    print(f"demo: {100 * score['correct']:.1f} % of {score['patches']} textured patches "
          f"inside one region correctly identified ({len(bank)} motion PSFs, noise 0.01); "
          f"pictures in {args.out}")


COMMANDS = {"identify": _cmd_identify, "batch": _cmd_batch, "regularize": _cmd_regularize,
            "deblur": _cmd_deblur,
            "inspect": _cmd_inspect, "bank": _cmd_bank, "calibrate": _cmd_calibrate,
            "simulate": _cmd_simulate,
            "demo": _cmd_demo}


def main(argv=None):
    """Entry point of the ``blurmap`` command; returns the exit code."""
    args = _parser().parse_args(argv)
    try:
        code = COMMANDS[args.command](args)
    except (ValueError, TypeError, OSError, ImportError) as err:
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"blurmap: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("blurmap: interrupted", file=sys.stderr)
        return 130
    return code or 0


if __name__ == "__main__":
    sys.exit(main())
