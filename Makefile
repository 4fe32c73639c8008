# Two entry points, each doing its own idempotent set-up on a fresh machine:
#   make demo   -- customize the shipped HalfCheetah prior with Residual-MPPI (about 3 minutes)
#   make test   -- the whole test suite (what .ci/run calls, after make lint)
#   make lint   -- ruff (check and format), mypy (pyproject.toml's [tool.mypy]: strict for the core) and vulture
#                  (dead code, pyproject.toml's [tool.vulture])
#   make docs   -- the site and its API reference (mkdocs.yml), warnings as errors; into site/
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
# The version lives in _version.py (pyproject.toml reads it), so a bump reinstalls too: the metadata records it.
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml residual_mppi_gym/_version.py | cksum | cut -d' ' -f1)
PYTEST_ARGS ?=

.PHONY: setup demo test lint docs bench clean

$(STAMP): pyproject.toml residual_mppi_gym/_version.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# CPU torch first (it lies on this disk); a bare `torch` would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[mujoco,highway,robotics,dev]"
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/residual-mppi demo

test: $(STAMP)
	@$(PY) -m pytest -q $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests"; exit 0; fi; exit $$rc

lint: $(STAMP)
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check . && $(VENV)/bin/mypy && $(VENV)/bin/vulture

docs: $(STAMP)
	$(VENV)/bin/mkdocs build --strict --site-dir site

bench: $(STAMP)
	$(PY) benchmarks/planner_latency.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache *.egg-info site
