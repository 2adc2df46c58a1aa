"""Input checks: what images are accepted, how they are converted, one-line errors."""

import numpy as np
import pytest

from blurmap import PSFBank, identify
from blurmap.checks import as_float_image

TEXTURE = np.random.default_rng(0).random((40, 60))
BANK = PSFBank.motion([1, 2, 3])


@pytest.mark.parametrize(("image", "message"), [
    (np.full((10, 10), np.nan), "NaN or infinite"),
    (np.where(np.eye(10) > 0, np.inf, 0.5), "NaN or infinite"),
    (np.where(np.eye(10) > 0, -np.inf, 0.5), "NaN or infinite"),
    (np.zeros((0, 10)), "empty"),
    (np.full((10, 10), 0.3), "constant"),
    (np.zeros((4, 4, 4, 4)), "2-D"),
    (np.zeros((4, 4, 3)), "needs channel_axis"),
])
def test_bad_image_is_rejected(image, message):
    with pytest.raises(ValueError, match=message):
        identify(image, BANK, patch=(1, 4), cache=False)


@pytest.mark.parametrize(("image", "message"), [
    ("camera.png", "must be an array"),
    (np.ones((4, 4), dtype=bool), "integer or float dtype, got bool"),
    (np.ones((4, 4), dtype=complex), "integer or float dtype, got complex"),
    ([[1, 2], [3]], "array of numbers"),
    ([["a", "b"], ["c", "d"]], "integer or float dtype"),
])
def test_image_of_wrong_type_is_a_type_error(image, message):
    with pytest.raises(TypeError, match=message):
        identify(image, BANK, patch=(1, 2), cache=False)


def test_integer_images_are_scaled_as_scikit_image_does():
    img8 = (TEXTURE * 255).astype(np.uint8)
    np.testing.assert_allclose(as_float_image(img8), img8 / 255.0, rtol=1e-15)
    img16 = (TEXTURE * 65535).astype(np.uint16)
    np.testing.assert_allclose(as_float_image(img16), img16 / 65535.0, rtol=1e-15)
    signed = (TEXTURE * 1000).astype(np.int16)
    np.testing.assert_allclose(as_float_image(signed), signed / 32767.0)


def test_float_images_keep_their_precision_without_a_copy():
    single = TEXTURE.astype(np.float32)
    assert as_float_image(single) is single
    assert as_float_image(TEXTURE) is TEXTURE
    assert as_float_image(TEXTURE.astype(np.float16)).dtype == np.float32


def test_nested_lists_are_accepted_as_scikit_image_does():
    rows = TEXTURE[:8, :20].tolist()
    from_list = identify(rows, BANK, patch=(1, 10), cache=False)
    from_array = identify(TEXTURE[:8, :20], BANK, patch=(1, 10), cache=False)
    assert from_list == from_array


@pytest.mark.parametrize("variant", ["float32", "uint16", "int32", "big-endian",
                                     "big-endian float32", "non-contiguous", "fortran"])
def test_every_image_layout_gives_the_labels_of_float64(variant):
    image = np.round(TEXTURE * 1000) / 1000  # exact in every type below
    converted = {
        "float32": image.astype(np.float32),
        "uint16": np.round(image * 1000).astype(np.uint16),
        "int32": np.round(image * 1000).astype(np.int32),
        "big-endian": image.astype(">f8"),
        "big-endian float32": image.astype(">f4"),
        "non-contiguous": np.repeat(image, 2, axis=1)[:, ::2],
        "fortran": np.asfortranarray(image),
    }[variant]
    reference = identify(image, BANK, patch=(5, 5), cache=False)
    bmap = identify(converted, BANK, patch=(5, 5), cache=False)
    np.testing.assert_array_equal(bmap.mask, reference.mask)
    np.testing.assert_array_equal(bmap.label, reference.label)
    # a scaled image shifts every cost by the same 2 log(scale); float32 input keeps ~1e-7
    shift = np.nanmedian(bmap.cost - reference.cost)
    np.testing.assert_allclose(bmap.cost - shift, reference.cost, atol=2e-5)


def test_colour_is_converted_to_luminance():
    rgb = np.stack([TEXTURE, TEXTURE * 0.5, TEXTURE * 0.2], axis=0)
    grey = as_float_image(rgb, channel_axis=0)
    np.testing.assert_allclose(grey, 0.2125 * TEXTURE + 0.7154 * 0.5 * TEXTURE
                               + 0.0721 * 0.2 * TEXTURE)
    bmap = identify(rgb, BANK, patch=(1, 20), channel_axis=0, cache=False)
    assert bmap.image_shape == (40, 60)
    with pytest.raises(ValueError, match="expected 1, 3 or 4 channels"):
        as_float_image(np.ones((2, 4, 4)), channel_axis=0)
