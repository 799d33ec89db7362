# CONTRACT section 1: install, run, test.
VENV := .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

.PHONY: install run test bench lint

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

run: install
	$(VENV)/bin/loopscope serve

test: install
	$(PY) -m mypy engine
	$(PY) -m pytest

bench: install
	$(PY) bench/run_all.py

lint: install
	$(VENV)/bin/ruff check engine app tests bench
