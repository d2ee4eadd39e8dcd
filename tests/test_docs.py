"""The documentation site (mkdocs.yml, docs/) and the README.

- The site builds with ``mkdocs build --strict`` (a broken link or anchor, a page missing from the
  nav, an undocumented or unreferenced public symbol fails), and its API reference renders every
  name of ``qpctrl.__all__``.
- The hook's check (docs/hooks.py) names an export without a docstring, a public method without
  one, an undocumented data export, and (in a strict build of a copy of the pages) an export no
  API page renders.
- Every ```python block of the pages and of the README runs, each in a fresh namespace in a
  scratch folder (blocks not meant to run are written ```text, ```console or ```sh); the URDF
  scenario's TOML example is a valid ``[model]`` table.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

import qpctrl
from qpctrl.scenarios import spec

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```$", re.S | re.M)


def _hooks() -> ModuleType:
    """docs/hooks.py, imported from its file (it is not a package module)."""
    loaded = importlib.util.spec_from_file_location("qpctrl_docs_hooks", DOCS / "hooks.py")
    assert loaded is not None and loaded.loader is not None
    module = importlib.util.module_from_spec(loaded)
    loaded.loader.exec_module(module)
    return module


def _build(config: Path, site: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d", str(site)],
        cwd=config.parent,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )


def _pages() -> list[Path]:
    return [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]


def _python_blocks() -> list[Any]:
    params = []
    for page in _pages():
        for k, block in enumerate(PYTHON_BLOCK.findall(page.read_text(encoding="utf-8"))):
            name = f"{page.relative_to(ROOT)}#{k + 1}"
            params.append(pytest.param(page, block, id=name))
    return params


def test_the_site_builds_in_strict_mode_with_every_export_rendered(tmp_path: Path) -> None:
    site = tmp_path / "site"
    done = _build(ROOT / "mkdocs.yml", site)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "WARNING" not in done.stderr, done.stderr[-3000:]
    api = "".join(p.read_text(encoding="utf-8") for p in (site / "api").glob("*.html"))
    for name in qpctrl.__all__:
        assert f'id="qpctrl.{name}"' in api, name  # each export has its anchor in the reference
    assert 'id="qpctrl.Controller.step"' in api  # and its members are rendered
    for page in ("index", "getting-started", "papers", "ui", "guide/controller", "findings"):
        assert (site / f"{page}.html").is_file(), page


def test_the_hook_names_what_has_no_docstring(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    package = tmp_path / "fakepkg"
    package.mkdir()
    (package / "values.py").write_text(
        'VERSION = "1.0"\n"""The version."""\n\nBARE = 3\n', encoding="utf-8"
    )
    (package / "__init__.py").write_text(
        '''"""A fake package: one export of each kind, documented and not."""

from fakepkg.values import BARE, VERSION


def documented() -> None:
    """Has one."""


def bare() -> None:
    pass


def _factory() -> property:
    return property(lambda self: 1)


class Klass:
    """Documented, with one undocumented method and one property documented in the body."""

    made = _factory()
    """A property made by a factory, documented after its assignment."""

    unmade = _factory()

    def go(self) -> None:
        pass

    def stop(self) -> None:
        """Documented."""

    def _private(self) -> None:
        pass


__all__ = ["BARE", "VERSION", "Klass", "bare", "documented"]
''',
        encoding="utf-8",
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    fake = importlib.import_module("fakepkg")
    hooks = _hooks()
    assert hooks.undocumented(fake) == ["BARE", "Klass.unmade", "Klass.go", "bare"]
    pages = {"api/a.md": "# A\n\n::: fakepkg.Klass\n\n::: fakepkg.bare\n"}
    assert hooks.missing_from_reference(fake, pages) == ["BARE", "VERSION", "documented"]
    assert hooks.undocumented(qpctrl) == []  # and the real package has none


def test_a_strict_build_fails_naming_an_export_no_page_renders(tmp_path: Path) -> None:
    shutil.copytree(DOCS, tmp_path / "docs", ignore=shutil.ignore_patterns("data", "__pycache__"))
    shutil.copy(ROOT / "mkdocs.yml", tmp_path / "mkdocs.yml")
    (tmp_path / "docs" / "data").mkdir()
    for name in ("robustness.csv.gz", "robustness_2026-12-17.csv.gz", "robustness_report.html"):
        (tmp_path / "docs" / "data" / name).write_bytes(b"")
    errors = tmp_path / "docs" / "api" / "errors.md"
    text = errors.read_text(encoding="utf-8")
    assert "::: qpctrl.SolverError\n" in text
    errors.write_text(text.replace("::: qpctrl.SolverError\n", ""), encoding="utf-8")
    done = _build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert done.returncode != 0
    said = done.stdout + done.stderr
    assert "qpctrl.SolverError is in qpctrl.__all__ but no API page renders it" in said
    assert "Aborted with 1 warnings in strict mode" in said


@pytest.mark.parametrize(("page", "block"), _python_blocks())
def test_the_python_example_runs(
    page: Path, block: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # an example may write files (robot.to_urdf("nao.urdf"))
    namespace: dict[str, object] = {"__name__": "docs_example"}
    exec(compile(block, str(page.relative_to(ROOT)), "exec"), namespace)
    for written in re.findall(r"\.to_urdf\(\"([^\"]+)\"\)", block):
        assert (tmp_path / written).is_file(), written  # the URDF export did write its file


def test_the_examples_are_there() -> None:
    """Each guide with an example keeps it (a block turned to ```text would drop it silently)."""
    pages = {str(p.values[0].relative_to(ROOT)) for p in _python_blocks()}
    for page in (
        "README.md",
        "docs/getting-started.md",
        "docs/guide/models.md",
        "docs/guide/any-robot.md",
        "docs/guide/kinematics.md",
        "docs/guide/controller.md",
        "docs/guide/dynamics.md",
        "docs/guide/compliance.md",
        "docs/guide/scenarios.md",
        "docs/guide/analysis.md",
        "docs/guide/user-tasks.md",
    ):
        assert page in pages, page


def test_the_urdf_scenario_example_parses(tmp_path: Path) -> None:
    text = (DOCS / "guide" / "any-robot.md").read_text(encoding="utf-8")
    (toml,) = (b for b in re.findall(r"```toml\n(.*?)```", text, flags=re.S) if "urdf =" in b)
    data = tomllib.loads(toml)
    scenario = spec.parse(
        {"name": "x", **data, "task": {"waypoints": [{"offset": [0.0, 0.0, 0.01]}]}},
        source=str(tmp_path / "x.toml"),
    )
    assert scenario.urdf is not None and scenario.urdf.loop[1] == "gripper_right_base_link"
    assert scenario.urdf.locked == {"torso_1_joint": 0.0}
    assert scenario.urdf.base == str(tmp_path)


def test_the_readme_links_resolve() -> None:
    """Every relative link and image of the README is a file (or folder) of the checkout."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)\s#]+)(?:#[^)]*)?\)", text)
    relative = [t for t in targets if "://" not in t]
    assert len(relative) >= 20
    for target in relative:
        assert (ROOT / target).exists(), target
