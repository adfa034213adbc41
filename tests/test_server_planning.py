"""Planning through the API and the scene: rank policy samples (fan coloured by energy), CEM populations and
elites, constraints (presets, forbidden zones), candidate rollouts."""
from __future__ import annotations

import contextlib
import json

import numpy as np
import pytest

pytest.importorskip("viser")
pytest.importorskip("nwm.planning")
from fastapi.testclient import TestClient  # noqa: E402

from polling import wait_for  # noqa: E402
from test_page_contract import ranking_table_reads  # noqa: E402
from server.app import create_app  # noqa: E402
from server.settings import Settings  # noqa: E402
from viser_protocol import SUBPROTOCOL, ProtocolClient  # noqa: E402

FAST = {"sampler": "ddim", "steps": 2, "seed": 3}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path_factory.mktemp("pl")), default_sampler_steps=2))
    with TestClient(app) as c:
        wait_for(lambda: c.get("/api/ready").status_code == 200, 60)
        c.app_state = app.state
        yield c


@pytest.fixture(scope="module")
def start(client):
    return client.get("/api/worlds/yard/5/start").json()


def test_the_queue_is_told_one_prediction_per_time_skip(client, start):
    """A planning job's estimate (what its ETA starts from) counts the frames each candidate imagines: at time
    skip 8 a horizon of 8 is one prediction, not eight (the page showed 7.4 s for a 2 s ranking)."""
    from server.schemas import RankRequest
    ex = client.app_state.explorer
    goal = {"x": start["x"] + 1.0, "y": start["y"], "yaw": start["yaw"]}
    for skip, predictions in ((8, 1), (2, 4)):
        body = RankRequest(world={"family": "yard", "seed": 5}, start=start, goal=goal, n=8, horizon=8,
                           settings={**FAST, "time_skip": skip})
        job = ex.planner.submit("rank", body)
        assert job.estimate_s == pytest.approx(ex.engine.cost_s(predictions, FAST["steps"], 8, decoded=predictions))
        wait_for(lambda: job.status not in ("queued", "running"), 60)
        assert job.status == "done", job.error


def test_presets(client):
    names = {p["name"] for p in client.get("/api/planning/presets").json()["presets"]}
    assert {"forward_first", "left_right_first", "straight_then_forward", "no_left_turns"} <= names


def test_rank_16_toward_goal(client, start):
    goal = {"x": start["x"] + 1.5 * np.cos(start["yaw"]), "y": start["y"] + 1.5 * np.sin(start["yaw"]), "yaw": start["yaw"]}
    body = {"world": {"family": "yard", "seed": 5}, "start": start, "goal": goal, "n": 16, "horizon": 4,
            "settings": FAST, "wait": True}
    r = client.post("/api/planning/rank", json=body)
    assert r.status_code == 200, r.text
    res = r.json()["result"]
    assert len(res["candidates"]) == 16 and res["seed"] == 3
    assert res["settings"]["timestep_spacing"] == client.app_state.explorer.engine.wm.default_timestep_spacing
    # the planners' one policy source: the shipped NoMaD when present (else the flagged fallback)
    from nwm.planning.policy import DEFAULT_NOMAD
    assert res["policy"]["fallback"] is (not DEFAULT_NOMAD.is_file())
    assert res["note"].startswith(f"policy: {res['policy']['name']}")
    assert all(len(c["steps"]) == 4 for c in res["candidates"])  # a 4-step prefix of the policy's 8
    too_long = client.post("/api/planning/rank", json={**body, "horizon": 12, "wait": False})
    assert too_long.status_code == 422 and "proposes 8 steps" in too_long.json()["detail"]
    energies = [c["energy"] for c in res["candidates"]]
    assert all(e is not None for e in energies)
    assert res["candidates"][res["best"]]["energy"] == min(energies)
    from nwm.planning.navigation_rows import spearman   # is the energy telling the truth about this pool?
    errors = [np.hypot(c["poses"][-1][0] - goal["x"], c["poses"][-1][1] - goal["y"]) for c in res["candidates"]]
    np.testing.assert_allclose([c["goal_error_m"] for c in res["candidates"]], errors, atol=1e-3)
    assert res["energy_truth_spearman"] == pytest.approx(spearman(energies, errors), abs=1e-3)
    result_fields, candidate_fields = ranking_table_reads()   # what the page's ranking table shows
    assert result_fields <= res.keys() and all(candidate_fields <= c.keys() for c in res["candidates"])
    assert client.get(f"/api/planning/results/{res['id']}").json()["id"] == res["id"]
    # a hard forbidden zone over everything: all rejected, the least-violating one shown
    zone = {"xmin": start["x"] - 50, "ymin": start["y"] - 50, "xmax": start["x"] + 50, "ymax": start["y"] + 50}
    res2 = client.post("/api/planning/rank", json={**body, "forbidden": [zone]}).json()["result"]
    assert res2["all_rejected"] and "least-violating" in res2["message"]
    assert all(c["energy"] is None and not c["feasible"] and c["colour"] == [150, 150, 150] for c in res2["candidates"])
    # an action rule: no left turns holds on every sample
    res3 = client.post("/api/planning/rank", json={**body, "preset": "no_left_turns"}).json()["result"]
    assert all(s[2] <= 1e-6 for c in res3["candidates"] for s in c["steps"])
    bad = client.post("/api/planning/rank", json={**body, "preset": "fly"})
    assert bad.status_code == 422
    assert client.post("/api/planning/rank", json={**body, "n": 100000}).status_code == 422


def test_cem_defaults_search_the_policys_latent_space(client, start):
    goal = {"x": start["x"] + 1.0, "y": start["y"], "yaw": 0.0}
    body = {"world": {"family": "yard", "seed": 5}, "start": start, "goal": goal, "n": 6, "topk": 2,
            "iterations": 2, "repeats": 1, "horizon": 4, "settings": FAST, "wait": True}
    r = client.post("/api/planning/cem", json=body)
    assert r.status_code == 200, r.text
    res = r.json()["result"]
    assert res["policy"]["name"]  # the policy whose latent space was searched is named
    # every candidate of the last population, and the plan, is a policy sample (a 4-step prefix of its 8):
    # a sample carries no yaw of its own, each step turns to face its own displacement
    paths = [np.array(c["steps"]) for c in res["candidates"]] + [np.array(res["plan"]["steps"])]
    for steps in paths:
        assert steps.shape == (4, 3)
        np.testing.assert_allclose(steps[:, 2], np.arctan2(steps[:, 1], steps[:, 0]), atol=1e-4)
    assert res["plan"]["source"] == "mean"
    per_step = client.post("/api/planning/cem", json={**body, "parameterisation": "per_step"}).json()["result"]
    last = per_step["iterations"][-1]  # per step, the plan is the per-step mean of the last elites' steps
    elite_steps = np.array([per_step["candidates"][i]["steps"] for i in last["elites"]])
    np.testing.assert_allclose(np.array(per_step["plan"]["steps"]), elite_steps.mean(0), atol=1e-4)
    drawn = np.array([c["steps"] for c in per_step["candidates"]])  # its refit Gaussian leaves the policy
    assert np.abs(drawn[..., 2] - np.arctan2(drawn[..., 1], drawn[..., 0])).max() > 1e-3
    refused = client.post("/api/planning/cem", json={**body, "parameterisation": "official"})
    assert refused.status_code == 422 and "per_step" in refused.text


def test_cem(client, start):
    goal = {"x": start["x"] + 1.0, "y": start["y"], "yaw": 0.0}
    body = {"world": {"family": "yard", "seed": 5}, "start": start, "goal": goal, "n": 8, "topk": 2,
            "iterations": 2, "repeats": 1, "horizon": 4, "settings": FAST, "wait": True,
            "parameterisation": "official", "first": "gaussian"}
    r = client.post("/api/planning/cem", json=body)
    assert r.status_code == 200, r.text
    res = r.json()["result"]
    assert len(res["iterations"]) == 2 and len(res["iterations"][0]["elites"]) == 2
    assert len(res["energy_curve"]) == 2 and len(res["plan"]["steps"]) == 4
    assert all(c["goal_error_m"] >= 0 for c in res["candidates"]) and -1 <= res["energy_truth_spearman"] <= 1
    result_fields, candidate_fields = ranking_table_reads()   # the table sorts a population with no "order"
    assert result_fields - {"order"} <= res.keys() and all(candidate_fields <= c.keys() for c in res["candidates"])
    for curve, it in zip(res["energy_curve"], res["iterations"]):  # elites: the top-k of each population
        order = np.argsort(it["energies"], kind="stable")
        assert curve == it["best_energy"] == min(it["energies"]) and it["elites"] == order[:2].tolist()
    last = res["iterations"][-1]
    elite_steps = np.array([res["candidates"][i]["steps"] for i in last["elites"]])
    assert res["plan"]["source"] == "mean" and res["plan"]["feasible"]
    # the plan: the official parameterisation at the mean of the last elites' parameters, i.e. their mean
    # first-step displacement d, driven straight at |d| per step, heading atan2(d), and their mean final turn
    plan, d = np.array(res["plan"]["steps"]), elite_steps[:, 0, :2].mean(0)
    np.testing.assert_allclose(plan[0, :2], d, atol=1e-4)
    np.testing.assert_allclose(plan[0, 2], np.arctan2(d[1], d[0]), atol=1e-4)
    np.testing.assert_allclose(plan[1:, 0], np.linalg.norm(d), atol=1e-4)
    np.testing.assert_allclose(plan[-1, 2], elite_steps[:, -1, 2].mean(), atol=1e-4)


def test_planners_roll_out_with_the_requested_time_skip_and_feedback(client, start):
    goal = {"x": start["x"] + 1.0, "y": start["y"], "yaw": 0.0}
    body = {"world": {"family": "yard", "seed": 5}, "start": start, "goal": goal, "n": 4, "horizon": 4,
            "settings": {**FAST, "seed": 2}, "wait": True}
    plain = client.post("/api/planning/rank", json=body).json()["result"]
    skip = {**body, "settings": {**FAST, "seed": 2, "time_skip": 2, "feedback": "decode"}}
    skipped = client.post("/api/planning/rank", json=skip).json()["result"]
    assert skipped["settings"]["time_skip"] == 2 and skipped["settings"]["feedback"] == "decode"
    same_paths = [c["steps"] for c in skipped["candidates"]] == [c["steps"] for c in plain["candidates"]]
    assert same_paths and [c["energy"] for c in skipped["candidates"]] != [c["energy"] for c in plain["candidates"]]
    cem = client.post("/api/planning/cem", json={**skip, "n": 4, "topk": 2, "iterations": 1}).json()["result"]
    assert cem["settings"]["time_skip"] == 2 and len(cem["plan"]["steps"]) == 4
    assert client.post("/api/planning/rank", json={**skip, "horizon": 5}).status_code == 422  # not whole hops
    assert client.post("/api/planning/rank", json={**body, "settings": {"block": 2}}).status_code == 422


def test_workspace_rank_draws_fan_and_candidate_rollout(client):
    ex = client.app_state.explorer
    scene = client.app_state.scene
    with client.websocket_connect("/viser/ws/plan-tab", subprotocols=[SUBPROTOCOL]) as sock:
        ProtocolClient(sock).handshake()
        view = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == "plan-tab"), None))
        ws = view.ws
        ex.update_settings(ws, steps=2, seed=1)
        g = ws.start.copy()
        g[0] += 1.0
        client.patch("/api/workspaces/plan-tab", json={"goal": {"x": g[0], "y": g[1], "yaw": g[2]}})
        client.put("/api/planning/workspaces/plan-tab/forbidden",
                   json={"zones": [{"xmin": g[0] - 0.2, "ymin": g[1] - 0.2, "xmax": g[0] + 0.2, "ymax": g[1] + 0.2}]})
        assert view.client.scene.get_handle_by_name("/zones/0") is not None
        r = client.post("/api/planning/workspaces/plan-tab/rank", json={"n": 8, "horizon": 4})
        assert r.status_code in (200, 202), r.text
        wait_for(lambda: ws.rank_id is not None, 60)
        # the lines node comes after the last knob (draw_fan): wait for both, not the knob alone
        wait_for(lambda: view.client.scene.get_handle_by_name("/fan_ends/7") is not None
                 and view.client.scene.get_handle_by_name("/fan/lines") is not None)
        res = ex.planner.get(ws.rank_id).to_json()
        best = view.client.scene.get_handle_by_name("/fan/best")
        assert tuple(best.color) == (255, 215, 0)
        assert np.allclose(best.points[-1][:2], res["candidates"][res["best"]]["poses"][-1][:2], atol=1e-4)
        lines = view.client.scene.get_handle_by_name("/fan/lines")   # the other 7, one node
        assert len(lines.points) == 7 * len(res["candidates"][0]["poses"])
        colours = {tuple(c) for c in np.asarray(lines.colors).reshape(-1, 3)}
        assert len(colours) > 2    # coloured by energy
        assert {tuple(view.client.scene.get_handle_by_name(f"/fan_ends/{i}").color) for i in range(8)} == \
            colours | {(255, 215, 0)}
        r = client.post("/api/planning/workspaces/plan-tab/candidates/2/rollout")
        assert r.status_code in (200, 202)
        wait_for(lambda: ws.rollout_id is not None and view.client.scene.get_handle_by_name("/rollout/pred/3"), 60)


def test_workspace_planning_imagines_the_goal_frame_in_one_prediction_where_the_horizon_allows(client):
    ex = client.app_state.explorer
    wid = client.post("/api/workspaces").json()["id"]
    ws = ex.workspaces.get(wid)
    ex.update_settings(ws, steps=2, seed=1, time_skip=1)
    g = ws.start.copy()
    g[0] += 1.0
    client.patch(f"/api/workspaces/{wid}", json={"goal": {"x": g[0], "y": g[1], "yaw": g[2]}})
    ran = {}
    for body in ({"n": 2, "horizon": 8}, {"n": 2, "horizon": 6}, {"n": 2, "horizon": 8, "time_skip": 2}):
        before = ws.rank_id
        assert client.post(f"/api/planning/workspaces/{wid}/rank", json=body).status_code in (200, 202)
        wait_for(lambda: ws.rank_id not in (None, before), 60)
        ran[str(body)] = ex.planner.get(ws.rank_id).settings.time_skip
    assert list(ran.values()) == [8, 1, 2]  # 8 divides the horizon; 6 takes the workspace's 1; asked for 2
    assert ws.settings.time_skip == 1  # the workspace's own rollouts keep theirs


# --- the oracle as the planners' world model (issue 21: where the model's plan and the perfect model's part) --

# The poses a result gives are rounded to 1e-5 m, so views drawn there differ from the planner's by a hair
# (energies within 0.1 %); an untrained model's energies differ from the true views' by 4-8 %.
TRUE_RTOL = 5e-3


def _true_energies(client, world, final_poses, goal) -> np.ndarray:
    """The server's energy (the default similarity, no constraints) of each final pose, from the true renders:
    the true view there, through the autoencoder, against the true view of the goal."""
    from nwm.data import transforms as T
    from nwm.planning import Energy
    from server.sources import render_truth
    engine = client.app_state.explorer.engine
    views = render_truth(world["family"], world["seed"], np.asarray(final_poses), engine.image_size)
    goal_view = render_truth(world["family"], world["seed"], [[goal["x"], goal["y"], goal["yaw"]]], engine.image_size)
    energy = Energy(engine.wm, goal_image=T.images_to_tensor(goal_view))
    latents = engine.wm.encode(T.images_to_tensor(views))
    pred = latents if energy.similarity.space == "latent" else engine.wm.decode(latents)
    return -energy.similarity(pred, energy.goal).double().numpy()


def _energies(res) -> list:
    return [c["energy"] for c in res["candidates"]]


def test_oracle_ranking_scores_the_true_views(client, start):
    world = {"family": "yard", "seed": 5}
    goal = {"x": start["x"] + 1.0, "y": start["y"], "yaw": start["yaw"]}
    body = {"world": world, "start": start, "goal": goal, "n": 6, "horizon": 4, "settings": FAST, "wait": True}
    runs = {}
    for world_model in ("model", "oracle"):
        for steps in (2, 3):   # the same seed: the same policy samples, another denoising
            r = client.post("/api/planning/rank", json={**body, "world_model": world_model,
                                                         "settings": {**FAST, "steps": steps}})
            assert r.status_code == 200, r.text
            runs[world_model, steps] = r.json()["result"]
    oracle = runs["oracle", 2]
    assert oracle["world_model"] == "oracle" and runs["model", 2]["world_model"] == "model"
    assert "oracle" in oracle["message"]
    assert client.get(f"/api/planning/results/{oracle['id']}").json()["world_model"] == "oracle"
    assert [c["steps"] for c in oracle["candidates"]] == [c["steps"] for c in runs["model", 2]["candidates"]]
    # each energy is the true views' (a learned model's imagined frames would give others)
    np.testing.assert_allclose(_energies(oracle), _true_energies(client, world, [c["poses"][-1] for c in
                                                                                 oracle["candidates"]], goal),
                               rtol=TRUE_RTOL)
    # no sampling noise: the sampler's settings change nothing for the oracle, everything for the model
    assert _energies(runs["oracle", 3]) == _energies(oracle)
    assert _energies(runs["model", 3]) != _energies(runs["model", 2])
    for route in ("rank", "cem"):
        bad = client.post(f"/api/planning/{route}", json={**body, "world_model": "perfect"})
        assert bad.status_code == 422 and "world_model" in bad.text


def test_looking_around_scores_each_candidate_by_its_best_turned_true_view(client, start):
    world = {"family": "yard", "seed": 5}
    goal = {"x": start["x"] + 1.0, "y": start["y"], "yaw": start["yaw"] + 0.5}
    body = {"world": world, "start": start, "goal": goal, "n": 6, "horizon": 4, "settings": FAST, "wait": True,
            "world_model": "oracle"}
    straight = client.post("/api/planning/rank", json=body).json()["result"]
    around = client.post("/api/planning/rank", json={**body, "look_around": [0.5, -0.5, 0.5]}).json()["result"]
    assert straight["look_around"] == [0.0] and around["look_around"] == [0.0, 0.5, -0.5]
    assert [c["steps"] for c in around["candidates"]] == [c["steps"] for c in straight["candidates"]]
    by_steps = lambda result: {json.dumps(c["steps"]): c["energy"] for c in result["candidates"]}
    e_straight, e_around = by_steps(straight), by_steps(around)
    assert all(e_around[k] <= e_straight[k] + 1e-9 for k in e_straight)  # the straight view is among the looks
    assert any(e_around[k] < e_straight[k] - 1e-6 for k in e_straight)    # and a turned one is nearer the goal's
    nine_turns = [0.1 * k for k in range(1, 10)]  # with the straight view, ten looks
    for bad in ([4.0], [0.1] * 10, nine_turns):
        r = client.post("/api/planning/rank", json={**body, "look_around": bad})
        assert r.status_code == 422 and "look_around" in r.text


def test_oracle_cem_plans_on_the_true_views(client, start):
    world = {"family": "yard", "seed": 5}
    goal = {"x": start["x"] + 1.0, "y": start["y"], "yaw": start["yaw"]}
    body = {"world": world, "start": start, "goal": goal, "n": 6, "topk": 2, "iterations": 2, "horizon": 4,
            "world_model": "oracle", "wait": True}
    plans = [client.post("/api/planning/cem", json={**body, "settings": {**FAST, "steps": steps}}) for steps in (2, 3)]
    assert all(r.status_code == 200 for r in plans), plans[0].text
    first, second = (r.json()["result"] for r in plans)
    assert first["world_model"] == "oracle" and len(first["plan"]["steps"]) == 4
    np.testing.assert_allclose(_energies(first), _true_energies(client, world, [c["poses"][-1] for c in
                                                                                first["candidates"]], goal),
                               rtol=TRUE_RTOL)
    # the same seed draws the same populations, and the truth scores them alike: the same plan
    assert second["plan"]["steps"] == first["plan"]["steps"] and second["energy_curve"] == first["energy_curve"]


def test_page_and_scene_send_the_world_model_with_their_plans(client):
    from viser_protocol import gui_click_message
    from viser._messages import GuiUpdateMessage
    ex, scene, wid = client.app_state.explorer, client.app_state.scene, "plan-oracle"
    assert client.get("/api/options").json()["world_models"] == ["model", "oracle"]
    with client.websocket_connect(f"/viser/ws/{wid}", subprotocols=[SUBPROTOCOL]) as sock:
        pc = ProtocolClient(sock)
        pc.handshake()
        view = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == wid), None))
        ws = view.ws
        ex.update_settings(ws, steps=2, seed=1)
        g = ws.start.copy()
        g[0] += 1.0
        client.patch(f"/api/workspaces/{wid}", json={"goal": {"x": g[0], "y": g[1], "yaw": g[2]}})
        # the page's route
        route = f"/api/planning/workspaces/{wid}/rank"
        assert client.post(route, json={"n": 4, "horizon": 4, "world_model": "perfect"}).status_code == 422
        r = client.post(route, json={"n": 4, "horizon": 4, "world_model": "oracle"})
        assert r.status_code in (200, 202), r.text
        wait_for(lambda: ws.rank_id is not None, 60)
        assert ex.planner.get(ws.rank_id).out.world_model == "oracle"
        # the scene's Plan tab: choose the model in its dropdown, then plan with CEM
        labelled = lambda kind, label: lambda m: m.get("type") == kind and m["props"]["label"] == label
        pc.read_until(labelled("GuiButtonMessage", "Plan (CEM)"))
        dropdown = next(filter(labelled("GuiDropdownMessage", "World model"), pc.messages))
        assert list(dropdown["props"]["options"]) == ["model", "oracle"]
        pc.send(GuiUpdateMessage(uuid=dropdown["uuid"], updates={"value": "oracle"}))
        pc.send(gui_click_message(next(filter(labelled("GuiButtonMessage", "Plan (CEM)"), pc.messages))["uuid"]))
        wait_for(lambda: ws.plan_id is not None, 120)
        assert ex.planner.get(ws.plan_id).out.world_model == "oracle"
        wait_for(lambda: "CEM:" in view.md_plan.content and "oracle" in view.md_plan.content)  # drawn, and says so



@contextlib.contextmanager
def ranked(client, wid: str):
    """(the scene view, its workspace) of a viser client on ``wid``, with a drawn path and a ranking of 4."""
    ex, scene = client.app_state.explorer, client.app_state.scene
    with client.websocket_connect(f"/viser/ws/{wid}", subprotocols=[SUBPROTOCOL]) as sock:
        ProtocolClient(sock).handshake()
        view = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == wid), None))
        ws = view.ws
        ex.update_settings(ws, steps=2, seed=1)
        ex.set_waypoints(ws, [[float(ws.start[0]) + 0.6, float(ws.start[1]) + 0.3]])
        ex.set_goal(ws, ws.start + np.array([1.0, 0.0, 0.0]))
        assert client.post(f"/api/planning/workspaces/{wid}/rank", json={"n": 4, "horizon": 4}).status_code in (200, 202)
        wait_for(lambda: ws.rank_id is not None, 60)
        wait_for(lambda: view.client.scene.get_handle_by_name("/fan_ends/3") is not None)
        yield view, ws


def test_a_candidate_rolls_out_beside_the_drawn_path_and_is_offered_as_one(client):
    """A candidate's rollout leaves the drawn path alone; making it the path is a request of its own."""
    ex = client.app_state.explorer
    with ranked(client, "cand-path") as (view, ws):
        drawn, pid = list(ws.waypoints), ws.rank_id
        cands = ex.planner.get(pid).to_json()["candidates"]
        r = client.post(f"/api/planning/workspaces/cand-path/candidates/1/rollout?plan_id={pid}")
        assert r.status_code in (200, 202), r.text
        wait_for(lambda: ws.rollout_id is not None, 60)
        assert ws.waypoints == drawn                                  # kept, not replaced
        assert np.allclose(ex.engine.results.get(ws.rollout_id).spec.steps, cands[1]["steps"], atol=1e-5)
        r = client.post("/api/planning/workspaces/cand-path/candidate-path", json={"plan_id": pid, "index": 1})
        assert r.status_code == 200, r.text
        assert np.allclose(r.json()["waypoints"], np.asarray(cands[1]["poses"])[:, :2], atol=1e-4)
        bad = client.post("/api/planning/workspaces/cand-path/candidate-path", json={"plan_id": pid, "index": 7})
        assert bad.status_code == 404 and "no candidate #7" in bad.json()["detail"]


def test_the_selected_candidate_is_ringed_in_the_scene_until_the_map_changes(client):
    """The candidate the page's ranking table selects is drawn amber in the scene's fan, as in the table; a
    new map forgets the fan, the ring and their text."""
    ex = client.app_state.explorer
    with ranked(client, "cand-select") as (view, ws):
        pid = ws.rank_id
        cands = ex.planner.get(pid).to_json()["candidates"]
        r = client.put("/api/planning/workspaces/cand-select/selected", json={"plan_id": pid, "index": 2})
        assert r.status_code == 200 and r.json() == {"plan_id": pid, "index": 2}
        ring = wait_for(lambda: view.client.scene.get_handle_by_name("/fan_selected/end"))
        assert np.allclose(ring.position[:2], cands[2]["poses"][-1][:2], atol=1e-4)
        assert tuple(view.client.scene.get_handle_by_name("/fan_selected/path").color) == (245, 158, 11)
        assert "#2" in view.md_plan.content
        put = lambda body: client.put("/api/planning/workspaces/cand-select/selected", json=body).status_code
        assert put({"plan_id": "p-000000000000", "index": 2}) == 404   # not this workspace's result
        assert put({"plan_id": pid, "index": 9}) == 404 and put({"plan_id": pid, "index": 999}) == 422
        client.patch("/api/workspaces/cand-select", json={"world": {"family": ws.family, "seed": int(ws.seed) + 1}})
        wait_for(lambda: view.client.scene.get_handle_by_name("/fan/lines") is None)
        assert view.client.scene.get_handle_by_name("/fan_selected/end") is None
        assert "Set a goal" in view.md_plan.content
