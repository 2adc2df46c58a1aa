"""What the CLI tests of the regularised map share: a saved image's identify arguments and
the regularisation record a run wrote."""

import json
from pathlib import Path

import numpy as np


def identify_args(tmp_path, image, bank, *, name="scene.npy", patch="15", step=None):
    """``blurmap identify`` of ``image``, saved as ``tmp_path / name``, with ``bank``, the
    patch and the step, without the cache or the progress bar (options and --out to add)."""
    path = Path(tmp_path) / name
    np.save(path, image)
    args = ["identify", str(path), "--bank", bank, "--patch", patch]
    return args + (["--step", step] if step else []) + ["--no-cache", "--quiet"]


def regularization(out):
    """The ``regularization`` record of the ``summary.json`` a run wrote in ``out``."""
    return json.loads((Path(out) / "summary.json").read_text())["regularization"]
