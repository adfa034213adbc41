"""Every tab of the viser scene, opened in headless Debian Chromium at three window sizes, with no page error.

The CEM preset dropdown once got dicts for options: opening the Plan tab threw `[@mantine/core] Each option
must have value property` and WebGL lost its context, blanking the whole scene (at 800x900 already on load).
"""
from __future__ import annotations

import pytest

from chromium import launch, playwright_or_skip, untrained_explorer

SIZES = [(1600, 1000), (1366, 768), (800, 900)]
pytestmark = [pytest.mark.browser, pytest.mark.slow]
sync_api = playwright_or_skip()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    with untrained_explorer(tmp_path_factory.mktemp("tabs")) as (base, _):
        yield base


def page_errors(page) -> list[str]:
    """Uncaught exceptions and console errors of the page and of the scene's frame, and failed loads with
    their URLs (the console's own "Failed to load resource" line names none), as they happen."""
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(f"pageerror: {exc}"))
    page.on("console", lambda msg: errors.append(f"console.{msg.type}: {msg.text}")
            if msg.type == "error" and not msg.text.startswith("Failed to load resource") else None)
    page.on("response", lambda r: errors.append(f"HTTP {r.status}: {r.url}") if r.status >= 400 else None)
    return errors


def test_every_scene_tab_opens_without_a_page_error(live):
    with sync_api.sync_playwright() as p:
        browser = launch(p)
        try:
            for width, height in SIZES:
                page = browser.new_page(viewport={"width": width, "height": height})
                page.set_default_timeout(180_000)  # a busy 2-core machine renders in software
                errors = page_errors(page)
                page.goto(live + "/")
                scene = page.frame_locator("#scene")
                scene.locator("canvas").first.wait_for()
                tabs = scene.get_by_role("tab")
                tabs.first.wait_for()
                names = [t.strip() for t in tabs.all_text_contents()]
                assert len(names) >= 3, f"the scene shows its tabs at {width}x{height}: {names}"
                for i, name in enumerate(names):
                    tabs.nth(i).click()
                    page.wait_for_timeout(700)  # let the tab's panels mount and the scene redraw
                    assert tabs.count() == len(names), f"the scene blanked on tab {name!r} at {width}x{height}: {errors}"
                    assert tabs.nth(i).get_attribute("aria-selected", timeout=10_000) == "true", f"tab {name!r} opened"
                    assert scene.locator("canvas").first.is_visible(), f"the 3D scene survives tab {name!r}"
                    assert not errors, f"page errors at {width}x{height} after opening tab {name!r}: {errors}"
                page.close()
        finally:
            browser.close()
