# One-command set-up: every target creates/refreshes .venv itself.
# Supported: Python 3.11, 3.12 and 3.13. .venv gets the first interpreter in that range among
# CANDIDATES, 3.11 first (the only one with a CPU build of torch on this machine's disk);
# `make test PY=python3.13` picks one. A .venv made by another Python is rebuilt (its stamp
# records the version). CANDIDATES: the names on PATH, then pyenv's own installs, whose
# python3.x shims on PATH run only the versions pyenv has selected.
PYENV_ROOT ?= $(HOME)/.pyenv
CANDIDATES := python3.11 python3.12 python3.13 python3 $(sort $(wildcard $(PYENV_ROOT)/versions/3.1[1-3]*/bin/python3))
in_range = $(shell command -v $(1) >/dev/null 2>&1 && $(1) -c 'import sys; sys.exit(not (3, 11) <= sys.version_info[:2] <= (3, 13))' 2>/dev/null && echo $(1))
PY ?= $(firstword $(foreach p,$(CANDIDATES),$(call in_range,$(p))))
ifeq ($(strip $(PY)),)
$(error no Python 3.11-3.13 found on PATH or in $(PYENV_ROOT); install one or pass PY=/path/to/python3.x)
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
	$(BIN)/python -m pytest -n 2 -q --durations=15

# ruff (pinned in the lint extra, configured in pyproject.toml): lint, and the format checked, not applied
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test-slow: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q -m slow

# The suite on the newest supported Python among CANDIDATES (PY_NEWEST=/path/to/python3.x picks
# one), in its own venv .venv/newest: the package and its dependencies but torch and
# Stable-Baselines3, for which this machine has no CPU build beyond 3.11 (PyPI's would be a
# multi-GB CUDA one); the tests that need them are skipped, saying so (tests/conftest.py).
# Where the newest found is .venv's own version there is nothing more to run: `make test` did.
PY_NEWEST ?= $(shell for p in $(CANDIDATES); do $$p -c 'import sys; v = sys.version_info; (3, 11) <= v[:2] <= (3, 13) and print("%d.%d.%d" % v[:3], sys.executable)' 2>/dev/null; done | sort -V | tail -n 1 | cut -d" " -f2)
NEW_VENV := $(VENV)/newest
NEW_BIN := $(NEW_VENV)/bin
# pyproject's dependencies and test extra, less what needs torch
NO_TORCH_DEPS = $(NEW_BIN)/python -c 'import re, tomllib; p = tomllib.load(open("pyproject.toml", "rb"))["project"]; print(*(r for r in p["dependencies"] + p["optional-dependencies"]["test"] if re.split("[^A-Za-z0-9._-]", r)[0].lower() not in ("torch", "stable-baselines3")))'

.PHONY: test-newest
test-newest:
	@test -n "$(PY_NEWEST)" || { echo "test-newest: no Python 3.11-3.13 found"; exit 1; }
	@ver=$$($(PY_NEWEST) -c 'import sys; print("%d.%d" % sys.version_info[:2])'); \
	if [ "$$ver" = "$(PYVER)" ]; then echo "test-newest: the newest supported Python found is $$ver, the one make test used"; exit 0; fi; \
	stamp=$(NEW_VENV)/.installed-$$ver; \
	if [ ! -f $$stamp ] || [ pyproject.toml -nt $$stamp ]; then \
		echo "test-newest: building $(NEW_VENV) with $(PY_NEWEST) (Python $$ver, without torch)"; \
		rm -rf $(NEW_VENV) && $(PY_NEWEST) -m venv $(NEW_VENV) \
		&& $(NEW_BIN)/python -m pip install -q --upgrade pip \
		&& $(NEW_BIN)/python -m pip install -q $$($(NO_TORCH_DEPS)) \
		&& $(NEW_BIN)/python -m pip install -q --no-deps -e . \
		&& touch $$stamp || exit 1; \
	fi; \
	echo "test-newest: the suite on Python $$ver ($(PY_NEWEST)), what needs torch skipped"; \
	$(NEW_BIN)/python -m pytest -n 2 -q

.PHONY: bench
BENCH_ARGS ?=
JAX_VENV := $(VENV)/jax
# The benchmarks (benchmarks/README.md): peers from the [bench] extra, JaxMARL best-effort in
# its own venv (skipped with a note where it does not install), the TorchRL figure's venv
# (.venv/marl, the [marl] extra with VMAS) best-effort too, then every script -> RESULTS.md
bench: $(STAMP)
	$(BIN)/python -m pip install -q torch==2.13.0 -e ".[bench]"
	-test -x $(JAX_VENV)/bin/python || ($(PY) -m venv $(JAX_VENV) && timeout 600 $(JAX_VENV)/bin/python -m pip install -q "jaxmarl>=0.2") || (rm -rf $(JAX_VENV); echo "jaxmarl did not install: its figure is skipped")
	-$(MAKE) $(MARL_STAMP) || echo ".venv/marl did not build: the TorchRL figure is skipped"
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

# The TorchRL faces (uavtrack_env.torchrl_face) in their own venv, so that .venv's torch stays
# the only one `make test` sees: torch first (pinned, or pip may pull a CUDA build), then
# .[test,marl]; runs their tests only (UAVTRACK_REQUIRE_MARL: fail, never skip)
MARL_VENV := $(VENV)/marl
MARL_STAMP := $(MARL_VENV)/.installed
$(MARL_STAMP): pyproject.toml
	test -x $(MARL_VENV)/bin/python || $(PY) -m venv $(MARL_VENV)
	$(MARL_VENV)/bin/python -m pip install -q --upgrade pip
	$(MARL_VENV)/bin/python -m pip install -q torch==2.13.0
	$(MARL_VENV)/bin/python -m pip install -q torch==2.13.0 -e ".[test,marl]"
	touch $(MARL_STAMP)

# BenchMARL pins torchrl<0.12: the [benchmarl] extra gets a venv of its own, where the TorchRL
# faces' tests run again (on that older torchrl) beside the BenchMARL ones (a tiny MAPPO run)
BENCHMARL_VENV := $(VENV)/benchmarl
BENCHMARL_STAMP := $(BENCHMARL_VENV)/.installed
$(BENCHMARL_STAMP): pyproject.toml
	test -x $(BENCHMARL_VENV)/bin/python || $(PY) -m venv $(BENCHMARL_VENV)
	$(BENCHMARL_VENV)/bin/python -m pip install -q --upgrade pip
	$(BENCHMARL_VENV)/bin/python -m pip install -q torch==2.13.0
	$(BENCHMARL_VENV)/bin/python -m pip install -q torch==2.13.0 -e ".[test,benchmarl]"
	touch $(BENCHMARL_STAMP)

.PHONY: test-marl
test-marl: $(MARL_STAMP) $(BENCHMARL_STAMP)
	UAVTRACK_REQUIRE_MARL=1 OMP_NUM_THREADS=1 $(MARL_VENV)/bin/python -m pytest -q -p no:xdist tests/test_torchrl_env.py
	UAVTRACK_REQUIRE_MARL=1 OMP_NUM_THREADS=1 $(BENCHMARL_VENV)/bin/python -m pytest -q -p no:xdist tests/test_torchrl_env.py tests/test_benchmarl.py

# CI's MARL check (issue 27): only .venv/benchmarl (torchrl 0.11 is in it too), then the TorchRL
# env's spec checks and replay identity, and a tiny MAPPO training whose checkpoint the leaderboard
# ranks (`benchmarl:<run>`, refused on its training seeds); measured from a fresh clone: docs/marl.md
# BenchMARL and TorchRL in .venv/benchmarl, for the README's MARL commands
.PHONY: install-benchmarl
install-benchmarl: $(BENCHMARL_STAMP)

.PHONY: test-marl-ci
test-marl-ci: $(BENCHMARL_STAMP)
	UAVTRACK_REQUIRE_MARL=1 OMP_NUM_THREADS=1 $(BENCHMARL_VENV)/bin/python -m pytest -q -p no:xdist tests/test_torchrl_env.py tests/test_benchmarl.py

clean:
	rm -rf $(VENV) out .pytest_cache

# The documentation site (mkdocs.yml; MkDocs + Material + mkdocstrings, pinned) in its own venv:
# the API pages are read from the sources by griffe, so the package itself is not installed
# there. Strict: a broken link, a page missing from the nav or an unresolved reference fails.
DOCS_VENV := $(VENV)/docs
DOCS_STAMP := $(DOCS_VENV)/.installed
$(DOCS_STAMP): pyproject.toml
	test -x $(DOCS_VENV)/bin/python || $(PY) -m venv $(DOCS_VENV)
	$(DOCS_VENV)/bin/python -m pip install -q --upgrade pip
	$(DOCS_VENV)/bin/python -m pip install -q $$($(DOCS_VENV)/bin/python -c 'import tomllib; print(*tomllib.load(open("pyproject.toml", "rb"))["project"]["optional-dependencies"]["docs"])')
	touch $(DOCS_STAMP)

.PHONY: docs docs-serve
docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(DOCS_VENV)/bin/mkdocs build --strict --site-dir site

docs-serve: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(DOCS_VENV)/bin/mkdocs serve

# The HTML report in a real browser (tests/test_report.py): Debian's chromium, installed with
# apt-get where it is missing and this runs as root, driven by playwright (the [browser] extra);
# no browser build is downloaded. Without a chromium the test skips, saying why (-rs).
.PHONY: test-browser
test-browser: $(STAMP)
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 \
		&& apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } \
		|| echo "test-browser: no chromium and none installable here (Debian: apt-get install chromium)"
	$(BIN)/python -c 'import playwright' 2>/dev/null || $(BIN)/python -m pip install -q -e ".[browser]"
	$(BIN)/python -m pytest -q -n 0 -rs tests/test_report.py -k browser
