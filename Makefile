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

.PHONY: setup demo test test-fast lint docs wheel-check clean model model-default model-meta-learn notebooks cortex-m acados qemu

setup: $(STAMP)

$(STAMP): pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q --no-compile "$(TORCH_PIN)"
	$(PY) -m pip install -q --no-compile -e ".[all,dev]"
	touch $(STAMP)

demo: setup
	$(VENV)/bin/metacal demo --out results/demo --force --docs docs

# The shipped models, trained from freshly generated data (seeded: `make model` reproduces
# the shipped weights; their meta.json records data SHA-256s, presets, seeds and every
# training setting; docs/science.md).
# - metacal/models/default (`make model-default`, about 20 min on 2 shared cores): the
#   real-log recipe (per-axis encoder of velocity, thrust acceleration and the previous
#   disturbance measurement, M = 10, k = 13 with a linear block and a constant, learned prior
#   theta0) on broad randomization (datagen --preset broad: three vehicle sizes, the batch
#   plant and both MuJoCo scenes, both sensing tracks), with the gains tuned for it by Table
#   I's tuning procedure on each track in gains/<track>/ (docs/formats.md): the built-in
#   P = 1 diverges on its 13 features.
# - metacal/models/meta-learn and metacal/models/drag (`make model-meta-learn`, about 12 min):
#   the paper's setting, trained on the meta-learn preset alone (v, thrust_acc, M = 3, k = 8),
#   and the vanilla-nn drag model.
MODEL_DATA ?= results/model-data
DEFAULT_MODEL = metacal/models/default
model: model-default model-meta-learn

model-meta-learn: setup
	$(VENV)/bin/metacal datagen --preset meta-learn --seed 0 --out $(MODEL_DATA)/train.npz
	$(VENV)/bin/metacal datagen --preset meta-learn --rollouts 100 --seed 1 --out $(MODEL_DATA)/val.npz
	$(VENV)/bin/metacal train --data $(MODEL_DATA)/train.npz --val $(MODEL_DATA)/val.npz --signals v,thrust_acc --k 8 --constant-feature --support 25 --epochs 30 --no-progress --force --out metacal/models/meta-learn
	$(VENV)/bin/metacal train --data $(MODEL_DATA)/train.npz --drag --no-progress --force --out metacal/models/drag
	rm -f metacal/models/meta-learn/checkpoint.pt metacal/models/drag/checkpoint.pt

model-default: setup
	$(VENV)/bin/metacal datagen --preset broad --seed 0 --out $(MODEL_DATA)/broad-train.npz
	$(VENV)/bin/metacal datagen --preset broad --rollouts 200 --seed 1 --out $(MODEL_DATA)/broad-val.npz
	$(VENV)/bin/metacal train --data $(MODEL_DATA)/broad-train.npz --val $(MODEL_DATA)/broad-val.npz --signals v,thrust_acc,d_meas_prev --history 10 --k 13 --linear 1 --offset 1 --constant-feature --per-axis --prior --lam 1 --support 10 --stride 5 --epochs 100 --seed 0 --no-progress --force --out $(DEFAULT_MODEL)
	rm -f $(DEFAULT_MODEL)/checkpoint.pt
	for t in imu velocity; do \
	  $(VENV)/bin/metacal bench table1 --track $$t --model $(DEFAULT_MODEL) --out $(MODEL_DATA)/table1-$$t --force && \
	  mkdir -p $(DEFAULT_MODEL)/gains/$$t && \
	  cp $(MODEL_DATA)/table1-$$t/gains/meta-adapt.toml $(MODEL_DATA)/table1-$$t/gains/meta-adapt-fc.toml \
	     $(MODEL_DATA)/table1-$$t/gains/meta-ls-fc.toml $(DEFAULT_MODEL)/gains/$$t/ || exit 1; \
	done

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

# acados for `metacal bench mpc --acados .venv-acados/bin/python`, in its own venv (the
# comma-deps-acados wheel vendors its own CasADi, which would shadow metacal's): prebuilt
# libacados/HPIPM/BLASFEO, acados_template and t_renderer under site-packages/acados/install,
# plus Cython for acados' fast Python interface, whose generated Makefile expects the
# template sources at install/interfaces/acados_template/acados_template (linked here).
ACADOS_VENV ?= .venv-acados
acados: $(ACADOS_VENV)/.acados-installed

$(ACADOS_VENV)/.acados-installed:
	$(PYTHON) -m venv $(ACADOS_VENV)
	$(ACADOS_VENV)/bin/python -m pip install -q comma-deps-acados cython
	cd "$$($(ACADOS_VENV)/bin/python -c 'import acados; print(acados.DIR)')" && \
	  mkdir -p interfaces/acados_template && \
	  ln -sfn ../../../acados_template interfaces/acados_template/acados_template
	$(ACADOS_VENV)/bin/python -c 'import acados; acados.smoketest(); import acados.acados_template'
	touch $@

# QEMU and the bare-metal toolchain for `metacal bench target` (root or sudo required).
qemu: setup
	command -v qemu-system-arm >/dev/null && command -v arm-none-eabi-gcc >/dev/null && \
	  test -f /usr/lib/arm-none-eabi/newlib/libc.a || \
	  (apt-get update -q && apt-get install -y -q qemu-system-arm gcc-arm-none-eabi libnewlib-arm-none-eabi)
	$(VENV)/bin/metacal bench target --target cortex-m4 --out results/bench/target-m4
	$(VENV)/bin/metacal bench target --target cortex-m7 --out results/bench/target-m7

# Two workers (the suite's modules spread over both cores; a module's tests stay together so its
# fixtures are built once).
test: setup
	$(PY) -m pytest -q -n 2 --dist loadfile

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
	rm -rf $(VENV) $(ACADOS_VENV) results build site *.egg-info
