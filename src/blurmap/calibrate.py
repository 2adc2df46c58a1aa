"""PSF banks calibrated from a real lens: pairs of sharp and blurred photographs of one scene.

For each pair the blurred image is modelled as ``y = g (h * x) + c``: the sharp image ``x``
convolved by the PSF ``h`` (non-negative, unit sum), an exposure gain ``g`` and offset ``c``.
With depth maps, one PSF per depth bin, from the pixels of that bin. Per bin the
non-negative least-squares problem in ``g h`` is solved on the pixels' ``size x size``
windows of the sharp image (both images centred on the bin's pixels, which removes ``c``),
with a penalty on the PSF's first differences; ``h`` is then its normalisation (the gain is
its sum). A PSF is defined up to a shift of the scene, so the registration fixes it: each
sharp image is first aligned to its blurred one to the pixel by phase correlation
(scikit-image), then shifted (sub-pixel, cubic spline) so that the PSF estimated from it has
its centroid on the centre (two rounds).
"""

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import linalg, ndimage, optimize
from skimage.registration import phase_cross_correlation

from .bank import PSFBank
from .checks import as_float_channels, as_float_image, check_choice, check_count, check_real

CALIBRATED_CHANNELS = ("luminance", "each")
DEFAULT_SIZE = 21
DEFAULT_SMOOTHNESS = 1e-2
"""Weight of the squared first differences of the PSF, relative to the mean diagonal of the
normal equations (a scale-free choice: the same for any image contrast and pixel count)."""
MAX_PIXELS = 40_000
"""Pixels per depth bin at most (the most textured of them): the normal equations cost
``pixels x size^4``."""
MIN_PIXELS_PER_UNKNOWN = 4


def calibrate(sharp, blurred, *, depth=None, bins=None, size=DEFAULT_SIZE,
              smoothness=DEFAULT_SMOOTHNESS, register=True, channel_axis=None,
              channels="luminance"):
    """A PSF bank estimated from sharp and blurred images of the same scenes.

    Parameters
    ----------
    sharp, blurred : array_like or sequence of array_like
        2-D images (or lists of them, pair by pair), the same shape within a pair; colour
        with ``channel_axis``.
    depth : array_like or sequence of array_like, optional
        Depth maps in metres, of the images' shapes (0 or NaN: no measurement). With
        ``bins``, one PSF per depth bin; without ``depth``, one PSF from every pixel.
    bins : array_like of float, optional
        Edges of the depth bins, metres, increasing (at least two); needed with ``depth``.
    size : int, optional
        Side of the PSFs (odd).
    smoothness : float, optional
        Weight of the PSF's squared first differences (see :data:`DEFAULT_SMOOTHNESS`).
    register : bool, optional
        Register each sharp image to its blurred one (sub-pixel shift) first.
    channel_axis : int, optional
    channels : {"luminance", "each"}, optional
        With ``channel_axis``: one PSF per bin from the luminance, or one per bin and
        colour channel, each from its channel (registered on its own): a chromatic bank
        (:meth:`PSFBank.chromatic`) for a lens whose channels blur apart.

    Returns
    -------
    PSFBank
        Values the bin centres (m, unit "m") with ``depth``; a single PSF (value 0)
        without. Bins with too few pixels (fewer than 4 per unknown) are left out (with
        ``channels="each"``, those that any channel leaves out).

    Raises
    ------
    ValueError
        Shapes that differ, a bad ``size``, ``bins`` without ``depth`` or the reverse, bins
        not increasing, no bin with enough pixels; with ``channels="each"``, no
        ``channel_axis``, or images of different numbers of channels or of one.

    Examples
    --------
    >>> from blurmap.bank import gaussian_psf
    >>> from blurmap.simulation import blur
    >>> x = np.random.default_rng(0).random((90, 90))
    >>> psf = gaussian_psf(1.5)
    >>> bank = calibrate(x, blur(x, psf), size=psf.shape[0], register=False)
    >>> bool(np.abs(bank[0] - psf).max() < 0.005)
    True
    """
    check_choice(channels, "channels", CALIBRATED_CHANNELS)
    if channels == "each" and channel_axis is None:
        raise ValueError("channels='each' needs the channel_axis of colour images")
    if channels == "each":
        return _chromatic(sharp, blurred, depth=depth, bins=bins, size=size,
                          smoothness=smoothness, register=register, channel_axis=channel_axis)
    pairs = _checked_pairs(sharp, blurred, depth, channel_axis)
    size = check_count(size, "size", minimum=1)
    if size % 2 == 0:
        raise ValueError(f"size must be odd, got {size}")
    check_real(smoothness, "smoothness", low=0.0)
    if (depth is None) != (bins is None):
        raise ValueError("depth and bins go together: give both or neither")
    edges = _checked_bins(bins) if bins is not None else None
    if register:
        pairs = [_registered(x, y, d, size, smoothness) for x, y, d in pairs]
    groups = ([(None, None)] if edges is None else
              [(low, high) for low, high in zip(edges[:-1], edges[1:], strict=True)])
    gradients = [_gradient(x) for x, _, _ in pairs]  # once per image, not once per bin
    psfs, values = [], []
    for low, high in groups:
        psf = _psf_of_bin(pairs, gradients, low, high, size, smoothness)
        if psf is not None:
            psfs.append(psf)
            values.append(0.0 if low is None else (low + high) / 2)
    if not psfs:
        raise ValueError("no depth bin has enough pixels to estimate a PSF")
    if edges is None:
        return PSFBank(psfs, values, name="calibrated", descriptions=["calibrated"])
    return PSFBank(psfs, values, unit="m", name="calibrated",
                   descriptions=[f"{v:.3g} m" for v in values],
                   families=["calibrated"] * len(psfs))


def _chromatic(sharp, blurred, *, depth, bins, channel_axis, **options):
    """:func:`calibrate` of each colour channel, as one chromatic bank over the bins every
    channel kept."""
    split = [[as_float_channels(image, channel_axis=channel_axis) for image in _as_list(images)]
             for images in (sharp, blurred)]
    counts = {len(channels) for images in split for channels in images}
    if len(counts) != 1 or counts.pop() < 2:
        raise ValueError("channels='each' needs colour images of one number of channels "
                         f"(two or more), got {sorted(len(c) for i in split for c in i)}")
    count = len(split[0][0])
    banks = [calibrate(*([channels[c] for channels in images] for images in split),
                       depth=depth, bins=bins, **options) for c in range(count)]
    kept = set.intersection(*(set(b.values.tolist()) for b in banks))
    if not kept:
        raise ValueError("no depth bin has enough pixels in every channel")
    return PSFBank.chromatic([_bins_of(b, kept) for b in banks], name="calibrated")


def _bins_of(bank, values):
    """The bank's PSFs whose value is in ``values``."""
    keep = [k for k, v in enumerate(bank.values) if v in values]
    return PSFBank([bank[k] for k in keep], bank.values[keep], unit=bank.unit, name=bank.name,
                   descriptions=[bank.descriptions[k] for k in keep],
                   families=[bank.families[k] for k in keep])


def _as_list(value):
    if isinstance(value, (list, tuple)):
        return list(value)
    return [value]


def _checked_pairs(sharp, blurred, depth, channel_axis):
    sharp, blurred = _as_list(sharp), _as_list(blurred)
    depths = _as_list(depth) if depth is not None else [None] * len(sharp)
    if not (len(sharp) == len(blurred) == len(depths)) or not sharp:
        raise ValueError(f"{len(sharp)} sharp, {len(blurred)} blurred and {len(depths)} depth "
                         "images: give one of each per pair")
    pairs = []
    for x, y, d in zip(sharp, blurred, depths, strict=True):
        x = as_float_image(x, channel_axis=channel_axis).astype(np.float64)
        y = as_float_image(y, channel_axis=channel_axis).astype(np.float64)
        if x.shape != y.shape:
            raise ValueError(f"sharp {x.shape} and blurred {y.shape} images differ in shape")
        if d is not None:
            d = np.asarray(d, dtype=np.float64)
            if d.shape != x.shape:
                raise ValueError(f"depth {d.shape} is not of the images' shape {x.shape}")
            d = np.where(np.isfinite(d) & (d > 0), d, np.nan)
        pairs.append((x, y, d))
    return pairs


def _checked_bins(bins):
    edges = np.asarray(bins, dtype=np.float64).ravel()
    if edges.size < 2 or not np.all(np.isfinite(edges)) or np.any(np.diff(edges) <= 0) \
            or edges[0] <= 0:
        raise ValueError("bins must be at least two increasing positive depths (m)")
    return edges


REGISTRATION_ROUNDS = 2


def _registered(sharp, blurred, depth, size, smoothness):
    """The pair with ``sharp`` shifted onto ``blurred``: to the pixel by phase correlation,
    then until the PSF of the whole pair has its centroid on the centre."""
    shift, _, _ = phase_cross_correlation(blurred, sharp, normalization=None)
    total = np.asarray(shift, dtype=np.float64)
    moved = ndimage.shift(sharp, total, order=3, mode="nearest")
    for _ in range(REGISTRATION_ROUNDS):
        psf = _psf_of_bin([(moved, blurred, depth)], [_gradient(moved)], None, None, size,
                          smoothness)
        if psf is None:
            break
        total = total + np.array(ndimage.center_of_mass(psf)) - (size - 1) / 2
        moved = ndimage.shift(sharp, total, order=3, mode="nearest")
    return moved, blurred, depth


def _psf_of_bin(pairs, gradients, low, high, size, smoothness):
    """The PSF from the pixels whose depth is in [low, high) (all pixels if ``low`` is
    None), or None where too few; ``gradients`` (of the sharp images) rank the pixels."""
    radius = size // 2
    budget = max(1, 2 * MAX_PIXELS // len(pairs))
    rows, targets = [], []
    for (x, y, d), gradient in zip(pairs, gradients, strict=True):
        inner = np.zeros(x.shape, dtype=bool)
        inner[radius:x.shape[0] - radius, radius:x.shape[1] - radius] = True
        if low is not None:
            with np.errstate(invalid="ignore"):
                inner &= (d >= low) & (d < high)
        where = _most_textured(gradient, np.flatnonzero(inner), budget)
        if where.size == 0:
            continue
        windows = sliding_window_view(x, (size, size))
        r, c = np.unravel_index(where, x.shape)
        rows.append(windows[r - radius, c - radius].reshape(len(where), -1))
        targets.append(y[r, c])
    if not rows or sum(len(t) for t in targets) < MIN_PIXELS_PER_UNKNOWN * size * size:
        return None
    design, target = np.concatenate(rows), np.concatenate(targets)
    keep = _most_varied(design, MAX_PIXELS)
    design, target = design[keep], target[keep]
    design = design - design.mean(axis=0)  # the offset c
    target = target - target.mean()
    normal = design.T @ design
    normal += smoothness * np.trace(normal) / len(normal) * _difference_penalty(size)
    factor = linalg.cholesky(normal + 1e-12 * np.trace(normal) * np.eye(len(normal)),
                             lower=True)
    rhs = linalg.solve_triangular(factor, design.T @ target, lower=True)
    weights, _ = optimize.nnls(factor.T, rhs, maxiter=50 * len(normal))
    if weights.sum() <= 0:
        return None
    # the windows run over the sharp image in correlation order: flip to a convolution PSF
    return (weights / weights.sum()).reshape(size, size)[::-1, ::-1]


def _gradient(image):
    """Sobel gradient magnitude, flattened."""
    return np.hypot(ndimage.sobel(image, axis=0), ndimage.sobel(image, axis=1)).ravel()


def _most_textured(gradient, where, count):
    """At most ``count`` of the flat indices ``where``, those of largest ``gradient``."""
    if where.size <= count:
        return where
    return where[np.argpartition(gradient[where], -count)[-count:]]


def _most_varied(design, count):
    """Indices of at most ``count`` rows, those whose windows vary most."""
    if len(design) <= count:
        return np.arange(len(design))
    return np.argpartition(design.std(axis=1), -count)[-count:]


def _difference_penalty(size):
    """``D^T D`` of the horizontal and vertical first differences on a size x size grid."""
    one = np.diff(np.eye(size), axis=0)
    laplacian = one.T @ one
    identity = np.eye(size)
    return np.kron(laplacian, identity) + np.kron(identity, laplacian)
