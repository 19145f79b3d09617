# Everything a fresh machine needs: `make train` and `make test` create .venv and install first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

export WANDB_MODE ?= offline
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: install train test test-slow bench lint clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# torch first, from its pin (a looser request would pull CUDA wheels), then the project.
$(STAMP): $(PY) pyproject.toml constraints.txt
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install -c constraints.txt torch
	$(PY) -m pip install -c constraints.txt -e '.[dev,distributed]'
	touch $(STAMP)

install: $(STAMP)

# The default job: DA-RL, RS-1, two Sawyers, kinematic (see configs/config.yaml).
train: $(STAMP)
	$(VENV)/bin/marl-manip train

LINT_PATHS := marl_manip tests benchmarks $(wildcard examples)

test: $(STAMP)
	$(VENV)/bin/ruff check $(LINT_PATHS)
	$(VENV)/bin/ruff format --check $(LINT_PATHS)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

lint: $(STAMP)
	$(VENV)/bin/ruff check $(LINT_PATHS)
	$(VENV)/bin/ruff format --check $(LINT_PATHS)

clean:
	rm -rf $(VENV) outputs runs
