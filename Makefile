# Two commands on a fresh machine: `make demo` and `make test`. Both create .venv once;
# the stamp file makes re-runs skip the install unless requirements.txt or setup.py change.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.grasp_cell-installed

.PHONY: demo demo-train test bench clean-venv

$(STAMP): requirements.txt setup.py package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -r requirements.txt
	$(BIN)/pip install --no-deps --no-build-isolation -e .
	touch $(STAMP)

# The shipped network (models/default) on 3 test runs of 10-object clutter: the benchmark's table in about a minute.
demo: $(STAMP)
	$(BIN)/grasp_cell evaluate --clutter 10 --runs 3 --model default --out runs/demo-$$(date +%Y%m%d-%H%M%S)

# Learning from scratch: 30 grasp attempts of online training, the run directory under runs/.
demo-train: $(STAMP)
	$(BIN)/grasp_cell run --attempts 30

test: $(STAMP)
	$(BIN)/python -m pytest -q test

bench: $(STAMP)
	$(BIN)/grasp_cell bench

clean-venv:
	rm -rf $(VENV)
