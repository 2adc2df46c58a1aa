"""PSF banks: the finite set of candidate blurs, their physical meaning, and their rendering.

Every model PSF is rendered by area sampling (each pixel receives the integral of the
continuous blur over its square), so a PSF is a continuous function of its parameter: a motion
of length 2.5 px is neither length 2 nor length 3, and neighbouring depths never get identical
PSFs.
"""

import re
from pathlib import Path

import numpy as np
from scipy import special

BANK_SUFFIXES = (".npz", ".tif", ".tiff", ".mat")
_DISK_SAMPLES = 64  # midpoint samples per pixel column for the disk's area integral


def _as_psf(psf, index=None):
    """Validate one PSF and return it normalised to sum 1 (float64, C-contiguous)."""
    where = "" if index is None else f" {index}"
    psf = np.asarray(psf)
    if psf.dtype == object or not np.issubdtype(psf.dtype, np.number):
        raise TypeError(f"PSF{where} must be a numeric array, got dtype {psf.dtype}")
    if np.iscomplexobj(psf):
        raise TypeError(f"PSF{where} must be real, got dtype {psf.dtype}")
    if psf.ndim == 1:
        psf = psf[None, :]
    if psf.ndim != 2:
        raise ValueError(f"PSF{where} must be 2-D, got shape {psf.shape}")
    if psf.size == 0:
        raise ValueError(f"PSF{where} is empty (shape {psf.shape})")
    psf = psf.astype(np.float64)
    if not np.all(np.isfinite(psf)):
        raise ValueError(f"PSF{where} has NaN or infinite entries")
    total = psf.sum()
    if not np.any(psf):
        raise ValueError(f"PSF{where} is all zero")
    if total <= 0:
        raise ValueError(f"PSF{where} has a non-positive sum ({total:g})")
    if abs(total - 1.0) > 1e-13:  # leave normalised PSFs bit-identical (stable cache keys)
        psf = psf / total
    return np.ascontiguousarray(psf)


# Model PSFs are rendered from these parameters, in px: below the smallest every family is a
# point; above the largest a PSF (and its decomposition) would not fit in memory or an image
BLUR_BOUNDS = {"motion lengths": (1e-3, 1000.0), "Gaussian sigmas": (1e-3, 100.0),
               "disk radii": (0.01, 100.0), "blur diameters": (1e-3, 1000.0)}
# PSFs one bank spec may make
LUMINANCE_WEIGHTS = (0.2125, 0.7154, 0.0721)
"""The weights of red, green and blue in the luminance (:func:`skimage.color.rgb2gray`, as
:func:`blurmap.checks.as_float_image` reads a colour image)."""


def _channel_psfs(channel_psfs, count):
    """C tuples of ``count`` checked, normalised, read-only PSFs."""
    if isinstance(channel_psfs, (str, bytes)):
        raise TypeError("channel_psfs must be a sequence of sequences of PSFs")
    out = []
    for c, psfs in enumerate(channel_psfs):
        psfs = list(psfs)
        if len(psfs) != count:
            raise ValueError(f"channel {c} has {len(psfs)} PSFs for a bank of {count}")
        checked = tuple(_as_psf(p, f"{k} of channel {c}") for k, p in enumerate(psfs))
        for p in checked:
            p.flags.writeable = False
        out.append(checked)
    if len(out) < 2:
        raise ValueError("channel_psfs must hold two or more colour channels")
    return tuple(out)


def _channel_weights(weights, count):
    if weights is None:
        weights = LUMINANCE_WEIGHTS if count == 3 else np.ones(count)
    weights = np.asarray(weights, dtype=np.float64).ravel()
    if weights.shape != (count,) or not np.all(np.isfinite(weights)) or np.any(weights <= 0):
        raise ValueError(f"weights must be {count} positive finite numbers, one per channel")
    return weights / weights.sum()


def centred(psf, shape):
    """The PSF zero-padded to ``shape``, centred (its centre within half a pixel of the
    larger array's where the parities differ).

    Examples
    --------
    >>> centred(np.ones((1, 3)) / 3, (3, 3))[1].tolist()
    [0.3333333333333333, 0.3333333333333333, 0.3333333333333333]
    """
    out = np.zeros(shape)
    top, left = (np.asarray(shape) - psf.shape) // 2
    out[top:top + psf.shape[0], left:left + psf.shape[1]] = psf
    return out


def _mixture(psfs, weights):
    """The PSFs weighed and summed, each centred in the largest shape."""
    shape = tuple(np.max([p.shape for p in psfs], axis=0))
    return sum(weight * centred(psf, shape) for psf, weight in zip(psfs, weights, strict=True))


def _same_psfs(a, b):
    return len(a) == len(b) and all(p.shape == q.shape and np.array_equal(p, q)
                                    for p, q in zip(a, b, strict=True))


MOST_PSFS = 2000


def _positive_values(values, what):
    values = np.atleast_1d(np.asarray(values))
    if values.dtype == object or not np.issubdtype(values.dtype, np.number) \
            or np.iscomplexobj(values):
        raise TypeError(f"{what} must be real numbers, got dtype {values.dtype}")
    values = values.astype(np.float64)
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"{what} must be a non-empty 1-D sequence of numbers")
    if not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise ValueError(f"{what} must be finite and positive, got {values.tolist()[:5]}")
    smallest, largest = BLUR_BOUNDS.get(what, (0.0, np.inf))
    if np.any(values < smallest) or np.any(values > largest):
        raise ValueError(f"{what} must be in [{smallest:g}, {largest:g}] px, got "
                         f"{values.min():g} .. {values.max():g}")
    return values


def _crop_to_support(psf):
    rows = np.flatnonzero(psf.any(axis=1))
    cols = np.flatnonzero(psf.any(axis=0))
    return psf[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]


def motion_psf(length, angle=0.0):
    """Linear motion (box) blur: a segment of ``length`` px at ``angle`` degrees, area-sampled.

    The segment starts at the left edge of the first pixel and runs ``length`` px along the
    direction ``angle`` (counter-clockwise, 0 = horizontal to the right, 90 = upwards); each
    pixel receives the length of the segment inside its square. A horizontal motion of integer
    length ``L`` is exactly ``ones((1, L)) / L``.

    Examples
    --------
    >>> motion_psf(3)
    array([[0.33333333, 0.33333333, 0.33333333]])
    >>> motion_psf(2.5)
    array([[0.4, 0.4, 0.2]])
    """
    theta = np.deg2rad(angle)
    direction = np.array([np.cos(theta), np.sin(theta)])  # (x, y), y upwards
    direction[np.abs(direction) < 1e-12] = 0.0
    start, delta = -0.5 * direction, length * direction
    end = start + delta
    lo = np.floor(np.minimum(start, end) + 0.5).astype(int) - 1
    hi = np.ceil(np.maximum(start, end) - 0.5).astype(int) + 1
    xs = np.arange(lo[0], hi[0] + 1)
    ys = np.arange(lo[1], hi[1] + 1)
    t_lo = np.zeros((len(ys), len(xs)))
    t_hi = np.ones((len(ys), len(xs)))
    for axis, centres in ((0, xs[None, :]), (1, ys[:, None])):
        if delta[axis] == 0.0:
            inside = (centres - 0.5 <= start[axis]) & (start[axis] < centres + 0.5)
            t_hi = np.where(inside, t_hi, 0.0)
            continue
        a = (centres - 0.5 - start[axis]) / delta[axis]
        b = (centres + 0.5 - start[axis]) / delta[axis]
        t_lo = np.maximum(t_lo, np.minimum(a, b))
        t_hi = np.minimum(t_hi, np.maximum(a, b))
    weights = np.round(np.clip(t_hi - t_lo, 0.0, None) * length, 12)  # exact on the axes
    return _crop_to_support(weights[::-1]) / weights.sum()  # rows run downwards


def gaussian_psf(sigma, *, truncate=4.0):
    """Isotropic Gaussian blur, each pixel the integral of the Gaussian over its square.

    The support is ``2 * ceil(truncate * sigma) + 1`` px wide.

    Examples
    --------
    >>> psf = gaussian_psf(1.0)
    >>> psf.shape, round(float(psf.sum()), 12)
    ((9, 9), 1.0)
    """
    half = max(1, int(np.ceil(truncate * sigma)))
    edges = (np.arange(-half, half + 2) - 0.5) / sigma
    profile = np.diff(special.ndtr(edges))
    psf = np.outer(profile, profile)
    return psf / psf.sum()


def disk_psf(radius):
    """Uniform disk (pillbox) of ``radius`` px, each pixel the area of the disk inside it.

    Examples
    --------
    >>> psf = disk_psf(1.0)
    >>> psf.shape, bool(np.allclose(psf, psf.T))
    ((3, 3), True)
    """
    half = int(np.floor(radius + 0.5))
    centres = np.arange(-half, half + 1)
    offsets = (np.arange(_DISK_SAMPLES) + 0.5) / _DISK_SAMPLES - 0.5
    x = centres[:, None] + offsets[None, :]  # (column, sample)
    chord = np.sqrt(np.clip(radius**2 - x**2, 0.0, None))
    top = np.minimum(centres[:, None, None] + 0.5, chord[None])
    bottom = np.maximum(centres[:, None, None] - 0.5, -chord[None])
    area = np.clip(top - bottom, 0.0, None).mean(axis=2)  # (row, column)
    area = 0.5 * (area + area.T)  # exact along rows, midpoint along columns: average both
    return _crop_to_support(area) / area.sum()


def _overlap_matrix(out_size, centre, cell_edges):
    """Length of overlap between each output pixel and each input cell along one axis."""
    px_lo = np.arange(out_size)[:, None] - centre - 0.5
    lo = np.maximum(px_lo, cell_edges[None, :-1])
    hi = np.minimum(px_lo + 1.0, cell_edges[None, 1:])
    return np.clip(hi - lo, 0.0, None)


def rescale_aperture(mask, diameter, *, size=None):
    """Render an aperture ``mask`` (or calibrated PSF) scaled to a blur of ``diameter`` px.

    The mask is taken as piecewise constant over a square of side ``diameter`` px (its larger
    side; the other in proportion), centred on the output, and each output pixel receives
    its integral over the pixel's square. Negative calibration values are set to 0.

    Examples
    --------
    >>> rescale_aperture(np.ones((2, 2)), 2.0, size=3)
    array([[0.0625, 0.125 , 0.0625],
           [0.125 , 0.25  , 0.125 ],
           [0.0625, 0.125 , 0.0625]])
    """
    mask = np.clip(np.asarray(mask, dtype=np.float64), 0.0, None)
    scale = diameter / max(mask.shape)
    extent = np.array(mask.shape) * scale
    if size is None:
        width = int(np.ceil(diameter - 1e-9))
        size = width + 1 - width % 2
    size = int(size)
    if diameter > size + 1e-9:
        raise ValueError(f"blur diameter {diameter:g} px does not fit a {size} x {size} PSF")
    centre = (size - 1) / 2
    rows = _overlap_matrix(size, centre, np.linspace(-extent[0] / 2, extent[0] / 2,
                                                     mask.shape[0] + 1))
    cols = _overlap_matrix(size, centre, np.linspace(-extent[1] / 2, extent[1] / 2,
                                                     mask.shape[1] + 1))
    psf = rows @ mask @ cols.T
    if not np.any(psf > 0):
        raise ValueError("the aperture mask is all zero once negative values are removed")
    return psf / psf.sum()


def thin_lens_blur_diameter(depth, *, focal_length, f_number, focus_distance, pixel_pitch):
    """Blur-circle diameter in pixels of a point at ``depth`` for a thin lens.

    ``c = (f / N) * f / (d_f - f) * |d - d_f| / d / pitch``, all lengths in metres.

    Parameters
    ----------
    depth : float or array_like
        Distance of the point, in m.
    focal_length, f_number, focus_distance, pixel_pitch : float
        Lens focal length (m), f-number, distance of the plane in focus (m) and pixel pitch (m).

    Returns
    -------
    float or ndarray
        Blur diameter in pixels.

    Examples
    --------
    >>> round(float(thin_lens_blur_diameter(3.8, focal_length=0.035, f_number=3.0,
    ...                                     focus_distance=1.9, pixel_pitch=5e-6)), 3)
    21.895
    """
    for name, value in (("focal_length", focal_length), ("f_number", f_number),
                        ("focus_distance", focus_distance), ("pixel_pitch", pixel_pitch)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be finite and positive, got {value!r}")
    if focus_distance <= focal_length:
        raise ValueError("focus_distance must exceed focal_length")
    depth = np.asarray(depth, dtype=np.float64)
    if np.any(~np.isfinite(depth)) or np.any(depth <= 0):
        raise ValueError("depth must be finite and positive")
    aperture = focal_length / f_number
    magnification = focal_length / (focus_distance - focal_length)
    diameter = aperture * magnification * np.abs(depth - focus_distance) / depth / pixel_pitch
    return diameter if diameter.ndim else float(diameter)


class PSFBank:
    """A finite bank of K candidate PSFs with a physical value each.

    Parameters
    ----------
    psfs : sequence of 2-D array_like
        The PSFs; sizes may differ. Each is normalised to sum 1.
    values : array_like of float, shape (K,), optional
        The physical meaning of each PSF (length in px, sigma in px, depth in m, ...).
        Defaults to ``0 .. K - 1``.
    unit : str, optional
        Unit of ``values``.
    name : str, optional
        A short name for the bank.
    descriptions : sequence of str, optional
        A label per PSF for plots (e.g. ``"box 3 px @ 90"``).
    families : sequence of str, optional
        The family of each PSF (e.g. ``"motion @ 90 deg"``): PSFs of one family differ by
        their value only, so their values order them. Default: one family, the bank's name.
    channel_psfs : sequence of C sequences of K 2-D array_like, optional
        A PSF per colour channel for each entry (a chromatic bank, see :meth:`chromatic`):
        the joint evidence of a colour image's channels (``identify(...,
        channels="joint")``) scores channel ``c`` with ``channel_psfs[c]``; ``psfs`` is what
        every grey reading uses (the luminance).

    Examples
    --------
    >>> bank = PSFBank.motion([1, 2, 3]) + PSFBank.motion([2, 3], angle=90)
    >>> len(bank), bank.values.tolist(), bank.unit
    (5, [1.0, 2.0, 3.0, 2.0, 3.0], 'px')
    >>> bank[4].shape
    (3, 1)
    >>> bank.families
    ('motion @ 0 deg', 'motion @ 0 deg', 'motion @ 0 deg', 'motion @ 90 deg', 'motion @ 90 deg')
    """

    def __init__(self, psfs, values=None, *, unit="", name="", descriptions=None,
                 families=None, channel_psfs=None):
        if isinstance(psfs, np.ndarray) and psfs.dtype != object and psfs.ndim == 2:
            psfs = [psfs]
        psfs = list(psfs)
        if not psfs:
            raise ValueError("a PSF bank needs at least one PSF")
        self._psfs = tuple(_as_psf(p, i) for i, p in enumerate(psfs))
        for p in self._psfs:
            p.flags.writeable = False
        if values is None:
            values = np.arange(len(psfs), dtype=np.float64)
        values = np.asarray(values)
        if values.dtype == object or not np.issubdtype(values.dtype, np.number) \
                or np.iscomplexobj(values):
            raise TypeError(f"values must be real numbers, got dtype {values.dtype}")
        values = values.astype(np.float64).ravel()
        if values.shape != (len(psfs),):
            raise ValueError(f"values has {values.size} entries for {len(psfs)} PSFs")
        if not np.all(np.isfinite(values)):
            raise ValueError("values must be finite")
        self.values = values
        self.values.flags.writeable = False
        self.unit = str(unit)
        self.name = str(name)
        if descriptions is None:
            descriptions = [f"{v:g} {self.unit}".strip() for v in values]
        if len(descriptions) != len(psfs):
            raise ValueError("descriptions must have one entry per PSF")
        self.descriptions = tuple(str(d) for d in descriptions)
        if families is None:
            families = [self.name or "psf"] * len(psfs)
        if len(families) != len(psfs):
            raise ValueError("families must have one entry per PSF")
        self.families = tuple(str(f) for f in families)
        self._channel_psfs = None if channel_psfs is None else _channel_psfs(channel_psfs,
                                                                            len(psfs))

    @property
    def psfs(self):
        """Tuple of the K normalised PSFs (read-only arrays)."""
        return self._psfs

    @property
    def channel_psfs(self):
        """The PSFs of each colour channel, C tuples of K (read-only), or None: a bank of
        one PSF for every channel."""
        return self._channel_psfs

    def channel_bank(self, channel):
        """The bank of one colour channel's PSFs (values, unit, names and families kept);
        the bank itself if it is not chromatic.

        Examples
        --------
        >>> bank = PSFBank.chromatic([PSFBank.gaussian([1, 2]), PSFBank.gaussian([2, 1])],
        ...                          values=[0.8, 1.6], unit="m")
        >>> bank.channel_bank(1)[0].shape, bank.channel_bank(1).values.tolist()
        ((17, 17), [0.8, 1.6])
        """
        if self._channel_psfs is None:
            return self
        return PSFBank(self._channel_psfs[channel], self.values, unit=self.unit,
                       name=self.name, descriptions=self.descriptions, families=self.families)

    def family_ranks(self):
        """Family index and rank by value within the family, of each PSF.

        Returns
        -------
        family, rank : ndarray of int, shape (K,)
            PSFs ``i`` and ``j`` are neighbours in their family when
            ``family[i] == family[j]`` and ``abs(rank[i] - rank[j]) == 1``.

        Examples
        --------
        >>> bank = PSFBank.motion([3, 1, 2]) + PSFBank.motion([2], angle=90)
        >>> [a.tolist() for a in bank.family_ranks()]
        [[0, 0, 0, 1], [2, 0, 1, 0]]
        """
        names = list(dict.fromkeys(self.families))
        family = np.array([names.index(f) for f in self.families])
        rank = np.empty(len(self), dtype=int)
        for f in range(len(names)):
            members = np.flatnonzero(family == f)
            rank[members[np.argsort(self.values[members], kind="stable")]] = np.arange(
                len(members))
        return family, rank

    def no_blur(self):
        """Indices of the bank's PSFs that are a unit impulse ("no blur").

        Returns
        -------
        tuple of int
            Empty where the bank has none; two where, say, two motion families both start
            at 1 px.

        Examples
        --------
        >>> PSFBank.motion([1, 2, 3]).no_blur(), PSFBank.gaussian([1.0, 2.0]).no_blur()
        ((0,), ())
        """
        return tuple(i for i, psf in enumerate(self._psfs) if psf.max() >= 1.0 - 1e-9)

    def __len__(self):
        return len(self._psfs)

    def __getitem__(self, index):
        return self._psfs[index]

    def __iter__(self):
        return iter(self._psfs)

    def __repr__(self):
        shapes = sorted({p.shape for p in self._psfs})
        channels = "" if self._channel_psfs is None else f", channels={len(self._channel_psfs)}"
        return (f"PSFBank(name={self.name!r}, K={len(self)}, unit={self.unit!r}, "
                f"values={self.values.min():g}..{self.values.max():g}, shapes={shapes}"
                f"{channels})")

    def __add__(self, other):
        if not isinstance(other, PSFBank):
            return NotImplemented
        if self.unit != other.unit:
            raise ValueError(f"cannot join banks in {self.unit!r} and {other.unit!r}")
        mine, theirs = self._channel_psfs, other.channel_psfs
        if (mine is None) != (theirs is None) or (mine is not None
                                                  and len(mine) != len(theirs)):
            raise ValueError("cannot join banks of different colour channels (a chromatic "
                             "bank joins only one with as many channels)")
        name = " + ".join(n for n in (self.name, other.name) if n)
        return PSFBank(self.psfs + other.psfs, np.concatenate([self.values, other.values]),
                       unit=self.unit, name=name,
                       descriptions=self.descriptions + other.descriptions,
                       families=self.families + other.families,
                       channel_psfs=None if mine is None else [
                           a + b for a, b in zip(mine, theirs, strict=True)])

    def __eq__(self, other):
        if not isinstance(other, PSFBank):
            return NotImplemented
        mine, theirs = self._channel_psfs, other.channel_psfs
        return (len(self) == len(other) and self.unit == other.unit
                and np.array_equal(self.values, other.values)
                and _same_psfs(self.psfs, other.psfs)
                and (mine is None) == (theirs is None)
                and (mine is None or (len(mine) == len(theirs) and all(
                    _same_psfs(a, b) for a, b in zip(mine, theirs, strict=True)))))

    __hash__ = None

    # -- constructors -----------------------------------------------------------------------

    @classmethod
    def from_arrays(cls, psfs, values=None, unit="", name=""):
        """Bank from arrays: a (K, h, w) array or a sequence of 2-D arrays of any sizes.

        Examples
        --------
        >>> PSFBank.from_arrays(np.ones((3, 5, 5)), values=[2.4, 2.5, 2.6], unit="m").unit
        'm'
        """
        psfs = np.asarray(psfs) if not isinstance(psfs, (list, tuple)) else psfs
        if isinstance(psfs, np.ndarray) and psfs.dtype != object:
            if psfs.ndim == 2:
                psfs = psfs[None]
            if psfs.ndim != 3:
                raise ValueError(f"psfs must be (K, h, w) or a list of 2-D arrays, got "
                                 f"shape {psfs.shape}")
        return cls(list(psfs), values, unit=unit, name=name)

    @classmethod
    def motion(cls, lengths, angle=0.0):
        """Linear motion blurs of the given ``lengths`` (px) at ``angle`` degrees.

        Examples
        --------
        >>> PSFBank.motion([1, 2.5, 4])[2]
        array([[0.25, 0.25, 0.25, 0.25]])
        """
        lengths = _positive_values(lengths, "motion lengths")
        if not np.isfinite(angle):
            raise ValueError(f"angle must be finite, got {angle!r}")
        name = f"motion @ {angle:g} deg"
        return cls([motion_psf(length, angle) for length in lengths], lengths, unit="px",
                   name=name, descriptions=[f"box {v:g} px @ {angle:g}" for v in lengths],
                   families=[name] * len(lengths))

    @classmethod
    def gaussian(cls, sigmas, *, truncate=4.0):
        """Gaussian blurs of standard deviations ``sigmas`` (px).

        Examples
        --------
        >>> [p.shape for p in PSFBank.gaussian([0.5, 1.0])]
        [(5, 5), (9, 9)]
        """
        sigmas = _positive_values(sigmas, "Gaussian sigmas")
        return cls([gaussian_psf(s, truncate=truncate) for s in sigmas], sigmas, unit="px",
                   name="gaussian", descriptions=[f"gaussian {s:g} px" for s in sigmas],
                   families=["gaussian"] * len(sigmas))

    @classmethod
    def disk(cls, radii):
        """Uniform disk (pillbox) blurs of the given ``radii`` (px).

        Examples
        --------
        >>> [p.shape for p in PSFBank.disk([1, 2])]
        [(3, 3), (5, 5)]
        """
        radii = _positive_values(radii, "disk radii")
        return cls([disk_psf(r) for r in radii], radii, unit="px", name="disk",
                   descriptions=[f"disk {r:g} px" for r in radii], families=["disk"] * len(radii))

    @classmethod
    def coded_aperture(cls, mask, diameters, size=None, values=None, unit=""):
        """An aperture mask or calibrated PSF rescaled to each blur diameter (px).

        Parameters
        ----------
        mask : 2-D array_like
            The aperture pattern or a calibrated PSF image.
        diameters : array_like of float
            Blur diameters in px (e.g. from :func:`thin_lens_blur_diameter`).
        size : int, optional
            Common side of the rendered PSFs; by default the smallest odd size that holds
            each diameter.
        values, unit : optional
            Physical values (e.g. depths) and their unit; default: the diameters in px.

        Examples
        --------
        >>> depths = np.arange(2.4, 3.85, 0.1)
        >>> diam = thin_lens_blur_diameter(depths, focal_length=0.035, f_number=3.2,
        ...                                focus_distance=1.9, pixel_pitch=5e-6)
        >>> bank = PSFBank.coded_aperture(np.eye(5), diam, size=21, values=depths, unit="m")
        >>> len(bank), bank[0].shape
        (15, (21, 21))
        """
        mask = np.asarray(mask, dtype=np.float64)
        if mask.ndim != 2 or mask.size == 0 or not np.all(np.isfinite(mask)):
            raise ValueError("mask must be a non-empty finite 2-D array")
        diameters = _positive_values(diameters, "blur diameters")
        if values is None:
            values, unit = diameters, unit or "px"
        psfs = [rescale_aperture(mask, d, size=size) for d in diameters]
        return cls(psfs, values, unit=unit, name="coded aperture")

    @classmethod
    def chromatic(cls, banks, *, values=None, unit="", name=None, weights=None):
        """A bank with one PSF per colour channel for each entry: lenses whose channels
        focus at different distances (chromatic aberration, which some depth-from-defocus
        cameras use on purpose), or any PSFs calibrated per channel.

        Parameters
        ----------
        banks : sequence of C PSFBank
            Channel ``c``'s K PSFs, in the order of the image's channels (red, green,
            blue).
        values : array_like of float, shape (K,), optional
            The physical meaning of each entry (a depth, say), with ``unit``. Default: the
            banks' own, which must then agree, with their units (the names and descriptions
            are the first's; ``unit`` is then not read).
        unit, name : str, optional
            Of ``values``; the bank's name (default: the first bank's, with "chromatic").
            The families are the banks' where they agree (so that a bank of disks or
            Gaussians keeps the defaults of :mod:`blurmap.eight_bit`), else one, ``name``.
        weights : sequence of C float, optional
            The luminance's weights of the channels, for the bank's own ``psfs``: the
            channels' PSFs mixed by them, centred, the PSF a neutral (grey) scene's
            luminance sees, which every grey reading uses (the texture test, the aperture
            evidence, the fitted scene blur, the luminance's map). Default: those of
            :func:`skimage.color.rgb2gray` for three channels, else equal.

        Returns
        -------
        PSFBank
            With ``channel_psfs``: a colour image identified with ``channels="joint"``
            scores each channel with its own PSFs (:mod:`blurmap.channels`).

        Raises
        ------
        ValueError
            Fewer than two banks, banks of different lengths, banks whose values, units or
            families differ with no ``values`` given, or weights that are not C positive
            finite numbers.

        Examples
        --------
        A lens whose red focuses farther than its blue, at two depths on either side of its
        focus: the green is blurred alike, the red and the blue not.

        >>> bank = PSFBank.chromatic([PSFBank.gaussian([2.0, 1.0]),
        ...                           PSFBank.gaussian([1.5, 1.5]),
        ...                           PSFBank.gaussian([1.0, 2.0])],
        ...                          values=[1.2, 2.5], unit="m")
        >>> len(bank.channel_psfs), bank.values.tolist(), bank[0].shape
        (3, [1.2, 2.5], (17, 17))
        """
        banks = list(banks)
        if len(banks) < 2 or not all(isinstance(b, PSFBank) for b in banks):
            raise ValueError("a chromatic bank needs a PSFBank per colour channel (two or "
                             "more)")
        first = banks[0]
        if any(len(b) != len(first) for b in banks):
            raise ValueError("the channels' banks must hold as many PSFs each")
        if any(b.channel_psfs is not None for b in banks):
            raise ValueError("a channel's bank must not itself be chromatic")
        name = f"{first.name} chromatic".strip() if name is None else str(name)
        same_families = all(b.families == first.families for b in banks[1:])
        if values is None:
            if any(b.unit != first.unit or not np.array_equal(b.values, first.values)
                   for b in banks[1:]) or not same_families:
                raise ValueError("the channels' banks differ in values, unit or families: "
                                 "give the entries' values")
            labels = {"unit": first.unit, "descriptions": first.descriptions,
                      "families": first.families}
            values = first.values
        else:
            labels = {"unit": unit,
                      "families": first.families if same_families else [name] * len(first)}
        weights = _channel_weights(weights, len(banks))
        mixed = [_mixture([b[k] for b in banks], weights) for k in range(len(first))]
        return cls(mixed, values, name=name, channel_psfs=[b.psfs for b in banks], **labels)

    @classmethod
    def from_spec(cls, spec):
        """Bank from a file path or a compact spec such as ``"box:1-10+box:2-10@90"``.

        Grammar: ``TERM ('+' TERM)*`` with ``TERM = FAMILY ':' RANGE ['@' ANGLE]``,
        ``FAMILY`` one of ``box`` (alias ``motion``), ``gaussian``, ``disk``, and ``RANGE``
        one number ``a``, a comma list ``a,b,c`` or ``a-b[:step]`` (inclusive, step 1 by
        default). ``@ANGLE`` (degrees, box only) sets the motion direction. A spec that names
        a ``.npz``, ``.tif``/``.tiff`` or ``.mat`` file loads that bank.

        Examples
        --------
        >>> PSFBank.from_spec("box:2-8:0.5").values[:3].tolist()
        [2.0, 2.5, 3.0]
        >>> len(PSFBank.from_spec("box:1-10+box:2-10@90"))
        19
        """
        if not isinstance(spec, (str, Path)):
            raise TypeError(f"a bank spec must be a string or path, got {type(spec).__name__}")
        text = str(spec).strip()
        if text.lower().endswith(BANK_SUFFIXES):
            return cls.load(text)
        terms = [_parse_term(term.strip()) for term in re.split(r"(?<![eE])\+", text)]
        if sum(len(t) for t in terms) > MOST_PSFS:
            raise ValueError(f"bank spec {text!r} makes more than {MOST_PSFS} PSFs")
        bank = terms[0]
        for term in terms[1:]:
            bank = bank + term
        return bank

    # -- files ------------------------------------------------------------------------------

    def save(self, path):
        """Write the bank to ``.npz`` (keys ``psfs``, ``values``, ``unit``, ``name``).

        ``psfs`` is a (K, h, w) array when all PSFs share a size, else an object array.

        Examples
        --------
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "bank.npz"
        >>> PSFBank.motion([1, 2]).save(path)
        >>> PSFBank.load(path).values.tolist()
        [1.0, 2.0]
        """
        from . import io

        io.write_npz(path, **io.bank_arrays(self))

    @classmethod
    def load(cls, path, *, key=None, allow_pickle=False):
        """Read a bank from ``.npz``, a multi-page TIFF stack or a MATLAB ``.mat`` file.

        A ``.mat`` file may hold a cell array of 2-D kernels or an ``h x w x K`` array;
        ``key`` names the variable when there are several.

        ``allow_pickle=True`` reads ``.npz`` banks of mixed PSF sizes written by blurmap
        0.1, which stored them as pickled objects. It is unsafe: unpickling runs whatever
        code the file names, so use it only on files you made yourself.

        Examples
        --------
        >>> from blurmap.datasets import coded_aperture_kernels_path
        >>> len(PSFBank.load(coded_aperture_kernels_path("recover_kernel.mat")))
        8
        """
        from . import io

        return cls(**io.read_bank(path, key=key, allow_pickle=allow_pickle))


_NUMBER = r"[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?"
_TERM = re.compile(rf"^(?P<family>[a-z]+):(?P<range>[^@]+?)(?:@(?P<angle>-?{_NUMBER}))?$")
_FAMILIES = {"box": "motion", "motion": "motion", "gaussian": "gaussian", "disk": "disk"}


def _parse_range(text, term):
    text = text.strip()
    if re.fullmatch(rf"{_NUMBER}(,{_NUMBER})*", text):
        values = [float(v) for v in text.split(",")]
        if len(values) > MOST_PSFS:
            raise ValueError(f"bank spec {term!r} lists more than {MOST_PSFS} PSFs")
        return values
    match = re.fullmatch(rf"(?P<a>{_NUMBER})-(?P<b>{_NUMBER})(?::(?P<step>{_NUMBER}))?", text)
    if not match:
        raise ValueError(f"bad range {text!r} in bank spec {term!r} (use a, a,b,c or a-b[:step])")
    a, b = float(match["a"]), float(match["b"])
    step = float(match["step"]) if match["step"] else 1.0
    if step <= 0 or b < a:
        raise ValueError(f"bad range {text!r} in bank spec {term!r}: need a <= b and step > 0")
    count = (b - a) / step + 1
    if count > MOST_PSFS:
        raise ValueError(f"range {text!r} in bank spec {term!r} makes {count:.3g} PSFs, more "
                         f"than {MOST_PSFS}")
    count = int(np.floor((b - a) / step + 1e-9)) + 1
    return np.round(a + step * np.arange(count), 10).tolist()


def _parse_term(term):
    match = _TERM.match(term)
    if not match or match["family"] not in _FAMILIES:
        raise ValueError(f"unknown bank spec {term!r}: expected FAMILY:RANGE[@ANGLE] with "
                         f"FAMILY in box, gaussian, disk (e.g. box:1-10@90), or a bank file")
    values = _parse_range(match["range"], term)
    family = _FAMILIES[match["family"]]
    if match["angle"] is not None and family != "motion":
        raise ValueError(f"an @ANGLE only applies to box (motion) blurs, in {term!r}")
    if family == "motion":
        return PSFBank.motion(values, angle=float(match["angle"] or 0.0))
    return getattr(PSFBank, family)(values)
