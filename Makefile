# Quick start: `make demo` runs the main job, `make test` runs the whole suite.
# The interpreter: Python 3.11 (the product's, and the one its images run: Debian bookworm's), else
# the next supported one present (pyproject.toml's requires-python: 3.11-3.13), or PYTHON=.
SUPPORTED_PYTHONS := 3.11 3.12 3.13
# pythonX.Y on PATH, else a pyenv installation of it (whose shim runs only where pyenv selects it).
ifeq ($(origin PYTHON), undefined)
PYTHON := $(shell for v in $(SUPPORTED_PYTHONS); do for p in python$$v $${PYENV_ROOT:-$$HOME/.pyenv}/versions/$$v.*/bin/python$$v; do \
	"$$p" -c '' >/dev/null 2>&1 && { echo "$$p"; exit 0; }; done; done)
endif
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
STAMP_TEST := $(VENV)/.installed-test
OUT ?= runs

COMPOSE_DIR ?= $(abspath $(OUT)/compose)
COMPOSE_CERTS ?= $(abspath $(OUT)/certs)

.PHONY: demo test check bench venv kernels clean image compose

# compileall: the project's bytecode, once (an editable install compiles none, and where
# PYTHONDONTWRITEBYTECODE is set every command would compile ~50 modules: 0.1 s).
$(STAMP): pyproject.toml
	@test -x $(PY) || test -n "$(PYTHON)" || { echo "make: no Python $(SUPPORTED_PYTHONS) found; pass PYTHON=/path/to/python3.x" >&2; exit 2; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	$(PY) -m compileall -q teleop netem leader_site follower_site
	touch $@

$(STAMP_TEST): $(STAMP)
	$(PY) -m pip install -q -e '.[test]'
	touch $@

venv: $(STAMP)

# The kernels of this version of the sources, compiled ahead of the first command, once: after
# that (or when this version's cache has them) `teleop compile` prints a line and compiles nothing.
kernels: $(STAMP)
	$(VENV)/bin/teleop compile scenarios/test_b.toml

demo: kernels
	$(VENV)/bin/teleop launch scenarios/test_b.toml --case s2 --scheme B --clock realtime --out $(OUT)/demo --force

test: $(STAMP_TEST) kernels
	$(PY) -m pytest -q

# The fast tier, for the inner loop: no real time, no Docker, nothing slow (tests/helpers/tiers.py).
check: $(STAMP_TEST) kernels
	$(PY) -m pytest -q -m "not e2e and not realtime and not slow"

bench: $(STAMP_TEST) kernels   # the test extras: psutil, with which the soak group samples memory
	$(PY) -m teleop.apps.bench --docs docs/performance.md

# teleop:latest: on the official Python image where it can be pulled, else on a debootstrap base
# (root or sudo the first time), then the project.
image:
	bash docker/build-image.sh

# The default scenario (Test B s2, real time) on Docker Compose, as you (your uid writes
# COMPOSE_DIR); exits with the run's status, then takes the project down. TELEOP_* variables
# (see docker-compose.yml) pass through, e.g. make compose TELEOP_DURATION=20.
compose: image $(STAMP)
	mkdir -p $(COMPOSE_DIR)
	$(VENV)/bin/teleop certs $(COMPOSE_CERTS) --bundles >/dev/null
	TELEOP_RUN_DIR=$(COMPOSE_DIR) TELEOP_CERTS=$(COMPOSE_CERTS) TELEOP_UID=$$(id -u) TELEOP_GID=$$(id -g) \
		docker-compose up --exit-code-from report report; rc=$$?; \
		[ $$rc -eq 0 ] || docker-compose logs --no-color --tail 20 netem leader follower; \
		docker-compose down --remove-orphans; exit $$rc

clean:
	rm -rf $(VENV) $(OUT)
