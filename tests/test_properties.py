"""Property-based tests (hypothesis): invariances of identify, and inputs that must fail cleanly.

Every property is checked on fresh inputs drawn by hypothesis: images (seeded synthetic scenes,
blurred and noisy, or pixels drawn one by one), banks of 2 to 4 motion and Gaussian PSFs, patch
grids, bank specs and file contents. Sizes are bounded so that the file runs in seconds, and
the examples are derandomized (no database) so that a run is reproducible.

- Labels and the texture mask do not move under ``image -> a * image + b`` (``a > 0``); the
  costs move by exactly ``2 log a``.
- Transposing the image, the patch, the step and the PSFs transposes the map.
- The chunk size, the thread count and the projection route change no label and no cost.
- ``PSFBank.from_spec`` returns a bank or raises ValueError / TypeError with one line.
- The file readers return what they read or raise ValueError / TypeError with one line.
"""

import io
import math
import re
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
import tifffile
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy import io as scipy_io
from scipy import signal

from blurmap import BlurMap, PSFBank, identify
from blurmap import io as blurmap_io
from blurmap.cache import DecompositionCache

# Decompositions by PSF content and patch shape, shared by the examples (memory only)
CACHE = DecompositionCache(disk=False)
# Two costs closer than this are a tie: either label is right
TIE = 1e-6


def fuzz(max_examples):
    """Settings of these properties: reproducible, no deadline (first decompositions)."""
    return settings(max_examples=max_examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# -- strategies ----------------------------------------------------------------------------------

@st.composite
def banks(draw, min_size=2, max_size=4):
    """2 to 4 distinct PSFs: motions (any length, four directions) and Gaussians."""
    motion = st.builds(lambda length, angle: PSFBank.motion([length], angle=angle),
                       st.floats(1.0, 6.0).map(lambda v: round(v, 2)),
                       st.sampled_from([0.0, 90.0, 45.0, 30.0]))
    gaussian = st.builds(lambda sigma: PSFBank.gaussian([sigma]),
                         st.floats(0.3, 1.2).map(lambda v: round(v, 2)))
    parts = draw(st.lists(st.one_of(motion, gaussian), min_size=min_size, max_size=max_size))
    unique = {}
    for part in parts:
        unique.setdefault((part[0].shape, part[0].tobytes()), part)
    assume(len(unique) >= min_size)
    bank = None
    for part in unique.values():
        bank = part if bank is None else bank + part
    return bank


@st.composite
def images(draw, bank=None, min_shape=(12, 20), max_shape=(30, 50)):
    """A float image of 12..30 x 20..50 pixels, not constant.

    Either a synthetic scene (random texture or blocks, blurred by a PSF of ``bank``, noisy,
    optionally 8-bit) from a seed, or 8-bit pixels drawn by hypothesis one by one.
    """
    shape = (draw(st.integers(min_shape[0], max_shape[0])),
             draw(st.integers(min_shape[1], max_shape[1])))
    kind = draw(st.sampled_from(["scene", "scene", "pixels"]))
    if kind == "pixels":
        image = draw(hnp.arrays(np.uint8, shape)).astype(np.float64) / 255.0
    else:
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        psf = (np.ones((1, 1)) if bank is None else
               bank[draw(st.integers(0, len(bank) - 1))])
        big = (shape[0] + psf.shape[0] - 1, shape[1] + psf.shape[1] - 1)
        if draw(st.booleans()):
            sharp = rng.random(big)
        else:  # blocks: large flat areas and sharp edges, as in photographs
            block = draw(st.integers(2, 8))
            coarse = rng.random((big[0] // block + 1, big[1] // block + 1))
            sharp = np.kron(coarse, np.ones((block, block)))[:big[0], :big[1]]
        image = signal.convolve2d(sharp, psf, mode="valid")
        image = image + draw(st.sampled_from([0.0, 1e-3, 1e-2, 5e-2])) * rng.standard_normal(
            shape)
        if draw(st.booleans()):
            image = np.round(np.clip(image, 0, 1) * 255) / 255
    assume(image.min() < image.max())
    return image


@st.composite
def grids(draw, shape, dense=False):
    """A patch (1-D 1 x n or n x 1, or small 2-D) and a step for an image of ``shape``."""
    kind = draw(st.sampled_from(["row", "column", "block"]))
    if kind == "row":
        patch = (1, draw(st.integers(4, min(shape[1], 30))))
    elif kind == "column":
        patch = (draw(st.integers(4, min(shape[0], 20))), 1)
    else:
        patch = (draw(st.integers(2, 6)), draw(st.integers(2, 6)))
    if dense:
        return patch, (1, 1)
    step = (draw(st.integers(1, patch[0] + 2)), draw(st.integers(1, patch[1] + 2)))
    return patch, step


@st.composite
def scenes(draw, dense=False):
    bank = draw(banks())
    image = draw(images(bank))
    patch, step = draw(grids(image.shape, dense=dense))
    return image, bank, patch, step


def assert_same_labels(expected, got, cost, what):
    """Labels equal except on ties: patches whose costs of the two labels are within TIE."""
    differ = np.argwhere(expected != got)
    for r, c in differ:
        a, b = expected[r, c], got[r, c]
        assert a >= 0 and b >= 0, f"{what}: patch {(r, c)} estimated in one map only"
        gap = abs(cost[a, r, c] - cost[b, r, c])
        assert gap <= TIE, (f"{what}: patch {(r, c)} label {a} -> {b}, their costs "
                            f"{cost[a, r, c]!r} and {cost[b, r, c]!r} differ by {gap:.3g}")


def every_pixel(image):
    return np.ones(image.shape, dtype=bool)


def _one_bright_pixel():
    """Flat but for one pixel: one patch to score among flat ones (S = 0 on those)."""
    image = np.zeros((12, 20))
    image[0, 0] = 1.0
    return image


def _flat_but_one_pixel():
    """A constant image but for a dark corner: its constant patches are never scored."""
    image = np.full((12, 20), 3 / 255)
    image[0, 0] = 0.0
    return image


def _two_steps():
    """Two step edges at pixel boundaries: Canny's non-maximum suppression meets exact ties."""
    image = np.zeros((12, 20))
    image[:, 10:] = 1.0
    image[6:, :] += 0.5
    return image


ONE_ROW_MOTIONS = PSFBank.motion([1, 2])


# -- 1. brightness and contrast ------------------------------------------------------------------

affine = st.tuples(st.floats(1e-2, 1e2), st.floats(-10.0, 10.0))


@fuzz(40)
@given(scene=scenes(), ab=affine)
@example(scene=(_one_bright_pixel(), ONE_ROW_MOTIONS, (1, 4), (1, 1)), ab=(3.0, 0.0))
def test_labels_and_costs_under_affine_change_of_the_image(scene, ab):
    """Every patch scored: the same labels (ties excepted), every cost moved by 2 log a."""
    image, bank, patch, step = scene
    a, b = ab
    ref = identify(image, bank, patch=patch, step=step, mask=every_pixel(image), cache=CACHE)
    out = identify(a * image + b, bank, patch=patch, step=step, mask=every_pixel(image),
                   cache=CACHE)
    np.testing.assert_array_equal(out.scores.scored, ref.scores.scored)
    scored = ref.scores.scored
    np.testing.assert_allclose(out.cost[:, scored], ref.cost[:, scored] + 2 * math.log(a),
                               rtol=0, atol=1e-6)
    assert_same_labels(ref.label, out.label, ref.cost, f"a={a!r}, b={b!r}")


@fuzz(40)
@given(scene=scenes(), ab=affine)
@example(scene=(_two_steps(), ONE_ROW_MOTIONS, (1, 4), (1, 1)), ab=(3.0, 0.0))
def test_texture_mask_under_affine_change_of_the_image(scene, ab):
    """The default texture test picks the same patches: its thresholds follow the range."""
    image, bank, patch, step = scene
    a, b = ab
    ref = identify(image, bank, patch=patch, step=step, cache=CACHE)
    out = identify(a * image + b, bank, patch=patch, step=step, cache=CACHE)
    np.testing.assert_array_equal(out.mask, ref.mask)
    assert_same_labels(ref.label, out.label, ref.cost, f"a={a!r}, b={b!r}")


# -- 2. transposition ----------------------------------------------------------------------------

@fuzz(40)
@given(scene=scenes())
def test_transposing_everything_transposes_the_map(scene):
    """Rows for columns everywhere: the labels and costs of the transposed patches."""
    image, bank, patch, step = scene
    bank_t = PSFBank.from_arrays([p.T for p in bank], values=bank.values)
    ref = identify(image, bank, patch=patch, step=step, mask=every_pixel(image), cache=CACHE)
    out = identify(image.T, bank_t, patch=patch[::-1], step=step[::-1],
                   mask=every_pixel(image.T), cache=CACHE)
    np.testing.assert_array_equal(out.scores.scored, ref.scores.scored.T)
    np.testing.assert_allclose(out.cost, ref.cost.transpose(0, 2, 1), rtol=0, atol=1e-8)
    assert_same_labels(ref.label.T, out.label, ref.cost.transpose(0, 2, 1), "transposed")


# -- 3. how the work is done ---------------------------------------------------------------------

@fuzz(60)
@given(scene=st.booleans().flatmap(lambda dense: scenes(dense=dense)),
       chunk_size=st.sampled_from([1, 2, 3, 7, 64, 4096]), workers=st.integers(1, 3),
       projection=st.sampled_from(["gemm", "fft", "auto"]))
@example(scene=(_flat_but_one_pixel(), ONE_ROW_MOTIONS, (1, 4), (1, 1)), chunk_size=4096,
         workers=1, projection="fft")
def test_chunks_threads_and_route_change_nothing(scene, chunk_size, workers, projection):
    """float64: the same scored patches, labels (ties excepted) and costs to 1e-9."""
    image, bank, patch, step = scene
    if step != (1, 1):
        projection = "gemm"  # the FFT route needs a dense grid
    kwargs = {"patch": patch, "step": step, "mask": every_pixel(image), "cache": CACHE}
    ref = identify(image, bank, projection="gemm", workers=1, chunk_size=4096, **kwargs)
    out = identify(image, bank, projection=projection, workers=workers, chunk_size=chunk_size,
                   **kwargs)
    np.testing.assert_array_equal(out.scores.scored, ref.scores.scored)
    np.testing.assert_allclose(out.cost, ref.cost, rtol=0, atol=1e-9)
    assert_same_labels(ref.label, out.label, ref.cost,
                       f"{projection}, workers={workers}, chunk_size={chunk_size}")


# -- 4. bank specs -------------------------------------------------------------------------------

def assert_one_line_error(call):
    """``call()`` succeeds (its result returned) or raises ValueError/TypeError in one line."""
    try:
        return call()
    except (ValueError, TypeError) as err:
        message = str(err)
        assert message and "\n" not in message, f"{type(err).__name__}: {message!r}"
        return None


# Positive values of a few px (banks of a few small PSFs), and degenerate ones that must
# fail at once: zero, tiny, huge (but not so large that a slow or giant bank is built)
sane_values = st.floats(0.1, 12.0).map(lambda v: round(v, 3))
degenerate_values = st.one_of(st.just(0.0), st.floats(5e-324, 1e-3), st.floats(1e15, 1e308),
                              st.just(math.inf))


def number_text(value):
    """The ways a spec may write a number: 3, 3.0, 3.0000, 3.000000e+00, 3.00E+00."""
    return st.sampled_from(["{:g}", "{!r}", "{:.4f}", "{:e}", "{:.2E}"]).map(
        lambda form: form.format(value))


def exact_text(value):
    """A number of a few binary digits written exactly, without '+' (the terms' separator)."""
    return st.sampled_from(["{:g}", "{!r}", "{:.5f}", "{:.6e}", "{:.5E}"]).map(
        lambda form: form.format(value).replace("e+", "e").replace("E+", "E"))


@st.composite
def ranges(draw):
    """RANGE := a | a,b,c | a-b[:step], of at most 40 values, or one that must be refused."""
    kind = draw(st.sampled_from(["one", "list", "span", "span", "bad"]))
    value = st.one_of(sane_values, sane_values, degenerate_values)
    if kind == "one":
        return draw(value.flatmap(number_text))
    if kind == "list":
        return ",".join(draw(st.lists(value.flatmap(number_text), min_size=1, max_size=4)))
    if kind == "span":
        a, b = draw(value), draw(value)
        step = draw(st.one_of(st.none(), sane_values, degenerate_values))
        count = (b - a) / (step or 1.0) if math.isfinite(b - a) else math.inf
        # a bounded bank, an empty or reversed range, or a count that no bank can hold
        assume(count <= 40 or count >= 1e15 or math.isnan(count))
        text = f"{draw(number_text(a))}-{draw(number_text(b))}"
        return text if step is None else f"{text}:{draw(number_text(step))}"
    return draw(st.sampled_from(["", "-", "1-", "-1", "1--2", "1,", ",1", "1-2:", "1:2",
                                 "a", "1..2", "1-2-3", "nan", "inf", "1e", "1-2:3:4"]))


@st.composite
def specs(draw):
    """Strings shaped by the grammar of the README, with random numbers and a few typos."""
    terms = []
    for _ in range(draw(st.integers(1, 3))):
        family = draw(st.sampled_from(["box", "motion", "gaussian", "disk", "Box", "boxx",
                                       "", "gauss"]))
        term = f"{family}:{draw(ranges())}"
        if draw(st.booleans()):
            angle = draw(st.one_of(st.floats(-720, 720), st.floats(allow_nan=True),
                                   st.just(1e308)))
            term += "@" + draw(number_text(angle))
        spaces = draw(st.sampled_from(["", " ", "  "]))
        terms.append(spaces + term + spaces)
    return draw(st.sampled_from(["+", "+", " + ", "++"])).join(terms)


_NUMBER = re.compile(r"[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?")


def small_numbers_only(text):
    """No number that could ask for a giant bank (arbitrary text is not bounded otherwise)."""
    return all(float(v) == 0 or 0.1 <= float(v) <= 12 for v in _NUMBER.findall(text))


@fuzz(400)
@given(text=st.one_of(specs(), st.text(max_size=40).filter(small_numbers_only),
                      st.text(alphabet="boxgaussiandkmtn:@+-,.0123456789e ", max_size=30)
                      .filter(small_numbers_only),
                      st.text(max_size=20).map(lambda t: t + ".npz"),
                      st.sampled_from([".tif", ".tiff", ".mat", ".NPZ", ".Mat"]).map(
                          lambda suffix: f"/nonexistent/dir/bank{suffix}")))
@example("box:1-10+box:2-10@90")
@example("box:1e-300")
@example("disk:0.001")
@example("box:1-1e308:1e-10")
@example("box:1e20")
def test_bank_spec_gives_a_bank_or_one_line_error(text):
    """Any text: a bank of at least one PSF, or ValueError / TypeError in one line."""
    bank = assert_one_line_error(lambda: PSFBank.from_spec(text))
    if bank is not None:
        assert isinstance(bank, PSFBank) and len(bank) >= 1


quarters = st.integers(1, 16).map(lambda q: q / 4)  # 0.25 .. 4 px, exact in binary


@st.composite
def sane_terms(draw):
    """One TERM of the grammar that must be accepted, and the bank it stands for."""
    family = draw(st.sampled_from(["box", "motion", "gaussian", "disk"]))
    kind = draw(st.sampled_from(["one", "list", "span", "span with step"]))
    if kind == "one":
        values = [draw(quarters)]
        text = draw(exact_text(values[0]))
    elif kind == "list":
        values = draw(st.lists(quarters, min_size=1, max_size=4))
        text = ",".join(draw(exact_text(v)) for v in values)
    else:
        a, count = draw(quarters), draw(st.integers(1, 5))
        step = draw(quarters.map(lambda v: v / 2)) if kind == "span with step" else 1.0
        values = [a + step * i for i in range(count)]
        b = values[-1] + step * draw(st.sampled_from([0.0, 0.25, 0.5, 0.75]))  # inclusive end
        text = f"{draw(exact_text(a))}-{draw(exact_text(b))}"
        if kind == "span with step":
            text += ":" + draw(exact_text(step))
    if family in ("box", "motion"):
        angle = draw(st.one_of(st.none(), st.integers(-180, 360).map(float)))
        bank = PSFBank.motion(values, angle=angle or 0.0)
        if angle is not None:
            text += "@" + draw(exact_text(angle))
    else:
        bank = getattr(PSFBank, family)(values)
    return f"{family}:{text}", bank


@fuzz(150)
@given(terms=st.lists(sane_terms(), min_size=1, max_size=3),
       joint=st.sampled_from(["+", " + ", "+ "]))
def test_bank_spec_is_the_bank_it_names(terms, joint):
    """A spec of valid terms gives the bank of its terms' constructors, in order."""
    bank = PSFBank.from_spec(joint.join(text for text, _ in terms))
    expected = terms[0][1]
    for _, part in terms[1:]:
        expected = expected + part
    assert bank == expected
    np.testing.assert_allclose(bank.values, expected.values, rtol=1e-12)
    assert bank.families == expected.families
    assert bank.descriptions == expected.descriptions


# -- 5. files ------------------------------------------------------------------------------------

SUFFIXES = (".npz", ".tif", ".mat", ".png", ".npy")


def _valid_files():
    """The bytes of files blurmap writes or reads, made once: map, bank, TIFF, .mat, PNG, .npy."""
    with tempfile.TemporaryDirectory(prefix="blurmap-props-") as tmp:
        return _write_valid_files(Path(tmp))


def _write_valid_files(folder):
    rng = np.random.default_rng(1)
    image = rng.random((10, 24))
    bank = PSFBank.motion([1, 2.5]) + PSFBank.gaussian([0.6])
    bmap = identify(image, bank, patch=(1, 8), step=(3, 4), cache=CACHE)
    bmap.save(folder / "map.npz")
    bank.save(folder / "bank.npz")
    tifffile.imwrite(folder / "bank.tif", rng.random((3, 5, 5)), photometric="minisblack")
    cells = np.empty((1, 2), dtype=object)
    cells[0, 0], cells[0, 1] = np.ones((3, 3)), np.eye(2)
    scipy_io.savemat(folder / "bank.mat", {"kernels": cells})
    blurmap_io.write_image(folder / "image.png", image)
    np.save(folder / "image.npy", image)
    return {name: (folder / name).read_bytes() for name in
            ("map.npz", "bank.npz", "bank.tif", "bank.mat", "image.png", "image.npy")}


VALID = _valid_files()


@st.composite
def damaged(draw):
    """A valid file's bytes, truncated, with bytes overwritten, inserted or removed."""
    name = draw(st.sampled_from(sorted(VALID)))
    content = bytearray(VALID[name])
    for _ in range(draw(st.integers(0, 4))):
        action = draw(st.sampled_from(["truncate", "set", "set", "insert", "delete"]))
        at = draw(st.integers(0, max(0, len(content) - 1)))
        if action == "truncate":
            del content[at:]
        elif action == "set" and content:
            content[at] = draw(st.integers(0, 255))
        elif action == "insert":
            content[at:at] = draw(st.binary(min_size=1, max_size=8))
        elif content:
            del content[at:at + draw(st.integers(1, 16))]
    return Path(name).suffix, bytes(content)


FIELD_TYPES = (np.float64, np.float32, np.int64, np.int8, np.uint8, np.bool_, np.dtype("<U3"),
               np.complex128)


def small_arrays(dtypes=FIELD_TYPES, min_dims=0, max_dims=4, min_side=0):
    """Arrays that could stand in a file for any field: any small shape, a simple type."""
    return hnp.arrays(st.sampled_from(dtypes),
                      hnp.array_shapes(min_dims=min_dims, max_dims=max_dims, min_side=min_side,
                                       max_side=4))


@st.composite
def tampered_npz(draw):
    """A map or bank file written again with fields removed, replaced or resized (valid zip)."""
    name = draw(st.sampled_from(["map.npz", "bank.npz"]))
    with np.load(io.BytesIO(VALID[name])) as data:
        arrays = {key: data[key] for key in data.files}
    keys = sorted(arrays)
    for key in draw(st.lists(st.sampled_from(keys), max_size=3, unique=True)):
        if draw(st.booleans()):
            del arrays[key]
        else:
            arrays[key] = draw(small_arrays())
    if draw(st.booleans()):  # a plausible value of another shape: a map of another grid
        key = draw(st.sampled_from(keys))
        if key in arrays and np.ndim(arrays[key]) >= 1 and arrays[key].dtype.kind in "fiub":
            arrays[key] = np.resize(arrays[key], draw(hnp.array_shapes(max_dims=3,
                                                                        max_side=5)))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return ".npz", buffer.getvalue()


@st.composite
def tampered_banks(draw):
    """A TIFF or .mat file of any small arrays, as a user's calibration tool might write."""
    with tempfile.TemporaryDirectory() as tmp:
        if draw(st.booleans()):
            path = Path(tmp) / "bank.tif"
            stack = draw(small_arrays((np.float64, np.float32, np.uint8, np.uint16, np.int16,
                                       np.complex64), min_dims=2, min_side=1))
            tifffile.imwrite(path, stack, photometric="minisblack")
        else:
            path = Path(tmp) / "bank.mat"
            cell_values = st.one_of(small_arrays(max_dims=3), st.text(max_size=3))
            cells = draw(st.lists(cell_values, min_size=0, max_size=3))
            array = np.empty((1, len(cells)), dtype=object)
            for i, cell in enumerate(cells):
                array[0, i] = cell
            variables = {"kernels": array}
            if draw(st.booleans()):
                variables["stack"] = draw(small_arrays(max_dims=4))
            scipy_io.savemat(path, variables)
        return path.suffix, path.read_bytes()


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzzed-files")


def _read_every_way(path):
    bank = assert_one_line_error(lambda: PSFBank.load(path))
    assert bank is None or (isinstance(bank, PSFBank) and len(bank) >= 1)
    bmap = assert_one_line_error(lambda: BlurMap.load(path))
    assert bmap is None or isinstance(bmap, BlurMap)
    image = assert_one_line_error(lambda: blurmap_io.read_image(path))
    if hasattr(image, "close"):  # an open archive: close it before failing below
        image.close()
    assert image is None or isinstance(image, np.ndarray), type(image)


def _huge_grid_map():
    """A map file whose image_shape asks for a grid of 1e17 rows."""
    with np.load(io.BytesIO(VALID["map.npz"])) as data:
        arrays = {key: data[key] for key in data.files}
    arrays["image_shape"] = np.array([10**17, 24])
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


@fuzz(400)
@given(file=st.one_of(st.binary(max_size=600).map(lambda content: (None, content)), damaged(),
                      tampered_npz(), tampered_banks(),
                      st.sampled_from(sorted(VALID)).map(lambda n: (None, VALID[n]))),
       suffix=st.sampled_from(SUFFIXES), own_suffix=st.booleans())
@example(file=(None, VALID["bank.npz"]), suffix=".npy", own_suffix=False)
@example(file=(None, _huge_grid_map()), suffix=".npz", own_suffix=False)
def test_file_readers_read_or_fail_in_one_line(folder, file, suffix, own_suffix):
    """Any bytes under any of the suffixes: a bank, a map, an image, or one line of error."""
    natural, content = file
    path = folder / f"fuzzed{natural if own_suffix and natural else suffix}"
    path.write_bytes(content)
    _read_every_way(path)


def test_valid_files_are_read_back():
    """The fuzzed files start from files that are read: the damage is what the readers see."""
    with tempfile.TemporaryDirectory() as tmp:
        for name, content in VALID.items():
            path = Path(tmp) / name
            path.write_bytes(content)
            if name.startswith("bank"):
                assert len(PSFBank.load(path)) >= 2
            elif name == "map.npz":
                assert BlurMap.load(path).label.shape == (4, 5)
            else:
                assert blurmap_io.read_image(path).shape == (10, 24)
        assert zipfile.is_zipfile(Path(tmp) / "map.npz")
