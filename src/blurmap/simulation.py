"""Spatially varying blur for testing: a scene, a bank, a layout of labels -> image and truth.

Each region of the layout is cut from the whole scene blurred by one PSF of the bank (the scene
padded by reflection, then a "valid" convolution), so every patch inside a region follows the
model ``y = H_k x + n`` exactly, borders included.
"""

import numpy as np
from scipy import signal

from .bank import PSFBank
from .channels import channel_banks

LAYOUTS = ("rows", "cols", "blocks", "uniform:K")


def layout_labels(shape, n_labels, layout):
    """A pixel map of labels ``0 .. n_labels - 1``.

    ``rows``: horizontal bands, label 0 at the bottom rising to the top (the paper's Fig. 1);
    ``cols``: vertical stripes from left to right (Fig. 2); ``blocks``: a near-square grid of
    blocks in raster order; ``uniform:K``: label K everywhere.

    Examples
    --------
    >>> layout_labels((4, 3), 2, "rows")[:, 0].tolist()
    [1, 1, 0, 0]
    >>> layout_labels((2, 4), 4, "uniform:3").max()
    np.int64(3)
    """
    height, width = shape
    if layout == "rows":
        band = (height - 1 - np.arange(height)) * n_labels // height
        return np.repeat(band[:, None], width, axis=1)
    if layout == "cols":
        stripe = np.arange(width) * n_labels // width
        return np.repeat(stripe[None, :], height, axis=0)
    if layout == "blocks":
        across = int(np.ceil(np.sqrt(n_labels)))
        down = int(np.ceil(n_labels / across))
        r = np.arange(height) * down // height
        c = np.arange(width) * across // width
        return np.minimum(r[:, None] * across + c[None, :], n_labels - 1)
    if isinstance(layout, str) and layout.startswith("uniform:"):
        try:
            k = int(layout.split(":", 1)[1])
        except ValueError:
            k = -1
        if not 0 <= k < n_labels:
            raise ValueError(f"layout {layout!r}: K must be a label in 0..{n_labels - 1}")
        return np.full(shape, k, dtype=np.int64)
    raise ValueError(f"unknown layout {layout!r}: use one of {', '.join(LAYOUTS)}")


def blur(scene, psf):
    """``scene`` blurred by ``psf``, same shape: reflect padding, then a valid convolution.

    Examples
    --------
    >>> blur(np.eye(3), np.ones((1, 1))).tolist() == np.eye(3).tolist()
    True
    """
    p1, p2 = psf.shape
    top, left = (p1 - 1) // 2, (p2 - 1) // 2
    padded = np.pad(scene, ((top, p1 - 1 - top), (left, p2 - 1 - left)), mode="symmetric")
    return signal.fftconvolve(padded, psf, mode="valid")


def simulate(scene, bank, *, layout="rows", labels=None, noise=0.01, seed=None,
             channel_axis=None):
    """A spatially varying blurred image of ``scene`` and its true label map.

    Parameters
    ----------
    scene : ndarray, 2-D float
        The sharp scene, grey levels in [0, 1]; colour with ``channel_axis``.
    bank : PSFBank
        A chromatic bank (:meth:`PSFBank.chromatic`) blurs each channel of a colour scene
        with its own PSFs, and a grey scene with its luminance PSFs (``bank.psfs``).
    layout : str, optional
        See :func:`layout_labels`; ignored when ``labels`` is given.
    labels : ndarray of int, optional
        An explicit pixel map of labels.
    noise : float, optional
        Standard deviation of the white Gaussian noise added (no clipping), each channel
        its own.
    seed : int, optional
    channel_axis : int, optional
        The axis of a colour scene's channels.

    Returns
    -------
    image : ndarray
        Of the scene's shape.
    truth : ndarray of int
        The label of the PSF that made each pixel.

    Raises
    ------
    ValueError
        A scene that is not 2-D (3-D with ``channel_axis``), a negative noise, labels of
        another shape, a chromatic bank of another number of channels.

    Examples
    --------
    >>> img, truth = simulate(np.random.default_rng(0).random((20, 30)),
    ...                       PSFBank.motion([1, 2, 3]), layout="cols", noise=0.0)
    >>> img.shape, np.unique(truth).tolist()
    ((20, 30), [0, 1, 2])
    >>> lens = PSFBank.chromatic([PSFBank.gaussian([0.5, 2.0]), PSFBank.gaussian([2.0, 0.5]),
    ...                           PSFBank.gaussian([1.0, 1.0])], values=[1.2, 2.4], unit="m")
    >>> colour, _ = simulate(np.random.default_rng(0).random((20, 30, 3)), lens,
    ...                      layout="cols", channel_axis=-1)
    >>> colour.shape
    (20, 30, 3)
    """
    if not isinstance(bank, PSFBank):
        raise TypeError(f"bank must be a PSFBank, got {type(bank).__name__}")
    scene = np.asarray(scene, dtype=np.float64)
    if channel_axis is not None:
        if scene.ndim != 3:
            raise ValueError(f"a colour scene must be 3-D, got shape {scene.shape}")
        scene = np.moveaxis(scene, channel_axis, -1)
    elif scene.ndim != 2:
        raise ValueError(f"scene must be 2-D, got shape {scene.shape}")
    if not np.isfinite(noise) or noise < 0:
        raise ValueError(f"noise must be a non-negative number, got {noise!r}")
    if labels is None:
        labels = layout_labels(scene.shape[:2], len(bank), layout)
    labels = np.asarray(labels)
    if labels.shape != scene.shape[:2]:
        raise ValueError(f"labels shape {labels.shape} differs from the scene "
                         f"{scene.shape[:2]}")
    if channel_axis is None:
        image = _blurred(scene, bank, labels)
    else:
        banks = channel_banks(bank, scene.shape[-1])
        image = np.stack([_blurred(scene[..., c], banks[c], labels)
                          for c in range(scene.shape[-1])], axis=-1)
    rng = np.random.default_rng(seed)
    image = image + noise * rng.normal(size=image.shape)
    if channel_axis is not None:
        image = np.moveaxis(image, -1, channel_axis)
    return image, labels.astype(np.int64)


def _blurred(scene, bank, labels):
    """Each region of ``labels`` of the grey ``scene`` blurred by its PSF."""
    image = np.zeros_like(scene)
    for k in np.unique(labels):
        region = labels == k
        image[region] = blur(scene, bank[int(k)])[region]
    return image


def patch_truth(truth, grid):
    """The true label of each patch of a :class:`PatchGrid`, -1 where it straddles regions.

    Examples
    --------
    >>> from blurmap.grid import PatchGrid
    >>> truth = np.repeat([[0, 0, 1, 1]], 2, axis=0)
    >>> patch_truth(truth, PatchGrid.for_image(truth.shape, 2, step=1)).tolist()
    [[0, -1, 1]]
    """
    windows = grid.windows(np.asarray(truth))
    low, high = windows.min(axis=(2, 3)), windows.max(axis=(2, 3))
    return np.where(low == high, low, -1).astype(np.int64)


def accuracy(bmap, truth):
    """Share of correct labels over the estimated patches that lie inside one region.

    Returns
    -------
    dict
        ``correct``: share of exact labels; ``within_one``: share of labels that are the
        true PSF or one of its two neighbours by value in the same family (a motion of the
        next length in the same direction, the next depth), see
        :meth:`PSFBank.family_ranks`; ``patches``: how many were compared.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> bank = PSFBank.motion([1, 2, 3])
    >>> image, truth = simulate(np.random.default_rng(0).random((20, 90)), bank,
    ...                         layout="uniform:1", noise=0.01, seed=0)
    >>> score = accuracy(identify(image, bank, patch=(1, 30), cache=False), truth)
    >>> score["patches"] > 40, score["within_one"]
    (True, 1.0)
    """
    grid = patch_truth(truth, bmap.grid)
    compared = (grid >= 0) & bmap.estimated
    if not compared.any():
        return {"correct": float("nan"), "within_one": float("nan"), "patches": 0}
    picked, true = bmap.label[compared], grid[compared]
    family, rank = bmap.bank.family_ranks()
    near = (family[picked] == family[true]) & (np.abs(rank[picked] - rank[true]) <= 1)
    return {"correct": float(np.mean(picked == true)), "within_one": float(np.mean(near)),
            "patches": int(compared.sum())}
