"""Closed-loop navigation over the API (server.navigation_host): a job that drives from the workspace's start to
its goal, each plan a workspace event, its record typed; bad input (no goal, a goal inside a wall or off the
map, a start inside a solid) answered 422 in words, nothing queued and nothing changed."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from polling import wait_for  # noqa: E402

WORLD = {"family": "rooms", "seed": 1070000}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    from server.app import create_app
    from server.settings import Settings
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path_factory.mktemp("nav")), default_sampler_steps=2,
                              viser=False))
    with TestClient(app) as c:
        wait_for(lambda: c.get("/api/ready").status_code == 200, 60)
        c.ex = app.state.explorer
        yield c


def far_pair(world_map, seed=0):
    rng = np.random.default_rng(seed)
    while True:
        a, b = world_map.sample_free_poses(2, rng, clearance=0.6)
        if 3.0 < np.linalg.norm(a[:2] - b[:2]) < 5.0:
            return a, b


def pose(p) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "yaw": float(p[2])}


def test_a_navigation_drives_to_the_goal_and_tells_each_step(client):
    from nwm.worlds import ROBOT_RADIUS, make_map
    world_map = make_map(WORLD["family"], WORLD["seed"])
    start, goal = far_pair(world_map)
    wid = "nav-ok"
    client.patch(f"/api/workspaces/{wid}", json={"world": WORLD, "start": pose(start), "goal": pose(goal)})
    r = client.post(f"/api/navigation/workspaces/{wid}", json={"planner": "nomad", "execute": 4})
    assert r.status_code == 202 and r.json()["kind"] == "navigate"
    ws = client.ex.workspaces.get(wid)
    done = wait_for(lambda: next((e for e in list(ws.events) if e["type"] in ("navigate_done", "navigate_failed")),
                                 None), 120, "the navigation's end")
    assert done["type"] == "navigate_done", done
    events = [e for e in ws.events if e["type"].startswith("navigate_")]
    started, steps = events[0], [e for e in events if e["type"] == "navigate_step"]
    assert started["type"] == "navigate_started" and len(started["route_images"]) == len(started["route"])
    assert steps and all(s["seen"].startswith("data:image/png;base64,") and s["imagined"] is None for s in steps)
    record = client.get(f"/api/navigation/results/{done['id']}").json()
    assert record["n_plans"] == len(steps) and len(record["poses"]) == record["steps"] + 1
    assert record["success"] == (record["final_error_m"] <= 1.0) == done["success"]
    assert world_map.is_free(np.asarray(record["poses"])[:, :2], ROBOT_RADIUS - 1e-6).all()   # never in a wall
    assert client.get("/api/navigation/results/n-000000000000").status_code == 404


@pytest.mark.parametrize("where, why", [("none", "Set a goal first"), ("wall", "the goal"),
                                        ("off", "inside a wall or off the map"), ("start", "the start")])
def test_a_goal_nowhere_reachable_is_refused_in_words(client, where, why):
    from nwm.worlds import make_map
    world_map = make_map(WORLD["family"], WORLD["seed"])
    start, free_goal = far_pair(world_map, seed=1)
    x0, y0, x1, y1 = world_map.solids[0]
    in_wall = ((x0 + x1) / 2, (y0 + y1) / 2, 0.0)
    goal = {"none": None, "wall": pose(in_wall), "start": pose(free_goal),
            "off": pose((world_map.bounds[2] + 5.0, world_map.bounds[3] + 5.0, 0.0))}[where]
    wid = f"nav-{where}"
    client.patch(f"/api/workspaces/{wid}", json={"world": WORLD, "start": pose(start)})
    if where == "start":   # the workspace refuses such a start itself; one restored from elsewhere meets the loop's check
        r = client.patch(f"/api/workspaces/{wid}", json={"start": pose(in_wall)})
        assert r.status_code == 422 and "inside a wall" in r.json()["detail"]
        client.ex.workspaces.get(wid).start = np.asarray(in_wall, np.float64)
    if goal is not None:
        client.patch(f"/api/workspaces/{wid}", json={"goal": goal})
    before = client.get(f"/api/workspaces/{wid}").json()
    submitted = client.ex.queue.stats["submitted"]
    r = client.post(f"/api/navigation/workspaces/{wid}", json={"planner": "nwm_rank"})
    assert r.status_code == 422 and why in r.json()["detail"], r.json()
    assert client.ex.queue.stats["submitted"] == submitted                  # nothing queued
    after = client.get(f"/api/workspaces/{wid}").json()
    assert {k: after[k] for k in ("start", "goal", "waypoints")} == {k: before[k] for k in ("start", "goal", "waypoints")}


def test_a_navigation_request_keeps_to_its_bounds(client):
    for body in ({"planner": "teleport"}, {"n": 1}, {"route_spacing": 0.0}, {"execute": 9}, {"extra": 1}):
        assert client.post("/api/navigation/workspaces/nav-ok", json=body).status_code == 422, body


def test_the_scene_draws_the_route_and_the_path_driven(tmp_path):
    """A viser client of the workspace draws a navigation's route and path as its events arrive."""
    from types import SimpleNamespace

    from server.scene.tab_plan import PlanTab
    added = []
    scene = SimpleNamespace(remove_by_name=lambda name: added.append(("remove", name)),
                            add_point_cloud=lambda name, *a, **k: added.append(("points", name)),
                            add_line_segments=lambda name, segs, *a, **k: added.append(("lines", name, len(segs))),
                            add_icosphere=lambda name, *a, **k: added.append(("bump", name)))
    tab = SimpleNamespace(client=SimpleNamespace(scene=scene), md_plan=SimpleNamespace(content=""), navigation=None)
    route = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]
    PlanTab.on_navigate_started(tab, {"route": route, "planner": "nomad", "route_m": 2.0})
    PlanTab.on_navigate_step(tab, {"at": [0.0, 0.0, 0.0], "executed": [[0.25, 0, 0], [0.5, 0, 0]],
                                   "collided": [False, True], "index": 0, "subgoal": 1, "steps": 2, "budget": 24,
                                   "collisions": 1})
    assert ("lines", "/navigate/path", 2) in added and ("bump", "/navigate/bumps/0") in added
    assert "plan 1, subgoal 1 of 2" in tab.md_plan.content
