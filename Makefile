# AeroGround: set-up and everyday commands. Everything installs into .venv.
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip -q --disable-pip-version-check
# The CPU build of PyTorch (a plain "torch" may pull a CUDA build of several GB).
TORCH  ?= torch==2.13.0

.PHONY: demo test install install-all lint bench stress clean

$(VENV)/.core: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -e .
	touch $@

$(VENV)/.all: $(VENV)/.core
	$(PIP) install "$(TORCH)"
	$(PIP) install -e ".[rl,bench,dev]"
	touch $@

install: $(VENV)/.core
install-all: $(VENV)/.all

## the main job: the default scenario (4 pairs, dynamic UAVs, nominal policy, shield on)
demo: install
	$(VENV)/bin/aeroground run

## the test suite
test: install-all
	$(PY) -m pytest -q

lint: install-all
	$(VENV)/bin/ruff check .

bench: install-all
	$(VENV)/bin/aeroground bench

stress: install-all
	$(VENV)/bin/aeroground stress

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis build *.egg-info
