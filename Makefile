# The two commands a newcomer needs (see README): `make run` and `make test`.
# Each creates .venv if it is missing and installs the pinned packages (constraints.txt).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.qpctrl-installed

.PHONY: setup run test lint typecheck pytest bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(BIN)/qpctrl demo

test: $(STAMP) lint typecheck pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# mypy cannot follow setuptools' package-dir mapping of an editable install, so it checks a tree of
# links laid out as the installed package (qpctrl/, qpctrl/tasks -> tasks/, ...).
typecheck: $(STAMP)
	rm -rf .typecheck && mkdir -p .typecheck/qpctrl
	for f in qpctrl/*.py qpctrl/py.typed; do ln -s ../../$$f .typecheck/qpctrl/; done
	for d in tasks constraints models scenarios; do ln -s ../../$$d .typecheck/qpctrl/$$d; done
	MYPYPATH=.typecheck $(BIN)/mypy -p qpctrl
	MYPYPATH=.typecheck $(BIN)/mypy tests

pytest: $(STAMP)
	$(BIN)/pytest

clean:
	rm -rf .typecheck build dist *.egg-info .pytest_cache .mypy_cache .ruff_cache
