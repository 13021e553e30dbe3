# make demo | make test | make bench — each creates .venv and installs from this repo's files.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip --disable-pip-version-check -q

.PHONY: install test test-fast lint format bench demo graph clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -e '.[test,tools]'
	touch $@

$(VENV)/.bench-installed: $(VENV)/.installed
	$(PIP) install -e '.[test,bench]'
	touch $@

install: $(VENV)/.installed

test: $(VENV)/.bench-installed
	$(PY) -m pytest -q --durations=25

test-fast: $(VENV)/.bench-installed
	$(PY) -m pytest -q -m "not slow"

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(VENV)/.installed
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: $(VENV)/.bench-installed
	$(PY) -m bench

demo: $(VENV)/.installed
	$(PY) examples/demo.py

graph:
	$(PYTHON) tools/import_graph.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis out
