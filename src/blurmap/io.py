"""Files: images, bank files and result files, each written atomically.

An output file is first written under a temporary name beside its destination and then
renamed over it, so an interrupted run never leaves a half-written file.
"""

import contextlib
import json
import os
import shutil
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
            with open(path, "rb") as handle:
                image = np.load(handle, allow_pickle=False)
                if not isinstance(image, np.ndarray):  # a .npz archive under another name
                    image.close()
                    raise ValueError("not a .npy array")
                return image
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


def write_zarr(path, arrays):
    """A dict of arrays to a new Zarr store at ``path``: numbers and booleans as Zarr arrays,
    texts as attributes. Written beside it, then moved into place: never half written."""
    zarr = _zarr()
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    shutil.rmtree(temporary, ignore_errors=True)
    try:
        group = zarr.open_group(store=str(temporary), mode="w")
        texts = {}
        for name, values in arrays.items():
            values = np.asarray(values)
            if values.dtype.kind in "US":
                texts[name] = values.tolist()
            else:
                group.create_array(name, data=values)
        group.attrs["texts"] = texts
        if path.exists():
            shutil.rmtree(path)
        os.replace(temporary, path)
    finally:
        shutil.rmtree(temporary, ignore_errors=True)


def read_zarr(path):
    """The dict of arrays of a store written by :func:`write_zarr`."""
    zarr = _zarr()
    path = Path(path)
    try:
        group = zarr.open_group(store=str(path), mode="r")
        data = {name: np.asarray(array[...]) for name, array in group.arrays()}
        texts = dict(group.attrs.get("texts", {}))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"cannot read {str(path)!r} as a Zarr store: {err}") from None
    if not data:
        raise ValueError(f"cannot read {str(path)!r}: no Zarr arrays there")
    for name, value in texts.items():
        data[name] = np.str_(value) if isinstance(value, str) else np.array(value, dtype=str)
    return data


def _zarr():
    try:
        import zarr
    except ImportError:
        raise ImportError("Zarr stores need zarr: pip install 'blurmap[dask]'") from None
    return zarr


def write_json(path, data):
    """JSON with an indent, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, default=_json_default) + "\n")


def json_text(data):
    """``data`` as compact JSON text, numpy scalars and arrays included."""
    return json.dumps(data, default=_json_default)


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def load_npz(path, *, allow_pickle=False):
    """Read a ``.npz`` into a dict of arrays.

    Parameters
    ----------
    path : path-like
    allow_pickle : bool, optional
        Also read object arrays (pickles). Unsafe: unpickling runs whatever code the file
        names, so only for files you made yourself; blurmap writes none.

    Raises
    ------
    ValueError
        Missing, damaged or not a ``.npz``, or pickled objects without ``allow_pickle``.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"cannot read {str(path)!r}: no such file")
    try:
        with open(path, "rb") as handle, np.load(handle, allow_pickle=allow_pickle) as data:
            if not hasattr(data, "files"):
                raise ValueError("not a .npz archive")
            return {key: data[key] for key in data.files}
    except ValueError as err:
        if "allow_pickle" in str(err):
            raise ValueError(f"cannot read {str(path)!r}: it holds pickled objects, which "
                             f"can run code; pass allow_pickle=True only for a file you "
                             f"trust (e.g. one written by blurmap 0.1)") from None
        raise ValueError(f"cannot read {str(path)!r}: {err}") from None
    except Exception as err:  # zipfile and numpy raise many types; the user needs one line
        raise ValueError(f"cannot read {str(path)!r}: {type(err).__name__}: {err}") from None


# -- bank files -------------------------------------------------------------------------------

def bank_arrays(bank, prefix=""):
    """A bank as plain arrays: the PSFs zero-padded to (K, h, w) with their (K, 2) shapes.

    No object arrays, so the file is read back without unpickling anything.
    """
    padded, shapes = _padded(bank.psfs)
    arrays = {"psfs": padded, "shapes": shapes, "values": np.asarray(bank.values),
              "unit": np.str_(bank.unit), "name": np.str_(bank.name),
              "descriptions": np.array(bank.descriptions, dtype=str),
              "families": np.array(bank.families, dtype=str)}
    if bank.channel_psfs is not None:  # (C, K, h, w) and (C, K, 2)
        per_channel = [_padded(psfs) for psfs in bank.channel_psfs]
        largest = np.max([p.shape[1:] for p, _ in per_channel], axis=0)
        arrays["channel_psfs"] = np.stack([
            np.pad(p, ((0, 0), (0, largest[0] - p.shape[1]), (0, largest[1] - p.shape[2])))
            for p, _ in per_channel])
        arrays["channel_shapes"] = np.stack([s for _, s in per_channel])
    return {prefix + key: value for key, value in arrays.items()}


def _padded(psfs):
    """PSFs zero-padded to (K, h, w), and their (K, 2) shapes."""
    shapes = np.array([p.shape for p in psfs], dtype=np.int64)
    padded = np.zeros((len(psfs), *shapes.max(axis=0)))
    for k, psf in enumerate(psfs):
        padded[k, :psf.shape[0], :psf.shape[1]] = psf
    return padded, shapes


def _unpadded(psfs, shapes, what):
    """The PSFs of :func:`_padded`, checked against their shapes."""
    shapes = np.asarray(shapes)
    if shapes.dtype.kind not in "iu" or psfs.dtype.kind not in "iuf":
        raise ValueError(f"{what} shapes must be integers and its PSFs real numbers, got "
                         f"{shapes.dtype} and {psfs.dtype}")
    if (shapes.ndim != 2 or shapes.shape != (len(psfs), 2) or psfs.ndim != 3
            or np.any(shapes < 1) or np.any(shapes > psfs.shape[1:])):
        raise ValueError(f"{what} shapes {shapes.shape} do not fit its PSFs {psfs.shape}")
    return [psfs[k, :h, :w] for k, (h, w) in enumerate(shapes)]


def bank_fields(data, prefix="", *, default_name=""):
    """The keyword arguments of :class:`blurmap.PSFBank` from :func:`bank_arrays`' arrays.

    Also reads banks without ``shapes``: a (K, h, w) or (h, w) array, or (written by blurmap
    0.1, and read only with ``allow_pickle=True``) an object array of 2-D arrays.
    """
    def get(key, default=None):
        return data.get(prefix + key, default)

    psfs, shapes = get("psfs"), get("shapes")
    if psfs is None:
        raise KeyError(prefix + "psfs")
    if shapes is not None:
        psfs = _unpadded(np.asarray(psfs), shapes, f"{prefix}psfs'")
    elif psfs.dtype == object or psfs.ndim == 3:
        psfs = list(psfs)
    else:
        psfs = [psfs]
    listed = {name: (None if get(name) is None else [str(v) for v in np.atleast_1d(get(name))])
              for name in ("descriptions", "families")}
    return {"psfs": psfs, "values": get("values"), "unit": str(get("unit", "")),
            "name": str(get("name", default_name)), **listed,
            "channel_psfs": _channel_fields(get("channel_psfs"), get("channel_shapes"),
                                            prefix)}


def _channel_fields(psfs, shapes, prefix):
    """A chromatic bank's PSFs per channel from ``channel_psfs`` (C, K, h, w) and
    ``channel_shapes`` (C, K, 2), or None where the file has none."""
    if psfs is None and shapes is None:
        return None
    psfs, shapes = np.asarray(psfs), np.asarray(shapes)
    if psfs.ndim != 4 or shapes.ndim != 3 or len(psfs) != len(shapes):
        raise ValueError(f"{prefix}channel_psfs {psfs.shape} and {prefix}channel_shapes "
                         f"{shapes.shape} are not one chromatic bank")
    return [_unpadded(p, s, f"{prefix}channel_psfs'") for p, s in zip(psfs, shapes,
                                                                      strict=True)]


def read_bank(path, *, key=None, allow_pickle=False):
    """Read a bank file; returns the keyword arguments of :class:`blurmap.PSFBank`."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        data = load_npz(path, allow_pickle=allow_pickle)
        try:
            return bank_fields(data, default_name=path.stem)
        except KeyError:
            raise ValueError(f"bank file {str(path)!r} has no 'psfs' array") from None
    if suffix in (".tif", ".tiff"):
        return _read_bank_tiff(path)
    if suffix == ".mat":
        return _read_bank_mat(path, key)
    raise ValueError(f"unsupported bank file {str(path)!r}: use .npz, .tif/.tiff or .mat")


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
    return {"psfs": list(stack), "name": path.stem}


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
            return {"psfs": kernels, "name": name}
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
