"""The page with a model too slow to drive live (issue 38: an official size on a CPU takes seconds a frame), in
headless Debian Chromium. The stand-in is the untrained tiny model made slow where an official one is: each
denoiser forward and each decode sleeps, so that everything the server measures of its speed is measured for
real. The page says before any key that drive is not live and why; a held key then sends one step at a time (each
press waits for its frame); the cost line counts the slow decodes; and a rollout's frame shows its denoising
steps as they go."""
from __future__ import annotations

import time

import pytest

from chromium import launch, playwright_or_skip
from polling import serve_on_loopback

pytestmark = [pytest.mark.browser, pytest.mark.slow]
sync_api = playwright_or_skip()
FORWARD_S, DECODE_S = 0.8, 0.5   # a step at DDIM 2: 2 x 0.8 + 0.5 = 2.1 s, over LIVE_STEP_S


def test_a_slow_model_says_drive_is_not_live_and_shows_its_denoising(tmp_path, monkeypatch):
    from nwm.world_model import WorldModel
    from server.app import create_app
    from server.engine import LIVE_STEP_S
    from server.settings import Settings
    denoise, decode = WorldModel._denoise, WorldModel.decode

    def slow_denoise(self, *args):
        time.sleep(FORWARD_S)
        return denoise(self, *args)

    def slow_decode(self, latents):
        time.sleep(DECODE_S)
        return decode(self, latents)
    monkeypatch.setattr(WorldModel, "_denoise", slow_denoise)
    monkeypatch.setattr(WorldModel, "decode", slow_decode)
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path), default_sampler_steps=2, viser=False))
    ex = app.state.explorer
    with serve_on_loopback(app) as port, sync_api.sync_playwright() as p:
        browser = launch(p)
        page = browser.new_page(viewport={"width": 1366, "height": 768})
        page.set_default_timeout(60_000)
        page.goto(f"http://127.0.0.1:{port}/")
        page.wait_for_function("document.getElementById('ws-badge').textContent.startsWith('workspace ')")
        ws = ex.workspaces.get(page.locator("#ws-badge").text_content().split()[-1])
        # before any key: the card's estimate at the default steps, from the measured forward and decode
        page.wait_for_function("document.getElementById('drive-info').textContent.startsWith('Not live')")
        note = page.locator("#drive-info").text_content()
        seconds = ex.engine.card["drive"]["step_estimate_s"]
        assert seconds > LIVE_STEP_S and f"about {seconds:.1f} s a step with untrained-tiny at ddim 2" in note
        assert seconds == pytest.approx(2 * FORWARD_S + DECODE_S, rel=0.25)

        # a held key (its auto-repeat) sends one step, and no more until that step's frame is back
        page.locator("body").click(position={"x": 5, "y": 5})
        for _ in range(6):
            page.keyboard.down("i")   # each a keydown with repeat after the first, as a held key gives
            page.wait_for_timeout(150)
        page.keyboard.up("i")
        page.wait_for_function("document.getElementById('drive-info').textContent.startsWith('t=1 ')", timeout=30_000)
        page.wait_for_timeout(int(seconds * 1000) + 500)   # time for a second step, had one been sent
        assert ws.drive.t == 1 and page.locator("#drive-info").text_content().startswith("t=1 ")

        # the cost line counts the decodes; a frame of a rollout shows its denoising steps as they go
        ex.set_waypoints(ws, [[float(ws.start[0]) + 0.25 * i, float(ws.start[1])] for i in (1, 2)])
        page.wait_for_function("/cost ≈ .* \\([1-9]/.test(document.getElementById('cost').textContent)")
        line = page.locator("#cost").text_content()          # "cost ≈ 2.2 s (1 predictions × 2 steps × 1 samples)"
        cost, predictions = float(line.split("≈")[1].split()[0]), int(line.split("(")[1].split()[0])
        assert cost == pytest.approx(predictions * (2 * FORWARD_S + DECODE_S), rel=0.25)
        page.locator("#rollout").click()
        page.wait_for_function(f"/step 1\\/{predictions}: denoising 1\\/2/.test("
                               "document.getElementById('job-info').textContent)")
        page.wait_for_function("document.getElementById('progress').value > 0 && "
                               "document.getElementById('progress').value < 0.5")
        page.wait_for_function("document.getElementById('progress').value === 1", timeout=60_000)
        browser.close()
