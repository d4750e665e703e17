# Two commands for a new user: `make demo` and `make test`. Both set up .venv once;
# a second run only re-installs when pyproject.toml changed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.difftrans-installed
SYSSTAMP := $(VENV)/.difftrans-system

.PHONY: demo test lint setup clean bench study

setup: $(STAMP)

$(SYSSTAMP):
	./scripts/setup-system.sh
	@mkdir -p $(VENV) && touch $(SYSSTAMP)

$(STAMP): pyproject.toml $(SYSSTAMP)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/difftrans demo --out out/demo

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile tests

lint: $(STAMP)
	$(VENV)/bin/ruff check difftrans tests

bench: $(STAMP)
	$(VENV)/bin/difftrans bench --out benchmarks/bench.json --md BENCHMARKS.md

study: $(STAMP)
	$(VENV)/bin/difftrans study --out out/study

clean:
	rm -rf $(VENV) out .cache
