# Two entry points, both self-contained on a fresh machine: `make run` and `make test`.
# `make test` is the fast tier (every test not marked `slow`); `make test-all` is lint and every test,
# and is what CI runs (with `make docs`).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test test-all docs results clean

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e ".[bench,torch,dev,kinetix,diffusion,docs,ray]"
	# the real openpi client, for the wire-compatibility test (its numpy<2 pin is stale: no deps)
	$(PY) -m pip install -q --no-deps openpi-client==0.1.2
	touch $(STAMP)

run: $(STAMP)  ## the main job on its built-in default: the benchmark's headline preset (rtc bench --preset cpu: everything)
	$(VENV)/bin/rtc bench --jobs 2

PYTEST := $(PY) -m pytest -q --durations=15 -n auto --maxprocesses 4 --dist loadfile --no-loadscope-reorder

test: $(STAMP)  ## lint + the fast tier: every test not marked slow (minutes)
	$(VENV)/bin/ruff check src tests
	$(PYTEST) -m "not slow"

test-all: $(STAMP)  ## lint + every test, slow ones included (what CI runs; tests/dev/test_pages.py checks the generated pages)
	$(VENV)/bin/ruff check src tests
	$(PYTEST)

docs: $(STAMP)  ## the documentation site in site/ (fails on any warning: a broken link, a missing page)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

results: $(STAMP)  ## rewrite the generated pages (results tables, CLI and API reference) from committed files
	$(PY) -m rtc.dev.pages

clean:
	rm -rf $(VENV) rtc-results site
