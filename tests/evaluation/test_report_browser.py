"""The HTML report in a real browser: headless Chromium (Debian's, driven by playwright) loads
it at 1280 px with no console error, no page error, no image that fails to load and no
horizontal scrolling. ``.ci/run`` installs Chromium; without it or playwright the test is
skipped, and the markup tests in tests/cli/test_commands.py still run."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

from tests.conftest import run_cli

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None or importlib.util.find_spec("playwright") is None,
    reason="needs Chromium and playwright ('apt-get install chromium', the dev extras)")

# a closed network: no background connections, no update checks (they fail, and log errors)
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _render(page_path: Path, width: int = 1280) -> dict:
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": width, "height": 900})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(page_path.resolve().as_uri(), wait_until="load")
            seen = page.evaluate("""() => ({
                overflow: document.documentElement.scrollWidth
                          - document.documentElement.clientWidth,
                broken: Array.from(document.images)
                             .filter(i => !i.complete || i.naturalWidth === 0)
                             .map(i => i.getAttribute('src')),
                images: document.images.length,
                tables: document.querySelectorAll('table').length,
            })""")
        finally:
            browser.close()
    return {**seen, "errors": errors}


def test_the_grid_report_renders_in_chromium_and_fits_1280_px(tmp_path):
    run_cli("run", "scale=smoke", cwd=tmp_path, check=True)
    out = json.loads(run_cli("report", "scale=smoke", "--json", cwd=tmp_path,
                             check=True).stdout)
    seen = _render(Path(tmp_path, out["report"]))
    assert seen["errors"] == []
    assert seen["broken"] == [] and seen["images"] > 0 and seen["tables"] > 0
    assert seen["overflow"] <= 0, f"{seen['overflow']} px of horizontal scrolling at 1280 px"


@pytest.mark.slow
def test_the_highway_report_renders_in_chromium_and_fits_1280_px(tmp_path):
    """Highway's verdict table is the widest (it once ran to 1610 px in a 1440 px window)."""
    run_cli("run", "env=highway", "scale=smoke", cwd=tmp_path, check=True)
    out = json.loads(run_cli("report", "env=highway", "scale=smoke", "--json", cwd=tmp_path,
                             check=True).stdout)
    seen = _render(Path(tmp_path, out["report"]))
    assert seen["errors"] == []
    assert seen["broken"] == [] and seen["images"] > 0
    assert seen["overflow"] <= 0, f"{seen['overflow']} px of horizontal scrolling at 1280 px"
