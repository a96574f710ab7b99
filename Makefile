# Entry points: `make demo`, `make test` (the fast suite, for the edit-test
# loop) and `make test-all` (everything, the slow accuracy tests included).
# Each does all set-up first and is idempotent: a finished set-up is detected
# by stamp files and skipped.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.transplant-installed
SYSSTAMP := $(VENV)/.system-packages-ok
CORES ?= 2

.PHONY: setup system-packages demo test test-all bench clean-results

setup: $(STAMP)

# Debian packages: SuiteSparse headers (CHOLMOD for scikit-sparse) and libGL (pymeshlab).
$(SYSSTAMP): scripts/system-packages.sh scripts/node/package-lock.json
	@bash scripts/system-packages.sh
	@mkdir -p $(VENV) && touch $@

$(STAMP): $(SYSSTAMP) pyproject.toml requirements.lock
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip setuptools wheel
	$(BIN)/python -m pip install --quiet -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $@

demo: $(STAMP)
	@start=$$(date +%s); \
	$(BIN)/snakemake --cores $(CORES) --quiet rules && \
	$(BIN)/snakemake --cores $(CORES) --report results/report.html --quiet && \
	echo "demo finished in $$(( $$(date +%s) - start )) s" && \
	cat results/demo/report/table1.md && \
	echo && \
	echo "Report (Table 1, strips, plots, viewer): results/report.html" && \
	echo "Pictures with captions: results/demo/report/index.html" && \
	echo "Viewer (source and targets side by side, offline): results/demo/report/viewer/index.html" && \
	for d in results/demo/export/*/; do echo "Exports: $$d: $$(cd $$d && ls | tr '\n' ' ')"; done

# the fast suite: every module and the workflow on a tiny dataset
test: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m pytest -q -m "not slow"

# everything: the slow end-to-end and accuracy tests too (what CI runs)
test-all: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m pytest -q

bench: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python bench/run_all.py

clean-results:
	rm -rf results logs benchmarks .snakemake
