# The two commands a newcomer needs (see README): `make run` and `make test`.
# Each creates .venv if it is missing and installs the pinned packages (constraints.txt).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.qpctrl-installed

.PHONY: setup run demo test test-all lint typecheck pytest pytest-slow bench docs clean

# Debian's Chromium for the browser tests (Playwright drives it; it cannot download its own here).
CHROMIUM := /usr/bin/chromium
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

# The install builds the compiled step (csrc/step.cpp with pybind11 against the pin wheel's
# pinocchio, daqp's C sources from daqp's source distribution): about a minute here.
$(STAMP): pyproject.toml constraints.txt setup.py csrc/step.cpp csrc/dynamics.cpp csrc/common.hpp
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(BIN)/python app.py

demo: $(STAMP)
	$(BIN)/qpctrl demo

$(CHROMIUM):
	$(SUDO) apt-get update
	DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y chromium libgl1-mesa-dri libegl-mesa0

test: $(STAMP) $(CHROMIUM) lint typecheck pytest

# The slow tier too (tests marked `slow`: long sweeps, soak runs, the exhaustive browser sessions;
# docs/reliability.md says which claims rest on them). CI runs this.
test-all: test pytest-slow

bench: $(STAMP)
	$(BIN)/python bench/bench_step.py

# The documentation site (mkdocs.yml, docs/): strict, so a broken link, a page missing from the nav or
# an undocumented public symbol (docs/hooks.py) fails the build. Open site/index.html.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# mypy cannot follow setuptools' package-dir mapping of an editable install, so it checks a tree of
# links laid out as the installed package (qpctrl/, qpctrl/tasks -> tasks/, ...).
typecheck: $(STAMP)
	rm -rf .typecheck && mkdir -p .typecheck/qpctrl
	for f in qpctrl/*.py qpctrl/*.pyi qpctrl/py.typed; do ln -s ../../$$f .typecheck/qpctrl/; done
	for d in qpctrl/*/; do ln -s ../../$$d .typecheck/qpctrl/$$(basename $$d); done
	for d in tasks constraints models scenarios; do ln -s ../../$$d .typecheck/qpctrl/$$d; done
	MYPYPATH=.typecheck $(BIN)/mypy -p qpctrl
	MYPYPATH=.typecheck:bench $(BIN)/mypy tests app.py bench

# On both cores (pytest-xdist): each test file stays on one worker (its fixtures built once), the
# browser files share one worker between them (one Chromium at a time); tests/conftest.py groups them.
PYTEST_WORKERS ?= 2
pytest: $(STAMP)
	$(BIN)/pytest -n $(PYTEST_WORKERS) --dist loadgroup

pytest-slow: $(STAMP) $(CHROMIUM)
	$(BIN)/pytest -n $(PYTEST_WORKERS) --dist loadgroup -m slow

clean:
	rm -rf .typecheck site build dist *.egg-info .pytest_cache .mypy_cache .ruff_cache
