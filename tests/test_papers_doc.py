"""docs/papers.md against the code base and the papers.

Every ``tests/…::test_…`` it cites is a test function of that file (read as text) that asserts on
a number (its syntax tree: an assert comparing with a number or ordering two values, an approx, an
allclose, a ``np.testing.assert_…``, in the test or a helper of its file it calls; a refusal claim's
test, a ``pytest.raises`` with its message, where the row claims a refusal), every ``qpctrl.…``
name it gives resolves (importlib, then getattr along the rest), every image it embeds is a file, and every numbered equation, table and figure of each paper has a row in that paper's
section. The counts are written here and checked against the papers' own text when it is available
(``QPCTRL_PAPERS``, default the project's seeds folder).
"""

from __future__ import annotations

import ast
import importlib
import os
import re
from collections.abc import Mapping
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "papers.md"
PAPERS = Path(os.environ.get("QPCTRL_PAPERS", "/work/shared/seeds"))

#: paper -> (its text file, its numbered equations, tables and figures)
COUNTS: dict[str, tuple[str, int, int, int]] = {
    "000": ("000_f8d831bce280ccc5.txt", 39, 2, 10),
    "001": ("001_5c34b12a322dd658.txt", 37, 3, 7),
    "002": ("002_24c9826d47008338.txt", 51, 1, 7),
}

TEST_REF = re.compile(r"(tests/test_\w+\.py)::(test_\w+)")
CODE_REF = re.compile(r"`(qpctrl(?:\.\w+)+)`")
IMAGE = re.compile(r"!\[[^\]]*\]\(([^)\s]+)\)")
#: in an item cell: "eq. (12)" (or a range "eq. (4)-(5)"), "Table 2", "Fig. 4" (or "Fig. 4-8")
ITEM = {
    "eq": re.compile(r"eq\. \((\d+)\)(?:-\((\d+)\))?"),
    "table": re.compile(r"Table (\d+)(?:-(\d+))?"),
    "fig": re.compile(r"Fig\. (\d+)(?:-(\d+))?"),
}
#: an equation's tag in the papers' text: \tag{N}, or (N) at the end of a line (before $$)
EQ_TAG = re.compile(r"\\tag\{(\d{1,2})\}|\((\d{1,2})\)\s*(?:\$\$)?[ \t]*$", re.M)


def _text() -> str:
    return DOC.read_text(encoding="utf-8")


def _sections() -> dict[str, str]:
    """The doc's text under each paper's ``## 000``, ``## 001``, ``## 002`` heading."""
    parts = re.split(r"^## (\d{3})\b.*$", _text(), flags=re.M)
    return {parts[k]: parts[k + 1] for k in range(1, len(parts) - 1, 2)}


def _items(section: str) -> list[str]:
    """The first cell of every table row of a section (not the header nor the separator)."""
    cells = []
    for line in section.splitlines():
        if not line.startswith("|") or set(line) <= {"|", "-", " "}:
            continue
        first = line.split("|")[1].strip()
        if first != "item":
            cells.append(first)
    return cells


def _numbers(cells: list[str], kind: str) -> set[int]:
    found: set[int] = set()
    for cell in cells:
        for m in ITEM[kind].finditer(cell):
            first = int(m.group(1))
            found.update(range(first, int(m.group(2) or first) + 1))
    return found


def _resolve(name: str) -> object:
    """The object a dotted name gives: its longest importable module, then attributes."""
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)  # AttributeError: the doc names what does not exist
        return obj
    raise ModuleNotFoundError(name)


def test_the_doc_has_a_section_per_paper_and_the_readme_links_it() -> None:
    assert set(_sections()) == set(COUNTS)
    assert "docs/papers.md" in (ROOT / "README.md").read_text(encoding="utf-8")


@pytest.mark.parametrize("paper", sorted(COUNTS))
def test_every_equation_table_and_figure_has_an_entry(paper: str) -> None:
    _, equations, tables, figures = COUNTS[paper]
    cells = _items(_sections()[paper])
    for kind, count in (("eq", equations), ("table", tables), ("fig", figures)):
        assert _numbers(cells, kind) == set(range(1, count + 1)), (paper, kind)


@pytest.mark.parametrize("paper", sorted(COUNTS))
def test_the_counts_are_the_papers(paper: str) -> None:
    name, equations, tables, figures = COUNTS[paper]
    path = PAPERS / name
    if not path.is_file():
        pytest.skip(f"the paper's text is not here ({path})")
    text = path.read_text(encoding="utf-8")
    tags = {int(next(g for g in m.groups() if g)) for m in EQ_TAG.finditer(text)}
    assert tags == set(range(1, equations + 1))
    assert {int(n) for n in re.findall(r"Table\s+(\d+)", text)} == set(range(1, tables + 1))
    figs = {int(n) for n in re.findall(r"(?:Fig\.|Figure)\s*(\d+)", text)}
    assert figs == set(range(1, figures + 1))


def test_every_cited_test_exists() -> None:
    refs = set(TEST_REF.findall(_text()))
    assert len(refs) >= 50
    missing = []
    sources: dict[str, str] = {}
    for file, name in sorted(refs):
        path = ROOT / file
        if not path.is_file():
            missing.append(f"{file} (no such file)")
            continue
        source = sources.setdefault(file, path.read_text(encoding="utf-8"))
        if not re.search(rf"^(?:async )?def {name}\(", source, flags=re.M):
            missing.append(f"{file}::{name}")
    assert not missing, missing


#: numeric checks by the called function's name (np.testing's, pytest.approx, np.allclose, …)
NUMERIC_CALLS = {
    "approx", "allclose", "isclose", "array_equal", "array_less", "assert_allclose",
    "assert_array_equal", "assert_array_less", "assert_almost_equal", "assert_array_almost_equal",
    "assert_approx_equal", "assert_array_max_ulp",
}  # fmt: skip
#: cited tests whose row claims a refusal (bad input refused, naming it): they check the message of
#: a ``pytest.raises`` instead of a number; each must use one (checked)
REFUSALS = {
    ("tests/test_compliance.py", "test_bad_inputs_name_the_field"): "002 eq. (43): a non-PSD C*",
}


def _call_name(node: ast.Call) -> str:
    f = node.func
    return f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""


def _is_number(node: ast.AST) -> bool:
    return (
        isinstance(node, ast.Constant)
        and isinstance(node.value, int | float | complex)
        and not isinstance(node.value, bool)
    )


def _numeric(test: ast.AST) -> bool:
    """Whether an assert's condition compares numbers: an ordering (<, ≤, >, ≥), a comparison
    with a numeric literal somewhere in it, or a numeric call (approx, allclose, …)."""
    for node in ast.walk(test):
        if isinstance(node, ast.Compare):
            if any(isinstance(op, ast.Lt | ast.LtE | ast.Gt | ast.GtE) for op in node.ops):
                return True
            if any(_is_number(n) for n in ast.walk(node)):
                return True
        if isinstance(node, ast.Call) and _call_name(node) in NUMERIC_CALLS:
            return True
    return False


def _asserts_a_number(fn: ast.AST, helpers: Mapping[str, ast.AST], seen: set[str]) -> bool:
    """Whether ``fn`` asserts on a number, itself or through the module's functions it calls."""
    for node in ast.walk(fn):
        if isinstance(node, ast.Assert) and _numeric(node.test):
            return True
        if isinstance(node, ast.Call):
            name = _call_name(node)
            if name.startswith("assert_") and name in NUMERIC_CALLS:
                return True
            if name in helpers and name not in seen:
                seen.add(name)
                if _asserts_a_number(helpers[name], helpers, seen):
                    return True
    return False


def _raises_with_message(fn: ast.AST) -> bool:
    return any(
        isinstance(node, ast.Call)
        and _call_name(node) == "raises"
        and any(k.arg == "match" for k in node.keywords)
        for node in ast.walk(fn)
    )


def test_every_cited_test_asserts_on_a_number() -> None:
    """Each cited test is a module-level function of its file that checks a number (see the
    module docstring), not only a name that resolves; the refusal claims' tests check a message."""
    refs = set(TEST_REF.findall(_text()))
    trees: dict[str, dict[str, ast.AST]] = {}
    weak = []
    for file, name in sorted(refs):
        if file not in trees:
            tree = ast.parse((ROOT / file).read_text(encoding="utf-8"), filename=file)
            trees[file] = {n.name: n for n in tree.body
                           if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)}  # fmt: skip
        funcs = trees[file]
        fn = funcs.get(name)
        if fn is None:
            weak.append(f"{file}::{name}: not a module-level function")
        elif (file, name) in REFUSALS:
            if not _raises_with_message(fn):
                weak.append(f"{file}::{name}: a refusal's test without pytest.raises(match=...)")
        elif not _asserts_a_number(fn, funcs, {name}):
            weak.append(f"{file}::{name}: asserts on no number")
    assert not weak, weak
    assert set(REFUSALS) <= refs  # (an entry no row cites any more goes)


def test_the_number_check_tells_a_weak_test_from_a_strong_one() -> None:
    """The syntax-tree check itself, on tests written here: one that only calls, one that checks a
    flag, one that compares with a number, one through a helper, one with np.testing."""
    source = """
def helper(x):
    np.testing.assert_allclose(x, 1.0)
def test_calls(): run()
def test_flag(): assert ok(run())
def test_number(): assert run() == 4
def test_order(): assert a < b
def test_helper(): helper(run())
def test_approx(): assert run() == pytest.approx(x)
"""
    funcs = {n.name: n for n in ast.parse(source).body if isinstance(n, ast.FunctionDef)}
    got = {k: _asserts_a_number(f, funcs, {k}) for k, f in funcs.items() if k.startswith("test_")}
    assert got == {
        "test_calls": False, "test_flag": False, "test_number": True, "test_order": True,
        "test_helper": True, "test_approx": True,
    }  # fmt: skip


def test_every_named_module_and_function_exists() -> None:
    names = set(CODE_REF.findall(_text()))
    assert len(names) >= 40
    missing = []
    for name in sorted(names):
        try:
            obj = _resolve(name)
        except (ImportError, AttributeError) as error:
            missing.append(f"{name}: {error}")
            continue
        assert obj is not None and (callable(obj) or isinstance(obj, ModuleType | property)), name
    assert not missing, missing


def test_every_image_is_a_file() -> None:
    links = IMAGE.findall(_text())
    assert len(links) >= 6
    for link in links:
        assert not link.startswith(("http:", "https:", "/")), link
        assert (DOC.parent / link).is_file(), link
