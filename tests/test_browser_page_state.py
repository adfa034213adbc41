"""What the page says stays true as the workspace changes (headless Debian Chromium, Playwright; the viser
scene is not loaded: these are the page's own panels).

The film strip follows the timeline; a ranked candidate picked in the table is selected for the scene too and
offered as the drawn path, and rolling one out keeps the drawn path; a new map forgets the ranking (its
table, its "N/M candidates violate" line); a dataset start says which truth a drawn path and a replay
compare with, and leaving it for a map start forgets that line.
"""
from __future__ import annotations

import re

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
    page.evaluate("document.querySelector('#ranking-table tbody') && document.querySelector('#ranking-table tbody')"
                  ".replaceChildren()")   # a table left by an earlier ranking is not this one
    page.locator("#rank").click()
    page.wait_for_function("document.querySelectorAll('#ranking-table tbody tr').length === 4 && "
                           "!document.getElementById('ranking-table').hidden")
    page.wait_for_function("document.getElementById('zone-info').textContent.includes('candidates violate')")


def test_a_ranking_shows_its_fan_zoomed_beside_its_table(opened):
    page, ws, ex = opened
    rank_four(page, ws, ex)
    page.wait_for_function("!document.getElementById('plan-view').hidden")
    across = float(re.search(r"([\d.]+) m across", page.locator("#plan-view").get_attribute("title")).group(1))
    from nwm.worlds import make_map
    xmin, ymin, xmax, ymax = make_map(ws.family, ws.seed).bounds
    assert across < max(xmax - xmin, ymax - ymin) / 3             # the fan, not the map, fills the view
    view = page.locator("#plan-view").bounding_box()
    last_row = page.locator("#ranking-table tbody tr").last.bounding_box()
    assert last_row["y"] + last_row["height"] - view["y"] < 768 - 60   # on one 1366x768 screen together


def test_a_ranking_locks_its_buttons_until_it_ends_and_says_how_long_it_took(opened):
    page, ws, ex = opened
    ex.set_goal(ws, ws.start + np.array([1.2, 0.3, 0.0]))   # a request of its own: no cached result answers it
    page.evaluate("""() => { window.locks = []; const b = document.getElementById('rank');
        new MutationObserver(() => window.locks.push(b.disabled)).observe(b, {attributes: true, attributeFilter: ['disabled']}); }""")
    page.locator("#rank-n").fill("3")
    page.locator("#rank").click()
    page.wait_for_function("document.querySelectorAll('#ranking-table tbody tr').length === 3")
    page.wait_for_function("!document.getElementById('rank').disabled")
    locks = page.evaluate("window.locks")
    assert True in locks and locks[-1] is False           # locked while it ran (no second job), free after
    assert page.locator("#plan-cancel").is_disabled() and page.locator("#plan").is_enabled()
    assert re.search(r"ranked; best #\d+ .* · \d+\.\d s( · |$)", text(page, "#plan-info"))


def test_a_goal_too_near_for_any_sample_to_improve_on_is_called_out(opened):
    page, ws, ex = opened
    ex.set_forbidden(ws, [], [])
    ex.set_goal(ws, ws.start + np.array([0.05, 0.0, 0.0]))   # a step would drive past it
    page.locator("#rank-n").fill("4")
    page.evaluate("document.getElementById('plan-info').textContent = ''")   # not the last test's ranking's words
    page.locator("#rank").click()
    page.wait_for_function("document.getElementById('plan-info').textContent.includes('no candidate ends closer') "
                           "&& !document.getElementById('rank').disabled")
    assert "none improves on standing still" in text(page, "#plan-info")
    assert "Navigate drives there" not in text(page, "#plan-info")   # not a goal beyond reach


def test_the_oracles_ranking_keeps_the_models_beside_it_dashed(opened):
    page, ws, ex = opened
    ex.set_goal(ws, ws.start + np.array([1.0, -0.4, 0.0]))
    page.locator("#rank-n").fill("3")
    slate = """() => { const d = document.getElementById('minimap-overlay').getContext('2d').getImageData(0, 0, 256, 256).data;
        let k = 0; for (let i = 0; i < d.length; i += 4) if (Math.abs(d[i] - 51) + Math.abs(d[i+1] - 65) + Math.abs(d[i+2] - 85) < 30) k++; return k; }"""
    for world_model, told in (("model", "ranked; best"), ("oracle", "the model's best (dashed) ends")):
        page.locator("#world-model").select_option(world_model)
        page.locator("#rank").click()
        page.wait_for_function(f"document.getElementById('plan-info').textContent.includes({told!r}) && "
                               "!document.getElementById('rank').disabled")
        if world_model == "model":
            alone = page.evaluate(slate)
    assert "(rolled out by the oracle" in text(page, "#plan-info")
    assert page.evaluate(slate) > alone + 5                 # the model's best path, dashed, beside the oracle's fan
    page.locator("#world-model").select_option("model")


def rank_with(page, ws, world_model: str, preset: str = "") -> str:
    """Rank from the page with ``world_model`` under ``preset``; the result line once the new ranking shows."""
    page.locator("#preset").select_option(preset)
    wait_for(lambda: ws.preset == (preset or None), 10, "the constraint on the workspace")
    page.locator("#world-model").select_option(world_model)
    page.evaluate("document.getElementById('plan-info').textContent = ''")
    page.locator("#rank").click()
    page.wait_for_function("document.getElementById('plan-info').textContent.includes('ranked; best') && "
                           "!document.getElementById('rank').disabled")
    return text(page, "#plan-info")


def test_a_plan_under_other_constraints_is_not_shown_as_the_oracles(opened):
    page, ws, ex = opened
    ex.set_goal(ws, ws.start + np.array([1.1, 0.5, 0.0]))
    ex.set_forbidden(ws, [], [])
    page.locator("#rank-n").fill("3")
    rank_with(page, ws, "oracle")
    x, y = float(ws.start[0]), float(ws.start[1])
    ex.set_forbidden(ws, [], [[x + 0.5, y - 1.0, 0.3]])          # a zone, and "forward first": another problem
    assert "dashed" not in rank_with(page, ws, "model", "forward_first")   # not the oracle's unconstrained answer
    assert "the model's best (dashed)" in rank_with(page, ws, "oracle", "forward_first")   # the same problem: shown
    page.locator("#preset").select_option("")
    page.locator("#world-model").select_option("model")
    ex.set_forbidden(ws, [], [])


def test_the_page_and_the_scene_share_the_workspaces_constraint(opened):
    page, ws, ex = opened
    page.locator("#preset").select_option("forward_first")
    wait_for(lambda: ws.preset == "forward_first", 10, "the page's constraint on the workspace")
    ex.set_preset(ws, "straight_then_forward")                # as the scene's Plan tab sets it
    page.wait_for_function("document.getElementById('preset').value === 'straight_then_forward'")
    page.locator("#preset").select_option("")
    wait_for(lambda: ws.preset is None, 10, "none, on the workspace")


def test_the_film_strip_follows_the_timeline(opened):
    page, ws, ex = opened
    x, y = float(ws.start[0]), float(ws.start[1])
    ex.set_waypoints(ws, [[x + 4.0, y], [x + 4.0, y + 4.0]])    # 32 frames: wider than the strip
    page.locator("#rollout").click()
    page.wait_for_function("document.querySelectorAll('#strip-pred img').length >= 24")
    n = page.locator("#strip-pred img").count()
    page.evaluate(f"""() => {{ const t = document.getElementById('timeline'); t.value = {n - 1};
        t.dispatchEvent(new Event('input')); }}""")
    shown = page.evaluate("""() => { const s = document.getElementById('strip-pred'), img = s.querySelector('img.sel');
        const a = img.getBoundingClientRect(), b = s.getBoundingClientRect();
        return [s.scrollLeft, a.left >= b.left - 1 && a.right <= b.right + 1, +img.dataset.i]; }""")
    assert shown[0] > 0 and shown[1] and shown[2] == n - 1, shown


def test_a_rollout_into_a_wall_marks_its_bumps_in_the_film_strip(opened):
    from server import paths
    from server.sources import get_map
    page, ws, ex = opened
    x, y = float(ws.start[0]), float(ws.start[1])
    world_map = get_map(ws.family, ws.seed)
    for angle in np.linspace(0, 2 * np.pi, 16, endpoint=False):   # a straight line from the start into a wall
        waypoints = [[x + 6.0 * np.cos(angle), y + 6.0 * np.sin(angle)]]
        steps, poses = paths.polyline_to_steps(ws.start, waypoints, ex.engine.spacing, max_steps=24)
        walls = paths.wall_frames(ws.start, poses, world_map)
        if walls:
            break
    assert walls, "no wall within 6 m of the start"
    ex.set_waypoints(ws, waypoints)
    page.evaluate("document.getElementById('strip-pred').replaceChildren()")   # a strip left by an earlier rollout
    page.locator("#rollout").click()
    page.wait_for_function(f"document.querySelectorAll('#strip-pred img').length === {len(poses)} && "
                           "document.querySelectorAll('#strip-pred img.bumped').length > 0")
    marked = page.evaluate("[...document.querySelectorAll('#strip-pred img')].flatMap((img, i) => "
                           "img.classList.contains('bumped') ? [i] : [])")
    assert marked == walls
    assert "bumped a wall" in page.locator("#strip-pred img.bumped").first.get_attribute("title")
    assert f"red: bumped a wall at {len(walls)} of" in text(page, "#strip-info")


def minimap_px(page, bounds, xy) -> tuple[float, float]:
    """The page's point of map point ``xy`` on the minimap (web/minimap.js: 256 px, margin 8, y up)."""
    xmin, ymin, xmax, ymax = bounds
    s = (256 - 16) / max(xmax - xmin, ymax - ymin)
    box = page.locator("#minimap-overlay").bounding_box()
    px, py = 8 + (xy[0] - xmin) * s, 256 - 8 - (xy[1] - ymin) * s
    return box["x"] + px * box["width"] / 256, box["y"] + py * box["height"] / 256


def test_the_minimap_sets_a_start_with_its_heading_and_refuses_one_against_a_wall(opened):
    from server.sources import get_map
    page, ws, ex = opened
    bounds = get_map(ws.family, ws.seed).bounds
    page.locator("#map-tool").select_option("start")
    page.locator("#minimap-overlay").scroll_into_view_if_needed()
    x, y = float(ws.start[0]), float(ws.start[1])
    page.mouse.move(*minimap_px(page, bounds, (x, y)))
    page.mouse.down()
    page.mouse.move(*minimap_px(page, bounds, (x, y + 1.5)), steps=4)   # drag towards +y: the heading
    page.mouse.up()
    wait_for(lambda: abs(float(ws.start[2]) - np.pi / 2) < 0.2, 15, "the start's heading from the drag")
    before = ws.start.copy()
    page.mouse.click(*minimap_px(page, bounds, (bounds[0] + 0.1, bounds[1] + 0.1)))   # against the outer wall
    page.wait_for_function("document.getElementById('rollout-info').textContent.includes('the robot needs') || "
                           "document.getElementById('rollout-info').textContent.includes('inside a wall')")
    assert np.allclose(ws.start, before)
    page.locator("#map-tool").select_option("waypoint")


def test_the_error_chart_is_drawn_at_the_width_it_is_shown(opened):
    page, ws, ex = opened
    page.set_viewport_size({"width": 800, "height": 900})
    try:
        x, y = float(ws.start[0]), float(ws.start[1])
        ex.set_waypoints(ws, [[x + 0.5, y]])
        page.evaluate("document.getElementById('strip-pred').replaceChildren()")
        page.locator("#rollout").click()
        page.wait_for_function("document.querySelectorAll('#strip-pred img').length === 2")
        size = page.evaluate("""() => { const c = document.getElementById('error-curve');
            return [c.width, c.height, c.clientWidth, c.clientHeight]; }""")
        assert size[0] == size[2] > 600 and size[1] == size[3] >= 140, size   # pixels 1:1, not stretched
    finally:
        page.set_viewport_size({"width": 1400, "height": 950})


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
    page.locator("#energy-bars").scroll_into_view_if_needed()   # below the call-outs, as a user would scroll
    bars = page.locator("#energy-bars").bounding_box()   # the first bar: the best candidate, rolled out
    rollout_before = ws.rollout_id
    page.mouse.click(bars["x"] + 14, bars["y"] + bars["height"] - 10)
    wait_for(lambda: ws.rollout_id != rollout_before, 120, "the candidate's rollout")
    assert [list(w) for w in ws.waypoints] == drawn and "drawn path stays" in text(page, "#plan-info")
    best = ex.planner.get(ws.rank_id).out.best
    assert text(page, "#candidate-path") == f"Use candidate #{best} as the drawn path"
    page.locator("#candidate-path").click()
    page.wait_for_function(f"document.getElementById('plan-info').textContent.startsWith('candidate #{best} is now')")
    assert len(ws.waypoints) == 8 and [list(w) for w in ws.waypoints] != drawn


def test_a_new_map_forgets_the_ranking_and_its_lines(opened):
    page, ws, ex = opened
    rank_four(page, ws, ex)
    page.locator("#map-seed").fill(str(int(ws.seed) + 1))
    page.locator("#load-map").click()
    page.wait_for_function("document.getElementById('ranking-table').hidden && document.getElementById('zone-info')"
                           ".textContent === 'no forbidden zones'")
    assert text(page, "#plan-info") == ""
    assert not page.locator("#candidate-path").is_visible()


def test_a_dataset_start_names_both_truths_and_a_map_start_forgets_it(opened):
    page, ws, ex = opened
    x, y = float(ws.start[0]), float(ws.start[1])
    ex.set_goal(ws, ws.start + np.array([2.0, 0.0, 0.0]))
    ex.set_forbidden(ws, [[x + 0.4, y - 1.0, x + 0.6, y + 1.0]], [])
    page.locator("#ds-traj").select_option(page.locator("#ds-traj option").first.get_attribute("value"))
    page.locator("#ds-start").click()
    page.wait_for_function("document.getElementById('ds-info').textContent.startsWith('start: world')")
    assert "the recorded frames for a replay" in text(page, "#ds-info")
    # the goal and the zone of the last start are gone, and the page says so rather than drop them silently
    page.wait_for_function("document.getElementById('rollout-info').textContent.startsWith('New start: cleared')")
    assert "the goal, 1 forbidden zone" in text(page, "#rollout-info") and ws.goal is None and not ws.forbidden
    page.locator("#map-seed").fill("4")
    page.locator("#load-map").click()
    page.wait_for_function("document.getElementById('ds-info').textContent.startsWith('start: a pose on the map')")
    assert ws.dataset is None


def test_a_press_drives_one_step_and_a_held_key_drives_on_at_the_worlds_speed(opened):
    page, ws, ex = opened
    page.wait_for_function("!document.querySelector('.drive-keys button').disabled")  # the model is ready
    page.evaluate("""() => { const w = window.__drive = { sent: 0, open: 0, most: 0 }, f = window.fetch;
        window.fetch = async (url, opts) => { if (!String(url).includes('/api/drive/step')) return f(url, opts);
            w.sent++; w.open++; w.most = Math.max(w.most, w.open); (w.at = w.at || []).push(performance.now());
            try { return await f(url, opts); } finally { w.open--; } };
        document.activeElement && document.activeElement.blur(); }""")
    page.keyboard.press("j")  # keydown and keyup, no auto-repeat: one step
    page.wait_for_function("window.__drive.sent === 1 && window.__drive.open === 0")
    page.wait_for_timeout(400)
    assert page.evaluate("window.__drive.sent") == 1
    page.evaluate("""() => { window.__repeat = setInterval(() => document.dispatchEvent(
        new KeyboardEvent('keydown', { key: 'j', repeat: true, bubbles: true })), 100); }""")  # auto-repeat: held
    page.wait_for_function("window.__drive.sent >= 8")
    page.evaluate("""() => { clearInterval(window.__repeat);
        document.dispatchEvent(new KeyboardEvent('keyup', { key: 'j', bubbles: true })); }""")
    page.wait_for_function("window.__drive.open === 0")
    sent = page.evaluate("window.__drive.sent")
    page.wait_for_timeout(400)
    assert page.evaluate("window.__drive.sent") == sent  # the keyup ended the drive
    assert page.evaluate("window.__drive.most") <= 2  # never more than two steps on their way
    gaps = np.diff(page.evaluate("window.__drive.at")[1:])   # held: one step per frame of world time (k = 1)
    assert len(gaps) >= 6 and gaps.min() >= 240, gaps
    wait_for(lambda: ws.drive is not None and ws.drive.last is not None, 10)
    assert text(page, "#drive-info").startswith(f"t={ws.drive.last.t} ")  # the last answer is the one shown


DRIVE_BLUE = """() => { const d = document.getElementById('minimap-overlay').getContext('2d').getImageData(0, 0, 256, 256)
    .data; let n = 0; for (let i = 0; i < d.length; i += 4) if (d[i] === 37 && d[i + 1] === 99 && d[i + 2] === 235) n++;
    return n; }"""


def test_the_drive_stands_on_the_minimap_and_a_reset_clears_it(opened):
    page, ws, ex = opened
    page.wait_for_function("!document.querySelector('.drive-keys button').disabled")
    page.locator("#drive-reset").click()
    page.wait_for_function("document.getElementById('drive-info').textContent.startsWith('reset at the start pose')")
    assert page.evaluate(DRIVE_BLUE) == 0 and not page.locator("#drive-pred").get_attribute("src")
    page.locator(".drive-keys button[data-key='i']").click()   # one step forward
    page.wait_for_function("document.getElementById('drive-info').textContent.startsWith('t=1 ')")
    page.wait_for_function(f"({DRIVE_BLUE})() > 10")          # the drive's arrow and trail, in blue
    page.locator("#drive-reset").click()
    page.wait_for_function(f"({DRIVE_BLUE})() === 0")
    assert "press a key to drive" in text(page, "#drive-info")


def test_a_model_switch_shows_while_it_loads_and_clears_the_old_models_frames(opened, monkeypatch):
    import threading

    import server.model_host as model_host
    page, ws, ex = opened
    x, y = float(ws.start[0]), float(ws.start[1])
    ex.set_waypoints(ws, [[x + 1.0, y]])
    page.locator("#rollout").click()
    page.wait_for_function("document.getElementById('strip-info').textContent.startsWith('untrained-tiny · ')")
    gate, load = threading.Event(), model_host.load_named
    monkeypatch.setattr(model_host, "load_named", lambda name: (gate.wait(60), load(name))[1])
    page.locator("#model-select").select_option("embedded-ti")
    try:
        page.wait_for_function("document.getElementById('ready-badge').textContent.startsWith('Switching to "
                               "embedded-ti') && document.getElementById('model-badge').textContent === "
                               "'model: switching to embedded-ti…'")
        assert "busy" in page.locator("#ready-badge").get_attribute("class")          # not green while it loads
        page.wait_for_timeout(1500)                 # readiness polls meanwhile: the badge keeps saying so
        assert text(page, "#model-badge") == "model: switching to embedded-ti…"
        assert page.locator("#model-select").is_disabled()
    finally:
        gate.set()                                  # never leave the worker waiting for a failed test
    page.wait_for_function("document.getElementById('ready-badge').textContent === 'ready' && "
                           "document.getElementById('model-badge').textContent === 'model: embedded-ti'")
    assert page.locator("#strip-pred img").count() == 0 and text(page, "#strip-info") == ""   # not the new model's
    page.locator("#rollout").click()
    page.wait_for_function("document.getElementById('strip-info').textContent.startsWith('embedded-ti · ')")
    page.locator("#model-select").select_option("untrained-tiny")
    page.wait_for_function("document.getElementById('model-badge').textContent.startsWith('model: untrained-tiny')")


def test_navigate_drives_to_a_far_goal_and_shows_each_step(opened):
    from nwm.planning.route import make_route
    from nwm.worlds import make_map
    page, ws, ex = opened
    ex.set_world(ws, "yard", 1000001)                  # a held-out map (a test map of data/embedded)
    page.wait_for_function("document.getElementById('map-seed').value === '1000001'")
    world_map = make_map(ws.family, ws.seed)
    rng = np.random.default_rng(5)
    while True:   # a goal 4-8 m of path away
        start, goal = world_map.sample_free_poses(2, rng, clearance=0.6)
        try:
            if 4.0 < make_route(world_map, start, goal, 1.0).length < 8.0:
                break
        except ValueError:
            continue
    ex.set_start(ws, start.tolist())
    ex.set_goal(ws, goal.tolist())
    page.locator("#rank-n").fill("4")
    page.locator("#rank").click()      # a goal no sample of one horizon reaches: the page says so, offers Navigate
    page.wait_for_function("document.getElementById('plan-info').textContent.includes('Navigate drives there')")
    assert "suggested" in page.locator("#navigate").get_attribute("class")
    page.locator("#nav-planner").select_option("nomad")
    page.locator("#navigate").click()
    page.wait_for_function("/at most ~\\d+ s left/.test(document.getElementById('nav-info').textContent) || "
                           "/reached the goal/.test(document.getElementById('nav-info').textContent)", timeout=120_000)
    eta = text(page, "#nav-info")   # each step says the most the rest can take, from the budget left
    page.wait_for_function("/reached the goal|did not reach the goal/.test(document.getElementById('nav-info')"
                           ".textContent)", timeout=120_000)
    record = ex.navigation.results.values()[-1]
    assert page.locator("#nav-route img").count() == len(record["route"])
    assert page.locator("#nav-seen img").count() == record["n_plans"] == page.locator("#nav-imagined > *").count()
    assert page.locator("#nav-seen img.bumped").count() == sum(any(p["collided"]) for p in record["plans"])
    assert f"{record['steps']} steps in {record['n_plans']} plans" in text(page, "#nav-info")
    assert record["n_plans"] == 1 or re.search(r"at most ~\d+ s left \(\d+\.\d s a plan", eta), eta
    assert page.locator("#navigate").is_enabled() and page.locator("#nav-cancel").is_disabled()
    page.locator("#map-seed").fill(str(int(ws.seed) + 1))       # another map: its route and path go with it
    page.locator("#load-map").click()
    page.wait_for_function("document.getElementById('nav-panel').hidden && "
                           "!document.querySelectorAll('#strip-pred img').length")


def test_letters_in_a_number_field_are_named_as_such(opened):
    page, ws, ex = opened
    field = page.locator("#seed")
    field.fill("")
    field.press_sequentially("e")            # what a number field lets a person type that is not a number
    field.dispatch_event("change")
    message = page.locator('.field-msg[data-for="seed"]')
    message.wait_for()
    assert "this is not a number" in message.text_content() and "empty" not in message.text_content()
    field.fill("")
    field.dispatch_event("change")
    page.wait_for_function("!document.querySelector('.field-msg[data-for=\"seed\"]').textContent")


def test_the_ab_arms_start_at_the_servers_default_steps(opened):
    page, ws, ex = opened
    steps = str(ex.settings.default_sampler_steps)     # 2 here; the page's fields said 10 whatever it was
    assert page.locator("#ab-a-steps").input_value() == page.locator("#ab-b-steps").input_value() == steps
