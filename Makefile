# Two entry points for a fresh machine: `make demo` (the closed-loop demo) and `make test` (all tests).
# Both create and fill a virtual environment in $(VENV) first.
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= flight-results

.PHONY: demo test install

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

demo: install
	$(PY) tools/fly.py --out $(OUT)

test: install
	$(PY) -m pytest
