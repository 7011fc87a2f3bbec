# The two quick-start targets set up a virtual environment in .venv on first use
# (python3 -m venv + pip install), then run. Nothing needs to be installed by hand.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: demo test bench soak models clean

# The C kernels compile at install: a change to them (or to the build hook) reinstalls.
$(VENV)/.installed: pyproject.toml hatch_build.py src/qpdual/_kernels.c
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test]"
	touch $@

$(VENV)/.bench-installed: $(VENV)/.installed
	$(PY) -m pip install --quiet -e ".[test,bench]"
	touch $@

demo: $(VENV)/.installed
	MUJOCO_GL=egl $(VENV)/bin/qpdual demo

# Lint (ruff) and type-check (mypy, configured in pyproject.toml) first: seconds, then the tests.
# Two passes: the computation-only tests two at a time (pytest-xdist, one file per worker),
# then the ones that start servers and nodes or hold wall-clock limits, alone (the
# `serial` marker, tests/conftest.py). `pytest` by itself runs everything in one pass.
test: $(VENV)/.installed
	$(PY) -m ruff check src
	$(PY) -m mypy
	MUJOCO_GL=egl $(PY) -m pytest -q -n 2 --dist loadfile -m "not serial"
	MUJOCO_GL=egl $(PY) -m pytest -q -m serial

# The speed benchmarks, side by side with the peers (pink, mink, movement_primitives).
# The 30-minute soak is separate: make soak.
bench: $(VENV)/.bench-installed
	$(PY) benchmarks/bench_skills.py
	$(PY) benchmarks/bench_controller.py
	$(PY) benchmarks/bench_closed_loop.py

soak: $(VENV)/.installed
	$(PY) benchmarks/bench_long_run.py --minutes 30 --block 30 --no-heap

models: $(VENV)/.installed
	$(PY) robots/icub/generate.py

clean:
	rm -rf $(VENV) build dist
