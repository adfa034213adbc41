"""What a new user met in the 3D scene (issue 35): the page's constraint shown as 'none' in the Plan tab, an A/B
that defaulted to a 250-step DDPM arm, raw pydantic text from 'Start from this frame' with no dataset, and
planning's fan buried under the rollout's frustums and labels."""
from __future__ import annotations

import contextlib

import numpy as np
import pytest

pytest.importorskip("viser")
pytest.importorskip("nwm.planning")
from fastapi.testclient import TestClient  # noqa: E402

from polling import wait_for, wait_ready  # noqa: E402
from server.app import create_app  # noqa: E402
from server.settings import Settings  # noqa: E402
from viser_protocol import SUBPROTOCOL, ProtocolClient, gui_click_message  # noqa: E402


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path_factory.mktemp("first")), default_sampler_steps=2))
    with TestClient(app) as c:
        wait_ready(c)
        c.app_state = app.state
        yield c


@contextlib.contextmanager
def scene_view(client, wid: str):
    """(the protocol client, the scene view, its workspace) of a viser client linked to workspace ``wid``."""
    scene = client.app_state.scene
    with client.websocket_connect(f"/viser/ws/{wid}", subprotocols=[SUBPROTOCOL]) as sock:
        pc = ProtocolClient(sock)
        pc.handshake()
        view = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == wid), None))
        yield pc, view, view.ws


def click_button(pc: ProtocolClient, label: str) -> None:
    """Click the GUI button ``label`` as the browser does."""
    is_button = lambda m: m.get("type") == "GuiButtonMessage" and m["props"]["label"] == label
    if not any(map(is_button, pc.messages)):
        pc.read_until(is_button)
    pc.send(gui_click_message(next(filter(is_button, pc.messages))["uuid"]))


def with_goal(ex, ws) -> None:
    ex.update_settings(ws, steps=2, seed=1)
    ex.set_goal(ws, ws.start + np.array([1.0, 0.0, 0.0]))


def test_the_plan_tab_shows_the_constraint_the_page_planned_with(client):
    """The page sends its preset with each request (it is not the workspace's): the Plan tab shows the one the
    latest result used, keeps it through other changes, and the scene's own buttons plan with what it shows."""
    ex = client.app_state.explorer
    with scene_view(client, "first-preset") as (pc, view, ws):
        with_goal(ex, ws)
        r = client.post("/api/planning/workspaces/first-preset/rank",
                        json={"n": 4, "horizon": 4, "preset": "forward_first"})
        assert r.status_code in (200, 202), r.text
        wait_for(lambda: ws.rank_id is not None, 60)
        label = {p["name"]: p["label"] for p in ex.planner.presets()}
        assert label["forward_first"] != "forward_first"   # the page's words, not the key
        wait_for(lambda: view.dd_preset.value == label["forward_first"], 10, "the Plan tab shows the page's constraint")
        ex.update_settings(ws, seed=2)                 # a settings event redraws the knobs: the constraint stays
        assert view.dd_preset.value == label["forward_first"]
        first = ws.rank_id
        click_button(pc, "Rank samples toward goal")  # the scene's rank plans with the constraint it shows
        wait_for(lambda: ws.rank_id not in (None, first), 60)
        assert ex.planner.get(ws.rank_id).out.preset == "forward_first"
        view.dd_preset.value = label["no_left_turns"]  # a choice in the scene becomes the workspace's
        assert ws.preset == "no_left_turns"


def test_the_ab_arms_default_to_the_models_cost(tmp_path):
    """Both arms start at the server's default steps (what a rollout costs by default), arm B with the other
    sampler: read from the server's settings, not a copy (here DDPM 6 steps, so arm B is DDIM 6)."""
    from nwm.diffusion import SAMPLERS
    settings = Settings(untrained=True, data_dir=str(tmp_path), default_sampler="ddpm", default_sampler_steps=6)
    app = create_app(settings)
    with TestClient(app) as c:
        wait_ready(c)
        c.app_state = app.state
        with scene_view(c, "first-ab") as (pc, view, ws):
            assert view.dd_sampler.value == "ddpm"                       # arm A: the Model tab's sampler
            assert view.sl_ab_steps_a.value == view.sl_ab_steps_b.value == 6
            assert view.dd_ab_sampler_b.value == next(s for s in SAMPLERS if s != "ddpm")
            # both arms name the hosted model, as the page's menus do; a switch renames them with it
            hosted = app.state.explorer.engine.card["name"]
            assert view.dd_model_a.value == view.dd_model_b.value == f"hosted: {hosted}"
            assert view.dd_model_a.options[0] == f"hosted: {hosted}" and hosted not in view.dd_model_a.options[1:]
            app.state.explorer.engine.card = {**app.state.explorer.engine.card, "name": "embedded-ti"}
            view.sync_ab_models()
            assert view.dd_model_a.value == "hosted: embedded-ti" and "untrained-tiny" in view.dd_model_b.options


def test_start_from_a_frame_without_a_dataset_says_what_to_do(client):
    """With no dataset configured, 'Start from this frame' says so in words, not pydantic's error text."""
    assert client.app_state.explorer.engine.datasets.names() == []
    with scene_view(client, "first-dataset") as (pc, view, ws):
        click_button(pc, "Start from this frame")
        pc.read_until(lambda m: m.get("type") == "NotificationShowMessage")
        body = next(m for m in pc.messages if m.get("type") == "NotificationShowMessage")["props"]["body"]
        assert "--dataset NAME=DIR" in body
        assert "validation error" not in body and "pydantic" not in body
        assert ws.dataset is None


def test_the_rollout_steps_back_while_planning_is_drawn(client):
    """While a fan is drawn, the rollout's labels (at the start, where every candidate begins) and its truth row
    (the top layer seen from above; the timeline's panel shows the truth) are hidden, and the fan's lines are
    drawn thicker than the frustums'; once the fan is forgotten (a new map), the rollout shows whole again."""
    ex = client.app_state.explorer
    with scene_view(client, "first-fan") as (pc, view, ws):
        with_goal(ex, ws)
        ex.set_waypoints(ws, [[float(ws.start[0]) + 0.8, float(ws.start[1])]])
        ex.workspace_rollout(ws)
        wait_for(lambda: ws.rollout_id is not None and view.frustums, 60)
        handle = view.client.scene.get_handle_by_name
        aside = ("/rollout/label_pred", "/rollout/label_truth", "/rollout/truth")
        assert all(handle(name).visible for name in aside)
        r = client.post("/api/planning/workspaces/first-fan/rank", json={"n": 4, "horizon": 4})
        assert r.status_code in (200, 202), r.text
        wait_for(lambda: handle("/fan/lines") is not None and not any(handle(name).visible for name in aside), 60)
        assert handle("/rollout/pred/0").visible                       # the imagined row stays
        assert handle("/fan/lines").thickness > handle("/rollout/pred/0").thickness
        first = ws.rollout_id
        ex.update_settings(ws, seed=2)
        ex.workspace_rollout(ws)                                       # drawn while the fan is: it stays back
        wait_for(lambda: ws.rollout_id != first and view.frustums and not view.sl_frame.disabled, 60)
        assert not any(handle(name).visible for name in aside)
        with view.lock:
            view.clear_planning()                                      # as a new map does
        assert all(handle(name).visible for name in aside)
