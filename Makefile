# Two entry points for a fresh machine: `make demo` (the closed-loop demo) and `make test` (all tests).
# `make test-fast` is the edit-test loop: the tests without processes or sockets (`pytest --fast`).
# Both create and fill a virtual environment in $(VENV) first, with every extra (`.[all]`: the OSQP
# solver, the simulator, plots and tests); a companion computer needs only `pip install .` (see README).
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= flight-results

.PHONY: demo test test-fast install

# pytest-xdist workers: the real-time flights (mark e2e) run in one group on one worker, the rest spread.
WORKERS ?= 2

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml setup.py sim_vehicle/_cstep.c
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[all]'
	touch $@

demo: install
	$(PY) tools/fly.py --out $(OUT)

test: install
	$(PY) -m pytest -n $(WORKERS) --dist loadgroup

test-fast: install
	$(PY) -m pytest --fast -n $(WORKERS)
