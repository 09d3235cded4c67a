# Two commands from a fresh clone; each does its own set-up (a .venv with the package
# installed from this checkout, not editable, so the wheel's bundled data is what runs).
VENV ?= .venv
PY := $(VENV)/bin/python
SOURCES := pyproject.toml $(shell find hydroarc hydroarc_jax identification tuning data -type f -not -path '*/__pycache__/*' 2>/dev/null)
OUT ?= out

.PHONY: demo test test-all bench clean

$(VENV)/.installed: $(SOURCES)
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet ".[test]"
	touch $@

## demo: commissioning from cold on the bundled logs (see docs/commissioning.md): identify,
## tune from the paper's gains (what an un-commissioned machine runs; CMA-ES with the
## standstill and valve-activity limits as constraints, one CPU device per core), the
## acceptance gate (data/acceptance.json) on held-out scenarios against the paper's gains,
## export of passing gains only; OUT/pipeline/pipeline.toml holds the settings it used
demo: $(VENV)/.installed
	$(VENV)/bin/hydroarc pipeline --out $(OUT)/pipeline

## test: the test suite (slow tests excluded; under 10 minutes on 2 cores)
test: $(VENV)/.installed
	$(PY) -m pytest -q -m "not slow"

## test-all: including the slow tests
test-all: $(VENV)/.installed
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) build dist *.egg-info
