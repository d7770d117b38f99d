# Quick start: `make demo` runs the paper scenario with one OBU process per equipped vehicle
# and writes its figures to runs/paper; `make test` runs the whole test suite.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,sumo,dask]'  # the SUMO and Dask tests run too
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/simbridge run config/scenarios/paper.toml --out runs/paper

test: $(STAMP)
	$(PY) -m ruff check obu simbridge tests bench
	# the capture tests run Debian's tshark: install it where we can (root with apt-get)
	@command -v tshark >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 \
		&& apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q tshark >/dev/null; } \
		|| echo "tshark not installed: the capture tests skip (and fail under CI=true)"
	# the live view's browser test drives Debian's headless chromium through chromedriver
	@{ command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1; } \
		|| { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && apt-get update -q >/dev/null \
		&& DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver >/dev/null; } \
		|| echo "chromium not installed: the live view's browser test skips (and fails under CI=true)"
	# any non-zero exit fails, also 5 (no test collected: a suite that ran nothing is no pass);
	# every ring on both cores (a test file per worker), then the HIL tests marked paced alone:
	# they pace against the wall clock or time it, so they must not share the cores
	$(PY) -m pytest -q -n 2 --dist loadfile -m 'not paced' tests
	$(PY) -m pytest -q -m paced tests/hil

bench: $(STAMP)
	$(PY) -m pip install --quiet -e '.[test,sumo,bench]'
	for b in bench/*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) runs .pytest_cache
