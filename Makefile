# Two commands do all the set-up on a fresh clone:
#   make run   -> venv, install, then `pipeline run missions/lime.yaml`
#   make test  -> venv, install, then lint + import contracts + the test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
MISSION ?= missions/lime.yaml
RUN_ARGS ?=

.PHONY: install install-dev run test test-fast lint bench clean image

# `make run` needs the ground side only; `make test` adds the tools and the optional engines
# (Ray, Basilisk) so their tests run instead of skipping.
$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[ground]"
	touch $@

$(BIN)/.installed-dev: $(BIN)/.installed
	$(BIN)/pip install -q -e ".[ground,dev,ray,basilisk,satnogs]"
	touch $@

install: $(BIN)/.installed

install-dev: $(BIN)/.installed-dev

run: install
	$(BIN)/pipeline run $(MISSION) $(RUN_ARGS)

lint: install-dev
	$(BIN)/ruff check .
	$(BIN)/lint-imports

test: install-dev
	$(BIN)/python -m pytest -q

test-fast: install-dev
	$(BIN)/python -m pytest -q -m "not slow"

# The onboard and ground images, built offline from wheels the host downloads; a stand-in base
# from debootstrap when no registry has python:3.11-slim (docs/container.md).
image: install
	$(BIN)/python container/build.py

bench: install-dev
	for b in benchmarks/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
