"""One real-browser test: headless Debian Chromium driven by Playwright (never `playwright install`) through
the explorer's tour (tests/explorer_tour.py: waypoints clicked in the scene, a rollout, an A/B, a ranking of
policy samples, a forbidden zone, a GIF export). Its screenshots stay in the test's temporary folder: the docs'
pictures come from `make screenshots`, and a test run leaves the checkout as it was."""
from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from chromium import launch, playwright_or_skip, untrained_explorer
from explorer_tour import open_page, run_tour

DOCS_SHOTS = Path(__file__).resolve().parents[1] / "docs" / "screenshots"
pytestmark = [pytest.mark.browser, pytest.mark.slow]
sync_api = playwright_or_skip()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    with untrained_explorer(tmp_path_factory.mktemp("browser")) as served:
        yield served


def files_under(folder: Path) -> dict:
    """Each file under ``folder``: its modification time and the hash of its bytes."""
    return {p.relative_to(folder): (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_explorer_in_chromium(live, tmp_path):
    base, app = live
    docs_before = files_under(DOCS_SHOTS)
    with sync_api.sync_playwright() as p:
        browser = launch(p)
        page = open_page(browser)
        outside = []
        page.on("request", lambda r: outside.append(r.url) if not r.url.startswith((base, "blob:", "data:", "ws://127.0.0.1"))
                else None)
        tour = run_tour(page, base, app, tmp_path / "shots")
        assert not outside, f"the page loaded things from outside: {outside[:5]}"
        browser.close()
    print("browser timings:", tour.timings)
    assert tour.saved and all(shot.stat().st_size > 0 for shot in tour.saved)
    assert files_under(DOCS_SHOTS) == docs_before, "the browser test changed the docs' screenshots"
