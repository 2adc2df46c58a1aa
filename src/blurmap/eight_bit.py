"""Defaults for 8-bit images (JPEG and most PNG files): which scales, and which noise floor.

An 8-bit file is not the model's image: its values are rounded, and JPEG rounds its 8 x 8
blocks' DCT coefficients, the small high-frequency ones to zero, noise and detail alike. The
model reads the blocks' edges as sharp detail (wide Gaussian blurs read 2 to 4 times too
narrow at full resolution, right on block means: :mod:`blurmap.multiscale`) and the rounded-
away noise as blur (at a disk's spectral zeros, where only noise should be left, the void
reads as a wider disk: a white floor added after the texture test mends it). Measured in
``benchmarks/results/multiscale.md``; :func:`blurmap.identify` applies these defaults to
images of dtype uint8, the command line to files stored with 8 bits.
"""

import numbers

import numpy as np
from scipy.special import ndtri

SCALED_FAMILIES = ("gaussian", "disk")
"""The banks (``bank.families``) that read 8-bit images on several scales by default: the
defocus models, where it was measured (JPEG 50 to 90 and PNG)."""
DISK_DITHER = 0.015
"""The white floor (standard deviation, [0, 1] units) added to 8-bit images for disk banks:
chosen on the tuning scenes brick, grass and coins (worst radius of 1 to 12 px 77 to 79 %
within one step at 0.015 and 0.02, 67 to 72 % at 0.006, PNG and JPEG 50 to 90), above the
rounding error of JPEG at quality 50 (about 0.008)."""
GAUSSIAN_DITHER = 0.006
"""The white floor added to 8-bit images for Gaussian banks, at about the rounding error of
JPEG at quality 75, on the full-resolution reading only (:func:`floor_on_coarse_scales`).
Chosen on every fourth DFD indoor photograph (000, 004, ..., 080: the regularised map's
Spearman against depth 0.527 -> 0.609 with the photograph defaults of
:func:`blurmap.regularize`, flat from 0.004 to 0.015) and on simulated blurs (sigma 0.5 to
8 px, worst within one step as PNG / JPEG 90 / 75 / 50: 84 / 83 / 83 / 70 % against 84 / 83 /
83 / 66 without; sigma 2 at JPEG 75 84 -> 93 %, sigma 0.5 and 1 lose 3 to 6 points);
reported on the other 60 photographs in ``benchmarks/results/real_options.md``."""
DITHER_SEED = 0
"""The seed of the noise of :func:`white_noise`."""
COARSE_FLOOR_FAMILIES = ("disk",)
"""The banks whose floor is added to the full-resolution image before the block means, so
that every scale of :mod:`blurmap.multiscale` reads it (averaged down: a block mean of white
noise is the factor times weaker): disks, whose spectral zeros need it at every scale
(measured so, ``DISK_DITHER``). Other banks get it on the full-resolution reading only: the
block means have averaged JPEG's rounding away, and there a floor only costs signal
(Gaussian sigma 6 px, read at 4 x 4 block means: 80 -> 72 % within one step with 0.006 on
every scale, as PNG, measured before the coarse scales had the prior of block means)."""
PHOTO_SMOOTHNESS = 8.0
"""The default smoothness of :func:`blurmap.regularize` for maps of 8-bit images with a
bank of defocus (:data:`SCALED_FAMILIES`), nats."""
PHOTO_CONNECTIVITY = 8
"""The default neighbourhood of :func:`blurmap.regularize` for those maps.

Both chosen on every fourth DFD indoor photograph (``real_options.md``): the regularised
map's Spearman against depth (every patch with one) 0.547 at the defaults for float images
(4 nats, 4 neighbours), 0.590 at 8 nats, 0.606 on 8 neighbours, 0.609 at both (Gaussian
bank, dither 0.006); with the disk bank ``disk:0.5-6:0.5`` 0.511 -> 0.592. The posterior's
constants come from simulated float images with white noise (:mod:`blurmap.posterior`); on
a JPEG photograph a patch's evidence is worth less than they say (the file's rounding, a
scene unlike the prior's), so its neighbours must weigh more.
On simulated maps 8 neighbours are as good as 4 at half the weight (``maps.py``'s sweep):
the neighbourhood is not what the photographs need more of, the weight is."""


def default_scales(bank, *, eight_bit):
    """The scales :func:`blurmap.identify` uses when given none: ``"auto"`` for an 8-bit
    image and a bank of Gaussian or disk PSFs, else 1.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> default_scales(PSFBank.gaussian([1, 4]), eight_bit=True)
    'auto'
    >>> default_scales(PSFBank.motion([1, 4]), eight_bit=True), default_scales(
    ...     PSFBank.gaussian([1, 4]), eight_bit=False)
    (1, 1)
    """
    defocus = set(bank.families) <= set(SCALED_FAMILIES)
    return "auto" if eight_bit and defocus else 1


def default_dither(bank, *, eight_bit):
    """The noise floor :func:`blurmap.identify` adds when given none: :data:`DISK_DITHER`
    for an 8-bit image and a bank of disks, :data:`GAUSSIAN_DITHER` for one of Gaussians,
    else 0.

    A disk tells its radius by its spectral zeros, where the image holds only noise; an 8-bit
    file has rounded that noise away. Gaussians have no zeros, their evidence is the slope of
    the spectrum, and where JPEG's rounding is averaged away (block means) a floor only costs
    them signal; at full resolution it is what ranks the defocus of real JPEG photographs
    best, the fitted noise otherwise following JPEG's rounding rather than the sensor's
    (DFD indoor photographs: see :data:`GAUSSIAN_DITHER`).

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> default_dither(PSFBank.disk([1, 4]), eight_bit=True)
    0.015
    >>> default_dither(PSFBank.gaussian([1, 4]), eight_bit=True)
    0.006
    >>> default_dither(PSFBank.gaussian([1, 4]), eight_bit=False)
    0.0
    """
    floors = {frozenset({"disk"}): DISK_DITHER, frozenset({"gaussian"}): GAUSSIAN_DITHER}
    return floors.get(frozenset(bank.families), 0.0) if eight_bit else 0.0


def check_dither(dither):
    """``dither`` as a float >= 0, or a ValueError.

    Examples
    --------
    >>> check_dither(0.01)
    0.01
    """
    if isinstance(dither, (bool, np.bool_)) or not isinstance(dither, numbers.Real) \
            or not np.isfinite(dither) or dither < 0:
        raise ValueError(f"dither must be a noise level >= 0, got {dither!r}")
    return float(dither)


def dithered(image, dither):
    """``image`` plus white Gaussian noise of standard deviation ``dither``: the noise of
    :func:`white_noise` (seeded: the same image gets the same noise, and a tile of it the
    tile's share).

    Examples
    --------
    >>> out = dithered(np.zeros((2, 3)), 0.1)
    >>> out.shape, bool(np.array_equal(out, dithered(np.zeros((2, 3)), 0.1)))
    ((2, 3), True)
    """
    image = np.asarray(image)
    return image + dither * white_noise(image.shape).astype(image.dtype, copy=False)


def white_noise(shape, *, origin=(0, 0), width=None):
    """Standard normal noise at the pixels of a window of an image, the same at a pixel
    whichever window reads it.

    Pixel ``(r, c)`` of an image ``width`` pixels wide takes output ``r * width + c`` of
    one stream (PCG64 seeded with :data:`DITHER_SEED`: its top 53 bits as a uniform, through
    the normal quantile function), so that the tiles of an image read one by one (a dask
    array's blocks) get the noise the whole image gets.

    Parameters
    ----------
    shape : tuple of int
        Of the window; more than two axes are read as rows of the last one (stacked
        channels: one image of ``prod(shape[:-1])`` rows).
    origin : (int, int), optional
        The window's first pixel in the image.
    width : int, optional
        The image's width; default the window's.

    Returns
    -------
    ndarray of float64, ``shape``

    Examples
    --------
    >>> whole = white_noise((4, 6))
    >>> bool(np.array_equal(white_noise((2, 3), origin=(1, 2), width=6), whole[1:3, 2:5]))
    True
    """
    shape = tuple(int(n) for n in shape)
    rows, cols = int(np.prod(shape[:-1])), shape[-1]
    first_row, first_col = (int(o) for o in origin)
    width = cols if width is None else int(width)
    if first_row < 0 or first_col < 0 or first_col + cols > width:
        raise ValueError(f"a window of {cols} columns from {first_col} does not fit an image "
                         f"{width} wide")
    bits = np.random.PCG64(DITHER_SEED)
    bits.advance(first_row * width + first_col)
    if cols == width:  # whole rows: one run of the stream
        raw = bits.random_raw(rows * cols).reshape(rows, cols)
    else:
        raw = np.empty((rows, cols), dtype=np.uint64)
        for row in raw:
            row[:] = bits.random_raw(cols)
            bits.advance(width - cols)
    uniform = (raw >> np.uint64(11)).astype(np.float64)
    uniform *= 2.0 ** -53
    # 0 is the only draw whose quantile is infinite (one in 2^53)
    np.maximum(uniform, 2.0 ** -54, out=uniform)
    return ndtri(uniform, out=uniform).reshape(shape)


def regularize_defaults(bmap):
    """``(smoothness, connectivity)`` of :func:`blurmap.regularize` for ``bmap``: those for
    photographs (:data:`PHOTO_SMOOTHNESS`, :data:`PHOTO_CONNECTIVITY`) where its settings
    say the image had 8 bits and its bank is of defocus (:data:`SCALED_FAMILIES`, where
    they were measured), else None for each (the regularizer's own).

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> from blurmap import PSFBank
    >>> photo = {"eight_bit": True}
    >>> regularize_defaults(SimpleNamespace(settings=photo, bank=PSFBank.gaussian([1, 2])))
    (8.0, 8)
    >>> regularize_defaults(SimpleNamespace(settings=photo, bank=PSFBank.motion([1, 2])))
    (None, None)
    >>> regularize_defaults(SimpleNamespace(settings=None, bank=PSFBank.gaussian([1, 2])))
    (None, None)
    """
    defocus = set(bmap.bank.families) <= set(SCALED_FAMILIES)
    if (bmap.settings or {}).get("eight_bit") and defocus:
        return PHOTO_SMOOTHNESS, PHOTO_CONNECTIVITY
    return None, None


def floor_on_coarse_scales(bank):
    """Whether the floor goes to every scale (a bank of :data:`COARSE_FLOOR_FAMILIES` only)
    or to the full resolution only.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> floor_on_coarse_scales(PSFBank.disk([1, 4])), floor_on_coarse_scales(
    ...     PSFBank.gaussian([1, 4]))
    (True, False)
    """
    return set(bank.families) <= set(COARSE_FLOOR_FAMILIES)
