# Two commands work on a fresh clone (each sets itself up):
#   make paper   the main job: the paper's LQR/MPC comparison with defaults
#   make test    the test suite (what CI runs)
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
OUT    ?= out

.PHONY: setup install test paper bench clean

$(BIN)/twsbr: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet ".[test]"
	touch $@

setup: $(BIN)/twsbr

# the package itself is reinstalled every time (not its dependencies), so the
# targets below always run the current tree, installed as a user would have it
install: setup
	$(BIN)/pip install --quiet --no-deps --force-reinstall .

test: install
	cd tests && ../$(BIN)/pytest -q -p no:cacheprovider
	$(BIN)/python -m benchmarks --smoke --out $(OUT)/bench-smoke

paper: install
	$(BIN)/twsbr bench paper --out $(OUT)/paper

bench: install
	$(BIN)/pip install --quiet ".[bench]"
	$(BIN)/python -m benchmarks --out $(OUT)/bench

clean:
	rm -rf $(VENV) $(OUT) build *.egg-info
