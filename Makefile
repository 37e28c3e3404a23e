# Two commands on a fresh machine: `make demo` and `make test`. Both create .venv once;
# the stamp file makes re-runs skip the install unless requirements.txt or setup.py change.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.grasp_cell-installed

.PHONY: demo test test-fast lint bench clean-venv

$(STAMP): requirements.txt setup.py package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -r requirements.txt
	$(BIN)/pip install --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/grasp_cell run --attempts 30

# every test (CI runs this)
test: $(STAMP)
	$(BIN)/python -m pytest -q test

# the pure cores only: no processes, no DDS (markers: pytest.ini, rule: test/conftest.py)
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" test

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/grasp_cell bench

clean-venv:
	rm -rf $(VENV)
