"""An open page across a server restart (headless Debian Chromium, Playwright; the viser scene is not loaded).

While the server is down the page says so, not "ready" and "queue 0/8"; once a new server process answers on the
same address, the page shows what that server holds (a fresh workspace: no path) and offers to send back the path,
goal and zones the tab had drawn, which then stand on the new server.
"""
from __future__ import annotations

import numpy as np
import pytest

from chromium import launch, playwright_or_skip
from polling import free_port, serve_on_loopback, wait_for

pytestmark = [pytest.mark.browser, pytest.mark.slow]
sync_api = playwright_or_skip()


def explorer(data_dir):
    from server.app import create_app
    from server.settings import Settings
    return create_app(Settings(untrained=True, data_dir=str(data_dir), default_sampler_steps=2, viser=False))


def badge(page, selector: str) -> str:
    return page.locator(selector).text_content() or ""


def test_the_page_sees_a_restart_and_offers_its_path_back(tmp_path):
    port = free_port()
    with sync_api.sync_playwright() as p:
        browser = launch(p)
        page = browser.new_page(viewport={"width": 1366, "height": 768})
        page.route("**/viser/**", lambda route: route.abort())
        page.set_default_timeout(60_000)
        first = explorer(tmp_path / "first")
        with serve_on_loopback(first, port=port):
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_function("document.getElementById('ready-badge').textContent === 'ready' && "
                                   "document.getElementById('ws-badge').textContent.startsWith('workspace ')")
            wid = badge(page, "#ws-badge").split()[-1]
            ex = first.state.explorer
            ws = ex.workspaces.get(wid)
            x, y = float(ws.start[0]), float(ws.start[1])
            ex.set_waypoints(ws, [[x + 1.0, y], [x + 1.5, y + 0.5]])
            ex.set_goal(ws, ws.start + np.array([1.5, 0.5, 0.0]))
            ex.set_forbidden(ws, [], [[x + 0.5, y + 1.0, 0.3]])
            ex.set_preset(ws, "forward_first")
            page.wait_for_function("document.getElementById('path-info').textContent.startsWith('2 waypoints') && "
                                   "document.getElementById('queue-badge').textContent.startsWith('queue 0/')")
        page.wait_for_function("document.getElementById('ready-badge').textContent.includes('does not answer')")
        assert badge(page, "#queue-badge") == "queue: –"
        assert page.locator("#rank").get_attribute("title").startswith("The server does not answer")

        second = explorer(tmp_path / "second")
        with serve_on_loopback(second, port=port):
            page.wait_for_function("!document.getElementById('server-banner').hidden")
            assert "The server restarted" in badge(page, "#server-banner-text")
            page.wait_for_function("document.getElementById('path-info').textContent.startsWith('0 waypoints')")
            page.wait_for_function("document.getElementById('ready-badge').textContent === 'ready'")
            assert badge(page, "#queue-badge").startswith("queue 0/")
            page.locator("#server-restore").click()
            ws2 = second.state.explorer.workspaces.get(wid)
            wait_for(lambda: len(ws2.waypoints) == 2 and ws2.goal is not None and len(ws2.circles) == 1
                     and ws2.preset == "forward_first", 20,
                     "the path, goal and zone back on the new server")
            page.wait_for_function("document.getElementById('path-info').textContent.startsWith('2 waypoints')")
            assert page.locator("#server-banner").is_hidden()
        browser.close()
