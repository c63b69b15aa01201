# The two set-up commands of the README: `make demo` and `make test`.
# Both create .venv when it is missing and install the project into it.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= runs/demo

.PHONY: demo test fast check lint bench clean venv lock

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e ".[test]"
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/swarmbed run paper_corridor --out $(OUT)
	$(BIN)/swarmbed report $(OUT)
	$(BIN)/swarmbed replay $(OUT)/run.mcap -o $(OUT)/run.rrd

test: $(STAMP)
	$(BIN)/python -m pytest -q

# Everyday feedback: the unit tests (the pure cores, the wire, the files swarmbed writes), ~2-3 min.
fast: $(STAMP)
	$(BIN)/python -m pytest -q -x tests/unit

# What CI checks before the tests: lint and format, the layers (import-linter) and the pure cores'
# types (mypy: what it checks, and how strictly, is [tool.mypy] in pyproject.toml).
check lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/swarmbed bench --robots 10,50,100,200 --json runs/bench.json

clean:
	rm -rf $(VENV) runs build *.egg-info .mypy_cache .grimp_cache .import_linter_cache

# The lock after a deliberate dependency bump: a fresh venv from pyproject's bounds, frozen.
lock:
	rm -rf .venv-lock && $(PY) -m venv .venv-lock
	.venv-lock/bin/pip install --quiet --upgrade pip
	.venv-lock/bin/pip install --quiet -e ".[test,profile]"
	{ sed -n '1,2p' constraints.txt; .venv-lock/bin/pip freeze --exclude-editable; } > constraints.txt.new
	mv constraints.txt.new constraints.txt && rm -rf .venv-lock
