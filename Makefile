# Two commands on a fresh machine: `make demo` and `make test`. Both create .venv once;
# the stamp file makes re-runs skip the install unless requirements.txt or setup.py change.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.grasp_cell-installed

.PHONY: demo test bench clean-venv

$(STAMP): requirements.txt setup.py package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -r requirements.txt
	$(BIN)/pip install --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/grasp_cell run --attempts 30

test: $(STAMP)
	$(BIN)/python -m pytest -q test

bench: $(STAMP)
	$(BIN)/grasp_cell bench

clean-venv:
	rm -rf $(VENV)
