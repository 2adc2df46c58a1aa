"""The off-line step (paper sec. 2.3): one decomposition per PSF and patch shape.

For a patch of N pixels, a PSF with "valid" convolution matrix ``H`` (N x M) and the Laplacian
``R = D^T D`` of the first-order differences on the scene grid, let ``Q`` be an orthonormal
basis of the complement of the constant vector and ``G = Q^T H R^+ H^T Q = V diag(g) V^T``.
:func:`decompose` returns ``g`` and ``U = Q V``: everything eq. (3) needs of the PSF.

The prior family. ``R^+`` is the covariance of the paper's prior (white first-order
differences), diagonal in the DCT-II basis of the scene grid with the spectrum ``1 / lambda``.
With a scene blur ``s`` (px) the spectrum is ``exp(-s^2 omega^2) / lambda``, ``omega`` the
frequency of each DCT mode: the scene is that random field seen through a Gaussian of
``s`` px, the blur a photograph carries at its sharpest (optics, sensor, demosaicing). It has
the same eigenbasis and null space (the constant), so everything else is unchanged and
exact; ``s = 0`` is the paper's prior. More generally a :class:`SceneSpectrum` gives the
ratio ``r(omega)`` of the scene's spectrum to ``1 / lambda`` at every frequency (the scene
blur's is ``exp(-s^2 omega^2)``): any stationary scene whose spectrum is symmetric in each
axis, in the same eigenbasis, for example one measured on the image's sharpest patches.
"""

import hashlib
import numbers
from dataclasses import dataclass

import numpy as np
from scipy import fft, linalg
from scipy.interpolate import RegularGridInterpolator

METHODS = ("exact", "fourier")


@dataclass(frozen=True)
class Decomposition:
    """What eq. (3) needs of one PSF for one patch shape.

    Attributes
    ----------
    g : ndarray, shape (N - 1,)
        Generalized eigenvalues ``c_i^2 / s_i^2``, ascending, clipped at 0.
    basis : ndarray, shape (N, N - 1)
        Orthonormal ``U``, orthogonal to the constant patch; ``z = y @ basis``.
    """

    g: np.ndarray
    basis: np.ndarray


class ByToken:
    """Equality and hash by ``token``, the digest of what a prior scores: two priors that
    score alike are one key of the decomposition cache."""

    def __eq__(self, other):
        if not isinstance(other, type(self)):
            return NotImplemented
        return self.token == other.token

    def __hash__(self):
        return hash(self.token)


class SceneSpectrum(ByToken):
    """A stationary scene prior: its spectrum relative to the paper's ``1 / lambda``.

    Parameters
    ----------
    ratio : array_like, 2-D, positive
        ``r`` at the frequencies ``omega_i = pi k_i / n_i`` (``k_i = 0 .. n_i - 1``, the
        DCT-II modes of an ``n_1 x n_2`` grid), rows then columns; read at other
        frequencies by bilinear interpolation of ``log r``, and beyond the last ones as at
        the last. Its scale is immaterial (alpha absorbs it). ``r`` of ones is the paper's
        prior. A 1-row or 1-column patch reads the first row (``omega_1 = 0``).

    Attributes
    ----------
    ratio : ndarray
        The table, read-only, divided by the power of two nearest its mean on the lowest
        frequencies (``k_1 + k_2 <= 2`` but not 0): exact, so a table read back from a file
        is the same prior.
    token : str
        A digest of the table: its name in the decomposition cache.

    Raises
    ------
    ValueError
        A table that is not 2-D of at least 2 x 2, or not finite and positive.

    Examples
    --------
    >>> flat = SceneSpectrum(np.full((5, 5), 4.0))
    >>> flat.at(np.array([0.1, 3.0]), np.array([2.0, 0.5])).tolist()
    [1.0, 1.0]
    >>> flat == SceneSpectrum(np.ones((5, 5)))
    True
    """

    def __init__(self, ratio):
        ratio = np.array(ratio, dtype=np.float64)
        if ratio.ndim != 2 or min(ratio.shape) < 2:
            raise ValueError(f"a scene spectrum must be a 2-D table of at least 2 x 2, got "
                             f"shape {ratio.shape}")
        if not np.all(np.isfinite(ratio)) or np.any(ratio <= 0):
            raise ValueError("a scene spectrum must be finite and positive")
        k1, k2 = np.indices(ratio.shape)
        low = (k1 + k2 <= 2) & (k1 + k2 > 0)
        self.ratio = ratio / 2.0 ** np.round(np.log2(ratio[low].mean()))
        self.ratio.flags.writeable = False
        self._nodes = tuple(np.pi * np.arange(n) / n for n in ratio.shape)
        self._interpolate = RegularGridInterpolator(self._nodes, np.log(self.ratio))
        self.token = hashlib.sha256(f"{ratio.shape}".encode() + self.ratio.tobytes()
                                    ).hexdigest()[:16]

    def at(self, omega_1, omega_2):
        """``r`` at frequencies along the rows and the columns.

        Parameters
        ----------
        omega_1, omega_2 : array_like
            rad per px, broadcast together; their signs do not matter (the prior is even).

        Returns
        -------
        ndarray
            ``r`` of their broadcast shape.
        """
        omega_1, omega_2 = np.broadcast_arrays(np.abs(omega_1), np.abs(omega_2))
        points = np.stack([np.minimum(omega_1, self._nodes[0][-1]),
                           np.minimum(omega_2, self._nodes[1][-1])], axis=-1)
        return np.exp(self._interpolate(points))

    def along(self, angle):
        """The spectrum of the profiles across ``angle`` (those of :mod:`blurmap.aperture`:
        pixels binned by ``i cos + j sin`` in steps of ``w = max(|cos|, |sin|)``), as a
        table whose first row a 1-row patch reads.

        A profile averages the scene along its edges: its spectrum is the scene's on the
        line of frequencies ``(omega / w) (|cos|, |sin|)``, ``omega`` per bin.

        Examples
        --------
        >>> table = np.outer(np.linspace(1, 2, 8), np.linspace(1, 0.1, 8))
        >>> rows, cols = SceneSpectrum(table).along(0.0), SceneSpectrum(table).along(np.pi / 2)
        >>> bool(rows.ratio[0, -1] > 1), bool(cols.ratio[0, -1] < 0.5)
        (True, True)
        """
        cos, sin = abs(np.cos(angle)), abs(np.sin(angle))
        step = max(cos, sin)
        n = max(self.ratio.shape)
        omega = np.pi * np.arange(n) / n
        line = self.at(omega * cos / step, omega * sin / step)
        return SceneSpectrum(np.vstack([line, line]))

    def __repr__(self):
        return f"SceneSpectrum({self.ratio.shape[0]} x {self.ratio.shape[1]}, {self.token})"


def profile_prior(scene_blur, angle):
    """The prior of the profiles across ``angle`` for the patches' ``scene_blur``: a scene
    blur as it is, a :class:`SceneSpectrum` (or a family of priors,
    :class:`blurmap.engine.LocalSmoothness`) read along the profiles
    (:meth:`SceneSpectrum.along`)."""
    return scene_blur if isinstance(scene_blur, numbers.Real) else scene_blur.along(angle)


def prior_axes(patch_shape):
    """Axes along which the prior penalises first-order differences.

    Both axes for a 2-D patch; along the patch only for a 1-row or 1-column patch.

    Examples
    --------
    >>> prior_axes((25, 25)), prior_axes((1, 45)), prior_axes((45, 1))
    ((0, 1), (1,), (0,))
    """
    n1, n2 = patch_shape
    if n1 == 1:
        return (1,)
    if n2 == 1:
        return (0,)
    return (0, 1)


def valid_convolution_matrix(psf, patch_shape):
    """Matrix ``H`` (N x M) of the "valid" convolution of the scene grid by ``psf``.

    The scene grid is ``(n1 + p1 - 1) x (n2 + p2 - 1)``; rows and columns are in
    lexicographic (C) order, so ``H @ x.ravel()`` equals
    ``scipy.signal.convolve2d(x, psf, mode="valid").ravel()``.

    Examples
    --------
    >>> valid_convolution_matrix(np.array([[0.25, 0.75]]), (1, 2))
    array([[0.75, 0.25, 0.  ],
           [0.  , 0.75, 0.25]])
    """
    n1, n2 = patch_shape
    p1, p2 = psf.shape
    m2 = n2 + p2 - 1
    flipped = psf[::-1, ::-1]
    rows = np.arange(n1 * n2)
    row_of, col_of = np.divmod(rows, n2)
    matrix = np.zeros((n1 * n2, (n1 + p1 - 1) * m2))
    for a in range(p1):
        for b in range(p2):
            matrix[rows, (row_of + a) * m2 + col_of + b] += flipped[a, b]
    return matrix


def laplacian_eigenvalues(grid_shape, axes=(0, 1), periodic=False):
    """Eigenvalues of the grid Laplacian ``D^T D`` (first differences along ``axes``) in
    its DCT-II (Neumann) or DFT (periodic) basis, one per mode of ``grid_shape``.

    Examples
    --------
    >>> laplacian_eigenvalues((1, 4), axes=(1,)).round(3).tolist()
    [[0.0, 0.586, 2.0, 3.414]]
    """
    eig = np.zeros(grid_shape)
    for axis in axes:
        m = grid_shape[axis]
        k = np.arange(m)
        step = 2 * np.pi * k / m if periodic else np.pi * k / m
        shape = [1, 1]
        shape[axis] = m
        eig = eig + (2.0 - 2.0 * np.cos(step)).reshape(shape)
    return eig


def _prior_spectrum(grid_shape, axes, periodic, scene_blur):
    """The prior covariance in the grid's DCT-II (or DFT) basis: ``exp(-s^2 omega^2) / lambda``
    (or ``r(omega) / lambda``) off the null space, 0 on it."""
    spectrum = _pseudo_inverse(laplacian_eigenvalues(grid_shape, axes, periodic), axes)
    if isinstance(scene_blur, SceneSpectrum):
        omega = [_frequencies(grid_shape, axis, periodic) if axis in axes else np.zeros(1)
                 for axis in (0, 1)]
        return spectrum * scene_blur.at(omega[0][:, None], omega[1][None, :])
    if scene_blur > 0:
        spectrum = spectrum * np.exp(-scene_blur ** 2 * _squared_frequencies(grid_shape, axes,
                                                                            periodic))
    return spectrum


def _frequencies(grid_shape, axis, periodic):
    """``|omega|`` (rad per px) of the basis modes along ``axis``; the DFT's folded into
    [0, pi]."""
    m = grid_shape[axis]
    k = np.arange(m)
    return 2 * np.pi * np.minimum(k, m - k) / m if periodic else np.pi * k / m


def _squared_frequencies(grid_shape, axes, periodic):
    """``omega^2`` (rad^2 per px^2, summed over the prior axes) of each basis mode."""
    squared = np.zeros(grid_shape)
    for axis in axes:
        shape = [1, 1]
        shape[axis] = grid_shape[axis]
        squared = squared + (_frequencies(grid_shape, axis, periodic) ** 2).reshape(shape)
    return squared


def _pseudo_inverse(eigenvalues, axes):
    """``1 / lambda`` off the null space (all frequencies 0 along the prior axes), else 0."""
    null = np.ones(eigenvalues.shape, dtype=bool)
    for axis in axes:
        index = np.arange(eigenvalues.shape[axis])
        shape = [1, 1]
        shape[axis] = -1
        null = null & (index.reshape(shape) == 0)
    inverse = np.zeros_like(eigenvalues)
    inverse[~null] = 1.0 / eigenvalues[~null]
    return inverse


def _exact_prior_covariance(psf, patch_shape, scene_blur):
    """``H C H^T`` (N x N) under the valid model, ``C`` the prior covariance (``R^+`` for
    the paper's prior): C costs one DCT per unit vector."""
    spectra, weights = _rows_in_prior_basis(psf, patch_shape, scene_blur)
    return (spectra * weights) @ spectra.T


def _rows_in_prior_basis(psf, patch_shape, scene_blur):
    """The rows of ``H`` (N x M) in the scene grid's DCT basis, and the prior's variance of
    each basis mode: ``H C H^T = (rows * variances) @ rows.T``."""
    axes = prior_axes(patch_shape)
    grid_shape = (patch_shape[0] + psf.shape[0] - 1, patch_shape[1] + psf.shape[1] - 1)
    adjoint = valid_convolution_matrix(psf, patch_shape).reshape(-1, *grid_shape)
    spectra = fft.dctn(adjoint, type=2, norm="ortho", axes=[a + 1 for a in axes])
    return (spectra.reshape(len(adjoint), -1),
            _prior_spectrum(grid_shape, axes, False, scene_blur).ravel())


def _decomposition_of(covariance):
    """``g`` and ``U`` of ``H C H^T`` (N x N): its eigen-decomposition on the complement of
    the constant."""
    g, vectors = linalg.eigh(_deflate_constant(covariance), overwrite_a=True,
                             check_finite=False, driver="evd")
    return Decomposition(g=np.clip(g, 0.0, None), basis=_complement_times(vectors))


def _wrap_onto(psf, shape):
    """The PSF summed modulo ``shape``: its circulant action on a periodic patch."""
    wrapped = np.zeros(shape)
    rows, cols = np.indices(psf.shape)
    np.add.at(wrapped, (rows % shape[0], cols % shape[1]), psf)
    return wrapped


def _periodic_prior_covariance(psf, patch_shape, scene_blur):
    """``H C H^T`` (N x N) under the circulant model of the patch (paper's Fourier route)."""
    axes = prior_axes(patch_shape)
    transfer = np.abs(fft.fft2(_wrap_onto(psf, patch_shape))) ** 2
    weights = _prior_spectrum(patch_shape, axes, True, scene_blur)
    kernel = fft.ifft2(transfer * weights).real
    rows, cols = np.divmod(np.arange(patch_shape[0] * patch_shape[1]), patch_shape[1])
    return kernel[(rows[None, :] - rows[:, None]) % patch_shape[0],
                  (cols[None, :] - cols[:, None]) % patch_shape[1]]


def _householder_vector(n):
    """``u`` with ``P = I - 2 u u^T / (u^T u)`` sending e_0 to the unit constant vector."""
    u = np.full(n, -1.0 / np.sqrt(n))
    u[0] += 1.0
    return u, 2.0 / (u @ u)


def _deflate_constant(covariance):
    """``Q^T C Q`` for the Householder basis ``Q = P[:, 1:]`` of the complement of ``1``.

    The constant direction is removed exactly, never searched for among eigenvectors: for
    smooth PSFs many eigenvalues are close to 0 and their eigenvectors mix with it. ``P C P``
    is formed by rank-one updates, O(N^2).
    """
    u, beta = _householder_vector(len(covariance))
    v = beta * (covariance @ u)
    v -= (0.5 * beta * (u @ v)) * u
    reflected = covariance - np.outer(u, v) - np.outer(v, u)
    return reflected[1:, 1:]


def _complement_times(vectors):
    """``Q @ vectors`` for ``Q = P[:, 1:]``, without forming ``Q``."""
    u, beta = _householder_vector(len(vectors) + 1)
    padded = np.vstack([np.zeros((1, vectors.shape[1])), vectors])
    return padded - np.outer(u, beta * (u[1:] @ vectors))


def decompose_layers(psfs, layers, *, scene_blur=0.0):
    """Decompositions of patches whose pixels see different PSFs of one scene (exact).

    Pixel ``i`` of the patch is the valid convolution of the scene by ``psfs[layers[i]]``:
    a patch across the outline of a moving object over a static background, with the PSFs
    aligned as :func:`blurmap.simulation.blur` centres them. Eq. (3) holds as it is, with
    the rows of ``H`` taken from each pixel's PSF; the scene grid is that of the largest PSF
    along each axis, so a patch of one layer scores as the same PSF with that margin of
    unseen scene (close to, not equal to, :func:`decompose`'s own grid).

    Parameters
    ----------
    psfs : sequence of ndarray
        The PSFs of the layers.
    layers : ndarray of int, shape (n1, n2) or (S, n1, n2)
        The layer of each pixel of the patch, for one patch split or ``S`` of them.
    scene_blur : float or SceneSpectrum, optional
        As in :func:`decompose`.

    Returns
    -------
    list of Decomposition
        One per split (a list of one for a 2-D ``layers``).

    Examples
    --------
    A row of eight pixels, sharp on the left, blurred by a 3 px motion on the right:

    >>> impulse, motion = np.ones((1, 1)), np.ones((1, 3)) / 3
    >>> d, = decompose_layers([impulse, motion], np.array([[0, 0, 0, 0, 1, 1, 1, 1]]))
    >>> d.basis.shape, bool(np.allclose(d.basis.sum(axis=0), 0))
    ((8, 7), True)
    """
    psfs = [np.asarray(psf, dtype=np.float64) for psf in psfs]
    if not psfs or any(psf.ndim != 2 for psf in psfs):
        raise ValueError("psfs must be one or more 2-D arrays")
    layers = np.asarray(layers)
    if layers.ndim not in (2, 3) or not np.issubdtype(layers.dtype, np.integer):
        raise ValueError(f"layers must be a 2-D or 3-D array of integers, got "
                         f"{layers.ndim}-D {layers.dtype}")
    splits = layers[None] if layers.ndim == 2 else layers
    patch_shape = splits.shape[1:]
    if splits.min() < 0 or splits.max() >= len(psfs):
        raise ValueError(f"layers must be in 0..{len(psfs) - 1}")
    scene_blur = check_scene_blur(scene_blur)
    frame = tuple(max(psf.shape[axis] for psf in psfs) for axis in (0, 1))
    found = [_rows_in_prior_basis(_in_frame(psf, frame), patch_shape, scene_blur)
             for psf in psfs]
    spectra, weights = np.stack([rows for rows, _ in found]), found[0][1]
    pixels = np.arange(patch_shape[0] * patch_shape[1])
    out = []
    for split in splits:
        rows = spectra[split.ravel(), pixels]
        out.append(_decomposition_of((rows * weights) @ rows.T))
    return out


def _in_frame(psf, frame):
    """``psf`` zero-padded to ``frame``, its anchor (the sample that
    :func:`blurmap.simulation.blur` lays on the output pixel) on the frame's."""
    def anchor(size):
        return size - 1 - (size - 1) // 2
    framed = np.zeros(frame)
    top, left = (anchor(f) - anchor(p) for f, p in zip(frame, psf.shape, strict=True))
    framed[top:top + psf.shape[0], left:left + psf.shape[1]] = psf
    return framed


def check_scene_blur(scene_blur):
    """``scene_blur`` as a float, finite and non-negative (px), or a ValueError; a
    :class:`SceneSpectrum` as it is."""
    if isinstance(scene_blur, SceneSpectrum):
        return scene_blur
    if isinstance(scene_blur, (bool, np.bool_)):
        raise TypeError(f"scene_blur must be a number of px, got {scene_blur!r}")
    try:
        value = float(scene_blur)
    except (TypeError, ValueError):
        raise TypeError(f"scene_blur must be a number of px, got {scene_blur!r:.60}") from None
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"scene_blur must be finite and >= 0 px, got {scene_blur!r}")
    return value


def decompose(psf, patch_shape, *, method="exact", scene_blur=0.0):
    """Decompose one PSF for one patch shape: the off-line step of the paper (sec. 2.3).

    Parameters
    ----------
    psf : ndarray, shape (p1, p2)
        The PSF, of any size (it may be larger than the patch).
    patch_shape : tuple of int
        ``(n1, n2)``, with ``n1 * n2 >= 2``.
    method : {"exact", "fourier"}, optional
        "exact": valid convolution, the prior on the whole enlarged scene grid, no
        boundary assumption (the paper's GSVD route). "fourier": the same criterion under a
        periodic (circulant) model of the patch, as the paper's comparison.
    scene_blur : float or SceneSpectrum, optional
        The prior's scene blur ``s`` in px, or its whole spectrum (see the module's notes);
        0, the default, is the paper's prior.

    Returns
    -------
    Decomposition
        ``g`` and ``basis`` such that ``z = y @ basis`` and ``w = alpha / (alpha + g)``.

    Examples
    --------
    >>> d = decompose(np.ones((1, 3)) / 3, (1, 8))
    >>> d.basis.shape, bool(np.allclose(d.basis.sum(axis=0), 0))
    ((8, 7), True)
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    psf = np.asarray(psf, dtype=np.float64)
    scene_blur = check_scene_blur(scene_blur)
    if method == "exact":
        covariance = _exact_prior_covariance(psf, patch_shape, scene_blur)
    else:
        covariance = _periodic_prior_covariance(psf, patch_shape, scene_blur)
    return _decomposition_of(covariance)
