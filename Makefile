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

.PHONY: setup demo test test-fast lint docs wheel-check clean model notebooks cortex-m

setup: $(STAMP)

$(STAMP): pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q --no-compile "$(TORCH_PIN)"
	$(PY) -m pip install -q --no-compile -e ".[all,dev]"
	touch $(STAMP)

demo: setup
	$(VENV)/bin/metacal demo --out results/demo --force --docs docs

# The shipped models (metacal/models/default: velocity + thrust-acceleration window, constant
# feature, used by every meta-* estimator on both tracks; metacal/models/drag: the vanilla-nn
# drag model), trained from freshly generated data (~3 min, 2 cores).
MODEL_DATA ?= results/model-data
model: setup
	$(VENV)/bin/metacal datagen --preset meta-learn --seed 0 --out $(MODEL_DATA)/train.npz
	$(VENV)/bin/metacal datagen --preset meta-learn --rollouts 100 --seed 1 --out $(MODEL_DATA)/val.npz
	$(VENV)/bin/metacal train --data $(MODEL_DATA)/train.npz --val $(MODEL_DATA)/val.npz --signals v,thrust_acc --k 8 --constant-feature --support 25 --epochs 30 --no-progress --out metacal/models/default
	$(VENV)/bin/metacal train --data $(MODEL_DATA)/train.npz --drag --no-progress --out metacal/models/drag
	rm -f metacal/models/default/checkpoint.pt

# The notebooks: examples/verify_*.ipynb (gain verification) and
# examples/mpc_compare_estimators.ipynb (plain Jupyter, no outputs) are generated from their
# jupytext sources examples/*.py (paired; the tests check the sync).
notebooks: setup
	$(VENV)/bin/jupytext --sync examples/verify_*.py examples/mpc_compare_estimators.py

# The single-precision C library (estimator, DFBC, MPC) cross-compiled for Cortex-M4 and M7:
# code size, static data and worst-case stack per entry point in results/codegen/<target>.json.
# Needs Debian's gcc-arm-none-eabi (installed here when missing; root or sudo required).
cortex-m: setup
	command -v arm-none-eabi-gcc >/dev/null || apt-get install -y -q gcc-arm-none-eabi
	$(VENV)/bin/metacal codegen --controller mpc --estimator meta-adapt-fc --precision single --target cortex-m4 --out results/codegen/cortex-m4
	$(VENV)/bin/metacal codegen --controller mpc --estimator meta-adapt-fc --precision single --target cortex-m7 --out results/codegen/cortex-m7

test: setup
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not slow"

lint: setup
	$(VENV)/bin/ruff check .

# The documentation site (mkdocs + mkdocstrings API reference) -> results/site
docs: setup
	$(VENV)/bin/mkdocs build --strict --site-dir results/site

# Build the wheel, install it without extras in a clean venv, run the main commands.
wheel-check: setup
	PYTHON=$(PY) .ci/wheel-check

clean:
	rm -rf $(VENV) results build site *.egg-info
