"""The result: a :class:`BlurMap`, one PSF label per patch with what it means, and its file."""

import json
from dataclasses import dataclass, field

import numpy as np

from . import io
from .aperture import ApertureEvidence
from .bank import PSFBank
from .engine import LocalSmoothness, SceneSpectrum, check_scene_blur
from .grid import NOT_COVERED, PatchGrid
from .posterior import refined_value
from .scoring import AlphaSearch, GridScores

FILE_VERSION = 9
_PATCH_FIELDS = ("label", "value", "value_refined", "alpha", "noise_sigma", "confidence",
                 "alpha_at_edge", "mask")


@dataclass(eq=False)
class BlurMap:
    """One PSF label per patch and what it means: the result of :func:`blurmap.identify`.

    Attributes
    ----------
    scores : GridScores
        Per PSF and patch: ``cost``, ``log_alpha``, ``residual``, ``at_edge``, and the
        :class:`PatchGrid` (also reachable as ``bmap.cost``, ``bmap.grid``, ...).
    bank : PSFBank
        The candidate PSFs.
    mask : ndarray of bool, shape (rows, cols)
        Patches chosen for estimation (by default the texture test's).
    label : ndarray of int
        Index of the chosen PSF in ``bank``; -1 where the patch was not estimated.
    value : ndarray of float
        ``bank.values[label]`` (in ``bank.unit``); NaN where not estimated.
    alpha : ndarray of float
        The fitted ``alpha = sigma_b^2 / sigma_x^2`` of the chosen PSF; NaN where not.
    noise_sigma : ndarray of float
        The fitted noise standard deviation ``sqrt(S(alpha) / (N - 1))`` of the chosen
        PSF; NaN where not estimated.
    confidence : ndarray of float
        The posterior at the chosen label: its maximum in a raw map, but on the ambiguous
        patches (where the label is chosen among the PSFs the profile cannot tell apart; in
        a regularised map the label minimises the MRF's energy, which its marginals may not
        peak at on a few patches). NaN where not estimated.
    alpha_at_edge : ndarray of bool
        The optimum of the chosen PSF sat on an end of the searched alpha range. log GL has
        finite limits at both ends: at the low end the noise is below what the patch
        resolves (``noise_sigma`` tends to 0, the label stays valid), at the high end the
        patch is all noise (every PSF scores alike, ``confidence`` is about 1/K).
    posterior : ndarray of float, shape (K, rows, cols)
        Probability of each PSF per patch, under a uniform prior over the bank
        (:func:`blurmap.posterior.posterior`); NaN where the patch was not scored, summing
        to 1 elsewhere. In a regularised map, the MRF's marginals (see
        :func:`blurmap.regularize`).
    value_refined : ndarray of float
        A value between those of the bank: the posterior mean of the value over the PSFs of
        the label's family (:func:`blurmap.posterior.refined_value`); ``value`` where the
        family has fewer than 3 PSFs. NaN where not estimated.
    regularization : dict or None
        None for a raw map; for a map from :func:`blurmap.regularize`, the settings it used.
    settings : dict or None
        What :func:`blurmap.identify` decided for the image: ``eight_bit`` (the image was
        stored with 8 bits, so the defaults for photographs apply, here and in
        :func:`blurmap.regularize`), ``scales`` and ``dither`` (the values used); None for
        a map made otherwise (:func:`blurmap.select`, files of version 5 and before).
    aperture : ApertureEvidence or None
        The orientation of every patch and the profile scores of the ambiguous ones
        (:mod:`blurmap.aperture`); None where not computed (1-D patches, a bank whose PSFs
        differ along every direction, ``identify(..., aperture=False)``).
    scale : ndarray of int or None
        For a map of several scales (``identify(..., scales=...)``), the factor of the block
        means whose image decided each patch (1: full resolution; 0 where none did); None
        for a map of one scale.
    timings : dict
        Seconds per stage (``texture_s``, ``decompose_s``, ``score_s`` with its
        ``projection_s`` and ``search_s`` summed over threads, ``total_s``), the projection
        route and the modes projected.

    Notes
    -----
    Two maps are equal (``==``) when their grids, banks, methods and every array are equal
    (NaN equal to NaN); timings are not compared.
    """

    scores: GridScores
    bank: PSFBank
    mask: np.ndarray
    label: np.ndarray
    value: np.ndarray
    alpha: np.ndarray
    noise_sigma: np.ndarray
    confidence: np.ndarray
    alpha_at_edge: np.ndarray
    timings: dict = field(default_factory=dict)
    posterior: np.ndarray | None = None
    value_refined: np.ndarray | None = None
    regularization: dict | None = None
    scale: np.ndarray | None = None
    aperture: ApertureEvidence | None = None
    settings: dict | None = None

    def __post_init__(self):
        from .selection import scores_posterior  # selection builds maps

        if self.posterior is None:
            self.posterior = scores_posterior(self.scores, self.bank, self.aperture)
        if self.value_refined is None:
            self.value_refined = refined_value(self.posterior, self.label, self.bank)

    # -- views on the scores and the grid -------------------------------------------------------

    @property
    def grid(self):
        """The :class:`PatchGrid`."""
        return self.scores.grid

    @property
    def cost(self):
        """``min over alpha of log GL``, (K, rows, cols); NaN where not scored."""
        return self.scores.cost

    @property
    def log_alpha(self):
        """log of the minimising alpha of every PSF, (K, rows, cols); NaN where not scored."""
        return self.scores.log_alpha

    @property
    def residual(self):
        """``S`` at the minimum of every PSF, (K, rows, cols); NaN where not scored."""
        return self.scores.residual

    @property
    def method(self):
        return self.scores.method

    @property
    def scene_blur(self):
        """The prior's scene blur in px (0: the paper's prior), fitted or given, or its
        :class:`blurmap.engine.SceneSpectrum` (``scene_blur="sharpest"``), or a
        :class:`blurmap.engine.LocalSmoothness` of either (``local_smoothness=True``)."""
        return self.scores.scene_blur

    @property
    def rows(self):
        return self.grid.rows

    @property
    def cols(self):
        return self.grid.cols

    @property
    def patch(self):
        return self.grid.patch

    @property
    def step(self):
        return self.grid.step

    @property
    def image_shape(self):
        return self.grid.image_shape

    @property
    def textured(self):
        """The mask (named so when it could only come from the texture test)."""
        return self.mask

    @property
    def estimated(self):
        """Boolean grid of the patches that received a label."""
        return self.label >= 0

    @property
    def prior_member(self):
        """Under local smoothness (``scene_blur`` a
        :class:`blurmap.engine.LocalSmoothness`), the member of the prior that each patch's
        label took: the scene's smoothness fitted on the patch, an index into
        ``scene_blur.members`` (0: the base; else smoother along the axis
        ``scene_blur.member_axes[m]`` with the exponent ``scene_blur.member_exponents[m]``).
        On an ambiguous patch, whose label its profile chose, the member the whole patch
        took at that label: a striped patch reads smoother along its stripes. On a patch a
        coarse scale decided (``bmap.scale``), the member of that scale's family: the same
        axis and exponent, in the scale's pixels. -1 where the
        patch has no label or no score (a regularised map labels unscored patches too),
        and everywhere under one prior (or in a file of version 8 and before)."""
        member = self.scores.member
        if member is None:
            return np.full(self.grid.shape, -1, dtype=np.int64)
        chosen = np.take_along_axis(member, np.maximum(self.label, 0)[None], axis=0)[0]
        return np.where(self.label >= 0, chosen, -1)

    @property
    def ambiguous(self):
        """Boolean grid of the patches with one dominant orientation along which the bank
        holds PSFs that the patch cannot tell apart (the aperture problem): scored on their
        profile across it (see :mod:`blurmap.aperture`). All False without ``aperture``."""
        if self.aperture is None:
            return np.zeros(self.grid.shape, dtype=bool)
        return self.aperture.ambiguous.copy()

    def __eq__(self, other):
        if not isinstance(other, BlurMap):
            return NotImplemented
        mine, theirs = self._arrays(), other._arrays()
        return (self.grid == other.grid and self.bank == other.bank
                and self.method == other.method and self.scene_blur == other.scene_blur
                and self.regularization == other.regularization
                and self.settings == other.settings
                and mine.keys() == theirs.keys()
                and all(_same(mine[k], theirs[k]) for k in mine))

    __hash__ = None

    def _arrays(self):
        arrays = {name: getattr(self, name) for name in _PATCH_FIELDS}
        arrays["posterior"] = self.posterior
        if self.scale is not None:
            arrays["scale"] = self.scale
        if self.aperture is not None:
            arrays.update({f"aperture_{name}": values
                           for name, values in self.aperture.arrays().items()})
        for score in ("cost", "log_alpha", "residual", "at_edge", "scored"):
            arrays[score] = getattr(self.scores, score)
        if self.scores.member is not None:
            arrays["member"] = self.scores.member
        return arrays

    def to_pixels(self, field="value", *, kind="nearest", uncovered=None):
        """A full-resolution map of a field of the patch grid.

        Parameters
        ----------
        field : str, optional
            A field of the patch grid: ``"value"``, ``"value_refined"``, ``"label"``,
            ``"noise_sigma"``, ``"confidence"``, ``"alpha"``, ``"mask"``, ``"estimated"``, ...
        kind : {"nearest", "linear"}, optional
            "nearest": each pixel takes the field of the patch centred nearest; "linear":
            float fields interpolated between the patch centres (patches not estimated
            left out), see :meth:`PatchGrid.to_pixels`. Labels and masks are always
            nearest.
        uncovered : scalar, optional
            Value of the pixels that no patch covers (margins, gaps where the step exceeds
            the patch). Default: ``NOT_COVERED`` (-2) for ``"label"``, False for boolean
            fields, NaN otherwise.

        Returns
        -------
        ndarray, image shape
            Patches that were not estimated give NaN (-1, ``NOT_ESTIMATED``, for
            ``"label"``); pass another ``uncovered`` to tell uncovered pixels apart in a float
            map, or use ``bmap.grid.coverage()``.

        Examples
        --------
        >>> from blurmap import identify
        >>> bank = PSFBank.motion([1, 3])
        >>> img = np.random.default_rng(0).random((8, 12))
        >>> bmap = identify(img, bank, patch=(1, 5), cache=False)
        >>> labels = bmap.to_pixels("label")
        >>> labels.shape, int(labels[0, -1])
        ((8, 12), -2)
        """
        grid_values = getattr(self, field, None)
        if not isinstance(grid_values, np.ndarray) or grid_values.shape != self.grid.shape:
            raise ValueError(f"field {field!r} is not a map of the patch grid")
        if uncovered is None:
            uncovered = (NOT_COVERED if field == "label" else
                         False if grid_values.dtype == bool else np.nan)
        return self.grid.to_pixels(grid_values, kind=kind, uncovered=uncovered)

    def raw(self):
        """The map of the raw labels (least cost per patch) from this map's scores and mask:
        a regularised map keeps every score, so the raw one is rebuilt exactly.

        Examples
        --------
        >>> from blurmap import identify
        >>> img = np.random.default_rng(0).random((8, 20))
        >>> bmap = identify(img, PSFBank.motion([1, 2]), patch=(1, 10), cache=False)
        >>> bmap.raw() == bmap
        True
        """
        from .selection import select  # selection builds maps

        if self.regularization is None:
            return self
        raw = select(self.scores, self.bank, mask=self.mask, timings=self.timings,
                     aperture=self.aperture)
        raw.scale, raw.settings = self.scale, self.settings
        return raw

    # -- files ----------------------------------------------------------------------------------

    def save(self, path):
        """Write the map to ``.npz``: plain arrays only, read back without unpickling.

        Examples
        --------
        >>> import tempfile, pathlib
        >>> from blurmap import identify
        >>> img = np.random.default_rng(0).random((8, 20))
        >>> bmap = identify(img, PSFBank.motion([1, 2]), patch=(1, 10), cache=False)
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "map.npz"
        >>> bmap.save(path)
        >>> BlurMap.load(path) == bmap
        True
        """
        io.write_npz(path, **self._file_arrays())

    def to_zarr(self, store):
        """Write the map to a Zarr store (a directory): the arrays of :meth:`save`, each a
        Zarr array (the cost volume, K x rows x cols, chunked), the texts as attributes.
        Needs ``zarr`` (``pip install blurmap[dask]``).

        Examples
        --------
        >>> import tempfile, pathlib, zarr
        >>> from blurmap import identify
        >>> store = pathlib.Path(tempfile.mkdtemp()) / "map.zarr"
        >>> bmap = identify(np.random.default_rng(1).random((6, 30)), PSFBank.motion([1, 3]),
        ...                 patch=(1, 15), cache=False)
        >>> bmap.to_zarr(store)
        >>> zarr.open_group(str(store), mode="r")["cost"].shape, BlurMap.from_zarr(store) == bmap
        ((2, 6, 2), True)
        """
        io.write_zarr(store, self._file_arrays())

    @classmethod
    def from_zarr(cls, path):
        """Read a map written by :meth:`to_zarr`.

        Raises
        ------
        ValueError
            Not a Zarr store of a blurmap map, damaged or inconsistent.
        """
        return _map_of(io.read_zarr(path), path, "store")

    def _file_arrays(self):
        grid = self.grid
        return dict(
            **self._arrays(), rows=grid.rows, cols=grid.cols,
            patch=np.array(grid.patch), step=np.array(grid.step),
            image_shape=np.array(grid.image_shape), method=np.str_(self.method),
            scene_blur=_scene_blur_array(self.scene_blur),
            local_smoothness=_smoothness_array(self.scene_blur),
            log_alpha_grid=self.scores.log_alpha_grid,
            version=np.int64(FILE_VERSION),
            regularization=np.str_(io.json_text(self.regularization)),
            settings=np.str_(io.json_text(self.settings)),
            **io.bank_arrays(self.bank, prefix="bank_"))

    @classmethod
    def load(cls, path, *, allow_pickle=False):
        """Read a map written by :meth:`save`.

        ``allow_pickle=True`` also reads maps written by blurmap 0.1 with a bank of mixed
        PSF sizes, which stored it as pickled objects. It is unsafe: unpickling runs
        whatever code the file names, so use it only on files you made yourself.

        Raises
        ------
        ValueError
            Not a blurmap file, damaged, inconsistent, or pickled without ``allow_pickle``.
        """
        return _map_of(io.load_npz(path, allow_pickle=allow_pickle), path, "file")


def _map_of(data, path, kind):
    """The map of the arrays read from ``path`` (a blurmap "file" or "store"), or one line
    saying what is wrong with them."""
    try:
        return _from_arrays(data)
    except KeyError as err:
        raise ValueError(f"{str(path)!r} is not a blurmap {kind}: no {err}") from None
    except (ValueError, TypeError) as err:
        raise ValueError(f"{str(path)!r} is not a valid blurmap {kind}: {err}") from None


def _from_arrays(data):
    image_shape, patch, step = (_pair_of_counts(data, key) for key in
                                ("image_shape", "patch", "step"))
    bank = PSFBank(**io.bank_fields(data, prefix="bank_"))
    cost = _real(data, "cost")
    # the grid's shape from arithmetic first: a damaged image_shape must not allocate
    expected = (len(bank), *((n - p) // s + 1 for n, p, s in zip(image_shape, patch, step,
                                                                  strict=True)))
    if cost.shape != expected or min(expected) < 1:
        raise ValueError(f"cost {cost.shape} does not match {len(bank)} PSFs on the grid of "
                         f"{patch} patches, step {step}, over {image_shape}")
    grid = PatchGrid.for_image(image_shape, patch, step=step)
    missing = np.full(cost.shape, np.nan)  # files of blurmap 0.1 kept the chosen PSF's only
    scores = GridScores(
        grid=grid, cost=cost, log_alpha=_real(data, "log_alpha", missing),
        residual=_real(data, "residual", missing),
        at_edge=data.get("at_edge", np.zeros(cost.shape, dtype=bool)),
        scored=data.get("scored", np.isfinite(cost).all(axis=0)), method=str(data["method"]),
        scene_blur=_scene_blur(data),
        log_alpha_grid=data.get("log_alpha_grid", AlphaSearch().log_grid))
    scores.member = _member(data, scores)
    mask = data["mask"] if "mask" in data else data["textured"]
    optional = ("value_refined",)  # absent from files of version 2 and before
    fields_ = {name: _real(data, name) for name in _PATCH_FIELDS
               if name != "mask" and (name in data or name not in optional)}
    fields_["label"] = fields_["label"].astype(np.int64)
    for name, values in {**fields_, "mask": mask}.items():
        if np.shape(values) != grid.shape:
            raise ValueError(f"{name} {np.shape(values)} is not a map of the grid {grid.shape}")
    posterior = _real(data, "posterior") if "posterior" in data else None
    if posterior is not None and posterior.shape != cost.shape:
        raise ValueError(f"posterior {posterior.shape} does not match the costs {cost.shape}")
    scale = None
    if "scale" in data:
        scale = np.asarray(data["scale"])
        if scale.shape != grid.shape or scale.dtype.kind not in "iu" or np.any(scale < 0):
            raise ValueError("scale must be a map of the grid of non-negative integers")
        scale = scale.astype(np.int64)
    return BlurMap(scores=scores, bank=bank, mask=np.asarray(mask, dtype=bool), **fields_,
                   posterior=posterior, regularization=_record(data, "regularization"),
                   scale=scale, aperture=_aperture(data, cost.shape),
                   settings=_record(data, "settings"))


def _member(data, scores):
    """The member of the family each PSF took per patch (version 9); None in files of one
    prior, and of a family before version 9."""
    if "member" not in data:
        return None
    member = np.asarray(data["member"])
    if not isinstance(scores.scene_blur, LocalSmoothness):
        raise ValueError("member is for a map under local smoothness")
    if member.shape != scores.cost.shape or member.dtype.kind not in "iu":
        raise ValueError(f"member must be integers of the costs' shape {scores.cost.shape}")
    if np.any(member < -1) or np.any(member >= len(scores.scene_blur.members)):
        raise ValueError(f"member must lie in -1..{len(scores.scene_blur.members) - 1}")
    if not np.array_equal(member < 0, np.isnan(scores.cost)):
        raise ValueError("member must be -1 exactly where a PSF has no cost")
    return member.astype(np.int64)


def _aperture(data, shape):
    """The aperture evidence: absent from files of version 4 and before."""
    if "aperture_ambiguous" not in data:
        return None
    fields_ = {name: np.asarray(_real(data, f"aperture_{name}")) for name in
               ("coherence", "angle", "ambiguous", "cost", "log_alpha", "length")}
    for name, values in fields_.items():
        expected = shape if name in ("cost", "log_alpha") else shape[1:]
        if values.shape != expected:
            raise ValueError(f"aperture_{name} {values.shape} is not of the shape {expected}")
    if fields_["length"].dtype.kind not in "iu" or fields_["ambiguous"].dtype != bool:
        raise ValueError("aperture_length must be integers and aperture_ambiguous booleans")
    fields_["length"] = fields_["length"].astype(np.int64)
    return ApertureEvidence(**fields_)


def _scene_blur_array(scene_blur):
    """The prior as stored: the scene blur, or the table of a scene spectrum (version 7); of
    a LocalSmoothness, its base (its parameters: :func:`_smoothness_array`)."""
    scene_blur = getattr(scene_blur, "base", scene_blur)
    if isinstance(scene_blur, SceneSpectrum):
        return np.array(scene_blur.ratio)
    return np.float64(scene_blur)


def _smoothness_array(scene_blur):
    """``price, knee, exponents...`` of a LocalSmoothness (version 8), else empty."""
    if not isinstance(scene_blur, LocalSmoothness):
        return np.zeros(0)
    return np.array([scene_blur.price, scene_blur.knee, *scene_blur.exponents])


def _scene_blur(data):
    """The prior: its base (:func:`_base_scene_blur`), in a LocalSmoothness where the file
    holds one's parameters."""
    base = _base_scene_blur(data)
    smoothness = np.asarray(data.get("local_smoothness", np.zeros(0)))
    if smoothness.size == 0:
        return base
    if smoothness.ndim != 1 or smoothness.size < 3 or smoothness.dtype.kind not in "fiu":
        raise ValueError("local_smoothness must hold a price, a knee and exponents")
    price, knee, *exponents = (float(v) for v in smoothness)
    return LocalSmoothness(base, exponents=exponents, price=price, knee=knee)


def _base_scene_blur(data):
    """The prior's scene blur: 0 in files of version 3 and before; a 2-D table is a scene
    spectrum."""
    if "scene_blur" not in data:
        return 0.0
    value = np.asarray(data["scene_blur"])
    if value.dtype.kind not in "fiu" or value.ndim not in (0, 2):
        raise ValueError("scene_blur must be one number or a 2-D table of a scene spectrum")
    if value.ndim == 2:
        return SceneSpectrum(value)
    return check_scene_blur(value.item())


def _record(data, key):
    """The ``regularization`` or ``settings`` record: JSON text of a dict, or of null
    (absent: null)."""
    if key not in data:
        return None
    try:
        record = json.loads(str(data[key]))
    except json.JSONDecodeError:
        raise ValueError(f"{key} is not JSON text") from None
    if record is not None and not isinstance(record, dict):
        raise ValueError(f"{key} must be a JSON object or null")
    return record


def _pair_of_counts(data, key):
    values = np.asarray(data[key])
    if values.shape != (2,) or values.dtype.kind not in "iu" or np.any(values < 1):
        raise ValueError(f"{key} must be two positive integers, got {values.tolist()!r:.60}")
    return tuple(int(v) for v in values)


def _real(data, key, default=None):
    """``data[key]`` (or ``default``) if it is a real-valued (or boolean) array."""
    if key not in data and default is not None:
        return default
    values = np.asarray(data[key])
    if values.dtype.kind not in "biuf":
        raise ValueError(f"{key} must be real numbers, got dtype {values.dtype}")
    return values


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    if np.issubdtype(a.dtype, np.floating) or np.issubdtype(b.dtype, np.floating):
        return bool(np.array_equal(a, b, equal_nan=True))
    return bool(np.array_equal(a, b))
