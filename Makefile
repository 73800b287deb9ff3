# One-command set-up: every target creates/refreshes .venv itself.
# The first interpreter on PATH in the supported range (3.11-3.13), 3.11 first; `make test PY=python3.13`
# picks one. A .venv made by another Python is rebuilt (its stamp records the version).
SUPPORTED := python3.11 python3.12 python3.13 python3
PY ?= $(firstword $(foreach p,$(SUPPORTED),$(shell command -v $(p) >/dev/null 2>&1 && $(p) -c 'import sys; sys.exit(not (3, 11) <= sys.version_info[:2] <= (3, 13))' 2>/dev/null && echo $(p))))
ifeq ($(strip $(PY)),)
$(error no Python 3.11-3.13 found on PATH; install one or pass PY=/path/to/python3.x)
endif
VENV := .venv
BIN := $(VENV)/bin
PYVER := $(shell $(PY) -c 'import sys; print("%d.%d" % sys.version_info[:2])')
STAMP := $(VENV)/.installed-$(PYVER)

.PHONY: install demo test test-slow lint clean

$(STAMP): pyproject.toml
	@$(PY) -c 'import sys; assert (3, 11) <= sys.version_info[:2] <= (3, 13), f"Python {sys.version.split()[0]} is not 3.11-3.13"'
	test -x $(BIN)/python && $(BIN)/python -c 'import sys; sys.exit("%d.%d" % sys.version_info[:2] != "$(PYVER)")' || (rm -rf $(VENV) && $(PY) -m venv $(VENV))
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first, pinned, so nothing else pulls a multi-GB CUDA build
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e ".[test,train,lint]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m baselines.leaderboard --quick --replay feedback ppo:ppo_paper-2uav --out out/demo

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q

# ruff (pinned in the lint extra, configured in pyproject.toml): lint, and the format checked, not applied
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test-slow: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q -m slow

.PHONY: bench
BENCH_ARGS ?=
JAX_VENV := $(VENV)/jax
# The benchmarks (benchmarks/README.md): peers from the [bench] extra, JaxMARL best-effort in
# its own venv (skipped with a note where it does not install), then every script -> RESULTS.md
bench: $(STAMP)
	$(BIN)/python -m pip install -q torch==2.13.0 -e ".[bench]"
	-test -x $(JAX_VENV)/bin/python || ($(PY) -m venv $(JAX_VENV) && timeout 600 $(JAX_VENV)/bin/python -m pip install -q "jaxmarl>=0.2") || (rm -rf $(JAX_VENV); echo "jaxmarl did not install: its figure is skipped")
	UAVTRACK_BENCH_REQUIRE_PEERS=1 $(BIN)/python benchmarks/make_results.py $(BENCH_ARGS)

# The scale-out extras (docs/scaling.md) in their own venv, since RLlib pins gymnasium to one
# version: torch first (pinned, or pip may backtrack into a CUDA build), then .[test,rllib];
# runs the Ray backend and RLlib tests only (UAVTRACK_REQUIRE_RAY: fail, never skip)
RAY_VENV := $(VENV)/ray
RAY_STAMP := $(RAY_VENV)/.installed
$(RAY_STAMP): pyproject.toml
	test -x $(RAY_VENV)/bin/python || $(PY) -m venv $(RAY_VENV)
	$(RAY_VENV)/bin/python -m pip install -q --upgrade pip
	$(RAY_VENV)/bin/python -m pip install -q torch==2.13.0
	$(RAY_VENV)/bin/python -m pip install -q torch==2.13.0 -e ".[test,rllib]"
	touch $(RAY_STAMP)

.PHONY: test-ray
test-ray: $(RAY_STAMP)
	UAVTRACK_REQUIRE_RAY=1 OMP_NUM_THREADS=1 $(RAY_VENV)/bin/python -m pytest -q tests/test_ray_backend.py tests/test_rllib.py

clean:
	rm -rf $(VENV) out .pytest_cache
