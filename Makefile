# Two commands on a fresh machine: `make run` and `make test`.
# pybullet has wheels only up to CPython 3.11, so prefer python3.11 when it is installed.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3 2>/dev/null)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

# Arguments of the short demo session of `make run`: 30 evaluations at full speed, in the
# default (concurrent) schedule: the model trains while the robot walks, and since the
# learner's compute is charged on the simulated clock the run is the same every time.
RUN_ARGS ?= --speed max --evaluations 30

.PHONY: run test lint format bench clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "rfqd-rt needs Python >= 3.11 (found " + sys.version.split()[0] + "); install python3.11")'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first and pinned to 2.13.0, the CPU build: any other version, or torch unpinned
	# as a dependency of another package, pulls a CUDA build of several GB. --no-compile:
	# Python compiles what it imports anyway; compiling all of torch up front took 20 s.
	$(BIN)/python -m pip install --quiet --no-compile torch==2.13.0
	$(BIN)/python -m pip install --quiet --no-compile -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/rfqd-rt run $(RUN_ARGS)

# The suite on TEST_JOBS workers (pytest-xdist; "auto": one per core). Tests are
# independent: each daemon a test starts has its own port and folder. TEST_JOBS=0 runs
# it in one process (e.g. to debug a test with pdb).
TEST_JOBS ?= auto

test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_JOBS) --dist worksteal

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/python -m bench.perf.sim_speed
	$(BIN)/python -m bench.perf.archive_add
	$(BIN)/python -m bench.perf.model

clean:
	rm -rf $(VENV) build *.egg-info
