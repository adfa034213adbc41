"""What the page says stays true as the workspace changes (headless Debian Chromium, Playwright; the viser
scene is not loaded: these are the page's own panels).

A ranked candidate picked in the table is selected for the scene too and offered as the drawn path, and
rolling one out keeps the drawn path.
"""
from __future__ import annotations

import numpy as np
import pytest

from chromium import launch, playwright_or_skip
from polling import serve_on_loopback, wait_for

pytestmark = [pytest.mark.browser, pytest.mark.slow]
sync_api = playwright_or_skip()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    from nwm.worlds.dataset import make_dataset
    from server.app import create_app
    from server.settings import Settings
    world = tmp_path_factory.mktemp("datasets") / "world"
    make_dataset(world, families=("rooms",), n_maps=1, n_test_maps=1, trajectories_per_map=1, steps=16,
                 supersample=1, progress=False)
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path_factory.mktemp("page")), default_sampler_steps=2,
                              datasets={"world": str(world)}))
    with serve_on_loopback(app) as port:
        yield f"http://127.0.0.1:{port}", app


@pytest.fixture(scope="module")
def opened(live):
    """(the page, its workspace, the explorer): the page open on a fresh workspace with fast settings."""
    base, app = live
    ex = app.state.explorer
    with sync_api.sync_playwright() as p:
        browser = launch(p)
        page = browser.new_page(viewport={"width": 1400, "height": 950})
        page.route("**/viser/**", lambda route: route.abort())   # the scene is not under test here
        page.set_default_timeout(60_000)
        page.goto(base + "/")
        page.wait_for_function("document.getElementById('ws-badge').textContent.startsWith('workspace ')")
        ws = ex.workspaces.get(text(page, "#ws-badge").split()[-1])
        ex.update_settings(ws, steps=2, seed=3)
        yield page, ws, ex
        browser.close()


def text(page, selector: str) -> str:
    return page.locator(selector).text_content() or ""


def rank_four(page, ws, ex) -> None:
    """A goal 1.5 m ahead, a forbidden strip on the way, and 4 policy samples ranked from the page."""
    x, y = float(ws.start[0]), float(ws.start[1])
    ex.set_goal(ws, ws.start + np.array([1.5, 0.0, 0.0]))
    ex.set_forbidden(ws, [[x + 0.4, y - 3.0, x + 0.6, y + 3.0]], [])
    page.locator("#rank-n").fill("4")
    page.locator("#rank").click()
    page.wait_for_function("document.querySelectorAll('#ranking-table tbody tr').length === 4 && "
                           "!document.getElementById('ranking-table').hidden")
    page.wait_for_function("document.getElementById('zone-info').textContent.includes('candidates violate')")


def test_a_ranked_candidate_is_picked_for_both_views_and_offered_as_the_path(opened):
    page, ws, ex = opened
    x, y = float(ws.start[0]), float(ws.start[1])
    ex.set_waypoints(ws, [[x + 1.0, y + 1.0]])
    drawn = [list(w) for w in ws.waypoints]
    rank_four(page, ws, ex)
    rows = page.locator("#ranking-table tbody tr")
    picked = int(rows.nth(2).get_attribute("data-index"))
    rows.nth(2).click()
    wait_for(lambda: any(e["type"] == "candidate_selected" and e["index"] == picked for e in list(ws.events)),
             15, "the selection sent to the scene")
    assert page.locator("#candidate-path").is_visible()
    assert text(page, "#candidate-path") == f"Use candidate #{picked} as the drawn path"
    bars = page.locator("#energy-bars").bounding_box()   # the first bar: the best candidate, rolled out
    rollout_before = ws.rollout_id
    page.mouse.click(bars["x"] + 14, bars["y"] + bars["height"] - 10)
    wait_for(lambda: ws.rollout_id != rollout_before, 120, "the candidate's rollout")
    assert [list(w) for w in ws.waypoints] == drawn and "drawn path stays" in text(page, "#plan-info")
    best = ex.planner.get(ws.rank_id).json["best"]
    assert text(page, "#candidate-path") == f"Use candidate #{best} as the drawn path"
    page.locator("#candidate-path").click()
    page.wait_for_function(f"document.getElementById('plan-info').textContent.startsWith('candidate #{best} is now')")
    assert len(ws.waypoints) == 8 and [list(w) for w in ws.waypoints] != drawn
