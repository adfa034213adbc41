"""The page's layout in headless Debian Chromium: at 1366x768 the common actions (draw, roll out, rank, plan) are
on screen as the page opens, with nothing to scroll; at 1600x1000 too; at 800x900 the page stacks into one
column that scrolls as a whole. No size raises a page error.

The side column once scrolled on its own, taller than the window: at 1366x768 "Roll out" sat at y = 1114 in it,
below the model card, the minimap and the dataset panel.
"""
from __future__ import annotations

import pytest

from chromium import launch, playwright_or_skip, untrained_explorer

pytestmark = [pytest.mark.browser, pytest.mark.slow]
sync_api = playwright_or_skip()

# the drawing areas (the scene's ground, the minimap and its tool), the path's own buttons, and the actions
COMMON = ["#scene", "#minimap-overlay", "#map-tool", "#undo", "#clear", "#rollout", "#rank", "#plan"]

# each element's box, whether it is the topmost thing at its own centre (not covered, not clipped away), and
# every ancestor that scrolls on its own: a scroll container whose content is taller or wider than it
PROBE = """sels => sels.map(sel => {
  const el = document.querySelector(sel), r = el.getBoundingClientRect();
  const hit = document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2);
  const scrollers = [];
  for (let a = el.parentElement; a && a !== document.body && a !== document.documentElement; a = a.parentElement) {
    const s = getComputedStyle(a);
    const y = /(auto|scroll)/.test(s.overflowY) && a.scrollHeight > a.clientHeight + 1;
    const x = /(auto|scroll)/.test(s.overflowX) && a.scrollWidth > a.clientWidth + 1;
    if (x || y) scrollers.push(a.id || a.className || a.tagName);
  }
  return {sel, x: r.left, y: r.top, right: r.right, bottom: r.bottom,
          onTop: !!hit && (hit === el || el.contains(hit)), scrollers};
})"""


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    with untrained_explorer(tmp_path_factory.mktemp("layout")) as (base, _):
        yield base


def opened(browser, base: str, width: int, height: int):
    """(the page, its error list) at width x height, once the page has its workspace and the scene its canvas."""
    page = browser.new_page(viewport={"width": width, "height": height})
    page.set_default_timeout(180_000)  # a busy 2-core machine renders in software
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(f"pageerror: {exc}"))
    page.on("console", lambda msg: errors.append(f"console.{msg.type}: {msg.text}")
            if msg.type == "error" and not msg.text.startswith("Failed to load resource") else None)
    page.on("response", lambda r: errors.append(f"HTTP {r.status}: {r.url}") if r.status >= 400 else None)
    page.goto(base + "/")
    page.wait_for_function("document.getElementById('ws-badge').textContent.startsWith('workspace ')")
    page.frame_locator("#scene").locator("canvas").first.wait_for()
    page.wait_for_timeout(1000)  # let the scene lay itself out in its frame
    return page, errors


def test_the_common_actions_fit_1366x768_without_any_scrolling(live):
    with sync_api.sync_playwright() as p:
        browser = launch(p)
        try:
            for width, height in [(1366, 768), (1600, 1000)]:
                page, errors = opened(browser, live, width, height)
                assert page.evaluate("[window.scrollX, window.scrollY]") == [0, 0]
                boxes = page.evaluate(PROBE, COMMON)
                print(f"{width}x{height}:", {b["sel"]: round(b["y"]) for b in boxes})
                for b in boxes:
                    where = f"{b['sel']} at {width}x{height}: {b}"
                    assert b["x"] >= 0 and b["y"] >= 0 and b["right"] <= width and b["bottom"] <= height, \
                        f"{where} is not inside the viewport"
                    assert b["onTop"], f"{where} is covered or clipped"
                    assert not b["scrollers"], f"{where} sits in a column that scrolls on its own"
                assert page.evaluate("document.documentElement.scrollWidth") <= width, "no sideways scroll"
                assert not errors, f"page errors at {width}x{height}: {errors}"
                page.close()
        finally:
            browser.close()


def test_a_narrow_window_stacks_into_one_page_that_scrolls(live):
    with sync_api.sync_playwright() as p:
        browser = launch(p)
        try:
            page, errors = opened(browser, live, 800, 900)
            assert page.evaluate("document.documentElement.scrollWidth") <= 800, "no sideways scroll at 800 px"
            for b in page.evaluate(PROBE, COMMON):
                assert b["x"] >= 0 and b["right"] <= 800, f"{b['sel']} fits the width: {b}"
                assert not b["scrollers"], f"{b['sel']} sits in a column that scrolls on its own: {b}"
            page.locator("#plan").scroll_into_view_if_needed()   # the page itself scrolls to the last of them
            b = page.evaluate(PROBE, ["#plan"])[0]
            assert 0 <= b["y"] and b["bottom"] <= 900 and b["onTop"], f"#plan reached by the page's scroll: {b}"
            assert not errors, f"page errors at 800x900: {errors}"
            page.close()
        finally:
            browser.close()
