# omniform: `make run` runs the paper's simulation, `make test` runs the test suite.
# Both create and fill .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench clean

# everything make run / make test use: the core, video, dask, logs, cuspidal, recordings, global, tests,
# benchmarks, and OpenCV with its contrib modules (the camera-model cross-check) standing in for the vision extra
REQUIREMENTS := -e '.[video,dask,logs,cuspidal,recordings,global,test,bench]' 'opencv-contrib-python-headless>=4.8'

# installed by uv (from PyPI, into the venv: it fetches and unpacks the wheels in parallel, about
# 4x faster than pip on a fresh machine), compiled to bytecode as pip does (every process of the
# tests then imports from .pyc files, also where PYTHONDONTWRITEBYTECODE is set); by pip if uv
# cannot be had
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	if $(BIN)/pip install --quiet uv; then \
		$(BIN)/uv pip install --quiet --compile-bytecode --python $(BIN)/python $(REQUIREMENTS); \
	else \
		$(BIN)/pip install --quiet $(REQUIREMENTS); \
	fi
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/omniform simulate

# the test files run on TEST_JOBS worker processes (pytest-xdist; auto: one per core), each file
# whole on one worker (its compiled kernels are compiled once, in that worker), the files with the
# most slow tests first (tests/conftest.py orders them); then the tests marked serial (they start
# process clusters of their own) run alone
TEST_JOBS ?= auto

test: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_JOBS) --dist loadfile --no-loadscope-reorder -m "not serial"
	$(BIN)/python -m pytest -m serial

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

clean:
	rm -rf $(VENV) runs
