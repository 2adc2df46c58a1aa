VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip

BENCHMARKS := fig1_motion fig23_coded fig4_objects real_data ablations timing perf scaling \
	truncation

.PHONY: demo test bench clean

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet -e .
	touch $@

$(VENV)/.installed-test: $(VENV)/.installed
	$(PIP) install --quiet -e ".[test]"
	touch $@

$(VENV)/.installed-bench: $(VENV)/.installed
	$(PIP) install --quiet -e ".[bench]"
	touch $@

demo: $(VENV)/.installed
	$(VENV)/bin/blurmap demo --out demo_output

# One BLAS thread per test worker: each worker has a core, and BLAS threads spinning on the
# other's cost more than they gain (2 cores: 288 -> 228 s). The tests that need several
# threads ask for them (workers=, Execution(workers=...)).
test: $(VENV)/.installed-test
	$(VENV)/bin/ruff check src tests benchmarks
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \
		$(PY) -m pytest -n auto --dist worksteal src tests

# Every table and figure of benchmarks/results, from scratch: an empty decomposition cache,
# so that every timing and the total (under 30 min on 2 cores) are those of a fresh clone.
bench: $(VENV)/.installed-bench
	export BLURMAP_CACHE=$$(mktemp -d) && cd benchmarks && rc=0 && \
	for b in $(BENCHMARKS); do echo "== $$b"; $(abspath $(PY)) $$b.py || { rc=1; break; }; \
	done; rm -rf "$$BLURMAP_CACHE"; exit $$rc

clean:
	rm -rf $(VENV) demo_output .pytest_cache .hypothesis
