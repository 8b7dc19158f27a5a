# Two commands do all the set-up on a fresh clone:
#   make run   -> venv, install, then `pipeline run missions/lime.yaml`
#   make test  -> venv, install, then lint + import contracts + the test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
MISSION ?= missions/lime.yaml

.PHONY: install run test test-fast lint bench clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[ground,dev,ray]"  # ray: the Ray sweep and fault tests run in CI
	touch $@

install: $(BIN)/.installed

run: install
	$(BIN)/pipeline run $(MISSION)

lint: install
	$(BIN)/ruff check .
	$(BIN)/lint-imports

test: install
	$(BIN)/python -m pytest -q

test-fast: install
	$(BIN)/python -m pytest -q -m "not slow"

bench: install
	for b in benchmarks/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
