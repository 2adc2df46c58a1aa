"""Smoke test of the benchmarks: each script runs in its --quick mode and writes its results."""

import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import pytest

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
