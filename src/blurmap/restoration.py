"""Restoration: spatially varying deblurring, and all-in-focus images, from an identified map.

Each label ``k`` of the map stands for one PSF ``h_k`` and the fitted ``alpha_k`` and noise
level of its patches. The image is restored with each PSF by the MAP estimate under a prior
on the scene's gradients (:func:`map_deconvolution`)::

    method="gaussian":  x_k = argmin 1/2 ||y - H_k x||^2 + alpha_k / 2 ||D x||^2
    method="sparse":    x_k = argmin 1/2 ||y - H_k x||^2 + tau_k ||D x||_1

``H_k`` is the *valid* convolution of the model (the scene is larger than the image by the
PSF's size minus one, so there is no boundary assumption and nothing wraps around), ``D``
the horizontal and vertical first differences. The first is the criterion's own prior; the
second an anisotropic total variation whose Laplace law has the variance of that Gaussian,
``tau = sqrt(2) sigma_b sqrt(alpha)``, solved by half-quadratic splitting (Krishnan and
Fergus 2009). Both normal equations are solved by conjugate gradients preconditioned by
their circulant approximation.

The weight ``alpha_k`` is chosen per label on windows around the label's patches
(:func:`gcv_alpha`): generalized cross-validation (Golub, Heath and Wahba 1979) estimates
the noise ``sigma_b``, under a floor on that noise (:func:`noise_floor`) that
keeps a PSF the region was not blurred by from being inverted without limit, and alpha then
by the discrepancy principle at that noise. The alpha that identification fits on each
patch is a poor restoration weight: with the true PSF of a moving textured patch it
often sits near the low end of its range (the data explained with almost no noise), and the
median over a region under-regularises by 10 to 100 times
(``benchmarks/results/restoration.md``); ``alpha="fitted"`` uses it all the same.

The restorations are blended by a partition of unity over the patch grid
(:func:`label_weights`): each label's indicator, interpolated bilinearly between the patch
centres, so that the weights sum to 1 at every pixel, a boundary between two labels fades
over one grid step, and a uniformly blurred image comes back the same whatever the grid.
Each label's restoration is computed on the bounding box of its weights only, with a margin,
from the data of its own region (the other pixels weigh a tenth in its data term: blurred
otherwise, they would ring through it). A region without blur (a one-pixel PSF) is kept as
it is.
"""

import numpy as np
from scipy import ndimage, signal
from scipy.sparse.linalg import LinearOperator, cg

from .channels import channel_banks
from .checks import as_float_channels, as_float_image, check_choice, check_count, check_real
from .grid import PatchGrid

METHODS = ("gaussian", "sparse")
CG_TOLERANCE = 1e-5
"""Relative residual at which the conjugate gradients stop."""
CG_ITERATIONS = 200
SPLITTING_STEPS = 8
"""Half-quadratic splitting: the weight ``beta`` of ``||D x - w||^2`` grows from alpha by
``2 sqrt(2)`` per step (Krishnan and Fergus's schedule), to about 1400 alpha."""
SPLITTING_GROWTH = 2 * np.sqrt(2)
DATA_WEIGHT_FLOOR = 0.1
"""Least weight of a pixel in a label's data term: the other regions' pixels count a tenth
(their data, blurred otherwise, ring ten times less), which keeps the conjugate gradients
well conditioned where the label's own pixels end."""
MARGIN_PSFS = 2
"""Each label's box reaches this many PSF sizes (plus 8 px) beyond its weights."""


def deblur(image, bmap, *, method="sparse", channel_axis=None, alpha="gcv"):
    """The sharp image under the identified map: each region restored with its PSF.

    Parameters
    ----------
    image : array_like
        The image the map was identified on (``bmap.image_shape``), grey or colour with
        ``channel_axis``; integers are scaled to [0, 1].
    bmap : BlurMap
        From :func:`blurmap.identify` (patches not estimated take the label of the nearest
        estimated patch) or :func:`blurmap.regularize` (complete).
    method : {"sparse", "gaussian"}, optional
        The prior of the restoration, see the module's notes: a total variation (the
        default) or the criterion's Gaussian prior on the gradients (linear, about 4 times
        faster). On the simulated scenes of ``benchmarks/restoration.py`` the total variation
        gains 1.5 dB over the blurred images where the Gaussian prior gains 0.3 dB: with
        wide defocus at low noise, the Gaussian prior's alpha that fits the noise leaves
        ringing that costs it up to 6 dB.
    channel_axis : int, optional
        Axis of the colour channels: each is restored with the map's PSFs (each with its
        own where the bank is chromatic, :meth:`blurmap.PSFBank.chromatic`).
    alpha : "gcv", "fitted" or float, optional
        The weight of the prior per label: ``"gcv"`` (the default) the discrepancy
        principle at the noise level that generalized cross-validation finds on windows
        around the label's patches (:func:`gcv_alpha`); ``"fitted"`` the median of the
        alpha fitted on the label's patches (:func:`label_parameters`; it under-regularises,
        see the module's notes); a number for every label.

    Returns
    -------
    ndarray of float64, the shape of ``image``
        Not clipped: a restoration may overshoot [0, 1] near strong edges.

    Raises
    ------
    TypeError
        ``bmap`` is not a BlurMap.
    ValueError
        An image of another shape than the map's, a map with no estimated patch, an unknown
        method, an alpha that is not "gcv", "fitted" or a positive number, a colour image
        of another number of channels than the map's chromatic bank.

    Notes
    -----
    Pixels that no patch covers (the margins of the grid) take the label of the nearest
    patch. The ``scene_blur`` of the map's prior is not used: the restoration is the scene
    at the pixel scale. Cost per label: the conjugate gradients on its box, about 20 to 60
    iterations of two FFT convolutions ("sparse": 9 such solves, warm-started).

    References
    ----------
    D. Krishnan and R. Fergus, "Fast image deconvolution using hyper-Laplacian priors",
    NIPS 2009.

    Examples
    --------
    >>> from blurmap import PSFBank, identify, simulate
    >>> from skimage import data
    >>> scene = data.camera()[::8, ::8] / 255.0
    >>> bank = PSFBank.motion([1, 5])
    >>> blurred, _ = simulate(scene, bank, layout="uniform:1", noise=0.005, seed=0)
    >>> bmap = identify(blurred, bank, patch=(1, 31), cache=False)
    >>> sharp = deblur(blurred, bmap)
    >>> sharp.shape == blurred.shape
    True
    >>> bool(np.mean((sharp - scene) ** 2) < np.mean((blurred - scene) ** 2))
    True
    """
    from .maps import BlurMap  # maps does not import restoration

    if not isinstance(bmap, BlurMap):
        raise TypeError(f"bmap must be a BlurMap, got {type(bmap).__name__}")
    check_choice(method, "method", METHODS)
    _check_alpha(alpha)
    channels = (as_float_channels(image, channel_axis=channel_axis) if channel_axis is not None
                else [as_float_image(image)])
    if channels[0].shape != bmap.image_shape:
        raise ValueError(f"image of shape {channels[0].shape} is not the map's "
                         f"{bmap.image_shape}")
    labels = complete_labels(bmap)
    fitted = label_parameters(bmap, labels) if alpha == "fitted" else None
    floor = noise_floor(bmap) if alpha == "gcv" else None
    weights = label_weights(bmap.grid, labels)
    restored = [np.zeros(bmap.image_shape) for _ in channels]
    banks = channel_banks(bmap.bank, len(channels)) if channel_axis is not None else [bmap.bank]
    for k, weight in weights.items():
        for out, channel, bank in zip(restored, channels, banks, strict=True):
            psf = bank[k]
            box = _box(weight > 0, psf.shape, bmap.image_shape)
            if psf.size == 1:  # no blur: nothing to restore, the pixels are kept
                out += weight * channel
                continue
            if alpha == "fitted":
                label_alpha, noise = fitted[k]["alpha"], fitted[k]["noise_sigma"]
            elif alpha == "gcv":
                own = region_windows(channel, bmap.grid, labels == k, psf.shape)
                label_alpha, noise = gcv_alpha(own, psf, min_noise=floor)
            else:  # the noise level only weighs the total variation
                label_alpha, noise = float(alpha), 0.0
                if method == "sparse":
                    own = region_windows(channel, bmap.grid, labels == k, psf.shape)
                    noise = gcv_alpha(own, psf, alphas=[label_alpha])[1]
            out[box] += weight[box] * map_deconvolution(
                np.asarray(channel[box], dtype=np.float64), psf, alpha=label_alpha,
                method=method, tau=np.sqrt(2.0 * label_alpha) * noise,
                data_weight=np.maximum(weight[box], DATA_WEIGHT_FLOOR))
    if channel_axis is None:
        return restored[0]
    return np.moveaxis(np.stack(restored, axis=-1), -1, channel_axis)


def map_deconvolution(image, psf, *, alpha, method="gaussian", tau=None, data_weight=None,
                      iterations=CG_ITERATIONS, tol=CG_TOLERANCE):
    """The MAP restoration of an image blurred by one PSF, with valid boundaries.

    Parameters
    ----------
    image : ndarray, 2-D float
    psf : ndarray, 2-D
    alpha : float
        Weight of the Gaussian prior ``||D x||^2`` (the criterion's ``alpha``); for
        ``"sparse"``, the first weight of the splitting.
    method : {"gaussian", "sparse"}, optional
    tau : float, optional
        Weight of ``||D x||_1`` for ``"sparse"`` (required there).
    data_weight : ndarray, the image's shape, optional
        Weights in [0, 1] of the pixels in the data term, ``||W^(1/2) (y - H x)||^2``:
        :func:`deblur` restores each region from its own pixels only, so that the pixels
        blurred otherwise (whose data no scene blurred by ``psf`` explains) do not ring
        through it. Default: every pixel.
    iterations : int, optional
        Most conjugate-gradient iterations per solve.
    tol : float, optional
        Their relative residual.

    Returns
    -------
    ndarray, the image's shape
        The scene ``x`` (larger than the image by the PSF's size minus one) cropped to the
        image, aligned as :func:`blurmap.simulation.blur` aligns its PSFs.

    Examples
    --------
    >>> from blurmap.bank import motion_psf
    >>> from blurmap.simulation import blur
    >>> scene = np.random.default_rng(0).random((20, 30))
    >>> blurred = blur(scene, motion_psf(5))
    >>> sharp = map_deconvolution(blurred, motion_psf(5), alpha=1e-4)
    >>> float(np.mean((sharp - scene) ** 2) / np.mean((blurred - scene) ** 2)) < 0.2
    True
    """
    image = np.asarray(image, dtype=np.float64)
    psf = np.asarray(psf, dtype=np.float64)
    check_choice(method, "method", METHODS)
    check_count(iterations, "iterations", minimum=1)
    if method == "sparse" and (tau is None or not tau > 0):
        raise ValueError(f"method='sparse' needs a positive tau, got {tau!r}")
    problem = _ValidProblem(image, psf, data_weight)
    data = problem.adjoint(problem.weighted(image))
    x = problem.solve(alpha, data, problem.initial(), iterations, tol)
    if method == "sparse":
        beta = alpha
        for _ in range(SPLITTING_STEPS):
            beta *= SPLITTING_GROWTH
            w = [_soft(g, tau / beta) for g in _gradients(x)]
            x = problem.solve(beta, data + beta * _divergence(*w, x.shape), x, iterations,
                              tol)
    return problem.crop(x)


def gcv_alpha(image, psf, *, alphas=None, min_noise=None):
    """The weight ``alpha`` of the Gaussian prior for a region: the noise level by generalized
    cross-validation, then the discrepancy principle.

    Parameters
    ----------
    image : ndarray, 2-D float, or a stack of them (n, rows, cols)
        A region blurred by ``psf``, or windows of it (their spectra are pooled).
    psf : ndarray, 2-D
    alphas : sequence of float, optional
        Candidates; default 10^-8 to 10 by 8 per decade.
    min_noise : float, optional
        A floor on the noise level. With a PSF the region was not blurred by (a mislabelled
        patch), GCV fits the data exactly by a vanishing alpha and implies no noise, which
        would blow up the frequencies the PSF removes; the floor stops it.

    Returns
    -------
    alpha, noise_sigma : float
        ``noise_sigma``: the noise level ``sqrt(||(I - A) y||^2 / tr(I - A))`` at the
        minimiser of ``GCV(alpha) = N ||(I - A) y||^2 / tr(I - A)^2`` (``A`` the influence
        matrix of the restoration), or ``min_noise`` if larger; ``alpha``: the least
        candidate whose residual ``||(I - A) y||^2 / N`` reaches ``noise_sigma^2`` (the
        discrepancy principle, Morozov 1966). GCV's own minimiser predicts the data well but
        restores wide blurs poorly (sigma 3.5 px defocus: 9 dB, against 18.6 dB from the
        discrepancy at its noise level, on the Gaussian stripes of
        ``benchmarks/restoration.py``).

    Notes
    -----
    ``A = H (H^T H + alpha D^T D)^-1 H^T`` is evaluated in its circulant approximation on
    the region extended by its mirror image (so that the borders do not wrap around): in
    the Fourier domain ``1 - A`` is ``alpha |D|^2 / (|H|^2 + alpha |D|^2)``.

    References
    ----------
    G. H. Golub, M. Heath and G. Wahba, "Generalized cross-validation as a method for
    choosing a good ridge parameter", Technometrics 21(2), 1979. V. A. Morozov, "On the
    solution of functional equations by the method of regularization", Soviet Math.
    Dokl. 7, 1966.

    Examples
    --------
    >>> from blurmap.bank import gaussian_psf
    >>> from blurmap.simulation import blur
    >>> rng = np.random.default_rng(0)
    >>> scene = np.cumsum(rng.standard_normal((64, 64)), axis=1) / 20
    >>> blurred = blur(scene, gaussian_psf(1.5)) + 0.01 * rng.standard_normal(scene.shape)
    >>> alpha, noise = gcv_alpha(blurred, gaussian_psf(1.5))
    >>> bool(0.005 < noise < 0.02)
    True
    """
    image = np.asarray(image, dtype=np.float64)
    windows = image[None] if image.ndim == 2 else image
    psf = np.asarray(psf, dtype=np.float64)
    rows, cols = windows.shape[1:]
    mirrored = np.pad(windows, ((0, 0), (0, rows), (0, cols)), mode="symmetric")
    shape = mirrored.shape[1:]
    data_power = np.mean(np.abs(np.fft.rfft2(mirrored)) ** 2, axis=0)
    psf_power = np.abs(np.fft.rfft2(psf, shape)) ** 2
    difference_power = _difference_power(shape)
    count = np.full(psf_power.shape, 2.0)  # the half-spectrum's columns stand for two
    count[:, 0] = 1.0
    if shape[1] % 2 == 0:
        count[:, -1] = 1.0
    candidates = np.logspace(-8, 1, 73) if alphas is None else np.asarray(alphas, float)
    scores, noises, residuals = [], [], []
    for alpha in candidates:
        keep = alpha * difference_power / (psf_power + alpha * difference_power)
        residual = np.sum(count * keep ** 2 * data_power) / (shape[0] * shape[1])
        trace = np.sum(count * keep)
        scores.append(residual / trace ** 2)
        noises.append(np.sqrt(residual / trace))
        residuals.append(residual / (shape[0] * shape[1]))
    best = int(np.argmin(scores))
    noise = noises[best] if min_noise is None else max(noises[best], min_noise)
    # the discrepancy principle at that noise: the least alpha whose residual reaches it
    enough = np.flatnonzero(np.asarray(residuals) >= noise ** 2)
    best = int(enough[0]) if enough.size else len(candidates) - 1
    return float(candidates[best]), float(noise)


WINDOW_PSFS = 3
"""Windows for the choice of alpha: at least this many PSF sizes across (and the patch)."""
MAX_WINDOWS = 256


def region_windows(image, grid, where, psf_shape):
    """Square windows of ``image`` centred on the patches ``where`` of the grid (at most
    :data:`MAX_WINDOWS`, evenly chosen), of the patch's larger side or
    :data:`WINDOW_PSFS` PSF sizes, whichever is larger, inside the image: (n, side, side)."""
    side = min(max(max(grid.patch), WINDOW_PSFS * max(psf_shape), 8), *grid.image_shape)
    centre_rows, centre_cols = grid.centres()
    rows, cols = np.nonzero(where)
    chosen = np.unique(np.linspace(0, len(rows) - 1, min(len(rows), MAX_WINDOWS)).astype(int))
    tops = np.clip(np.round(centre_rows[rows[chosen]] - (side - 1) / 2).astype(int), 0,
                   grid.image_shape[0] - side)
    lefts = np.clip(np.round(centre_cols[cols[chosen]] - (side - 1) / 2).astype(int), 0,
                    grid.image_shape[1] - side)
    return np.stack([image[t:t + side, c:c + side] for t, c in zip(tops, lefts, strict=True)])


def complete_labels(bmap):
    """The map's labels with every patch not estimated given the nearest estimated one's.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> image = np.random.default_rng(0).random((8, 40))
    >>> bmap = identify(image, PSFBank.motion([1, 2]), patch=(1, 20), cache=False)
    >>> bmap.label[0, 0] = -1
    >>> bool(complete_labels(bmap)[0, 0] >= 0)
    True
    """
    labels = np.asarray(bmap.label)
    known = labels >= 0
    if not known.any():
        raise ValueError("the map has no estimated patch to take a PSF from")
    if known.all():
        return labels.copy()
    _, nearest = ndimage.distance_transform_edt(~known, return_indices=True)
    return labels[nearest[0], nearest[1]]


def noise_floor(bmap):
    """The lower quartile of the map's fitted noise over its estimated patches whose alpha is
    inside its range (None if there are none): a noise level the image surely has, from the
    patches the model fits best (where it fits worse, texture passes for noise).

    On the Fig. 4 scene it is 0.0054, 0.0095 and 0.029 for noise 0.003, 0.01 and 0.03.
    """
    fitted = bmap.estimated & ~np.asarray(bmap.alpha_at_edge) & np.isfinite(bmap.noise_sigma)
    return float(np.percentile(bmap.noise_sigma[fitted], 25)) if fitted.any() else None


def label_parameters(bmap, labels):
    """Per label of ``labels``: the median ``alpha`` and ``noise_sigma`` of its patches
    where they were fitted (of all the map's patches where none of its own were)."""
    alpha, noise = np.asarray(bmap.alpha), np.asarray(bmap.noise_sigma)
    fitted = np.isfinite(alpha) & np.isfinite(noise) & (alpha > 0)
    if not fitted.any():
        raise ValueError("the map has no fitted alpha to restore with")
    out = {}
    for k in np.unique(labels):
        own = fitted & (labels == k)
        where = own if own.any() else fitted
        out[int(k)] = {"alpha": float(np.exp(np.median(np.log(alpha[where])))),
                       "noise_sigma": float(np.median(noise[where]))}
    return out


def label_weights(grid, labels):
    """A partition of unity over the image from the labels of the patch grid.

    Parameters
    ----------
    grid : PatchGrid
    labels : ndarray of int, grid shape
        Every patch labelled (no -1).

    Returns
    -------
    dict
        ``{k: weight}`` for each label present, ``weight`` of the image's shape in [0, 1]:
        the indicator of label ``k`` interpolated bilinearly between the patch centres
        (constant beyond the outer centres). The weights sum to 1 at every pixel.

    Examples
    --------
    >>> grid = PatchGrid.for_image((4, 8), (4, 4))  # patch centres at columns 1.5 and 5.5
    >>> weights = label_weights(grid, np.array([[0, 1]]))
    >>> weights[1][0].tolist()
    [0.0, 0.0, 0.125, 0.375, 0.625, 0.875, 1.0, 1.0]
    """
    if not isinstance(grid, PatchGrid):
        raise TypeError(f"grid must be a PatchGrid, got {type(grid).__name__}")
    labels = np.asarray(labels)
    if labels.shape != grid.shape or (labels < 0).any():
        raise ValueError(f"labels must label every patch of the grid {grid.shape}")
    along_rows, along_cols = (_interpolation_matrix(n, centres) for n, centres in
                              zip(grid.image_shape, grid.centres(), strict=True))
    return {int(k): along_rows @ (labels == k).astype(np.float64) @ along_cols.T
            for k in np.unique(labels)}


def _interpolation_matrix(n, centres):
    """(n, len(centres)): linear interpolation at pixels 0..n-1 between the centres."""
    pixels = np.arange(n, dtype=np.float64)
    matrix = np.zeros((n, len(centres)))
    if len(centres) == 1:
        matrix[:, 0] = 1.0
        return matrix
    right = np.clip(np.searchsorted(centres, pixels, side="right"), 1, len(centres) - 1)
    left = right - 1
    share = np.clip((pixels - centres[left]) / (centres[right] - centres[left]), 0.0, 1.0)
    matrix[np.arange(n), left] = 1.0 - share
    matrix[np.arange(n), right] += share
    return matrix


def _check_alpha(alpha):
    if isinstance(alpha, str):
        if alpha not in ("gcv", "fitted"):
            raise ValueError(f"alpha must be 'gcv', 'fitted' or a positive number, got "
                             f"{alpha!r}")
        return
    check_real(alpha, "alpha")
    if not alpha > 0:
        raise ValueError(f"alpha must be 'gcv', 'fitted' or a positive number, got {alpha!r}")


def _difference_power(shape):
    """``|D|^2`` of the first differences on the half-spectrum of ``shape``."""
    return ((2 - 2 * np.cos(2 * np.pi * np.fft.fftfreq(shape[0])))[:, None]
            + (2 - 2 * np.cos(2 * np.pi * np.fft.rfftfreq(shape[1])))[None, :])


def _box(where, psf_shape, image_shape):
    """The bounding box of ``where`` with a margin of :data:`MARGIN_PSFS` PSF sizes."""
    rows, cols = np.flatnonzero(where.any(axis=1)), np.flatnonzero(where.any(axis=0))
    margin = MARGIN_PSFS * max(psf_shape) + 8
    return (slice(max(rows[0] - margin, 0), min(rows[-1] + 1 + margin, image_shape[0])),
            slice(max(cols[0] - margin, 0), min(cols[-1] + 1 + margin, image_shape[1])))


class _ValidProblem:
    """``H`` (valid convolution), the data weights ``W`` and ``D^T D`` on the scene grid, the
    normal equations ``(H^T W H + beta D^T D) x = b`` and their circulant preconditioner."""

    def __init__(self, image, psf, data_weight=None):
        self.image, self.psf = image, psf
        if data_weight is not None:
            data_weight = np.asarray(data_weight, dtype=np.float64)
            if data_weight.shape != image.shape:
                raise ValueError(f"data_weight {data_weight.shape} is not of the image's "
                                 f"shape {image.shape}")
            if np.any(data_weight < 0) or not np.any(data_weight > 0):
                raise ValueError("data_weight must be non-negative and positive somewhere")
        self.data_weight = data_weight
        self.shape = tuple(n + p - 1 for n, p in zip(image.shape, psf.shape, strict=True))
        self.offset = tuple((p - 1) // 2 for p in psf.shape)
        self.psf_power = np.abs(np.fft.rfft2(psf, self.shape)) ** 2
        self.difference_power = _difference_power(self.shape)

    def forward(self, x):
        return signal.fftconvolve(x, self.psf, mode="valid")

    def adjoint(self, r):
        return signal.fftconvolve(r, self.psf[::-1, ::-1], mode="full")

    def weighted(self, r):
        return r if self.data_weight is None else self.data_weight * r

    def initial(self):
        top, left = self.offset
        rows, cols = (s - n for s, n in zip(self.shape, self.image.shape, strict=True))
        return np.pad(self.image, ((top, rows - top), (left, cols - left)), mode="edge")

    def crop(self, x):
        top, left = self.offset
        return x[top:top + self.image.shape[0], left:left + self.image.shape[1]].copy()

    def solve(self, beta, rhs, start, iterations, tol):
        size = self.shape[0] * self.shape[1]

        def normal(v):
            x = v.reshape(self.shape)
            return (self.adjoint(self.weighted(self.forward(x)))
                    + beta * _divergence(*_gradients(x), x.shape)).ravel()

        spectrum = 1.0 / (self.psf_power + beta * self.difference_power)

        def precondition(v):
            return np.fft.irfft2(np.fft.rfft2(v.reshape(self.shape)) * spectrum,
                                 self.shape).ravel()

        operator = LinearOperator((size, size), matvec=normal, dtype=np.float64)
        preconditioner = LinearOperator((size, size), matvec=precondition, dtype=np.float64)
        x, _ = cg(operator, rhs.ravel(), x0=start.ravel(), rtol=tol, maxiter=iterations,
                  M=preconditioner)
        return x.reshape(self.shape)


def _gradients(x):
    return np.diff(x, axis=0), np.diff(x, axis=1)


def _divergence(rows, cols, shape):
    """``D^T`` of the two difference images: the adjoint of :func:`_gradients`."""
    out = np.zeros(shape)
    out[:-1, :] -= rows
    out[1:, :] += rows
    out[:, :-1] -= cols
    out[:, 1:] += cols
    return out


def _soft(values, threshold):
    return np.sign(values) * np.maximum(np.abs(values) - threshold, 0.0)
