"""Example data shipped with blurmap (see ``data/ATTRIBUTION.md`` for the sources)."""

from importlib import resources

import numpy as np
from scipy import io as scipy_io


def _data_path(name):
    return resources.files("blurmap") / "data" / name


def levin_coded_aperture():
    """Levin et al.'s real coded-aperture photograph and its calibrated PSF.

    Returns
    -------
    image : ndarray, shape (258, 369)
        The photograph taken through the coded aperture (float, 0.09 .. 0.46).
    psf : ndarray, shape (15, 15)
        The calibrated PSF of the aperture (sums to 1; a few slightly negative values).

    Examples
    --------
    >>> image, psf = levin_coded_aperture()
    >>> image.shape, psf.shape
    ((258, 369), (15, 15))
    """
    with resources.as_file(_data_path("levin_coded_aperture.mat")) as path:
        data = scipy_io.loadmat(path)
    return np.asarray(data["I"], dtype=np.float64), np.asarray(data["filt"], dtype=np.float64)


def coded_aperture_kernels_path(name="recover_kernel.mat"):
    """Path of a bundled calibrated kernel bank (``recover_kernel.mat`` or
    ``FinalKernelResult.mat``), for :meth:`blurmap.PSFBank.load`.

    Examples
    --------
    >>> coded_aperture_kernels_path().name
    'recover_kernel.mat'
    """
    if name not in ("recover_kernel.mat", "FinalKernelResult.mat"):
        raise ValueError(f"unknown kernel file {name!r}")
    return _data_path(name)
