"""Smoke test of the benchmarks: each script runs in its --quick mode and writes its results."""

import importlib
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from blurmap import PSFBank, identify
from blurmap.appearance import labels_energy

BENCHMARKS = Path(__file__).parents[1] / "benchmarks"
# the scripts (helpers such as common.py and edge_peer.py are modules they import)
SCRIPTS = sorted(p.name for p in BENCHMARKS.glob("*.py") if "__main__" in p.read_text())
ONE_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""A script's BLAS on one thread: each test worker has a core, and BLAS threads spinning on
the other worker's core cost more than they gain."""


@pytest.mark.parametrize("script", SCRIPTS)
def test_benchmark_quick_mode_writes_its_tables_and_readable_figures(script, tmp_path):
    done = subprocess.run([sys.executable, script, "--quick", "--out", str(tmp_path)],
                          cwd=BENCHMARKS, capture_output=True, text=True, timeout=240,
                          env={**os.environ, **ONE_THREAD})
    assert done.returncode == 0, done.stderr[-2000:]
    reports = [path.read_text() for path in tmp_path.glob("*.md")]
    assert any("|---" in text for text in reports), f"{script} wrote no table"
    assert all("Machine:" in text for text in reports), f"{script}: a report names no machine"
    for figure in tmp_path.glob("*.png"):
        assert iio.imread(figure).ndim == 3, figure.name


def test_the_prior_limits_corrections_change_only_the_patches_beyond_doubt(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    limits = importlib.import_module("prior_limits")
    fig4 = importlib.import_module("fig4_objects")
    bank = PSFBank.from_spec(fig4.BANK_SPEC)
    still, up = fig4.label_of(bank, "none", 1), fig4.label_of(bank, "vertical", 4)
    truth = np.full((30, 30), still)
    truth[5:20, 5:20] = up
    labels = truth.copy()
    labels[10:15, 10:15] = still  # the object's core, 5+ steps inside it
    labels[5, 5:20] = still  # its outline: within the margin, left alone
    labels[26:29, 26:29] = fig4.label_of(bank, "horizontal", 3)  # the far background
    labels[21, 8] = fig4.label_of(bank, "vertical", 6)  # next to the object: left alone
    found = limits.corrections(labels, truth, bank)
    filled, cleared, both = (found[name] for name in limits.CORRECTIONS)
    assert np.array_equal(filled != labels, (labels == still) & (truth == up)
                          & np.pad(np.ones((9, 9), bool), ((8, 13), (8, 13))))
    assert np.all(filled[10:15, 10:15] == up) and np.all(filled[5, 5:20] == still)
    assert np.array_equal(cleared != labels, np.pad(np.ones((3, 3), bool), ((26, 1), (26, 1))))
    assert np.all(cleared[26:29, 26:29] == still) and cleared[21, 8] == labels[21, 8]
    assert np.array_equal(both, np.where(filled != labels, filled, cleared))


def test_the_prior_limits_energy_terms_sum_to_the_energy_regularize_minimises(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    limits = importlib.import_module("prior_limits")
    rng = np.random.default_rng(0)
    image = rng.random((40, 40))
    raw = identify(image, PSFBank.motion([1, 3]), patch=9, step=4, cache=False)
    labels = rng.integers(0, 2, size=raw.grid.shape)
    prior = np.array([0.7, 0.3])
    terms = limits.energy_parts(raw, image, labels, prior)
    assert list(terms) == list(limits.TERMS)
    assert sum(terms.values()) == pytest.approx(
        labels_energy(raw, image, labels, label_prior=prior), rel=1e-9)
    assert terms["pairwise"] > 0 and terms["label prior"] > 0
