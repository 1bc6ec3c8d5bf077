# Two-command quick start: `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEMO_OUT ?= runs/demo

.PHONY: env demo test clean-demo

env: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip >/dev/null
	$(PY) -m pip install -e '.[dev]'
	touch $(STAMP)

# Headless batch on the bundled scenario: the paper's mixed platoons and a steady flow, method none.
demo: $(STAMP)
	$(PY) scripts/run_batch.py --scenario intersection \
		--demand sumo_scenarios/intersection/platoons.rou.xml sumo_scenarios/intersection/flows.rou.xml \
		--method none --jobs 2 --seed 1 --end 600 --out $(DEMO_OUT) --overwrite

test: $(STAMP)
	$(PY) -m pytest -q

clean-demo:
	rm -rf $(DEMO_OUT)
