# Two-command quick start: `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEMO_OUT ?= runs/demo
DEMO_DEMAND := --demand sumo_scenarios/intersection/platoons.rou.xml sumo_scenarios/intersection/flows.rou.xml

.PHONY: env demo test clean-demo

env: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip >/dev/null
	$(PY) -m pip install -e '.[dev]'
	touch $(STAMP)

# Headless batches on the bundled scenario (the paper's mixed platoons and a steady flow), without
# control and with the 1+n+1 controller, then the throughput and fuel report. Output: $(DEMO_OUT)
# (the demo's own folder, replaced on every `make demo`).
demo: $(STAMP)
	$(PY) scripts/run_batch.py --scenario intersection $(DEMO_DEMAND) \
		--method none --jobs 2 --seed 1 --end 600 --out $(DEMO_OUT)/runs --overwrite
	$(PY) scripts/run_batch.py --scenario intersection $(DEMO_DEMAND) \
		--method 1+n+1 --jobs 2 --seed 1 --end 600 --out $(DEMO_OUT)/runs --overwrite
	$(PY) scripts/report.py $(DEMO_OUT)/runs --out $(DEMO_OUT)/report --overwrite

# The suite on TEST_WORKERS processes (pytest-xdist). --dist loadfile keeps each test file on one worker,
# so a module-scoped fixture (a SUMO batch, a reproduce run) is built once, not once per worker;
# tests/conftest.py hands the long files out first. `make test TEST_WORKERS=0` runs it serially.
TEST_WORKERS ?= 2
test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

clean-demo:
	rm -rf $(DEMO_OUT)
