"""MkDocs hooks of qpctrl's site (``hooks:`` in mkdocs.yml).

- Before mkdocstrings reads the package, :func:`make_api_tree` lays it out as it installs
  (``qpctrl/tasks`` -> ``tasks/``, ...: ``[tool.setuptools.package-dir]`` maps four top-level
  folders into ``qpctrl``) as a tree of links under ``build/docs-api``, which mkdocs.yml gives the
  handler as its path (as ``make typecheck`` does for mypy).
- After the pages are collected, every name of ``qpctrl.__all__`` must have a docstring, and so
  must each public method and property of an exported class (:func:`undocumented`), and each must
  be rendered by an API reference page, a ``::: qpctrl.NAME`` line under ``docs/api/``
  (:func:`missing_from_reference`). Each miss is a warning naming the symbol, which
  ``mkdocs build --strict`` turns into a failed build.
- The stacks guide's table of term kinds is the registry's (:func:`on_page_markdown`), as is the
  dynamics guide's table of their forms at acceleration level.
- The Sphinx roles the docstrings use (``:class:`~qpctrl.X```) are dropped from the rendered
  pages, the name kept as code (:func:`on_page_content`).
"""

from __future__ import annotations

import ast
import contextlib
import importlib
import importlib.util
import inspect
import logging
import os
import re
import textwrap
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import ModuleType
from typing import Any

from mkdocs.plugins import event_priority

log = logging.getLogger("mkdocs.hooks.qpctrl_api")
# pinocchio's own import of hppfcl (deprecated there, not ours), printed with its stack otherwise
warnings.filterwarnings("ignore", "Please update your 'hppfcl' imports", DeprecationWarning)

#: the folders ``[tool.setuptools.package-dir]`` maps into ``qpctrl`` (pyproject.toml)
MAPPED = ("tasks", "constraints", "models", "scenarios")
#: an API page's mkdocstrings directive: ``::: qpctrl.Controller``
DIRECTIVE = re.compile(r"^:::\s+([\w.]+)\s*$", re.M)


def make_api_tree(root: Path, dest: Path) -> Path:
    """Lay ``root``'s package out as it installs, as links under ``dest`` (made idempotently).

    ``dest/qpctrl`` holds a link to each entry of ``root/qpctrl`` and one to each of
    :data:`MAPPED` (``dest/qpctrl/tasks`` -> ``root/tasks``). Returns ``dest``.
    """
    package = dest / "qpctrl"
    package.mkdir(parents=True, exist_ok=True)
    entries = {p.name: p for p in (root / "qpctrl").iterdir() if p.name != "__pycache__"}
    entries.update({name: root / name for name in MAPPED})
    for name, target in entries.items():
        link = package / name
        if link.is_symlink() and Path(os.readlink(link)) == target:
            continue
        if link.is_symlink() or link.exists():
            link.unlink()
        with contextlib.suppress(FileExistsError):  # another build made it at the same moment
            link.symlink_to(target, target_is_directory=target.is_dir())
    return dest


def _has_attribute_docstring(module: ModuleType, name: str) -> bool:
    """Whether ``name`` is assigned in ``module``'s source (or in the module it is imported from)
    with a string literal right after it (an attribute docstring) or a ``#:`` comment above it."""
    try:
        source = inspect.getsource(module)
    except (OSError, TypeError):
        return False
    tree = ast.parse(source)
    lines = source.splitlines()
    body = tree.body
    for k, node in enumerate(body):
        targets: list[ast.expr] = []
        if isinstance(node, ast.Assign):
            targets = list(node.targets)
        elif isinstance(node, ast.AnnAssign):
            targets = [node.target]
        if any(isinstance(t, ast.Name) and t.id == name for t in targets):
            after = body[k + 1] if k + 1 < len(body) else None
            if (
                isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
                and after.value.value.strip()
            ):
                return True
            above = lines[node.lineno - 2].strip() if node.lineno >= 2 else ""
            return above.startswith("#:")
        if (
            isinstance(node, ast.ImportFrom)
            and node.module
            and any((alias.asname or alias.name) == name for alias in node.names)
        ):
            return _has_attribute_docstring(importlib.import_module(node.module), name)
    return False


def _own_doc(obj: Any) -> bool:
    doc = obj.__dict__.get("__doc__") if inspect.isclass(obj) else getattr(obj, "__doc__", None)
    return isinstance(doc, str) and bool(doc.strip())


def _class_attribute_doc(klass: type, name: str) -> bool:
    """Whether ``klass``'s body assigns ``name`` (``gain = setting("gain")``, a property made by a
    factory) with a string literal right after it: the attribute docstring mkdocstrings renders."""
    try:
        source = textwrap.dedent(inspect.getsource(klass))
    except (OSError, TypeError):
        return False
    node = ast.parse(source).body[0]
    if not isinstance(node, ast.ClassDef):
        return False
    for k, item in enumerate(node.body[:-1]):
        if isinstance(item, (ast.Assign, ast.AnnAssign)):
            targets = item.targets if isinstance(item, ast.Assign) else [item.target]
            if any(isinstance(t, ast.Name) and t.id == name for t in targets):
                after = node.body[k + 1]
                return (
                    isinstance(after, ast.Expr)
                    and isinstance(after.value, ast.Constant)
                    and isinstance(after.value.value, str)
                    and bool(after.value.value.strip())
                )
    return False


def _public_members(cls: type, package: str) -> Iterable[tuple[str, type, Any]]:
    """(name, the class defining it, member) of each public method and property ``cls`` has from
    a class of ``package`` (its own and those it inherits from the package's classes, not from
    ``object`` or ``Exception``)."""
    seen: set[str] = set()
    for klass in cls.__mro__:
        if klass.__module__.split(".")[0] != package:
            continue
        for name, member in vars(klass).items():
            if name.startswith("_") or name in seen:
                continue
            seen.add(name)
            if isinstance(member, (staticmethod, classmethod)):
                member = member.__func__
            if inspect.isfunction(member) or isinstance(member, property):
                yield name, klass, member


def undocumented(module: ModuleType) -> list[str]:
    """The names of ``module.__all__`` without a docstring, and ``Class.method`` for each public
    method or property of an exported class without one (``module.__all__`` is required). A
    property counts as documented by its own docstring or by an attribute docstring after its
    assignment in the class body; a data export by an attribute docstring in the module that
    assigns it (``__version__ = "0.1.0"`` then a string) or a ``#:`` comment above it."""
    package = module.__name__.split(".")[0]
    missing: list[str] = []
    for name in module.__all__:
        obj = getattr(module, name)
        if inspect.isclass(obj) or inspect.isfunction(obj) or inspect.isbuiltin(obj):
            if not _own_doc(obj):
                missing.append(name)
            if inspect.isclass(obj):
                for member_name, owner, member in _public_members(obj, package):
                    if not (_own_doc(member) or _class_attribute_doc(owner, member_name)):
                        missing.append(f"{name}.{member_name}")
        elif not _has_attribute_docstring(module, name):
            missing.append(name)
    return missing


def missing_from_reference(module: ModuleType, pages: Mapping[str, str]) -> list[str]:
    """The names of ``module.__all__`` that no page of ``pages`` (path -> Markdown) renders with a
    ``::: <module>.NAME`` directive."""
    rendered = {m for text in pages.values() for m in DIRECTIVE.findall(text)}
    return [name for name in module.__all__ if f"{module.__name__}.{name}" not in rendered]


def source_root() -> Path:
    """The folder holding the source of the ``qpctrl`` that imports here (the checkout of an
    editable install: ``qpctrl/``, ``tasks/``, ...), found without importing it."""
    spec = importlib.util.find_spec("qpctrl")
    if spec is None or spec.origin is None:
        raise RuntimeError("the API reference needs qpctrl installed (make setup)")
    return Path(spec.origin).resolve().parents[1]


@event_priority(100)  # before mkdocstrings reads its handler's paths
def on_config(config: Any) -> Any:
    """Make the package's tree of links for the API reference (see :func:`make_api_tree`) under
    the project's ``build/docs-api``, the handler's path in mkdocs.yml."""
    project = Path(config.config_file_path).resolve().parent
    make_api_tree(source_root(), project / "build" / "docs-api")
    return config


def on_files(files: Any, config: Any) -> Any:
    """Warn (an error under ``--strict``) for each undocumented or unreferenced public symbol."""
    import qpctrl

    pages = {
        f.src_uri: Path(f.abs_src_path).read_text(encoding="utf-8")
        for f in files
        if f.src_uri.startswith("api/") and f.src_uri.endswith(".md")
    }
    for name in undocumented(qpctrl):
        log.warning("qpctrl.%s has no docstring (a public symbol: qpctrl.__all__)", name)
    for name in missing_from_reference(qpctrl, pages):
        log.warning(
            "qpctrl.%s is in qpctrl.__all__ but no API page renders it: add '::: qpctrl.%s' "
            "to a page under docs/api/",
            name,
            name,
        )
    return files


#: a Sphinx role left in a rendered docstring: ":class:<code>~qpctrl.errors.SolverError"
SPHINX_ROLE = re.compile(r":(?:mod|func|class|meth|attr|data|exc|obj|const):(<code>)~?")


#: where a page shows the registry's table of term kinds (qpctrl.terms.kinds_table)
KINDS_MARKER = "<!-- term kinds -->"
#: where a page shows the kinds' forms at acceleration level (qpctrl.terms.acceleration_table)
ACCELERATION_MARKER = "<!-- acceleration forms -->"


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """Put the registry's table of term kinds where a page has :data:`KINDS_MARKER` (the stacks
    guide): the table is the registry's own, never a copy that could drift."""
    if KINDS_MARKER not in markdown and ACCELERATION_MARKER not in markdown:
        return markdown
    import qpctrl.scenarios.spec  # noqa: F401  (imports every task and constraint module)
    from qpctrl import terms

    markdown = markdown.replace(ACCELERATION_MARKER, terms.acceleration_table())
    return markdown.replace(KINDS_MARKER, terms.kinds_table())


def on_page_content(html: str, page: Any, config: Any, files: Any) -> str:
    """Drop the Sphinx roles the docstrings use (``:class:`~qpctrl.X```) from the rendered
    reference: the name stays, as code."""
    return SPHINX_ROLE.sub(r"\1", html)
