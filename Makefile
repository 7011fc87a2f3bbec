# The two quick-start targets set up a virtual environment in .venv on first use
# (python3 -m venv + pip install), then run. Nothing needs to be installed by hand.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: demo test bench models clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test]"
	touch $@

$(VENV)/.bench-installed: $(VENV)/.installed
	$(PY) -m pip install --quiet -e ".[test,bench]"
	touch $@

demo: $(VENV)/.installed
	MUJOCO_GL=egl $(VENV)/bin/qpdual demo

test: $(VENV)/.installed
	MUJOCO_GL=egl $(PY) -m pytest -q

bench: $(VENV)/.bench-installed
	for b in benchmarks/bench_*.py; do $(PY) $$b || exit 1; done

models: $(VENV)/.installed
	$(PY) robots/icub/generate.py

clean:
	rm -rf $(VENV) build dist
