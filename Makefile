# Two commands set everything up on a fresh machine (Python 3.11+):
#   make rehearse   - headless rehearsal of the default show, prints the report
#   make test       - lint, type-check and the whole test suite
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.skyform-installed
SHOW   ?= shows/default.json
REHEARSE_ARGS ?=

.PHONY: rehearse rehearse-wire rehearse-fast test lint typecheck unit bench clean setup

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[agent,gcs,sim,test]'
	@touch $(STAMP)

# The full-stack rehearsal (docs/rehearsal.md): GCS + broker, SITL and
# one agent per drone, in real time (the default show takes about 2.5 minutes). Above
# WIRE_REALTIME_MAX drones it says so and runs the fast rehearsal; REHEARSE_ARGS=--fast
# (or `make rehearse-fast`) always runs the fast one.
rehearse: $(STAMP)
	$(VENV)/bin/skyform rehearse $(SHOW) --wire $(REHEARSE_ARGS)

rehearse-wire: rehearse

rehearse-fast: $(STAMP)
	$(VENV)/bin/skyform rehearse $(SHOW) --fast $(REHEARSE_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: $(STAMP)
	$(VENV)/bin/mypy

# Two pytest workers (TEST_WORKERS=1 for one): most tests wait on real-time flights, so two
# halve the wall time on 2 cores. The --wire tests share one worker (xdist_group "wire").
TEST_WORKERS ?= 2
unit: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

test: lint typecheck unit

# Every benchmark in turn, with the options docs/benchmarks.md quotes (about 15 minutes; figures
# are printed, nothing is asserted). Each script's docstring gives its full options.
bench: $(STAMP)
	PYTHONPATH=. $(PY) bench/bench_validate.py --sizes 100,1000
	PYTHONPATH=. $(PY) bench/bench_rehearsal.py --sizes 10 100 1000 --budget 30
	PYTHONPATH=. $(PY) bench/bench_agent.py --seconds 5
	PYTHONPATH=. $(PY) bench/bench_sitl.py --n 50,100,200 --seconds 5
	PYTHONPATH=. $(PY) bench/bench_gcs.py
	PYTHONPATH=. $(PY) bench/bench_wire.py --sizes 5,10,20
	PYTHONPATH=. $(PY) bench/bench_dashboard.py --runs 1

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
