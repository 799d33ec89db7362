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

# `make run PORT=8001` where 8000 is taken (default: LOOPSCOPE_PORT, else 8000)
run: install
	$(VENV)/bin/loopscope serve $(if $(PORT),--port $(PORT))

test: install
	$(PY) -m mypy engine
	$(PY) -m pytest

bench: install
	$(PY) bench/run_all.py

lint: install
	$(VENV)/bin/ruff check engine app tests bench
