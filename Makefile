# Two commands work on a fresh clone (each sets itself up):
#   make paper   the main job: the paper's LQR/MPC comparison with defaults
#   make test    the test suite (what CI runs)
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
OUT    ?= out

.PHONY: setup install test test-fast lint test-viewer viewer-check paper bench campaign clean

$(BIN)/twsbr: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet ".[test]"
	touch $@

setup: $(BIN)/twsbr

# the package itself is reinstalled every time (not its dependencies), so the
# targets below always run the current tree, installed as a user would have it
install: setup
	rm -rf build  # setuptools reuses build/lib: a module moved or removed would stay installed
	$(BIN)/pip install --quiet --no-deps --force-reinstall .

test: install viewer-check
	cd tests && ../$(BIN)/pytest -q -p no:cacheprovider --durations=25
	$(BIN)/python -m benchmarks --smoke --out $(OUT)/bench-smoke

# the inner loop (< 2 min on 2 cores): no slow test, no browser, no cluster
test-fast: install
	cd tests && ../$(BIN)/pytest -q -p no:cacheprovider -m "not slow and not viewer and not cluster"

# the linter, the formatter (check only) and the type checker, as CI runs them
lint: setup
	$(BIN)/pip install --quiet ".[lint]"
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# the end-to-end test in Foxglove Studio 1.48 (tests/viewer/test_viewer.py): needs node,
# Debian's chromium and `npm ci` in tests/viewer (.ci/run installs them)
CHROMIUM ?= /usr/bin/chromium
viewer-check:
	@if command -v node >/dev/null && [ -x "$(CHROMIUM)" ] && [ -d tests/viewer/node_modules ]; then \
	  echo "viewer test: will run (node, $(CHROMIUM), tests/viewer/node_modules found)"; \
	else \
	  echo "viewer test: SKIPPED - it needs node, Debian's chromium ($(CHROMIUM)) and 'npm ci' in tests/viewer (see .ci/run)"; \
	fi

test-viewer: install viewer-check
	cd tests && TWSBR_CHROMIUM=$(CHROMIUM) ../$(BIN)/pytest -q -p no:cacheprovider -rs viewer/test_viewer.py

paper: install
	$(BIN)/twsbr bench paper --out $(OUT)/paper

# the robustness campaign on a local Dask cluster (README "Campaigns"); rerun to resume
campaign: install
	$(BIN)/twsbr campaign robustness --out $(OUT)/campaign/robustness

bench: install
	$(BIN)/pip install --quiet ".[bench]"
	$(BIN)/python -m benchmarks --out $(OUT)/bench

clean:
	rm -rf $(VENV) $(OUT) build *.egg-info
