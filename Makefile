# The two commands of the README: `make demo` (set up, then run the thesis demo) and
# `make test` (set up, then run the whole test suite). Both create ./.venv on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out/demo

.PHONY: demo test bench

$(VENV)/.installed: pyproject.toml
	@echo "setting up $(VENV): installing roverbed and its dependencies (a minute or two, once)"
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	$(VENV)/bin/roverbed demo --out $(OUT)

test: $(VENV)/.installed
	$(PY) -m pytest

bench: $(VENV)/.installed
	$(PY) -m pip install -q -e '.[test,bench]'
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done
