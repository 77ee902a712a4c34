# Two commands work on a fresh clone (each sets itself up):
#   make paper   the main job: the paper's LQR/MPC comparison with defaults
#   make test    the test suite (what CI runs)
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
OUT    ?= out

.PHONY: setup test paper bench-smoke bench clean

$(BIN)/twsbr: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet ".[test]"
	touch $@

setup: $(BIN)/twsbr

test: setup
	cd tests && ../$(BIN)/pytest -q -p no:cacheprovider
	$(BIN)/python -m benchmarks --smoke --out $(OUT)/bench-smoke

paper: setup
	$(BIN)/twsbr bench paper --out $(OUT)/paper

bench: setup
	$(BIN)/pip install --quiet ".[bench]"
	$(BIN)/python -m benchmarks --out $(OUT)/bench

clean:
	rm -rf $(VENV) $(OUT) build *.egg-info
