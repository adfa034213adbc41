"""A tour of the explorer in a real browser, with its checks, saving screenshots on the way: open `/` and wait
for the viser scene (closing its "Software WebGL rendering detected" notice, which would cover the scene),
click 3 waypoints on the ground, roll out (frames on the frustums and in the film strip with the truth and the
error curve), run an A/B of two sampler settings, rank 16 policy samples toward a goal (the fan coloured by
energy, the ranking table sorted by energy; a row click selects that sample), drag a forbidden rectangle on the
page's minimap and export a GIF.

tests/test_browser.py takes it with its screenshots in a temporary folder; tools/screenshots.py
(`make screenshots`) takes it to make the docs' pictures, docs/screenshots/*.png."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from polling import wait_for

VIEWPORT = {"width": 1400, "height": 950}


@dataclass
class Tour:
    """Where the tour is: the page, the app serving it, and what it has measured and saved so far."""
    page: object
    base: str
    app: object
    shots: Path                                   # the folder the screenshots go to
    timings: dict = field(default_factory=dict)
    saved: list = field(default_factory=list)     # the screenshots' paths
    view: object = None                           # the page's viser client view, once the scene is up

    @property
    def ex(self):
        return self.app.state.explorer

    @property
    def ws(self):
        return self.view.ws

    def screenshot(self, name: str, target=None, **options) -> None:
        """``target`` (the page unless given: a locator) as ``name`` in the screenshots' folder."""
        path = self.shots / name
        (target or self.page).screenshot(path=str(path), **options)
        self.saved.append(path)


def open_page(browser):
    """A page of the size the screenshots are taken at, with timeouts for a busy 2-core software renderer."""
    page = browser.new_page(viewport=VIEWPORT)
    page.set_default_timeout(180_000)
    return page


def run_tour(page, base: str, app, shots: Path) -> Tour:
    """The whole tour on ``page`` against the explorer ``app`` at ``base``; screenshots under ``shots``."""
    shots.mkdir(parents=True, exist_ok=True)
    tour = Tour(page, base, app, shots)
    open_scene(tour)
    check_menus(tour)
    draw_path(tour)
    roll_out(tour)
    run_ab(tour)
    if tour.ex.planner is not None:
        rank_samples(tour)
    drag_zone(tour)
    export_gif(tour)
    return tour


def webgl_notice(page):
    return page.frame_locator("#scene").locator(".mantine-Notification-root").filter(has_text="Software WebGL")


def dismiss_software_webgl_notice(page, appear_timeout_s: float = 60.0) -> bool:
    """Close viser's "Software WebGL rendering detected" notification (it never auto-closes and would cover
    the scene in the screenshots): its close button, else remove it from the iframe's DOM. It appears once
    the scene first renders, which on a busy machine takes a while: wait for it up to ``appear_timeout_s``."""
    notice = webgl_notice(page)
    try:
        notice.first.wait_for(timeout=appear_timeout_s * 1000)
    except Exception:  # noqa: BLE001 - no notice (a GPU browser): nothing to do
        return False
    try:
        notice.first.locator(".mantine-Notification-closeButton, button").first.click(timeout=10_000)
        notice.first.wait_for(state="detached", timeout=10_000)
        return True
    except Exception:  # noqa: BLE001
        inner = next((f for f in page.frames if "/viser/" in f.url), None)
        if inner is not None:
            inner.evaluate("""() => document.querySelectorAll('.mantine-Notification-root').forEach(n => {
                if (n.textContent.includes('Software WebGL')) n.remove(); })""")
        return True


def open_scene(tour: Tour) -> None:
    """`/` with its scene up and uncovered; finds the page's viser client."""
    page, scene = tour.page, tour.app.state.scene
    t0 = time.time()
    page.goto(tour.base + "/")
    frame = page.frame_locator("#scene")
    frame.locator("canvas").first.wait_for()
    frame.get_by_role("button", name="Undo waypoint").wait_for()
    tour.timings["scene_ready_s"] = round(time.time() - t0, 2)
    dismiss_software_webgl_notice(page)
    wait_for(lambda: webgl_notice(page).count() == 0 or (dismiss_software_webgl_notice(page, 2) and False),
             60, "the Software WebGL notice closed")
    wid = page.locator("#ws-badge").text_content().split()[-1]
    tour.view = wait_for(lambda: next((v for v in list(scene.views.values()) if v.ws.id == wid), None), 30,
                         "viser client")


def check_menus(tour: Tour) -> None:
    """The settings menus list what the API accepts; the knobs' "model default" names the hosted model's spacing."""
    from nwm.diffusion import SAMPLERS, TIMESTEP_SPACINGS
    from nwm.worlds.maps import FAMILIES
    page = tour.page

    def menu(selector):
        return page.locator(f"{selector} option").evaluate_all("os => os.map(o => [o.value, o.textContent])")
    assert [v for v, _ in menu("#spacing")] == ["", *TIMESTEP_SPACINGS] == [v for v, _ in menu("#ab-a-spacing")]
    page.wait_for_function("document.getElementById('spacing').options[0].textContent.includes('(')")
    assert menu("#spacing")[0][1] == f"model default ({tour.ex.engine.wm.default_timestep_spacing})"
    assert [v for v, _ in menu("#sampler")] == list(SAMPLERS) == [v for v, _ in menu("#ab-b-sampler")]
    assert [v for v, _ in menu("#family")] == list(FAMILIES)
    assert page.locator("#ab-b-sampler").input_value() == "ddpm"  # the A/B starts as DDIM against DDPM
    assert page.locator("#sampler").input_value() == tour.ws.settings.sampler


def draw_path(tour: Tour) -> None:
    """Three waypoints clicked on the ground of the scene, then the rollout's knobs set on the page."""
    page, view, ws = tour.page, tour.view, tour.ws
    # a known camera: looking down at the start from behind, so clicks near the centre hit the floor nearby
    sx, sy = float(ws.start[0]), float(ws.start[1])
    view.client.camera.position = (sx, sy - 2.5, 6.0)
    view.client.camera.look_at = (sx, sy, 0.0)
    time.sleep(1.5)
    box = page.locator("#scene").bounding_box()
    cx, cy = box["x"] + box["width"] * 0.40, box["y"] + box["height"] * 0.55
    for dx, dy in [(0, -60), (50, -110), (110, -90)]:
        n = len(ws.waypoints)
        page.mouse.click(cx + dx, cy + dy)
        wait_for(lambda: len(ws.waypoints) > n, 30, "a waypoint from a ground click")
    page.wait_for_function("document.getElementById('path-info').textContent.startsWith('3 waypoints')")
    assert len(ws.waypoints) == 3
    page.locator("#steps").fill("2")
    page.locator("#steps").dispatch_event("change")
    page.locator("#seed").fill("7")
    page.locator("#seed").dispatch_event("change")
    page.locator("#block").select_option("2")  # two predictions per hop from one window
    wait_for(lambda: ws.settings.steps == 2 and ws.settings.seed == 7 and ws.settings.block == 2, 10,
             "settings pushed")


def roll_out(tour: Tour) -> None:
    """A rollout along the path: the film strips, the frustums' frames, the error curve; then a timeline scrub."""
    page, view, ws, ex = tour.page, tour.view, tour.ws, tour.ex
    t1 = time.time()
    page.locator("#rollout").click()
    page.wait_for_function("document.querySelectorAll('#strip-pred img').length > 0 && "
                           "[...document.querySelectorAll('#strip-pred img, #strip-truth img')].every(i => i.complete && i.naturalWidth == 64)")
    tour.timings["click_to_film_strip_s"] = round(time.time() - t1, 2)
    result = ex.engine.results.get(ws.rollout_id)
    n = result.n_pred
    # the strip's line names this rollout once the page has taken it in (its id, then its settings)
    page.wait_for_function(f"document.getElementById('strip-info').textContent.includes({result.id!r})",
                           timeout=30_000)
    assert result.spec.block == 2 and n % 2 == 0 and "2 per hop" in page.locator("#strip-info").text_content()
    assert page.locator("#strip-pred img").count() == n == page.locator("#strip-truth img").count()
    assert page.locator("#strip-diff img").count() == n
    # frames on the frustums: the scene's handles carry the imagined and true frames (drawn once the page
    # has shown them: the page first)
    wait_for(lambda: view.awaiting_page is None and view.client.scene.get_handle_by_name(f"/rollout/truth/{n - 1}"),
             10, "the scene draws the rollout after the page")
    for i in range(n):
        assert (view.client.scene.get_handle_by_name(f"/rollout/pred/{i}").image == result.pred[0, i]).all()
        assert (view.client.scene.get_handle_by_name(f"/rollout/truth/{i}").image == result.truth[i]).all()
    # the error curve is drawn (red PSNR pixels on the canvas)
    red = page.evaluate("""() => { const c = document.getElementById('error-curve');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let k = 0;
        for (let i = 0; i < d.length; i += 4) if (d[i] > 200 && d[i+1] < 80 && d[i+2] < 80) k++; return k; }""")
    assert red > 20
    assert page.locator("#actions tbody tr").count() == n
    time.sleep(2.0)   # let the software renderer draw the frustums
    tour.screenshot("explorer-rollout.png")
    tour.screenshot("scene-frustums.png", page.locator("#scene"))

    # scrub the timeline from the page: the scene highlights that frustum
    page.locator("#strip-pred img").nth(min(2, n - 1)).click()
    wait_for(lambda: ws.frame == min(2, n - 1), 10, "timeline scrub")


def run_ab(tour: Tour) -> None:
    """An A/B of two sampler settings on the drawn path, side by side with their error curves."""
    page = tour.page
    n = tour.ex.engine.results.get(tour.ws.rollout_id).n_pred
    page.locator("#ab-a-steps").fill("2")
    page.locator("#ab-b-steps").fill("3")
    page.locator("#ab-run").click()
    page.wait_for_function("document.querySelectorAll('#ab-strip-b img').length > 0 && "
                           "document.getElementById('ab-info').textContent.includes('mean PSNR')", timeout=240_000)
    assert page.locator("#ab-strip-a img").count() == page.locator("#ab-strip-b img").count() == n
    page.locator("#ab-panel").scroll_into_view_if_needed()
    time.sleep(1.0)
    tour.screenshot("explorer-ab.png", full_page=True)


def rank_samples(tour: Tour) -> None:
    """16 policy samples ranked toward a goal (the end of the path): the fan appears coloured by energy."""
    page, view, ws, ex = tour.page, tour.view, tour.ws, tour.ex
    page.locator("#goal-from-path").click()
    wait_for(lambda: ws.goal is not None, 10, "goal set")
    page.locator("#rank-n").fill("16")
    t2 = time.time()
    page.locator("#rank").click()
    page.wait_for_function("document.getElementById('plan-info').textContent.includes('ranked')", timeout=240_000)
    tour.timings["rank16_s"] = round(time.time() - t2, 2)
    wait_for(lambda: view.client.scene.get_handle_by_name("/fan_ends/15") is not None, 30, "fan in the scene")
    res = ex.planner.get(ws.rank_id)
    assert len(res.out.candidates) == 16
    wait_for(lambda: view.client.scene.get_handle_by_name("/fan/lines") is not None, 10, "lines after the knobs")
    colours = {tuple(view.client.scene.get_handle_by_name(f"/fan_ends/{i}").color) for i in range(16)}
    assert (255, 215, 0) in colours and len(colours) > 3
    bars = page.evaluate("""() => { const c = document.getElementById('energy-bars');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let k = 0;
        for (let i = 3; i < d.length; i += 4) if (d[i] > 0) k++; return k; }""")
    assert bars > 500
    # the ranking table: one row per candidate, best first by energy; a row click selects the
    # candidate in the table and on the minimap, and neither rolls it out nor touches the drawn path
    rows = page.locator("#ranking-table tbody tr")
    page.wait_for_function("document.querySelectorAll('#ranking-table tbody tr').length === 16", timeout=10_000)
    shown = rows.evaluate_all("rs => rs.map(r => +r.dataset.index)")
    energies = [res.out.candidates[i].energy for i in shown]
    assert sorted(shown) == list(range(16)) and shown[0] == res.out.best
    assert [e for e in energies if e is not None] == sorted(e for e in energies if e is not None)
    assert "Spearman" in page.locator("#ranking-table .rank-corr").text_content()
    amber = """() => { const d = document.getElementById('minimap-overlay').getContext('2d').getImageData(0, 0, 256, 256).data;
        let k = 0; for (let i = 0; i < d.length; i += 4) if (d[i] > 230 && d[i+1] > 140 && d[i+1] < 175 && d[i+2] < 30) k++; return k; }"""
    before, rollout_id, waypoints = page.evaluate(amber), ws.rollout_id, list(ws.waypoints)
    rows.nth(3).click()
    page.wait_for_function("document.querySelectorAll('#ranking-table tr.sel').length === 1")
    assert "sel" in rows.nth(3).get_attribute("class") and rows.nth(3).get_attribute("aria-selected") == "true"
    assert page.evaluate(amber) > before + 30
    time.sleep(1.0)
    assert ws.rollout_id == rollout_id and list(ws.waypoints) == waypoints
    time.sleep(2.0)
    tour.screenshot("explorer-rank.png")


def drag_zone(tour: Tour) -> None:
    """A forbidden rectangle dragged on the page's minimap: the workspace and the scene get it."""
    page, view, ws = tour.page, tour.view, tour.ws
    page.locator("#map-tool").select_option("rect")
    page.locator("#minimap-overlay").scroll_into_view_if_needed()
    mm = page.locator("#minimap-overlay").bounding_box()
    page.mouse.move(mm["x"] + 150, mm["y"] + 150)
    page.mouse.down()
    page.mouse.move(mm["x"] + 175, mm["y"] + 170, steps=4)
    page.mouse.up()
    wait_for(lambda: len(ws.forbidden) == 1, 15, "a forbidden zone from the minimap")
    wait_for(lambda: view.client.scene.get_handle_by_name("/zones/0") is not None, 15, "the zone in the scene")
    page.wait_for_function("document.getElementById('zone-info').textContent.includes('1 forbidden zone')")
    page.locator("#map-tool").select_option("waypoint")
    time.sleep(1.0)
    tour.screenshot("explorer-zones.png")


def export_gif(tour: Tour) -> None:
    page = tour.page
    page.locator("#export-gif").click()
    link = page.locator("#export-info a")
    link.wait_for()
    gif = page.request.get(tour.base + link.get_attribute("href"))
    assert gif.ok and gif.body()[:6] in (b"GIF89a", b"GIF87a")
