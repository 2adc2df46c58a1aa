"""Local smoothness: scene priors among which each patch takes the one that explains it best.

A stationary prior (the paper's, a scene blur, or a :class:`SceneSpectrum` measured on the
image's sharpest patches) holds one smoothness for the whole image. A static texture that is
smoother than that along one axis (fur, grain, soft stripes) then reads as a short motion
along it: the likelihood explains the missing fine detail by blur. :class:`LocalSmoothness`
adds members to the prior, each the base made smoother along the rows or the columns by a
power law, and lets every PSF take on each patch the member of highest likelihood less a
price. The price keeps the members for patches that need them; a power law has none of the
zeros of a motion's spectrum, so it stands in for a blur only in part.
"""

import hashlib
import numbers

import numpy as np

from .decomposition import ByToken, SceneSpectrum, check_scene_blur

SMOOTHNESS_EXPONENTS = (0.5, 1.0)
"""Exponents ``q`` of the power law of the smoother members, each along each axis."""
SMOOTHNESS_KNEE = 0.1
"""Frequency (cycles per px) from which a smoother member steepens the base's spectrum."""
SMOOTHNESS_PRICE = 45.0 / 624
"""Nats of log-likelihood per pixel difference that a member of exponent ``q`` costs, times
``q``: 45 nats on a 25 x 25 patch (624 differences), about 12 on the 13 x 13 windows of
:func:`blurmap.outlines.refine_outlines`. A rate, so that a
member wins where it explains more per pixel than it costs, whatever the window. Measured on
the Fig. 4 scene (``benchmarks/results/prior.md`` (e); scratch sweeps over four of its
backgrounds): 35 and 45 nats on a 25 x 25 patch meet the same ones, at 55 chelsea's static
fur reads as motion again on one seed (its lower object 0.66). A price per patch instead
(the same nats on every window) let brick's upper object dissolve into a smooth static
scene at 35 to 40 (IoU 0.66)."""
TABLE_NODES = 32
"""Nodes along each axis of the table of a scene blur's smoother members."""


class LocalSmoothness(ByToken):
    """A scene prior each patch may make smoother along its rows or its columns, at a price.

    The members are ``base`` and, for each axis and each exponent ``q`` of ``exponents``, the
    base's spectrum times ``((lambda(omega) + lambda_0) / lambda_0) ** -q`` in the
    frequency ``omega`` along that axis (``lambda(omega) = 4 sin^2(omega / 2)``, the
    eigenvalue of the first differences, and ``lambda_0`` its value at ``knee`` cycles per
    px): the coarse frequencies as in the base, the fine ones falling faster. Axis 0 first
    (a scene smoother down its columns: less vertical detail), then axis 1 (smoother along
    its rows). Only 2-D patches score the members: a patch of one row or one column, and
    the aperture's profiles, take the base. Scored under it (:func:`blurmap.scoring.score_grid`,
    ``identify(..., local_smoothness=True)``), every PSF takes on every patch the member that
    minimises ``log GL + 2 price q`` over alpha (eq. 3's profile likelihood,
    ``GL^(-(N-1)/2)``, less ``price (N - 1) q`` nats on a patch of ``N`` pixels): the
    smoothness fitted per patch jointly with alpha, exactly.

    Parameters
    ----------
    base : float or SceneSpectrum
        The prior of the image (a scene blur in px, or a spectrum).
    exponents : sequence of float, optional
        The exponents ``q`` (> 0) of the smoother members (default
        :data:`SMOOTHNESS_EXPONENTS`).
    price : float, optional
        Nats per pixel difference and unit of ``q`` (>= 0; default
        :data:`SMOOTHNESS_PRICE`, 45 nats on a 25 x 25 patch).
    knee : float, optional
        ``lambda_0``'s frequency, cycles per px in (0, 0.5) (default
        :data:`SMOOTHNESS_KNEE`).

    Attributes
    ----------
    base, exponents, price, knee
        As given (``exponents`` a tuple of floats).
    members : tuple
        The base, then a :class:`SceneSpectrum` per axis (0, then 1) and exponent.
    member_exponents : tuple of float
        ``q`` of each member (0 for the base).
    member_axes : tuple
        The axis each member is smoother along (None for the base).
    token : str
        A digest of the members and the price.

    Raises
    ------
    ValueError, TypeError
        A bad base, no exponent or one that is not positive, a negative price, a knee
        outside (0, 0.5).

    Examples
    --------
    >>> prior = LocalSmoothness(0.0)
    >>> len(prior.members), prior.member_exponents
    (5, (0.0, 0.5, 1.0, 0.5, 1.0))
    >>> rows = prior.members[2].at(np.array([0.1, 3.0]), np.array([0.0, 0.0]))
    >>> bool(rows[1] < 0.2 * rows[0])
    True
    """

    def __init__(self, base, *, exponents=SMOOTHNESS_EXPONENTS, price=SMOOTHNESS_PRICE,
                 knee=SMOOTHNESS_KNEE):
        if isinstance(base, LocalSmoothness):
            raise TypeError("base must be a scene blur or a SceneSpectrum, not a "
                            "LocalSmoothness")
        base = check_scene_blur(base)
        self.exponents = _checked_exponents(exponents)
        self.price = check_price(price)
        self.knee = _checked_number(knee, "knee", low=0.0, high=0.5, open_low=True)
        table = _table_of(base)
        smoother = [SceneSpectrum(table * _power_law(table.shape, axis, q, self.knee))
                    for axis in (0, 1) for q in self.exponents]
        axes = [axis for axis in (0, 1) for _ in self.exponents]
        self._set_members((base, *smoother), (0.0, *self.exponents * 2), (None, *axes))

    def _set_members(self, members, member_exponents, member_axes):
        self.members = tuple(members)
        self.base = self.members[0]
        self.member_exponents = tuple(float(q) for q in member_exponents)
        self.member_axes = tuple(member_axes)
        names = "".join(m.token if isinstance(m, SceneSpectrum) else repr(float(m))
                        for m in self.members)
        self.token = hashlib.sha256(
            f"{names}|{self.member_exponents}|{self.price!r}".encode()).hexdigest()[:16]

    def along(self, angle):
        """The prior of the profiles across ``angle`` (:mod:`blurmap.aperture`): the base's,
        read along them (:meth:`SceneSpectrum.along`). A profile has one axis, and a scene
        smoother along one axis than along the other needs two."""
        return self.base.along(angle) if isinstance(self.base, SceneSpectrum) else self.base

    def scored_on(self, prior_axes):
        """The indices of the members scored on patches whose prior acts along
        ``prior_axes`` (:func:`blurmap.engine.prior_axes`): all on 2-D patches, the base
        alone on a row or a column of pixels, where smoother along its one axis would be a
        blur along it (a motion's, but for the zeros of its spectrum)."""
        return list(range(len(self.members))) if len(prior_axes) == 2 else [0]

    def prices(self):
        """The price of each member in units of ``log GL`` (the same on every patch)."""
        return 2.0 * self.price * np.array(self.member_exponents)

    def __repr__(self):
        return (f"LocalSmoothness({self.base!r}, exponents={self.exponents}, "
                f"price={self.price}, knee={self.knee})")


def check_prior(scene_blur):
    """A :class:`LocalSmoothness` as it is, else :func:`check_scene_blur`'s answer."""
    return scene_blur if isinstance(scene_blur, LocalSmoothness) else check_scene_blur(scene_blur)


def check_price(price):
    """``price`` as a float, finite and >= 0 (nats per pixel difference), or a TypeError /
    ValueError."""
    return _checked_number(price, "price", low=0.0)


def _table_of(base):
    """The base's ratio ``r`` at the nodes of a SceneSpectrum table (a wide scene blur's
    kept above the smallest positive float)."""
    if isinstance(base, SceneSpectrum):
        return np.array(base.ratio)
    omega = np.pi * np.arange(TABLE_NODES) / TABLE_NODES
    table = np.exp(-base ** 2 * (omega[:, None] ** 2 + omega[None, :] ** 2))
    return np.maximum(table, np.finfo(np.float64).tiny)


def _power_law(shape, axis, exponent, knee):
    """``((lambda + lambda_0) / lambda_0) ** -q`` along ``axis`` of a table of ``shape``."""
    omega = np.pi * np.arange(shape[axis]) / shape[axis]
    floor = 4.0 * np.sin(np.pi * knee) ** 2
    factor = ((4.0 * np.sin(omega / 2) ** 2 + floor) / floor) ** -exponent
    return factor[:, None] if axis == 0 else factor[None, :]


def _checked_exponents(exponents):
    try:
        values = tuple(float(q) for q in exponents)
    except (TypeError, ValueError):
        raise TypeError(f"exponents must be a sequence of numbers, got {exponents!r:.60}"
                        ) from None
    if not values or not all(np.isfinite(q) and q > 0 for q in values):
        raise ValueError(f"exponents must be one or more positive numbers, got {exponents!r}")
    return values


def _checked_number(value, name, *, low, high=np.inf, open_low=False):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {value!r:.60}")
    value = float(value)
    above = value > low if open_low else value >= low
    if not (np.isfinite(value) and above and value < high):
        bounds = f"in ({low}, {high})" if np.isfinite(high) else f">= {low}"
        raise ValueError(f"{name} must be {bounds}, got {value!r}")
    return value
