# R2R Supervisor — the two commands of the Quick start, and their helpers.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
R2R_PORT ?= 8000
STAMP   = $(VENV)/.installed

.PHONY: run test test-slow lint typecheck install clean bench models

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,plot,postgres]'
	$(BIN)/python -m control_core.jit  # compile the numba tick kernels into their on-disk cache (~10 s, once)
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	R2R_PORT=$(R2R_PORT) $(BIN)/r2r serve --port $(R2R_PORT)

lint: $(STAMP)
	$(BIN)/ruff check control_core backend tests benchmarks

typecheck: $(STAMP)
	$(BIN)/mypy

test: $(STAMP) lint typecheck
	$(BIN)/pytest -m "not slow"

test-slow: $(STAMP)
	$(BIN)/pytest -m slow

bench: $(STAMP)
	$(BIN)/r2r bench

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

# Regenerate the monitor models shipped in control_core/models (the 900k-sample healthy dataset, ~1.5 min each).
models: $(STAMP)
	$(BIN)/r2r train --preset rich --out control_core/models/monitor-rich.npz
	$(BIN)/r2r train --preset paper --out control_core/models/monitor-paper.npz
