# AeroGround: set-up and everyday commands. Everything installs into .venv, at the versions of
# requirements/lock.txt (a pip constraints file; pyproject.toml keeps the ranges).
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip -q --disable-pip-version-check
LOCK   ?= requirements/lock.txt
# The CPU build of PyTorch (a plain "torch" may pull a CUDA build of several GB).
TORCH  ?= torch==2.13.0

# BenchMARL's torchrl range excludes the torchrl extra's: its own environment and lock
BM_VENV ?= .venv-benchmarl
BM_LOCK ?= requirements/benchmarl-lock.txt
BM_PIP  := $(BM_VENV)/bin/pip -q --disable-pip-version-check

.PHONY: demo test test-benchmarl test-latest install install-all install-benchmarl lint bench \
	stress lock lock-benchmarl clean

$(VENV)/.core: pyproject.toml $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -c $(LOCK) -e .
	touch $@

$(VENV)/.all: $(VENV)/.core
	$(PIP) install -c $(LOCK) "$(TORCH)"
	$(PIP) install -c $(LOCK) -e ".[all]"
	touch $@

$(BM_VENV)/.done: pyproject.toml $(BM_LOCK)
	$(PYTHON) -m venv $(BM_VENV)
	$(BM_PIP) install -c $(BM_LOCK) "$(TORCH)"
	$(BM_PIP) install -c $(BM_LOCK) -e ".[benchmarl,dev]"
	touch $@

install: $(VENV)/.core
install-all: $(VENV)/.all
install-benchmarl: $(BM_VENV)/.done

## the main job: the default scenario (4 pairs, dynamic UAVs, nominal policy, shield on)
demo: install
	$(VENV)/bin/aeroground run

## the test suite, at the locked versions (then the BenchMARL tests in their own environment)
test: install-all
	$(PY) -m pytest -q
	$(MAKE) --no-print-directory test-benchmarl

## the BenchMARL engine's tests and the batched TorchRL env on its torchrl, in .venv-benchmarl
## (requirements/benchmarl-lock.txt)
test-benchmarl: install-benchmarl
	$(BM_VENV)/bin/python -m pytest -q tests/train/test_benchmarl.py tests/train/test_torchrl_vec.py

## the test suite at the newest versions pyproject.toml allows (a fresh .venv-latest): drift
## in the registry shows up here first; torch stays the CPU build
test-latest:
	rm -rf .venv-latest
	$(MAKE) --no-print-directory VENV=.venv-latest LOCK=requirements/torch-cpu.txt install-all
	.venv-latest/bin/pip -q --disable-pip-version-check install --upgrade \
		-c requirements/torch-cpu.txt -e ".[all]"
	.venv-latest/bin/pip list --format=freeze > .venv-latest/versions.txt
	.venv-latest/bin/python -m pytest -q

## rewrite requirements/lock.txt from a fresh install of the newest allowed versions
lock:
	rm -rf .venv-lock
	$(MAKE) --no-print-directory VENV=.venv-lock LOCK=requirements/torch-cpu.txt install-all
	{ sed -n '1,4p' $(LOCK); .venv-lock/bin/pip freeze --exclude-editable; } > $(LOCK).new
	mv $(LOCK).new $(LOCK)
	rm -rf .venv-lock

## rewrite requirements/benchmarl-lock.txt from a fresh install of the newest allowed versions
lock-benchmarl:
	rm -rf .venv-lock-bm
	$(MAKE) --no-print-directory BM_VENV=.venv-lock-bm BM_LOCK=requirements/torch-cpu.txt \
		install-benchmarl
	{ sed -n '1,5p' $(BM_LOCK); .venv-lock-bm/bin/pip freeze --exclude-editable; } > $(BM_LOCK).new
	mv $(BM_LOCK).new $(BM_LOCK)
	rm -rf .venv-lock-bm

lint: install-all
	$(VENV)/bin/ruff check .

bench: install-all
	$(VENV)/bin/aeroground bench

stress: install-all
	$(VENV)/bin/aeroground stress

clean:
	rm -rf $(VENV) $(BM_VENV) .venv-latest .venv-lock .venv-lock-bm .pytest_cache .ruff_cache .hypothesis build *.egg-info
