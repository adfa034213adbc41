"""The page before the model is ready, in headless Debian Chromium (as tests/test_browser.py drives it): it
shows the model host's start-up from the first paint, live drive waits, a number field outside the limits the
server publishes is named beside the field and not sent, and a rollout clicked while the model still loads
is refused with 503 + Retry-After, says that it waits, and completes by itself once the model is ready."""
from __future__ import annotations

import threading

import pytest

from chromium import launch, playwright_or_skip
from polling import serve_on_loopback

pytestmark = [pytest.mark.browser, pytest.mark.slow]
sync_api = playwright_or_skip()


def test_a_rollout_clicked_before_the_model_is_ready_completes_by_itself(tmp_path, monkeypatch):
    import server.model_host as model_host
    from server.app import create_app
    from server.settings import Settings
    gate = threading.Event()
    load = model_host.load_world_model

    def slow_load(settings):   # the model "loads" until the test opens the gate
        assert gate.wait(120), "the test never let the model load"
        return load(settings)
    monkeypatch.setattr(model_host, "load_world_model", slow_load)
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path), default_sampler_steps=2, retry_after_s=1,
                              viser=False))
    ex = app.state.explorer
    with serve_on_loopback(app, wait_for_model=False) as port, sync_api.sync_playwright() as p:
        base = f"http://127.0.0.1:{port}"
        browser = launch(p)
        page = browser.new_page(viewport={"width": 1366, "height": 768})
        page.set_default_timeout(60_000)
        errors, failed_loads = [], []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: m.type == "error" and failed_loads.append(m.location.get("url", "")))
        page.goto(base + "/")
        page.wait_for_function("document.getElementById('ready-badge').textContent.includes('Loading')")
        assert not ex.ready
        assert page.locator(".drive-keys button").first.is_disabled()
        assert "waits for the model" in page.locator("#rollout").get_attribute("title")
        page.wait_for_function("document.getElementById('ws-badge').textContent.startsWith('workspace ')")
        wid = page.locator("#ws-badge").text_content().split()[-1]
        ws = ex.workspaces.get(wid)
        sx, sy = float(ws.start[0]), float(ws.start[1])
        page.request.put(f"{base}/api/workspaces/{wid}/waypoints", data={"waypoints": [[sx + 0.3, sy], [sx + 0.6, sy]]})
        page.wait_for_function("document.getElementById('path-info').textContent.startsWith('2 waypoints')")
        assert "once the model is ready" in page.locator("#cost").text_content()

        # a value outside the published limits is named beside its field, and Roll out does not send it
        for wrong in ("0", "1e9", "2.5"):
            page.locator("#steps").fill(wrong)
            page.locator("#steps").dispatch_event("change")
            message = page.locator('.field-msg[data-for="steps"]')
            message.wait_for()
            assert message.text_content().startswith("Steps must be a whole number from 2 to 1000"), wrong
            page.locator("#rollout").click()
            page.wait_for_function("document.getElementById('rollout-info').textContent.startsWith('Not sent')")
        assert ws.settings.steps == 2 and ex.queue.stats["submitted"] == 0

        # a rollout clicked while the model loads waits (503 + Retry-After), then completes by itself
        page.locator("#steps").fill("2")
        page.locator("#steps").dispatch_event("change")
        page.wait_for_function("!document.querySelector('.field-msg[data-for=\"steps\"]').textContent")
        page.locator("#rollout").click()
        # one read of the text: a retry may replace it between two reads
        page.wait_for_function("(t => t.includes('retrying in') && t.includes('waiting for the model'))"
                               "(document.getElementById('rollout-info').textContent)")
        gate.set()
        page.wait_for_function("document.getElementById('ready-badge').textContent === 'ready'")
        page.wait_for_function("document.querySelectorAll('#strip-pred img').length > 0", timeout=120_000)
        assert ws.rollout_id is not None and not page.locator(".drive-keys button").first.is_disabled()
        assert page.locator("#cost").text_content().startswith("cost ≈")
        assert not errors, errors
        assert not [u for u in failed_loads if "/api/ready" in u], failed_loads   # its polls are no errors
        browser.close()
