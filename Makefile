# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
# Both create or refresh .venv (idempotent; quick when nothing changed).
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PKG := ros2_ws/src/soft_arm
PKG_SRC := $(shell find $(PKG) -type f \( -name '*.py' -o -name '*.xml' -o -name '*.cfg' -o -name '*.yaml' -o -name '*.npz' -o -name '*.json' \) -not -path '*/build/*' 2>/dev/null) $(wildcard $(PKG)/resource/*)
PYTEST_ARGS ?=
# What setuptools leaves at the top of the tree after `pip install -e .`.
EGG_INFO := softarm.egg-info
# The exact versions the suite passed with (pyproject.toml keeps the ranges); `make lock` renews it.
CONSTRAINTS := constraints.txt
FREEZE := $(BIN)/python -m pip freeze --disable-pip-version-check --exclude-editable --exclude soft_arm

.PHONY: demo test check validate venv clean info lock docs
venv: $(STAMP)

$(STAMP): pyproject.toml $(CONSTRAINTS) Makefile $(PKG_SRC)
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	@$(BIN)/python -m pip install -q --disable-pip-version-check --upgrade pip 'setuptools>=64,<80' wheel
	$(BIN)/python -m pip install -q --disable-pip-version-check -c $(CONSTRAINTS) -e '.[test]'
	@# The editable install runs from the sources (its finder is in .venv); the egg-info setuptools
	@# leaves at the top of the tree (a list of every file) is not needed.
	rm -rf $(EGG_INFO)
	@# The ROS package is built from a copy, so setuptools leaves no build/ or egg-info in the tree.
	$(BIN)/python scripts/install_ros_package.py
	@# The Cosserat rod's numba kernels into their persistent cache (compiled once per machine).
	$(BIN)/python -m sim warm-cache
	@touch $@

# The 40-segment arm with the shipped gains, 20 s of sim time in lockstep; prints the summary.
demo: $(STAMP)
	rm -rf out/demo
	$(BIN)/python scripts/spawn.py --n 40 --duration 20 --mode lockstep --out out/demo

# What the README and the docs quote from a design or a run, regenerated (DEMO=1: also the demo's
# console block, with date and machine, and the ros2 listings of a running arm; it runs graphs).
# tests/test_docs.py checks them.
docs: $(STAMP)
	$(BIN)/python scripts/make_docs.py $(if $(DEMO),--demo --listings,)

validate: $(STAMP)
	$(BIN)/python -m sim validate --out out/validation

# Everything CI runs (tests marked slow included), on TEST_JOBS workers, one test module at a
# time per worker (tests/machine_share.py: the namespace modules one after another, a real-time
# module alone); the 25 slowest tests are listed at the end. TEST_JOBS=0: one process.
TEST_JOBS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest --durations=25 $(if $(filter 0,$(TEST_JOBS)),,-n $(TEST_JOBS) --dist loadscope --no-loadscope-reorder) $(PYTEST_ARGS)

# The quick tier for iteration (under 3 min): the tests that start no ROS node and are not
# slow, the linter and the dependency checks among them, and one small graph over DDS; on the
# workers and scheduler of `make test`, the property tests on the hypothesis profile `quick`
# (fewer examples; tests/conftest.py). TEST_JOBS=0: one process.
check: $(STAMP)
	SOFTARM_HYPOTHESIS_PROFILE=quick $(BIN)/python -m pytest -q --durations=10 \
	  $(if $(filter 0,$(TEST_JOBS)),,-n $(TEST_JOBS) --dist loadscope --no-loadscope-reorder) \
	  -m "(not ros and not slow) or quick" $(PYTEST_ARGS)

# What the tests run on: processor (family, model), BLAS kernels of numpy, scipy and cvxopt, versions.
info: $(STAMP)
	@$(BIN)/python scripts/machine_info.py

# Renew constraints.txt on purpose: a new .venv from pyproject.toml's ranges alone (the newest
# versions the index has), the whole suite on it, and constraints.txt replaced only if it passed.
lock:
	rm -rf $(VENV)
	$(MAKE) $(STAMP) CONSTRAINTS=/dev/null
	$(FREEZE) > $(CONSTRAINTS).new
	$(BIN)/python scripts/machine_info.py
	$(BIN)/python -m pytest $(PYTEST_ARGS)
	mv $(CONSTRAINTS).new $(CONSTRAINTS)
	@touch $(STAMP)

clean:
	rm -rf out build $(EGG_INFO) ros2_ws/build ros2_ws/install ros2_ws/log $(PKG)/build $(PKG)/*.egg-info
