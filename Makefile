# Quick start: `make demo` runs the main job, `make test` runs the whole suite.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
STAMP_TEST := $(VENV)/.installed-test
OUT ?= runs

.PHONY: demo test bench venv clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	touch $@

$(STAMP_TEST): $(STAMP)
	$(PY) -m pip install -q -e '.[test]'
	touch $@

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/teleop launch scenarios/test_b.toml --case s2 --setting B --clock realtime --out $(OUT)/demo --force

test: $(STAMP_TEST)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m teleop.bench

clean:
	rm -rf $(VENV) $(OUT)
