"""Fixtures shared by the test files."""

from __future__ import annotations

import importlib.util
import signal
import sys
from collections.abc import Callable, Iterator
from functools import cache
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from qpctrl.control import QP, Controller, DaqpDirect, Solution, StepResult

StopQp = Callable[[int, str], None]


@pytest.fixture
def stop_qp_at(monkeypatch: pytest.MonkeyPatch) -> Iterator[StopQp]:
    """``stop_qp_at(at, action)``: at the QP controller's step ``at`` (0-based) send this process a
    SIGINT ("interrupt", a Ctrl-C: the command line's handler sets its flag, elsewhere Python
    raises KeyboardInterrupt), or from there on make DaqpDirect report no solution on its
    feasible QP ("fail": the controller runs its Python step from there on, whose backend that
    is). The reference runs are untouched. An interrupt is Python's own SIGINT handler's for the
    test (a KeyboardInterrupt; the command line installs its own over it): under a loaded xdist
    run the suite once saw the signal ignored by a handler another test had left in that worker."""

    def stop(at: int, action: str) -> None:
        if action == "interrupt":  # Python's own Ctrl-C, whatever an earlier test left installed
            previous = signal.signal(signal.SIGINT, signal.default_int_handler)
            restore.append(lambda: signal.signal(signal.SIGINT, previous))
        step, solve = Controller.step, DaqpDirect.solve
        calls: dict[int, int] = {}
        failing = [False]

        def patched_step(self: Controller, q: np.ndarray, dt: float | None = None) -> StepResult:
            if self.solver_name != "reference":
                k = calls[id(self)] = calls.get(id(self), -1) + 1
                if k == at and action == "interrupt":
                    signal.raise_signal(signal.SIGINT)
                if k >= at and action == "fail":
                    failing[0] = True
                    self.implementation, self._plan = "python", None  # DaqpDirect's step
            return step(self, q, dt)

        def patched_solve(self: DaqpDirect, qp: QP) -> Solution:
            sol = solve(self, qp)
            if failing[0]:
                return Solution(None, False, "forced failure", sol.iterations, 0.0)
            return sol

        monkeypatch.setattr(Controller, "step", patched_step)
        monkeypatch.setattr(DaqpDirect, "solve", patched_solve)

    restore: list[Callable[[], object]] = []
    yield stop
    for undo in restore:
        undo()


@cache
def load_app() -> ModuleType:
    """``app.py`` (the browser UI, a top-level script) imported as the module ``app``."""
    return _import_file("app", Path(__file__).parents[1] / "app.py")


def _import_file(name: str, path: Path) -> ModuleType:
    """The Python file ``path`` imported as the module ``name`` (registered in sys.modules)."""
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def app_module() -> ModuleType:
    """The module of ``app.py``."""
    return load_app()


@cache
def load_ui_kit() -> ModuleType:
    """tests/test_app_browser.py imported as the module ``ui_kit``: its helpers (the browser
    context, a connected tab, the page's readouts, typing, screenshots) for the other browser
    suites. Importing it skips the caller where Chromium is absent, as it skips itself."""
    return _import_file("ui_kit", Path(__file__).with_name("test_app_browser.py"))


@pytest.fixture(scope="session")
def ui_kit() -> ModuleType:
    """The browser suites' helpers (:func:`load_ui_kit`)."""
    return load_ui_kit()


def _drives_a_browser(path: Path) -> bool:
    """The test file drives Chromium (it imports Playwright, or takes the browser helpers)."""
    text = path.read_text(encoding="utf-8")
    return "playwright" in text or "ui_kit" in text


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Group the tests for ``pytest -n 2 --dist loadgroup`` (make test): each file's tests on one
    worker, so that its module and session fixtures are built once; every browser file on the
    same worker, so that one Chromium and one UI server run at a time beside the other worker's
    CPU-bound tests (two renderers on two cores starve each other)."""
    browser: dict[Path, bool] = {}
    for item in items:
        path = Path(item.path)
        if path not in browser:
            browser[path] = path.name != "conftest.py" and _drives_a_browser(path)
        item.add_marker(pytest.mark.xdist_group("browser" if browser[path] else path.stem))
