# berth: two commands on a fresh clone — `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEV_STAMP := $(VENV)/.installed-dev

.PHONY: demo test test-slow test-all check lint typecheck sysdeps sysdeps-test clean bench

# open3d's wheel links libusb-1.0 and libgomp; install them when we can, else say how.
sysdeps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing libusb-1.0-0 (open3d needs it)"; \
	    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null)); \
	  else echo "berth needs libusb-1.0 for open3d: run  sudo apt-get install libusb-1.0-0"; exit 1; fi; \
	fi

# The report test renders in headless Chromium: install Debian's when root, else say why
# that test will skip (it is a test-only need, so `make demo` does not pull it in).
sysdeps-test:
	@if ! command -v chromium >/dev/null && ! command -v chromium-browser >/dev/null; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing chromium (the report test renders in it)"; \
	    (apt-get install -y -qq --no-install-recommends chromium >/dev/null 2>&1 || \
	     (apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium >/dev/null 2>&1)) || \
	    echo "could not install chromium: the headless report test will skip"; \
	  else echo "chromium not installed and not root: the headless report test will skip (sudo apt-get install chromium)"; fi; \
	fi

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(MAKE) sysdeps
	$(BIN)/pip install -q -e '.[opencv]'
	touch $@

$(DEV_STAMP): pyproject.toml | $(BIN)/python
	$(MAKE) sysdeps sysdeps-test
	$(BIN)/pip install -q -e '.[opencv,dev]'
	touch $@ $(STAMP)

demo: $(STAMP)
	$(BIN)/berth demo

# -rs: a skipped test prints its reason (e.g. no chromium), never passes silently.
test: $(DEV_STAMP) check
	$(BIN)/pytest -q -rs

# The tests marked slow (about 5 min on 2 busy cores); CI runs both (.ci/run). Ray (the
# berth[cluster] extra, ~1 min to install) is needed only by the slow sweep tests, so
# `make test` stays free of it while CI still runs the Ray executor.
CLUSTER_STAMP := $(VENV)/.installed-cluster
$(CLUSTER_STAMP): pyproject.toml $(DEV_STAMP)
	$(BIN)/pip install -q -e '.[opencv,dev,cluster]'
	touch $@

test-slow: $(CLUSTER_STAMP)
	$(BIN)/pytest -q -rs -m slow

test-all: test test-slow

lint: $(DEV_STAMP)
	$(BIN)/ruff check slam tags control planning tools tests

typecheck: $(DEV_STAMP)
	$(BIN)/mypy

check: lint typecheck

# Every benchmark on its held-out inputs -> bench/results.json, then BENCHMARKS.md from it.
bench: $(STAMP)
	$(BIN)/berth bench all --render

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
