# Two set-up commands (README): `make demo` runs the main job, `make test` runs the tests.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

# The exact versions of requirements-dev.lock (the product's requirements.lock plus test and lint tools), then
# the product itself without dependencies, as the image does (there: requirements.lock and a wheel install).
$(STAMP): pyproject.toml requirements.lock requirements-dev.lock
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -r requirements-dev.lock
	$(BIN)/python -m pip install -q --no-deps -e . --config-settings editable_mode=compat
	# test-only reference decoder (GPL): kept in its own folder, never on the product's import path
	$(BIN)/python -m pip install -q --no-deps --target $(VENV)/asterix-decoder asterix-decoder==0.7.11
	touch $(STAMP)

.PHONY: install demo test test-fast lint lock bench docs
install: $(STAMP)

demo: $(STAMP)
	$(BIN)/atcbias demo

test: $(STAMP)
	bash scripts/services.sh
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow and not service" $(PYTEST_ARGS)

# ruff check and ruff format --check over the whole tree (pyproject.toml lists the per-path exceptions), mypy over the service layer and the
# estimator's public API (pyproject.toml [tool.mypy] files), and the generated docs up to date (make docs)
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/python scripts/gen_docs.py --check

# rewrite requirements.lock / requirements-dev.lock from the versions installed in .venv (upgrade there first)
lock:
	$(BIN)/python scripts/lock.py

# rewrite docs/openapi.json and the generated sections of docs/*.md from the code (tests/docs checks them)
docs: $(STAMP)
	$(BIN)/python scripts/gen_docs.py

bench: $(STAMP)
	$(BIN)/python -m bench
