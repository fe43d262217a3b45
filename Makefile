# All set-up lives here: `make demo` and `make test` work on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.metacal-installed
# torch==2.13.0 is a CPU build that pip takes from this machine's disk in seconds;
# pyproject keeps an ordinary range for users installing elsewhere.
TORCH_PIN ?= torch==2.13.0
export MPLBACKEND ?= Agg
export MUJOCO_GL ?= egl

.PHONY: setup demo test test-fast lint clean model

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_PIN)"
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

demo: setup
	$(VENV)/bin/metacal demo --out results/demo

test: setup
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not slow"

lint: setup
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) results build *.egg-info
