# Two entry points for a fresh machine: `make demo` (the closed-loop demo) and `make test` (all tests).
# Both create and fill a virtual environment in $(VENV) first, with every extra (`.[all]`: the OSQP
# solver, the simulator, plots and tests); a companion computer needs only `pip install .` (see README).
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= flight-results

.PHONY: demo test install

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[all]'
	touch $@

demo: install
	$(PY) tools/fly.py --out $(OUT)

test: install
	$(PY) -m pytest
