"""Input checks at the door: one-line messages that say what was wrong and what is allowed."""

import numbers

import numpy as np
from skimage import color, util


def as_float_image(image, *, channel_axis=None):
    """Check an image and return it as a 2-D float array (colour -> luminance).

    Accepts what scikit-image accepts: arrays of any integer or float type, byte order and
    memory layout, and nested lists. Integer images are scaled to [0, 1] (signed: [-1, 1])
    as ``skimage.util.img_as_float`` does; float32 and float64 images keep their precision
    and values (float16 becomes float32). Nothing is copied that need not be.

    Raises
    ------
    TypeError
        Not array-like, or a boolean, complex or non-numeric type.
    ValueError
        Not 2-D (after ``channel_axis``), empty, NaN or infinite pixels, or constant.

    Examples
    --------
    >>> as_float_image(np.array([[0, 255], [128, 64]], dtype=np.uint8)).max()
    np.float64(1.0)
    >>> as_float_image([[0.5, 0.25], [1.0, 0.0]]).dtype
    dtype('float64')
    """
    image = _as_numeric_array(image)
    if channel_axis is not None:
        image = _to_luminance(image, channel_axis)
    if image.ndim != 2:
        hint = " (a colour image needs channel_axis)" if image.ndim == 3 else ""
        raise ValueError(f"image must be 2-D, got shape {image.shape}{hint}")
    if image.size == 0:
        raise ValueError(f"image is empty (shape {image.shape})")
    image = _native_float(image)
    low, high = image.min(), image.max()  # NaN propagates, inf shows as an end
    if not (np.isfinite(low) and np.isfinite(high)):
        raise ValueError("image has NaN or infinite pixels")
    if low == high:
        raise ValueError("image is constant: there is no texture to identify a blur from")
    return image


def as_float_channels(image, *, channel_axis):
    """The colour channels of an image as 2-D float arrays (alpha dropped), each checked.

    A constant channel is kept (its patches carry no likelihood and are left out where the
    channels are combined); the image as a whole must not be constant.

    Examples
    --------
    >>> rgb = np.zeros((4, 5, 3), dtype=np.uint8); rgb[1, 2] = (255, 0, 10)
    >>> [c.shape for c in as_float_channels(rgb, channel_axis=-1)]
    [(4, 5), (4, 5), (4, 5)]
    """
    as_float_image(image, channel_axis=channel_axis)  # the luminance's checks
    image = np.moveaxis(_as_numeric_array(image), channel_axis, -1)
    image = image[..., :3] if image.shape[-1] == 4 else image
    channels = [_native_float(image[..., c]) for c in range(image.shape[-1])]
    for channel in channels:
        if not np.isfinite(channel).all():
            raise ValueError("image has NaN or infinite pixels")
    return channels


def _as_numeric_array(image):
    if isinstance(image, (str, bytes)):
        raise TypeError(f"image must be an array, got {type(image).__name__}")
    try:
        image = np.asarray(image)
    except (TypeError, ValueError) as err:  # ragged nested lists
        raise TypeError(f"image must be an array of numbers: {err}") from None
    if image.dtype == bool or not (np.issubdtype(image.dtype, np.integer)
                                   or np.issubdtype(image.dtype, np.floating)):
        raise TypeError(f"image must have an integer or float dtype, got {image.dtype}")
    return image


def _native_float(image):
    """float32/float64 in native byte order; integers scaled as scikit-image does."""
    if image.dtype.kind in "ui":
        return util.img_as_float64(image)
    if image.dtype.itemsize < 4:
        return image.astype(np.float32)
    return image.astype(image.dtype.newbyteorder("="), copy=False)


def _to_luminance(image, channel_axis):
    if image.ndim != 3:
        raise ValueError(f"channel_axis given but the image has shape {image.shape}")
    image = np.moveaxis(image, channel_axis, -1)
    channels = image.shape[-1]
    if channels == 1:
        return image[..., 0]
    if channels == 4:
        image = image[..., :3]
    elif channels != 3:
        raise ValueError(f"expected 1, 3 or 4 channels on channel_axis, got {channels}")
    return color.rgb2gray(_native_float(image))


def check_count(value, name, *, minimum=0):
    """An int (not a bool) of at least ``minimum``, else a one-line error.

    Examples
    --------
    >>> check_count(3, "workers", minimum=1)
    3
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {value}")
    return int(value)


def check_choice(value, name, choices):
    """``value`` if it is one of ``choices``, else a one-line error naming them."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return value


def check_real(value, name, *, low=-np.inf, high=np.inf, high_open=False):
    """A finite real number in ``[low, high]`` (``[low, high)`` with ``high_open``)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {value!r}")
    value = float(value)
    above = value >= high if high_open else value > high
    if not np.isfinite(value) or value < low or above:
        bracket = ")" if high_open else "]"
        raise ValueError(f"{name} must be in [{low:g}, {high:g}{bracket}, got {value!r}")
    return value
