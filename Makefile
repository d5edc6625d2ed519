# nmbc: two commands from a fresh clone (see README). Everything else is a helper.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
BIN := $(VENV)/bin
# make test installs the versions the suite was last green with; make test-latest the newest.
CONSTRAINTS := constraints.txt
VENV_LATEST ?= .venv-latest
EXTRAS_TEST := test,opensim,stream,stats,c3d,control,report,distributed
EXTRAS_DEMO := control,report,stats
LINT_PATHS := src tests benchmarks tools

.PHONY: demo test test-latest pytest bench lint lock clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed-test: pyproject.toml $(CONSTRAINTS) | $(BIN)/python
	$(BIN)/python -m pip install --quiet -c $(CONSTRAINTS) -e ".[$(EXTRAS_TEST)]"
	touch $@

$(VENV)/.installed-demo: pyproject.toml $(CONSTRAINTS) | $(BIN)/python
	$(BIN)/python -m pip install --quiet -c $(CONSTRAINTS) -e ".[$(EXTRAS_DEMO)]"
	touch $@

demo: $(VENV)/.installed-demo
	$(BIN)/nmbc demo

# The README's test command (and CI's): lint, then the suite, with the locked versions.
test: lint pytest

pytest: $(VENV)/.installed-test
	$(BIN)/python -m pytest -n 2 -q

# The same suite on the newest releases that pyproject.toml allows, in a venv of its own, so
# that drift shows up here before it shows up on a user's machine.
test-latest:
	$(PYTHON) -m venv $(VENV_LATEST)
	$(VENV_LATEST)/bin/python -m pip install --quiet --upgrade pip
	$(VENV_LATEST)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e ".[$(EXTRAS_TEST)]"
	$(VENV_LATEST)/bin/python -m pip freeze --exclude-editable | grep -v '^nmbc' > $(VENV_LATEST)/versions.txt
	$(VENV_LATEST)/bin/python -m pytest -n 2 -q -p no:cacheprovider

# After a green test-latest: take its versions as the new lock.
lock: $(VENV_LATEST)/versions.txt
	{ sed -n '1,2p' $(CONSTRAINTS); cat $(VENV_LATEST)/versions.txt; } > $(CONSTRAINTS).new
	mv $(CONSTRAINTS).new $(CONSTRAINTS)

bench: $(VENV)/.installed-test
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

lint: $(VENV)/.installed-test
	$(BIN)/ruff check $(LINT_PATHS)
	$(BIN)/ruff format --check $(LINT_PATHS)

clean:
	rm -rf $(VENV) $(VENV_LATEST) build dist src/*.egg-info .pytest_cache
