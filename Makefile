# speedmpc: every target creates or reuses the virtual environment .venv inside the repo.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Extras installed into .venv: the test suite uses SUMO, Dask and do-mpc ('bench', also for make bench);
# 'docs' builds the documentation (make docs); 'wltp' brings the WLTC cycle tables.
EXTRAS ?= test,sumo,dask,bench,docs,wltp

.PHONY: demo test validate bench docs clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $(STAMP)

## demo: the main job, MPC vs PI vs LPF over the bundled scenarios (results/compare)
demo: $(STAMP)
	$(VENV)/bin/speedmpc compare

## test: the default test suite (slow studies and benchmarks excluded)
test: $(STAMP)
	$(PY) -m pytest -q

validate: $(STAMP)
	$(VENV)/bin/speedmpc validate

## bench: benchmarks against peers, measured in one run
bench: $(STAMP)
	$(VENV)/bin/speedmpc bench

## docs: the user documentation and API reference, HTML in build/docs (warnings are errors)
docs: $(STAMP)
	$(PY) -m sphinx -W --keep-going -b html docs build/docs

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
