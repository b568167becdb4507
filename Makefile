# The two set-up commands of the README: `make demo` and `make test`.
# Each creates .venv when it is missing and (re)installs when pyproject.toml changes.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/llt demo

# The notebooks run top to bottom (nbmake) in a pytest run of their own: tests/conftest.py's settings
# (x64, forced host devices, Agg backend) are for the suite, not for a notebook's kernel. They run two at
# a time, one per core (02 takes about 170 s, 03 about 100 s, 01 about 85 s).
test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest -n 2 --dist loadfile tests
	$(PY) -m pytest --nbmake -n 2 notebooks -q

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
