# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SOURCES := $(wildcard fmus/*.py fmus/physics/*.py native/*.c native/*.h native/*/*.c)
FMUS := build/fmus/AdvectionMOL.fmu build/fmus/TravellingWave.fmu build/fmus/MassSpringDamper.fmu \
	build/fmus/fmi3/AdvectionMOL.fmu build/fmus/fmi3/TravellingWave.fmu build/fmus/fmi3/MassSpringDamper.fmu
SYSTEMS := advection-msd wave-msd wave-underwater-msd
# The same sources packed with each edition's FMUs: build/ssp/*.ssp (FMI 2.0), build/ssp/fmi3/*.ssp (FMI 3.0).
SSPS := $(SYSTEMS:%=build/ssp/%.ssp) $(SYSTEMS:%=build/ssp/fmi3/%.ssp)

.PHONY: setup build demo test test-fast bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml setup.py orchestrator/float_text.c orchestrator/master/step_loop.c
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

build: $(FMUS) $(SSPS)

$(FMUS) &: $(STAMP) $(SOURCES)
	$(PY) -m fmus.build build/fmus

$(SSPS) &: $(FMUS) $(wildcard ssp/*/SystemStructure.ssd ssp/*/resources/*.ssv) orchestrator/systems/ssp.py
	$(PY) -m orchestrator.systems.ssp build/fmus build/ssp

demo: build
	$(PY) -m orchestrator paper --output-dir build/paper
	$(PY) -m orchestrator study advection-msd --steps 0.2,0.1,0.05 --stop 50 --adaptive-tolerances 1e-3,1e-4 \
		--output-dir build/study
	@echo "Results: build/paper/report.md (figures 5-11, two-way coupling, Burgers), build/study/report.md (errors, orders, balance, budget, adaptive step)"
	@echo "The orchestrator command: . $(VENV)/bin/activate, then orchestrator --help (or $(VENV)/bin/orchestrator --help)"

test: build
	$(PY) -m pytest -q

test-fast: build
	$(PY) -m pytest -q -m "not slow"

# About 6 minutes on 2 cores (item 7 runs callgrind twice); writes benchmarks/results/<date>.md (see docs/benchmarks.md).
bench: build
	$(PY) benchmarks/run.py

clean:
	rm -rf build
