"""On-disk cache of the per-PSF decompositions of the engine.

A decomposition depends only on the PSF, the patch shape, the method and the prior's scene
blur; it is reused by every
patch of every image. Files are keyed by a hash of those and of :data:`FORMAT_VERSION`, and
carry a checksum of their content: a damaged or truncated file is detected, reported by a
warning, recomputed and rewritten, never trusted.
"""

import hashlib
import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import platformdirs

from . import engine, io
from .execution import blas_limit, blas_threads

FORMAT_VERSION = 1


def default_cache_dir():
    """``$BLURMAP_CACHE`` if set, else the platform's user cache directory for blurmap."""
    return Path(os.environ.get("BLURMAP_CACHE") or platformdirs.user_cache_dir("blurmap"))


def _checksum(g, basis):
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(g).tobytes())
    digest.update(np.ascontiguousarray(basis).tobytes())
    return digest.hexdigest()


class DecompositionCache:
    """Decompositions by PSF content, patch shape, method and scene blur, in memory and on disk.

    Parameters
    ----------
    directory : path-like, optional
        Where the files go; default :func:`default_cache_dir`.
    disk : bool, optional
        False keeps decompositions in memory only (``identify(..., cache=False)``).

    Examples
    --------
    >>> cache = DecompositionCache(disk=False)
    >>> d = cache.get(np.ones((1, 3)) / 3, (1, 10), "exact")
    >>> d.basis.shape, cache.get(np.ones((1, 3)) / 3, (1, 10), "exact") is d
    ((10, 9), True)
    """

    def __init__(self, directory=None, *, disk=True):
        self.directory = Path(directory) if directory is not None else default_cache_dir()
        self.disk = disk
        self._memory = {}
        self._scorers = {}
        self.hits = 0
        self.misses = 0

    @staticmethod
    def key(psf, patch_shape, method, scene_blur=0.0):
        """Hex digest naming one decomposition (the paper's prior keeps its old names)."""
        psf = np.ascontiguousarray(psf, dtype=np.float64)
        digest = hashlib.sha256()
        if isinstance(scene_blur, engine.SceneSpectrum):
            prior = f"|spectrum{scene_blur.token}"
        else:
            prior = f"|blur{float(scene_blur)!r}" if scene_blur else ""
        digest.update(f"v{FORMAT_VERSION}|{method}{prior}|{tuple(patch_shape)}|{psf.shape}|"
                      .encode())
        digest.update(psf.tobytes())
        return digest.hexdigest()

    def path(self, key):
        return self.directory / f"{key}.npz"

    def get(self, psf, patch_shape, method, scene_blur=0.0):
        """The decomposition of ``psf`` for ``patch_shape``, computed only when not cached."""
        key = self.key(psf, patch_shape, method, scene_blur)
        if key in self._memory:
            self.hits += 1
            return self._memory[key]
        decomposition = self._read(key, patch_shape) if self.disk else None
        if decomposition is None:
            self.misses += 1
            decomposition = engine.decompose(psf, patch_shape, method=method,
                                             scene_blur=scene_blur)
            if self.disk:
                self._write(key, decomposition)
        else:
            self.hits += 1
        self._memory[key] = decomposition
        return decomposition

    def get_many(self, psfs, patch_shape, method, scene_blur=0.0):
        """Decompositions of several PSFs; missing ones are computed in parallel threads.

        ``eigh`` is partly memory-bound: one PSF per core with one BLAS thread each is about
        twice as fast as one PSF at a time with all BLAS threads.
        """
        keys = [self.key(p, patch_shape, method, scene_blur) for p in psfs]
        missing = [p for p, k in zip(psfs, keys, strict=True)
                   if k not in self._memory and not (self.disk and self.path(k).exists())]
        workers = min(len(missing), blas_threads())
        if workers > 1:
            with blas_limit(1), ThreadPoolExecutor(max_workers=workers) as pool:
                list(pool.map(lambda p: self.get(p, patch_shape, method, scene_blur),
                              missing))
        return [self.get(p, patch_shape, method, scene_blur) for p in psfs]

    def scorer(self, psf, patch_shape, method, log_alpha_grid, *, mode_tol=0.0,
               scene_blur=0.0):
        """The :class:`engine.Scorer` of a decomposition on an alpha grid, kept in memory."""
        grid = np.ascontiguousarray(log_alpha_grid, dtype=np.float64)
        decomposition_key = self.key(psf, patch_shape, method, scene_blur)
        key = (decomposition_key, hashlib.sha256(grid.tobytes()).hexdigest(), mode_tol)
        if key not in self._scorers:
            decomposition = (self._memory.get(decomposition_key)
                             or self.get(psf, patch_shape, method, scene_blur))
            self._scorers[key] = engine.Scorer(decomposition.g, grid, mode_tol=mode_tol)
        return self._scorers[key]

    def _read(self, key, patch_shape):
        path = self.path(key)
        if not path.exists():
            return None
        n = patch_shape[0] * patch_shape[1]
        try:
            with open(path, "rb") as handle, np.load(handle, allow_pickle=False) as data:
                g, basis = data["g"], data["basis"]
                stored_key, checksum = str(data["key"]), str(data["checksum"])
            valid = (stored_key == key and g.shape == (n - 1,) and basis.shape == (n, n - 1)
                     and checksum == _checksum(g, basis))
        except Exception:  # a truncated zip raises whatever zipfile or numpy meets first
            valid = False
        if not valid:
            warnings.warn(f"blurmap: damaged cache file {path}, recomputing it",
                          RuntimeWarning, stacklevel=4)
            return None
        return engine.Decomposition(g=g, basis=basis)

    def _write(self, key, decomposition):
        try:
            io.write_npz(self.path(key), compressed=False, g=decomposition.g,
                         basis=decomposition.basis, key=np.str_(key),
                         checksum=np.str_(_checksum(decomposition.g, decomposition.basis)))
        except OSError as err:
            warnings.warn(f"blurmap: cannot write the cache in {self.directory}: {err}",
                          RuntimeWarning, stacklevel=4)


def resolve_cache(cache):
    """``True`` -> default on-disk cache, ``False`` -> memory only, a path or a cache object."""
    if isinstance(cache, DecompositionCache):
        return cache
    if cache is True:
        return DecompositionCache()
    if cache is False or cache is None:
        return DecompositionCache(disk=False)
    if isinstance(cache, (str, os.PathLike)):
        return DecompositionCache(cache)
    raise TypeError(f"cache must be a bool, a path or a DecompositionCache, got "
                    f"{type(cache).__name__}")
