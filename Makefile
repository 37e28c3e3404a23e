# Two commands on a fresh machine: `make demo` and `make test`. Both create .venv once;
# the stamp file makes re-runs skip the install unless requirements.txt or setup.py change.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.grasp_cell-installed
VIEW_STAMP := $(VENV)/.grasp_cell-view-installed
PYTEST_WORKERS ?= 3

.PHONY: demo demo-train test test-fast lint bench view-deps clean-venv

INTERFACES := interfaces/build_interfaces.py interfaces/wheel_targets.cmake \
	$(wildcard interfaces/*/package.xml interfaces/*/CMakeLists.txt interfaces/*/msg/*.msg interfaces/*/srv/*.srv \
		interfaces/*/action/*.action)

$(STAMP): requirements.txt setup.py package.xml $(INTERFACES)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -r requirements.txt
	$(BIN)/pip install --no-deps --no-build-isolation -e .
	@# tf2_msgs is not among the pip wheels, grasp_cell_interfaces is the project's own: built here, once. Without
	@# them the cell runs, minus /tf, the policy's service and the typed outcome.
	$(BIN)/python interfaces/build_interfaces.py || \
		echo "WARNING: interfaces not built: no /tf and /tf_static, no policy service, no typed outcome"
	touch $(STAMP)

# `grasp_cell view` (rerun-sdk, the `view` extra) and what its browser test drives: Playwright on Debian's chromium
# (no browser download). The plain install above stays without them; `make test` installs them so CI tests the viewer.
$(VIEW_STAMP): $(STAMP) setup.py
	$(BIN)/pip install --no-build-isolation -e ".[view,view-test]"
	command -v chromium >/dev/null 2>&1 || { apt-get update && apt-get install -y --no-install-recommends chromium; } || \
		echo "WARNING: chromium was not installed (apt-get needs root): the viewer's browser test will be skipped"
	touch $(VIEW_STAMP)

view-deps: $(VIEW_STAMP)

# the shipped network (models/default) on 3 test runs of 10-object clutter: the benchmark's table in a few minutes
demo: $(STAMP)
	$(BIN)/grasp_cell evaluate --clutter 10 --runs 3 --model default --out runs/demo-$$(date +%Y%m%d-%H%M%S)

# learning from scratch: 30 grasp attempts of online training
demo-train: $(STAMP)
	$(BIN)/grasp_cell run --attempts 30

# every test (CI runs this), on three workers (`make test PYTEST_WORKERS=2` for two): most of the suite waits (DDS discovery, node start-up,
# injected faults), so three share two cores. A module's tests stay on one worker (its fixtures are built once); modules go
# out longest first, in test/conftest.py's order (--no-loadscope-reorder keeps it), so none starts last.
test: $(STAMP) $(VIEW_STAMP)
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder --durations=15 test

# the unit tier (test/unit/) less its training runs: no node, no DDS (tiers: test/conftest.py); prints its time
test-fast: $(STAMP)
	@start=$$(date +%s); $(BIN)/python -m pytest -q -m "not slow" test/unit && \
		echo "make test-fast: $$(( $$(date +%s) - start )) s"

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/grasp_cell bench

clean-venv:
	rm -rf $(VENV)
