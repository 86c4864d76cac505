# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
# Both create or refresh .venv (idempotent; quick when nothing changed).
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PKG := ros2_ws/src/soft_arm
PKG_SRC := $(shell find $(PKG) -type f \( -name '*.py' -o -name '*.xml' -o -name '*.cfg' -o -name '*.yaml' -o -name '*.npz' -o -name '*.json' \) -not -path '*/build/*' 2>/dev/null) $(wildcard $(PKG)/resource/*)
PYTEST_ARGS ?=

.PHONY: demo test validate venv clean docs
venv: $(STAMP)

$(STAMP): pyproject.toml Makefile $(PKG_SRC)
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	@$(BIN)/python -m pip install -q --disable-pip-version-check --upgrade pip 'setuptools>=64,<80' wheel
	$(BIN)/python -m pip install -q --disable-pip-version-check -e '.[test]'
	@if [ -f $(PKG)/setup.py ]; then $(BIN)/python -m pip install -q --disable-pip-version-check --no-build-isolation --force-reinstall --no-deps ./$(PKG); fi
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

test: $(STAMP)
	$(BIN)/python -m pytest $(PYTEST_ARGS)

clean:
	rm -rf out build ros2_ws/build ros2_ws/install ros2_ws/log
