# Two entry points for a fresh machine: `make demo` (the closed-loop demo) and `make test` (all tests).
# `make test-fast` is the edit-test loop: the tests without processes or sockets (`pytest --fast`).
# Both create and fill a virtual environment in $(VENV) first, with every extra (`.[all]`: the OSQP
# solver, the simulator, plots and tests); a companion computer needs only `pip install .` (see README).
# `make lint` checks the architecture and the code: the import contracts (import-linter: the layers, no cycles,
# the gateway never imports the simulator or the tools), ruff, and mypy strict on gateway/safety and gateway/mavlink
# (their settings are in pyproject.toml).
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= flight-results

.PHONY: demo test test-fast install docs

# pytest-xdist workers: the real-time flights (mark e2e) run in one group on one worker, the rest spread.
WORKERS ?= 2

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml setup.py sim_vehicle/_cstep.c gateway/mavlink/_dataplane.c gateway/safety/_ckernel.c
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[all]'
	touch $@

.PHONY: lint
lint: install
	$(VENV)/bin/lint-imports
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

demo: install
	$(PY) tools/fly.py --out $(OUT)

test: install
	$(PY) -m pytest -n $(WORKERS) --dist loadgroup

test-fast: install
	$(PY) -m pytest --fast -n $(WORKERS)

# The generated tables of docs/parameters.md and docs/policy.md, rewritten from the code (tests check them).
docs: install
	$(PY) tools/param_table.py --write docs/parameters.md
	$(PY) tools/policy_table.py --write docs/policy.md
