"""The viser scene behind the reverse proxy (protocol-level client), access tokens on HTTP and on the
proxied WebSocket, CORS, and SSE disconnect -> job cancelled (live uvicorn)."""
from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("viser")
from fastapi.testclient import TestClient  # noqa: E402
from starlette.websockets import WebSocketDisconnect  # noqa: E402

from polling import serve_on_loopback, wait_for, wait_ready  # noqa: E402
from server.app import create_app  # noqa: E402
from server.settings import Settings, SettingsError  # noqa: E402
from viser_protocol import SUBPROTOCOL, ProtocolClient, click_message, gui_click_message  # noqa: E402

TOKEN = "test-token-0123456789abcdef"


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path_factory.mktemp("ex")), default_sampler_steps=2))
    with TestClient(app) as c:
        wait_ready(c)
        c.app_state = app.state
        yield c


def test_proxy_http_serves_the_viser_client(client):
    r = client.get("/viser/")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"] and len(r.content) > 100_000
    assert client.get("/viser", follow_redirects=False).status_code == 307


def test_scene_through_proxy_websocket(client):
    ex = client.app_state.explorer
    scene = client.app_state.scene
    wid = "tab-proto"
    with client.websocket_connect(f"/viser/ws/{wid}", subprotocols=[SUBPROTOCOL]) as sock:
        assert sock.accepted_subprotocol == SUBPROTOCOL
        pc = ProtocolClient(sock)
        pc.handshake()
        view = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == wid), None))
        ws = ex.workspaces.get(wid)
        assert view.client.client_id in ws.viser_clients
        pc.wait_names({"/map/walls", "/map/floor", "/start", "/start_cam"})
        assert any(m["props"]["label"] == "Roll out" for m in pc.of_type("GuiButtonMessage"))
        # share button hidden
        theme = pc.of_type("ThemeConfigurationMessage")
        assert theme and theme[-1]["show_share_button"] is False

        # click on the ground -> a waypoint at the ray's ground hit
        x, y = ws.start[0] + 1.0, ws.start[1]
        pc.send(click_message((x, y - 1.0, 10.0), (0.0, 0.1, -1.0)))
        wait_for(lambda: len(ws.waypoints) == 1)
        assert np.allclose(ws.waypoints[0], [x, y], atol=1e-6)
        ex.add_waypoint(ws, (x, y + 1.0))
        assert view.client.scene.get_handle_by_name("/waypoints/1") is not None

        # GUI button through the protocol: "Roll out"
        button = next(m for m in pc.of_type("GuiButtonMessage") if m["props"]["label"] == "Roll out")
        ex.update_settings(ws, seed=4, steps=2)
        pc.send(gui_click_message(button["uuid"]))
        wait_for(lambda: ws.rollout_id is not None, 60)
        result = ex.engine.results.get(ws.rollout_id)
        handle = wait_for(lambda: view.client.scene.get_handle_by_name(f"/rollout/pred/{result.n_pred - 1}"))
        assert np.array_equal(handle.image, result.pred[0, -1])
        truth = view.client.scene.get_handle_by_name("/rollout/truth/0")
        assert np.array_equal(truth.image, result.truth[0])
        pc.wait_names({f"/rollout/pred/{i}" for i in range(result.n_pred)})
        frustums = [m for m in pc.of_type("CameraFrustumMessage") if m["name"].startswith("/rollout/pred/")]
        assert len(frustums) >= result.n_pred
        # timeline scrub from the API shows up on the slider and the highlighted frustum
        ex.set_frame(ws, 1)
        wait_for(lambda: view.sl_frame.value == 1)
        assert view.frustums[1].scale > view.frustums[0].scale

        # the scene's "Predictions per hop" knob sets the workspace's block, and the cost line counts hops
        view.dd_block.value = "2"
        wait_for(lambda: ws.settings.block == 2)
        wait_for(lambda: "hops of 2" in view.md_cost.content)
        ex.update_settings(ws, block=16)  # set through the API, not offered by the menu: shown, not replaced
        wait_for(lambda: view.dd_block.value == "16")
        assert ws.settings.block == 16
        ex.update_settings(ws, block=1)

        # the scene's "Timestep spacing" knob: a named spacing, or the model's default (None in the workspace)
        view.dd_spacing.value = "leading"
        wait_for(lambda: ws.settings.timestep_spacing == "leading")
        ex.update_settings(ws, timestep_spacing=None)
        wait_for(lambda: view.dd_spacing.value == "model default")

        # A/B from the scene's own tab: two sampler settings on the drawn path, one seed, both strips shown
        view.sl_ab_steps_a.value, view.dd_ab_sampler_b.value, view.sl_ab_steps_b.value = 2, "ddim", 3
        button = next(m for m in pc.of_type("GuiButtonMessage") if m["props"]["label"].startswith("Compare A/B"))
        pc.send(gui_click_message(button["uuid"]))
        res = wait_for(lambda: ex.ab_results.get(getattr(view, "ab_id", None) or ""), 60)
        assert "2 steps" in res.a.label and "3 steps" in res.b.label
        ra, rb = ex.engine.results.get(res.a.rollout_id), ex.engine.results.get(res.b.rollout_id)
        assert ra.spec.seed == rb.spec.seed
        h, w = ra.pred.shape[2:4]
        wait_for(lambda: view.img_ab.image.shape[:2] == (3 * h, 9 * w))   # A | B | truth, 3x
        assert np.array_equal(view.img_ab.image[::3, ::3][:, :w], ra.pred[0, 0])
        assert "mean PSNR to truth" in view.md_ab.content
    wait_for(lambda: view.client.client_id not in ws.viser_clients)


def test_scene_draws_forbidden_zones_with_two_clicks(client):
    ex, scene, wid = client.app_state.explorer, client.app_state.scene, "tab-zones-scene"
    click = lambda x, y: click_message((x, y - 1.0, 10.0), (0.0, 0.1, -1.0))  # the ray hits the ground at (x, y)
    with client.websocket_connect(f"/viser/ws/{wid}", subprotocols=[SUBPROTOCOL]) as sock:
        pc = ProtocolClient(sock)
        pc.handshake()
        view = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == wid), None))
        ws = ex.workspaces.get(wid)
        x, y = float(ws.start[0]), float(ws.start[1])
        view.click_mode = "forbidden zone"
        pc.send(click(x + 1.2, y + 0.5))
        wait_for(lambda: view.zone_corner is not None)
        pc.send(click(x + 0.8, y - 0.5))  # the opposite corner, in any order
        wait_for(lambda: len(ws.forbidden) == 1)
        assert np.allclose(ws.forbidden[0], [x + 0.8, y - 0.5, x + 1.2, y + 0.5], atol=1e-6)
        view.click_mode = "forbidden circle"
        pc.send(click(x + 2.0, y))
        wait_for(lambda: view.zone_corner is not None)  # the scene handles clicks on threads: one at a time
        pc.send(click(x + 2.0, y + 0.3))  # a point on the edge
        wait_for(lambda: len(ws.circles) == 1)
        assert np.allclose(ws.circles[0], [x + 2.0, y, 0.3], atol=1e-6)
        pc.send(click(x + 3.0, y))
        wait_for(lambda: view.zone_corner is not None)
        pc.send(click(x + 3.0, y))  # a double click draws nothing
        wait_for(lambda: view.zone_corner is None)
        assert len(ws.circles) == 1 and len(ws.forbidden) == 1
        pc.send(click(x + 2.0, y))
        wait_for(lambda: view.zone_corner is not None)
        pc.send(click(x + 2.0, y + 150.0))  # a radius beyond the API's 100 m bound is refused, not clipped
        wait_for(lambda: view.zone_corner is None)
        assert len(ws.circles) == 1
        ex.set_forbidden(ws, [[x, y, x + 0.1, y + 0.1]] * 32, [])
        view.click_mode = "forbidden zone"
        pc.send(click(x + 4.0, y))
        wait_for(lambda: view.zone_corner is not None)
        pc.send(click(x + 4.5, y + 0.5))
        wait_for(lambda: view.zone_corner is None)
        assert len(ws.forbidden) == 32  # the cap holds on the scene's path too


def test_two_tabs_have_their_own_state(client):
    ex = client.app_state.explorer
    with client.websocket_connect("/viser/ws/tab-a", subprotocols=[SUBPROTOCOL]) as a, \
            client.websocket_connect("/viser/ws/tab-b", subprotocols=[SUBPROTOCOL]) as b:
        ProtocolClient(a).handshake()
        ProtocolClient(b).handshake()
        scene = client.app_state.scene
        va = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == "tab-a"), None))
        vb = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == "tab-b"), None))
        wa = ex.workspaces.get("tab-a")
        ex.add_waypoint(wa, (wa.start[0] + 1, wa.start[1]))
        assert va.client.scene.get_handle_by_name("/waypoints/0") is not None
        assert vb.client.scene.get_handle_by_name("/waypoints/0") is None


def test_a_following_page_shows_a_rollout_before_the_scene_draws_it(client, monkeypatch):
    """With a page following the workspace, the scene draws a finished rollout once the page says it has shown
    it (POST .../shown), not before; an unrelated id does not release it; without the page's word, after
    PAGE_FIRST_S."""
    from server.scene import tab_model
    monkeypatch.setattr(tab_model, "PAGE_FIRST_S", 60.0)
    ex, scene = client.app_state.explorer, client.app_state.scene
    with client.websocket_connect("/viser/ws/tab-first", subprotocols=[SUBPROTOCOL]) as sock:
        ProtocolClient(sock).handshake()
        view = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == "tab-first"), None))
        ws = ex.workspaces.get("tab-first")
        ex.add_waypoint(ws, (ws.start[0] + 1.0, ws.start[1]))
        with ws.followed(lambda: None):
            assert client.get("/api/workspaces/tab-first").json()["pages"] == 1
            assert client.post("/api/workspaces/tab-first/rollout?wait=true").status_code == 200
            wait_for(lambda: view.awaiting_page == ws.rollout_id)
            drawn = lambda: view.client.scene.get_handle_by_name("/rollout/pred/0")
            assert client.post("/api/workspaces/tab-first/shown", json={"rollout_id": "r-000000000000"}).status_code == 200
            time.sleep(0.3)
            assert drawn() is None and view.awaiting_page == ws.rollout_id
            r = client.post("/api/workspaces/tab-first/shown", json={"rollout_id": ws.rollout_id})
            assert r.status_code == 200 and r.json() == {"rollout_id": ws.rollout_id}
            handle = wait_for(drawn, 5)
            assert np.array_equal(handle.image, ex.engine.results.get(ws.rollout_id).pred[0, 0])
            monkeypatch.setattr(tab_model, "PAGE_FIRST_S", 0.2)   # a page that never says so
            first = ws.rollout_id
            ex.update_settings(ws, seed=5)
            assert client.post("/api/workspaces/tab-first/rollout?wait=true").status_code == 200
            assert ws.rollout_id != first
            handle = wait_for(lambda: view.awaiting_page is None and drawn(), 5)
            assert np.array_equal(handle.image, ex.engine.results.get(ws.rollout_id).pred[0, 0])
        assert client.get("/api/workspaces/tab-first").json()["pages"] == 0


def test_token_on_http_and_websocket(tmp_path):
    with pytest.raises(SettingsError, match="token"):
        create_app(Settings(host="0.0.0.0", untrained=True, data_dir=str(tmp_path)))
    app = create_app(Settings(host="0.0.0.0", token=TOKEN, untrained=True, data_dir=str(tmp_path)))
    with TestClient(app, base_url="http://testserver") as c:
        assert c.get("/").status_code == 200                      # the page asks for the token
        assert c.get("/api/health").status_code == 200
        assert c.get("/api/ready").status_code == 401
        assert c.get("/viser/").status_code == 401
        assert c.get("/api/auth").json() == {"token_required": True, "authorised": False}
        wait_ready(c, headers={"Authorization": f"Bearer {TOKEN}"})
        with pytest.raises(WebSocketDisconnect) as no:
            with c.websocket_connect("/viser/ws/t1", subprotocols=[SUBPROTOCOL]) as s:
                s.receive_bytes()
        assert no.value.code == 1008
        assert c.post("/api/auth", json={"token": "wrong"}).status_code == 401
        r = c.post("/api/auth", json={"token": TOKEN})
        cookie = r.headers["set-cookie"]
        assert "nwm_token=" in cookie and "HttpOnly" in cookie and "SameSite=strict" in cookie.replace("Strict", "strict")
        assert c.get("/api/ready").status_code == 200             # the cookie now travels
        with c.websocket_connect("/viser/ws/t1", subprotocols=[SUBPROTOCOL]) as s:
            assert s.accepted_subprotocol == SUBPROTOCOL
            ProtocolClient(s).handshake()
        c.cookies.clear()
        assert c.get("/api/sessions").status_code == 401


def test_cors_closed_by_default(client):
    r = client.options("/api/rollouts", headers={"Origin": "http://evil.example", "Access-Control-Request-Method": "POST"})
    assert "access-control-allow-origin" not in {k.lower() for k in r.headers}
    r = client.get("/api/health", headers={"Origin": "http://evil.example"})
    assert "access-control-allow-origin" not in {k.lower() for k in r.headers}


def test_sse_disconnect_cancels_job(tmp_path):
    import httpx
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path), viser=False))
    with serve_on_loopback(app) as port, httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as c:
        ex = app.state.explorer

        def slow(ctx):
            for i in range(2000):
                time.sleep(0.01)
                ctx.progress(i, 2000)
        job = ex.queue.submit("test-slow", slow)
        with c.stream("GET", f"/api/jobs/{job.id}/events") as s:
            for line in s.iter_lines():
                if line == "event: progress":
                    break
        assert job.wait(10), "closing the event stream did not cancel the job"
        assert job.status == "cancelled"


def test_plan_tab_offers_the_planners_presets_by_name(client):
    """The Constraint dropdown's options are the presets' names (dicts made the browser's Plan tab throw
    "Each option must have value property" and blank the scene); choosing one sets the workspace's preset."""
    ex, scene, wid = client.app_state.explorer, client.app_state.scene, "tab-presets"
    presets = ex.planner.presets()
    names = [p["label"] for p in presets]   # the scene shows the labels the page's menu shows
    with client.websocket_connect(f"/viser/ws/{wid}", subprotocols=[SUBPROTOCOL]) as sock:
        pc = ProtocolClient(sock)
        pc.handshake()
        view = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == wid), None))
        ws = ex.workspaces.get(wid)
        assert tuple(view.dd_preset.options) == ("none", *names)
        # what the browser receives: the dropdown, then its options once the planner's presets are known
        pc.read_until(lambda m: m.get("type") == "GuiDropdownMessage" and m["props"]["label"] == "Constraint")
        dropdown = next(m for m in pc.of_type("GuiDropdownMessage") if m["props"]["label"] == "Constraint")
        is_options_update = lambda m: (m.get("type") == "GuiUpdateMessage" and m["uuid"] == dropdown["uuid"]
                                       and "options" in m["updates"])
        already = list(dropdown["props"]["options"]) == ["none", *names]  # built after the planner was ready
        if not already and not any(map(is_options_update, pc.messages)):
            pc.read_until(is_options_update)  # (no update comes when it was: waiting for one blocked the suite)
        sent = [dropdown["props"]["options"]] + [m["updates"]["options"] for m in pc.messages if is_options_update(m)]
        assert all(isinstance(o, str) for options in sent for o in options)
        assert list(sent[-1]) == ["none", *names]
        chosen = presets[1]
        view.dd_preset.value = chosen["label"]         # as a selection in the browser (runs the callback)
        assert ws.preset == chosen["name"]
        assert [c.to_dict() for c in ex.planner.constraints(ws.preset, [])] == chosen["constraints"]
        view.dd_preset.value = "none"
        assert ws.preset is None
        ws.preset = chosen["name"]
        view.attach(ws)                                 # a view (re)attached shows the workspace's preset
        assert view.dd_preset.value == chosen["label"]
