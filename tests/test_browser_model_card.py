"""The page's Model card panel reads as a card (headless Debian Chromium, Playwright; the viser scene is not
loaded): the summary, the lineage, the headline figures and the limits in that order, readable in a 1366x768
window, and the raw record behind a disclosure that starts collapsed."""
from __future__ import annotations

from pathlib import Path

import pytest

from chromium import launch, playwright_or_skip
from polling import serve_on_loopback

pytestmark = [pytest.mark.browser, pytest.mark.slow]
sync_api = playwright_or_skip()
SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "embedded-ti" / "world_model.pt"


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    if not SHIPPED.is_file():
        pytest.skip("the shipped embedded-ti weights are absent")
    from server.app import create_app
    from server.settings import Settings
    app = create_app(Settings(shipped="embedded-ti", data_dir=str(tmp_path_factory.mktemp("card-page")),
                              default_sampler_steps=2))
    with serve_on_loopback(app, ready_timeout=120) as port:
        yield f"http://127.0.0.1:{port}", app


def test_the_card_panel_shows_the_headline_figures_and_keeps_the_raw_record_collapsed(live):
    base, app = live
    card = app.state.explorer.engine.card
    with sync_api.sync_playwright() as p:
        browser = launch(p)
        try:
            page = browser.new_page(viewport={"width": 1366, "height": 768})
            page.route("**/viser/**", lambda route: route.abort())   # the scene is not under test here
            page.set_default_timeout(60_000)
            page.goto(base + "/")
            page.wait_for_selector("#model-card .card-headline li", state="attached")
            page.locator("#card-panel > summary").click()
            panel = page.locator("#model-card")
            # the sections, in order
            order = panel.evaluate("el => [...el.querySelectorAll(':scope > section > h3')].map(h => h.textContent)")
            assert order == ["Lineage", "Headline figures", "What it cannot do"]
            assert card["summary"] in (panel.locator(".card-summary").text_content() or "")
            headline = panel.locator(".card-headline")
            assert headline.is_visible()
            items = headline.locator("li")
            assert items.count() == len(card["headline"]) >= 4
            first = items.first.text_content() or ""
            assert card["headline"][0]["name"] in first and card["headline"][0]["said"] in first
            # the raw record: present, collapsed, and opens to metrics.json as shipped
            raw = panel.locator("details.card-raw")
            assert raw.count() == 1 and raw.evaluate("d => d.open") is False
            assert not raw.locator("pre").first.is_visible()
            assert "one_shot" not in (panel.evaluate("el => el.innerText") or "")   # no key dump in sight
            # readable at 1366x768: no sideways scrolling in the panel, text at least 11 px
            assert panel.evaluate("el => el.scrollWidth <= el.clientWidth + 1")
            assert panel.evaluate("el => parseFloat(getComputedStyle(el.querySelector('.said')).fontSize)") >= 11
            raw.locator("summary").click()
            assert raw.evaluate("d => d.open") and '"one_shot"' in (raw.locator("pre").first.text_content() or "")
        finally:
            browser.close()
