# One command each: `make test` sets up .venv and runs lint + tests; `make demo` runs a short training.
# `make test-fast` leaves out the end-to-end modules (whole graphs, real node processes).
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup test test-fast lint demo bench reproduce clean

$(STAMP): requirements.txt requirements-dev.txt setup.py pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements-dev.txt
	$(PY) -m pip install -q --no-deps -e .
	touch $(STAMP)

setup: $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: lint
	$(PY) -m pytest -q

test-fast: lint
	$(PY) -m pytest -q -m "not e2e"

demo: $(STAMP)
	$(VENV)/bin/goid train --env point_mass_multipath --iterations 20 --coverage-every 5

# Every benchmark at its short default (minutes); reproduce.py at the paper's budget takes days here.
QUICK_BENCHES := dds_throughput sim_throughput ant_physics curriculum_step trpo_update record_throughput learning_curve throughput

bench: $(STAMP)
	for b in $(QUICK_BENCHES); do $(PY) bench/$$b.py || exit 1; done

reproduce: $(STAMP)
	$(PY) bench/reproduce.py --iterations 60 --seeds 0 --resume

clean:
	rm -rf $(VENV) build *.egg-info
