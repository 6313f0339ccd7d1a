# AeroGround: set-up and everyday commands. Everything installs into .venv, at the versions of
# requirements/lock.txt (a pip constraints file; pyproject.toml keeps the ranges).
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip -q --disable-pip-version-check
LOCK   ?= requirements/lock.txt
# The CPU build of PyTorch (a plain "torch" may pull a CUDA build of several GB).
TORCH  ?= torch==2.13.0

.PHONY: demo test test-latest install install-all lint bench stress lock clean

$(VENV)/.core: pyproject.toml $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -c $(LOCK) -e .
	touch $@

$(VENV)/.all: $(VENV)/.core
	$(PIP) install -c $(LOCK) "$(TORCH)"
	$(PIP) install -c $(LOCK) -e ".[all]"
	touch $@

install: $(VENV)/.core
install-all: $(VENV)/.all

## the main job: the default scenario (4 pairs, dynamic UAVs, nominal policy, shield on)
demo: install
	$(VENV)/bin/aeroground run

## the test suite, at the locked versions
test: install-all
	$(PY) -m pytest -q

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

lint: install-all
	$(VENV)/bin/ruff check .

bench: install-all
	$(VENV)/bin/aeroground bench

stress: install-all
	$(VENV)/bin/aeroground stress

clean:
	rm -rf $(VENV) .venv-latest .venv-lock .pytest_cache .ruff_cache .hypothesis build *.egg-info
