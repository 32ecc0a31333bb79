# Two entry points, both idempotent: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test docs lint bench clean setup

setup: $(STAMP)

$(BIN)/python:
	$(PY) -m venv $(VENV)

# torch first and pinned: an unpinned torch (or a package that pulls it) brings a CUDA build.
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install --quiet --disable-pip-version-check torch==2.13.0
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/competency demo

test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks scripts
	$(BIN)/ruff format --check src tests benchmarks scripts
	$(DOCS)
	$(BIN)/python -m pytest -q --durations=15 -n auto --dist loadgroup

# the documentation site (mkdocs.yml, docs/) into site/, every warning an error
DOCS = NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet --site-dir site

docs: $(STAMP)
	$(DOCS)

bench: $(STAMP)
	$(BIN)/python benchmarks/forecast.py

clean:
	rm -rf $(VENV) build site *.egg-info src/*.egg-info
