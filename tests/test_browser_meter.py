"""The hallucination meter in the page (issue 40), headless Debian Chromium: a start from a dataset without a map
turns the meter on by itself (its truth is only the nearest recorded frame); a rollout then shows each frame's
expected PSNR, the flagged frames, the expected-error line on the error chart and, on request, the spread laid
over the imagined frames."""
from __future__ import annotations

import shutil

import pytest

from chromium import launch, playwright_or_skip
from polling import serve_on_loopback
from test_meter import calibration_file

pytestmark = [pytest.mark.browser, pytest.mark.slow]
sync_api = playwright_or_skip()

EXPECTED_LINE = """() => { const d = document.getElementById('error-curve').getContext('2d'); const c = d.canvas;
    const px = d.getImageData(0, 0, c.width, c.height).data; let n = 0;
    for (let i = 0; i < px.length; i += 4) if (px[i] === 180 && px[i + 1] === 83 && px[i + 2] === 9) n++;
    return n; }"""


def test_a_dataset_start_without_a_map_shows_the_meter_its_line_and_overlay(tmp_path, monkeypatch):
    import server.meter
    from nwm.worlds.dataset import make_dataset
    from server.app import create_app
    from server.settings import Settings
    calibration = server.meter.Calibration.read(calibration_file(tmp_path))
    monkeypatch.setattr(server.meter, "calibration_for", lambda name: calibration if name == "untrained-tiny" else None)
    world, plain = tmp_path / "world", tmp_path / "plain"
    make_dataset(world, families=("rooms",), n_maps=1, n_test_maps=1, trajectories_per_map=1, steps=16,
                 supersample=1, progress=False)
    plain.mkdir()
    for d in world.iterdir():
        if d.is_dir() and (d / "traj_data.pkl").is_file():
            shutil.copytree(d, plain / d.name)
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path / "ex"), default_sampler_steps=2,
                              datasets={"plain": str(plain)}))
    ex = app.state.explorer
    with serve_on_loopback(app) as port, sync_api.sync_playwright() as p:
        browser = launch(p)
        page = browser.new_page(viewport={"width": 1366, "height": 768})
        page.route("**/viser/**", lambda route: route.abort())
        page.set_default_timeout(60_000)
        page.goto(f"http://127.0.0.1:{port}/")
        page.wait_for_function("document.getElementById('ws-badge').textContent.startsWith('workspace ')")
        ws = ex.workspaces.get(page.locator("#ws-badge").text_content().split()[-1])
        assert not page.locator("#meter").is_checked()             # a map start has its truth: no meter
        page.wait_for_function("document.querySelectorAll('#ds-traj option').length > 0")
        page.locator("#ds-start").click()
        page.wait_for_function("document.getElementById('samples').value === '4'")
        assert page.locator("#meter").is_checked() and ws.settings.samples == 4
        ex.set_waypoints(ws, [[float(ws.start[0]) + 0.5 * i, float(ws.start[1])] for i in (1, 2)])
        page.locator("#rollout").click()
        page.wait_for_function("!document.getElementById('meter-row').hidden && "
                               "document.querySelectorAll('#strip-meter .meter-cell').length > 0")
        result = ex.engine.results.get(ws.rollout_id).meter
        cells = page.locator("#strip-meter .meter-cell")
        assert cells.count() == len(result.spread) and cells.first.text_content().endswith(" dB")
        assert page.locator("#strip-meter .meter-cell.flagged").count() == len(result.flagged)
        assert "calibrated on the validation world (test)" in page.locator("#strip-info").text_content()
        page.wait_for_function(f"({EXPECTED_LINE})() > 20")        # the expected-PSNR line on the error chart
        # the spread laid over the imagined frames, and taken off again
        page.locator("#meter-overlay").check()
        page.wait_for_function("[...document.querySelectorAll('#strip-pred img')].every(i => i.src.includes("
                               "'data:image/png'))")
        overlaid = page.evaluate("[...document.querySelectorAll('#strip-pred img')].map(i => i.src)")
        page.locator("#meter-overlay").uncheck()
        plain_srcs = page.evaluate("[...document.querySelectorAll('#strip-pred img')].map(i => i.src)")
        assert overlaid != plain_srcs and len(overlaid) == len(result.spread)
        # the box off: one sample again, and the next rollout has no meter
        page.locator("#meter").uncheck()
        page.wait_for_function("document.getElementById('samples').value === '1'")
        page.locator("#rollout").click()
        page.wait_for_function("document.getElementById('meter-row').hidden")
        assert ex.engine.results.get(ws.rollout_id).meter is None
        browser.close()
