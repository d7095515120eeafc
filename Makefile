# Two entry points, both self-contained on a fresh machine: `make run` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test lint clean

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e ".[bench,torch,dev,kinetix,diffusion]"
	# the real openpi client, for the wire-compatibility test (its numpy<2 pin is stale: no deps)
	$(PY) -m pip install -q --no-deps openpi-client==0.1.2
	touch $(STAMP)

run: $(STAMP)  ## the main job on its built-in default: the benchmark's CPU preset (~18 min on 2 cores)
	$(VENV)/bin/rtc bench

test: $(STAMP)  ## lint + the whole test suite, one worker per core (up to 4; a test file stays on one worker, so its module fixtures are built once)
	$(VENV)/bin/ruff check src tests
	$(PY) -m pytest -q --durations=15 -n auto --maxprocesses 4 --dist loadfile --no-loadscope-reorder

clean:
	rm -rf $(VENV) rtc-results
