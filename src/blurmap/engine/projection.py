"""Projections of patches on a decomposition's basis by FFT correlation (dense grids)."""

from dataclasses import dataclass

import numpy as np
from scipy import fft


def basis_spectra(basis, patch_shape, fft_shape):
    """FFTs of the basis vectors as correlation kernels, for :func:`project_windows`.

    Returns
    -------
    BasisSpectra
    """
    n1, n2 = patch_shape
    kernels = basis.T.reshape(-1, n1, n2)[:, ::-1, ::-1]  # correlation = flipped convolution
    return BasisSpectra(fft.rfft2(kernels, s=fft_shape, axes=(1, 2)), tuple(fft_shape))


@dataclass(frozen=True)
class BasisSpectra:
    """Spectra (n, F1, F2 // 2 + 1) of the basis vectors on an FFT grid ``shape``."""

    spectra: np.ndarray
    shape: tuple


def project_windows(region, spectra, patch_shape, *, workers=None):
    """``z`` of every patch position of ``region`` at step 1, by FFT correlation.

    Equivalent to stacking every ``patch_shape`` window of ``region`` (row-major positions)
    and multiplying by the basis, at a cost that grows with the region's area times ``log``
    of it instead of the patch's N pixels per position.

    Parameters
    ----------
    region : ndarray, shape (r1, r2)
        At most ``spectra.shape`` in each axis.
    spectra : BasisSpectra
        From :func:`basis_spectra`.
    patch_shape : tuple of int
    workers : int, optional
        Threads for scipy.fft.

    Returns
    -------
    ndarray, shape ((r1 - n1 + 1) * (r2 - n2 + 1), n)

    Examples
    --------
    >>> from numpy.lib.stride_tricks import sliding_window_view
    >>> rng = np.random.default_rng(0)
    >>> region, basis = rng.random((9, 12)), rng.random((6, 4))
    >>> direct = sliding_window_view(region, (2, 3)).reshape(-1, 6) @ basis
    >>> fast = project_windows(region, basis_spectra(basis, (2, 3), (9, 12)), (2, 3))
    >>> bool(np.allclose(fast, direct))
    True
    """
    n1, n2 = patch_shape
    out1, out2 = region.shape[0] - n1 + 1, region.shape[1] - n2 + 1
    spectrum = fft.rfft2(region, s=spectra.shape, workers=workers)
    full = fft.irfft2(spectra.spectra * spectrum, s=spectra.shape, axes=(1, 2),
                      workers=workers)
    valid = full[:, n1 - 1:n1 - 1 + out1, n2 - 1:n2 - 1 + out2]
    return valid.reshape(len(valid), -1).T
