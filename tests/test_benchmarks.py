"""Smoke test of the benchmarks: each script runs in its --quick mode and writes its results."""

import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import pytest

BENCHMARKS = Path(__file__).parents[1] / "benchmarks"
SCRIPTS = sorted(p.name for p in BENCHMARKS.glob("*.py") if p.name != "common.py")


@pytest.mark.parametrize("script", SCRIPTS)
def test_benchmark_quick_mode_writes_a_table_and_readable_figures(script, tmp_path):
    done = subprocess.run([sys.executable, script, "--quick", "--out", str(tmp_path)],
                          cwd=BENCHMARKS, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    tables = list(tmp_path.glob("*.md"))
    assert tables, f"{script} wrote no table"
    for table in tables:
        text = table.read_text()
        assert "Machine:" in text and "|---" in text, table.name
    for figure in tmp_path.glob("*.png"):
        assert iio.imread(figure).ndim == 3, figure.name
