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

# One resolve of the project with every pin (torch's keeps out the CUDA wheels a looser request
# would pull). The byte-compiling pip would do one file at a time runs on every core instead; a few
# of torch's files are newer Python than 3.11 and fail there, as under pip, which ignores them too.
$(STAMP): $(PY) pyproject.toml constraints.txt
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install --no-compile -c constraints.txt -e '.[dev,distributed]'
	$(PY) -m compileall -qq -j 0 $(VENV)/lib || true
	touch $(STAMP)

install: $(STAMP)

# The default job: DA-RL, RS-1, two Sawyers, kinematic (see configs/config.yaml).
train: $(STAMP)
	$(VENV)/bin/marl-manip train

LINT_PATHS := marl_manip tests benchmarks $(wildcard examples)

# One pytest process per core, at most 4 (pytest-xdist); tests marked with the same xdist_group
# run in one process, one after another.
PYTEST_WORKERS := -n auto --maxprocesses=4 --dist loadgroup

test: $(STAMP)
	$(VENV)/bin/ruff check $(LINT_PATHS)
	$(VENV)/bin/ruff format --check $(LINT_PATHS)
	$(PY) -m pytest -q $(PYTEST_WORKERS)

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow $(PYTEST_WORKERS)

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

lint: $(STAMP)
	$(VENV)/bin/ruff check $(LINT_PATHS)
	$(VENV)/bin/ruff format --check $(LINT_PATHS)

clean:
	rm -rf $(VENV) outputs runs
