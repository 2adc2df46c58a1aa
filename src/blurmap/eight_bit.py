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

SCALED_FAMILIES = ("gaussian", "disk")
"""The banks (``bank.families``) that read 8-bit images on several scales by default: the
defocus models, where it was measured (JPEG 50 to 90 and PNG)."""
DISK_DITHER = 0.015
"""The white floor (standard deviation, [0, 1] units) added to 8-bit images for disk banks:
chosen on the tuning scenes brick, grass and coins (worst radius of 1 to 12 px 77 to 79 %
within one step at 0.015 and 0.02, 67 to 72 % at 0.006, PNG and JPEG 50 to 90), above the
rounding error of JPEG at quality 50 (about 0.008)."""
DITHER_SEED = 0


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
    for an 8-bit image and a bank of disks, else 0.

    A disk tells its radius by its spectral zeros, where the image holds only noise; an 8-bit
    file has rounded that noise away. Gaussians have no zeros, their evidence is the slope of
    the spectrum, and a floor only costs them signal (sigma 6 px: 80 -> 72 % within one step
    at 0.006 as PNG), so they get none.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> default_dither(PSFBank.disk([1, 4]), eight_bit=True)
    0.015
    >>> default_dither(PSFBank.gaussian([1, 4]), eight_bit=True)
    0.0
    """
    disks = set(bank.families) == {"disk"}
    return DISK_DITHER if eight_bit and disks else 0.0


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
    """``image`` plus white Gaussian noise of standard deviation ``dither`` (seeded: the same
    image gets the same noise).

    Examples
    --------
    >>> out = dithered(np.zeros((2, 3)), 0.1)
    >>> out.shape, bool(np.array_equal(out, dithered(np.zeros((2, 3)), 0.1)))
    ((2, 3), True)
    """
    noise = np.random.default_rng(DITHER_SEED).standard_normal(np.shape(image))
    return image + dither * noise.astype(np.asarray(image).dtype, copy=False)
