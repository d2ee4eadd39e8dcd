"""``qpctrl report``'s page in a real browser (Debian's Chromium, Playwright; the browser helpers of
tests/test_app_browser.py, ``ui_kit``): opened from the file, with the network cut off, it shows
its tables (provenance, statistics, failure rate, paired comparison, failures) and its four
figures, every image decoded (``naturalWidth`` > 0); no request leaves the page (its CSS and
figures are inline) and a hostile status in the table is text on the page, nothing run (no
dialog opens, no element made of it)."""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from playwright.sync_api import BrowserContext, Dialog, Page, Request

from qpctrl.scenarios import sweep
from qpctrl.scenarios.cli import capture

HOSTILE = 'failed at step 2: <script>alert("x")</script><img src=x onerror=alert(1)>'
TABLES = ("provenance", "summary-final_task_error", "summary-step_us_median", "failure-rate",
          "paired-final_task_error", "failures")  # fmt: skip


@pytest.fixture(scope="module")
def kit(ui_kit: ModuleType) -> ModuleType:
    return ui_kit


@pytest.fixture(scope="module")
def report_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``qpctrl report`` of a small table: point_to_point, two solvers × 8 seeds, one failed run
    with a hostile status."""
    folder = tmp_path_factory.mktemp("report-page")
    rng = np.random.default_rng(3)
    table = folder / "t.csv"
    with table.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(sweep.COLUMNS)
        for solver in ("daqp-direct", "placo"):
            for seed in range(8):
                row = dict.fromkeys(sweep.COLUMNS, "")
                status = HOSTILE if (solver, seed) == ("placo", 5) else "ok"
                row.update(
                    id=sweep.row_id("point_to_point", solver, "reachable", seed, "{}"),
                    scenario="point_to_point", solver=solver, case="reachable", seed=str(seed),
                    parameters="{}", status=status, steps="150",
                    final_task_error=repr(1e-9 * rng.lognormal()),
                    max_closure_position_m=repr(1e-8 * rng.lognormal()),
                    step_us_median=repr(float(rng.uniform(10, 300))), non_finite="False",
                )  # fmt: skip
                writer.writerow([row[c] for c in sweep.COLUMNS])
    out = folder / "report.html"
    res = capture(["report", str(table), "--resamples", "100", "--out", str(out)])
    assert res.code == 0, res.err
    return out


@pytest.fixture(scope="module")
def context(kit: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> Iterator[BrowserContext]:
    with kit.browser_context(tmp_path_factory.mktemp("chromium-profile")) as ctx:
        yield ctx


def test_the_page_shows_its_tables_and_figures_offline(
    kit: ModuleType, context: BrowserContext, report_file: Path
) -> None:
    page: Page = context.new_page()
    requests: list[str] = []
    dialogs: list[str] = []

    def seen(request: Request) -> None:
        if not request.url.startswith(("data:", "file:")):
            requests.append(request.url)

    def dialog(d: Dialog) -> None:
        dialogs.append(d.message)
        d.dismiss()

    page.on("request", seen)
    page.on("dialog", dialog)
    context.set_offline(True)  # nothing to fetch: the page is whole in its file
    try:
        page.goto(report_file.as_uri())
        page.wait_for_function(
            "() => document.images.length === 4 && [...document.images].every((i) => i.complete)",
            timeout=kit.TIMEOUT_MS,
        )
        widths = page.evaluate("() => [...document.images].map((i) => i.naturalWidth)")
        assert len(widths) == 4 and all(w > 0 for w in widths), widths
        for name in TABLES:
            rows = page.locator(f'table[data-table="{name}"] tr')
            assert rows.count() > 1, name  # a header and rows
            assert page.locator(f'table[data-table="{name}"]').is_visible(), name
        summary = page.locator('table[data-table="summary-final_task_error"] tbody tr')
        assert summary.count() == 2  # daqp-direct, placo
        status = page.locator('table[data-table="failures"] td.status')
        assert status.count() == 1 and status.inner_text() == HOSTILE
        assert page.locator("script").count() == 0  # the status made no element of its markup
        assert page.locator('img[src="x"]').count() == 0
        assert dialogs == [] and requests == []
    finally:
        context.set_offline(False)
        page.close()
