"""Files: images, bank files and result files, each written atomically.

An output file is first written under a temporary name beside its destination and then
renamed over it, so an interrupted run never leaves a half-written file.
"""

import contextlib
import json
import os
import tempfile
import warnings
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import tifffile
from scipy import io as scipy_io

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".gif", ".npy")


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "a.txt"
    >>> with atomic_path(target) as tmp:
    ...     _ = tmp.write_text("done")
    >>> target.read_text()
    'done'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, _new_file_mode())  # mkstemp makes 0600; give what open() would
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _new_file_mode():
    """The mode a new file gets from ``open``: 0666 less the process's umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def read_image(path):
    """Read an image file as an array, as stored (no type conversion).

    TIFF goes through tifffile, ``.npy`` through numpy, the rest through imageio.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"cannot read image {str(path)!r}: no such file")
    suffix = path.suffix.lower()
    try:
        if suffix in (".tif", ".tiff"):
            return tifffile.imread(path)
        if suffix == ".npy":
            return np.load(path, allow_pickle=False)
        content = path.read_bytes()  # imageio leaks its handle on files it cannot decode
        with warnings.catch_warnings():  # and its plugins warn while they try one
            warnings.simplefilter("ignore")
            return iio.imread(content, extension=suffix)
    except Exception as err:  # the readers raise many types; the user needs one line
        raise ValueError(f"cannot read image {str(path)!r}: {err}") from None


def write_image(path, image):
    """Write an image atomically: float TIFF for ``.tif``/``.tiff``, else 8-bit via imageio.

    Float images for 8-bit formats are clipped to [0, 1] and scaled.
    """
    path = Path(path)
    image = np.asarray(image)
    with atomic_path(path) as tmp:
        if path.suffix.lower() in (".tif", ".tiff"):
            tifffile.imwrite(tmp, image)
        else:
            if np.issubdtype(image.dtype, np.floating):
                image = np.round(np.clip(image, 0.0, 1.0) * 255).astype(np.uint8)
            iio.imwrite(tmp, image, extension=path.suffix)


def write_npz(path, *, compressed=True, **arrays):
    """``numpy.savez_compressed`` (or ``savez``) to ``path``, atomically."""
    save = np.savez_compressed if compressed else np.savez
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        save(handle, **arrays)


def write_json(path, data):
    """JSON with an indent, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, default=_json_default) + "\n")


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def load_npz(path):
    """Read a ``.npz`` into a dict; object arrays (banks of mixed sizes) are allowed."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"cannot read {str(path)!r}: no such file")
    try:
        with open(path, "rb") as handle, np.load(handle, allow_pickle=True) as data:
            return {key: data[key] for key in data.files}
    except Exception as err:
        raise ValueError(f"cannot read {str(path)!r}: {err}") from None


# -- bank files -------------------------------------------------------------------------------

def write_bank_npz(path, psfs, values, unit, name, descriptions):
    """Write a bank: ``psfs`` (K, h, w) when sizes agree, else an object array of 2-D arrays."""
    if len({p.shape for p in psfs}) == 1:
        stacked = np.stack(psfs)
    else:
        stacked = np.empty(len(psfs), dtype=object)
        stacked[:] = [np.asarray(p) for p in psfs]
    write_npz(path, psfs=stacked, values=np.asarray(values), unit=np.str_(unit),
              name=np.str_(name), descriptions=np.array(descriptions, dtype=str))


def read_bank(path, *, key=None):
    """Read a bank file; returns ``(psfs, values, unit, name, descriptions)``."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return _read_bank_npz(path)
    if suffix in (".tif", ".tiff"):
        return _read_bank_tiff(path)
    if suffix == ".mat":
        return _read_bank_mat(path, key)
    raise ValueError(f"unsupported bank file {str(path)!r}: use .npz, .tif/.tiff or .mat")


def _read_bank_npz(path):
    data = load_npz(path)
    if "psfs" not in data:
        raise ValueError(f"bank file {str(path)!r} has no 'psfs' array")
    psfs = data["psfs"]
    psfs = list(psfs) if psfs.dtype == object or psfs.ndim == 3 else [psfs]
    values = data.get("values")
    descriptions = data.get("descriptions")
    return (psfs, values, str(data.get("unit", "")), str(data.get("name", path.stem)),
            None if descriptions is None else descriptions.tolist())


def _read_bank_tiff(path):
    if not path.is_file():
        raise ValueError(f"cannot read {str(path)!r}: no such file")
    try:
        stack = tifffile.imread(path)
    except Exception as err:
        raise ValueError(f"cannot read {str(path)!r}: {err}") from None
    if stack.ndim == 2:
        stack = stack[None]
    if stack.ndim != 3:
        raise ValueError(f"TIFF bank {str(path)!r} must be a stack of 2-D pages, got shape "
                         f"{stack.shape}")
    return list(stack), None, "", path.stem, None


def _read_bank_mat(path, key):
    if not path.is_file():
        raise ValueError(f"cannot read {str(path)!r}: no such file")
    try:
        data = scipy_io.loadmat(path)
    except Exception as err:
        raise ValueError(f"cannot read {str(path)!r}: {err}") from None
    names = [k for k in data if not k.startswith("__")]
    if key is not None:
        if key not in data:
            raise ValueError(f"{str(path)!r} has no variable {key!r} (it has {names})")
        names = [key]
    for name in names:
        kernels = _kernels_from_matlab(data[name])
        if kernels is not None:
            return kernels, None, "", name, None
    raise ValueError(f"{str(path)!r} holds no cell array or 3-D array of kernels "
                     f"(variables: {names})")


def _kernels_from_matlab(value):
    """A MATLAB cell array of 2-D kernels, or an h x w x K array (kernels on the last axis)."""
    if value.dtype == object:
        cells = [np.asarray(c) for c in value.ravel(order="F")]
        if cells and all(c.ndim == 2 and np.issubdtype(c.dtype, np.number) for c in cells):
            return cells
        return None
    if np.issubdtype(value.dtype, np.number) and value.ndim == 3:
        return [value[:, :, k] for k in range(value.shape[2])]
    return None
