"""Dataset starts and replays (docs/explorer.md, What a person can do, item 1), A/B comparisons, the model card, over HTTP and in the
viser scene: a tiny world dataset (carries its maps: truth = oracle) and a map-less copy (truth = the
nearest recorded frame)."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

pytest.importorskip("viser")
from fastapi.testclient import TestClient  # noqa: E402

from polling import wait_for, wait_ready  # noqa: E402
from server.app import create_app  # noqa: E402
from server.schemas import DatasetRef  # noqa: E402
from server.settings import Settings  # noqa: E402

FAST = {"sampler": "ddim", "steps": 2, "seed": 5}


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    from nwm.worlds.dataset import make_dataset
    root = tmp_path_factory.mktemp("datasets")
    world = root / "world"
    make_dataset(world, families=("rooms",), n_maps=1, n_test_maps=1, trajectories_per_map=2, steps=16,
                 supersample=1, progress=False)
    plain = root / "plain"      # the same trajectories without their maps (like real data)
    plain.mkdir()
    for d in world.iterdir():
        if d.is_dir() and (d / "traj_data.pkl").is_file():
            shutil.copytree(d, plain / d.name)
    return {"world": str(world), "plain": str(plain)}


@pytest.fixture(scope="module")
def client(tmp_path_factory, datasets):
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path_factory.mktemp("ex")), default_sampler_steps=2,
                              datasets=datasets))
    with TestClient(app) as c:
        wait_ready(c)
        c.app_state = app.state
        yield c


def first_traj(client, name, split=None):
    params = {"split": split} if split else {}
    rows = client.get(f"/api/datasets/{name}/trajectories", params=params).json()["trajectories"]
    return rows[0]


def test_listing_and_frames(client):
    ds = {d["name"]: d for d in client.get("/api/datasets").json()["datasets"]}
    assert ds["world"]["has_maps"] and ds["world"]["splits"] == {"test": 2, "train": 2}
    assert not ds["plain"]["has_maps"] and ds["plain"]["splits"] == {"all": 4}
    row = first_traj(client, "world", "test")
    assert row["length"] == 16 and row["map"]["family"] == "rooms" and row["map"]["seed"] >= 1_000_000
    info = client.get(f"/api/datasets/world/trajectories/{row['name']}").json()
    assert len(info["poses"]) == 16 and info["truth"] == "oracle"
    png = client.get(f"/api/datasets/world/trajectories/{row['name']}/frames/3.png")
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
    # names are ids, never paths; unknown names and frames are 404/422 with a sentence
    assert client.get("/api/datasets/nope").status_code == 404
    assert client.get("/api/datasets/world/trajectories/..%2F..%2Fetc").status_code == 404
    assert client.get(f"/api/datasets/world/trajectories/{row['name']}/frames/99.png").status_code == 422
    assert client.get("/api/datasets/world/trajectories", params={"split": "nope"}).status_code == 404
    assert client.get("/api/datasets/world/trajectories", params={"limit": 10_000}).status_code == 422


def test_rollout_from_dataset_frame_truth_oracle_and_nearest(client):
    from nwm.data import actions as A
    ex = client.app_state.explorer
    for name, kind in (("world", "oracle"), ("plain", "nearest_recorded")):
        row = first_traj(client, name)
        body = {"dataset": {"name": name, "traj": row["name"], "t": 3},
                "actions": [[0.25, 0.0, 0.0], [0.25, 0.0, 0.1]], "settings": FAST, "wait": True}
        r = client.post("/api/rollouts", json=body)
        assert r.status_code == 200, r.text
        res = r.json()["result"]
        assert res["truth"]["kind"] == kind and len(res["metrics"]["psnr"]) == 2
        poses = np.asarray(client.get(f"/api/datasets/{name}/trajectories/{row['name']}").json()["poses"])
        assert np.allclose(res["start"], poses[3], atol=1e-6)        # the start is the recorded pose at t
        result = ex.engine.results.get(res["id"])
        ctx = ex.engine.datasets.context(DatasetRef(name=name, traj=row["name"], t=3), 4, 64)
        assert np.array_equal(result.context, ctx)                   # the context is the recorded frames
        if kind == "nearest_recorded":
            idx = res["truth"]["indices"]
            frames = ex.engine.datasets.frames(DatasetRef(name=name, traj=row["name"], t=0), idx, 64)
            assert np.array_equal(result.truth, frames)
            # nearest by pose: no recorded pose is closer than the chosen one
            q = A.compose(poses[3], np.array([0.5, 0.0, 0.1]))
            d = np.hypot(*(poses[:, :2] - q[:2]).T) + 0.5 * np.abs(A.wrap_angle(poses[:, 2] - q[2]))
            assert d[idx[1]] <= d.min() + 1e-6
    bad = {"dataset": {"name": "world", "traj": "../x", "t": 3}, "actions": [[0.25, 0, 0]], "wait": True}
    assert client.post("/api/rollouts", json=bad).status_code == 422
    bad["dataset"]["traj"] = "missing_traj"
    assert client.post("/api/rollouts", json=bad).status_code == 404
    two = {"dataset": {"name": "world", "traj": row["name"]}, "world": {"family": "rooms", "seed": 1},
           "actions": [[0.25, 0, 0]]}
    assert client.post("/api/rollouts", json=two).status_code == 422


def test_replay_recorded_trajectory_beside_real_frames(client):
    ex = client.app_state.explorer
    row = first_traj(client, "plain")
    r = client.post(f"/api/datasets/plain/trajectories/{row['name']}/replay",
                    json={"t": 3, "steps": 4, "settings": FAST, "wait": True})
    assert r.status_code == 200, r.text
    res = r.json()["result"]
    assert res["truth"]["kind"] == "recorded" and res["truth"]["indices"] == [4, 5, 6, 7]
    poses = np.asarray(client.get(f"/api/datasets/plain/trajectories/{row['name']}").json()["poses"])
    assert np.allclose(res["poses"], poses[4:8], atol=1e-4)          # the recorded motion, replayed
    result = ex.engine.results.get(res["id"])
    real = ex.engine.datasets.frames(DatasetRef(name="plain", traj=row["name"], t=0), [4, 5, 6, 7], 64)
    assert np.array_equal(result.truth, real)
    too_long = client.post(f"/api/datasets/plain/trajectories/{row['name']}/replay", json={"t": 10, "steps": 9})
    assert too_long.status_code == 422 and "at most" in too_long.json()["detail"]


def test_workspace_dataset_start_scene_and_replay(client):
    from viser_protocol import SUBPROTOCOL, ProtocolClient
    ex, scene = client.app_state.explorer, client.app_state.scene
    wid = "tab-dataset"
    with client.websocket_connect(f"/viser/ws/{wid}", subprotocols=[SUBPROTOCOL]) as sock:
        ProtocolClient(sock).handshake()
        view = wait_for(lambda: next((v for v in scene.views.values() if v.ws.id == wid), None))
        ws = ex.workspaces.get(wid)
        row = first_traj(client, "world", "test")
        r = client.put(f"/api/workspaces/{wid}/dataset-start", json={"name": "world", "traj": row["name"], "t": 2})
        assert r.status_code == 200, r.text
        st = r.json()
        assert st["dataset"] == {"name": "world", "traj": row["name"], "t": 2}
        assert st["world"] == {"family": row["map"]["family"], "seed": row["map"]["seed"]}   # its map is loaded
        wait_for(lambda: view.client.scene.get_handle_by_name("/dataset/frame") is not None)
        # the replay's truth row shows the recorded frames, whatever a drawn path is compared with: both named
        assert "oracle's render of its map for a drawn path, the recorded frames for a replay" in view.md_dataset.content
        assert view.client.scene.get_handle_by_name("/dataset/recorded") is not None
        job = client.post(f"/api/workspaces/{wid}/replay", params={"wait": True}, json={"steps": 3}).json()
        assert job["status"] == "done" and job["result"]["truth"]["kind"] == "recorded"
        wait_for(lambda: view.client.scene.get_handle_by_name("/rollout/truth/2") is not None)
        # from the scene's own GUI: a map-less dataset -> grid only, truth = nearest recorded frame
        plain = first_traj(client, "plain")
        view.dd_dataset.value = "plain"
        wait_for(lambda: plain["name"] in view.dd_traj.options)
        view.dd_traj.value = plain["name"]
        view.num_t.value = 3
        view.btn_dstart.value = True          # a click (runs the callback synchronously)
        wait_for(lambda: ws.dataset and ws.dataset.name == "plain")
        assert view.client.scene.get_handle_by_name("/map/walls") is None
        ex.set_waypoints(ws, [[float(ws.start[0]) + 1.0, float(ws.start[1])]])
        job = client.post(f"/api/workspaces/{wid}/rollout", params={"wait": True}).json()
        assert job["status"] == "done" and job["result"]["truth"]["kind"] == "nearest_recorded"
        ws.goal = np.asarray([float(ws.start[0]) + 1.0, float(ws.start[1]), 0.0])
        r = client.post(f"/api/planning/workspaces/{wid}/rank", json={"n": 4, "horizon": 4})
        assert r.status_code == 422 and "without one" in r.json()["detail"]   # no map: no goal view to plan toward
        assert client.delete(f"/api/workspaces/{wid}/dataset-start").json()["dataset"] is None
    assert client.put(f"/api/workspaces/{wid}/dataset-start", json={"name": "zzz", "traj": "a", "t": 0}).status_code == 404
    assert client.post("/api/workspaces/fresh-ws/replay", json={"steps": 2}).status_code == 409


def test_ab_two_sampler_settings_and_two_models(client):
    start = client.get("/api/worlds/rooms/3/start").json()
    body = {"world": {"family": "rooms", "seed": 3}, "start": start,
            "actions": [[0.25, 0.0, 0.0]] * 3,
            "a": {"settings": {"sampler": "ddim", "steps": 2}}, "b": {"settings": {"sampler": "ddpm", "steps": 3}},
            "wait": True}
    r = client.post("/api/ab", json=body)
    assert r.status_code == 200, r.text
    ab = r.json()["result"]
    assert ab["a"]["rollout"]["seed"] == ab["b"]["rollout"]["seed"]         # one shared seed
    assert ab["a"]["rollout"]["settings"]["sampler"] == "ddim" and ab["b"]["rollout"]["settings"]["sampler"] == "ddpm"
    assert len(ab["curves"]["psnr_a"]) == len(ab["curves"]["psnr_b"]) == len(ab["curves"]["psnr_a_vs_b"]) == 3
    assert "closer_to_truth" in ab["summary"]
    spacing = ab["a"]["rollout"]["settings"]["timestep_spacing"]  # the model's default, named in the label
    assert f"2 steps ({spacing})" in ab["a"]["label"] and f"3 steps ({spacing})" in ab["b"]["label"]
    assert client.get(f"/api/ab/{ab['id']}").json()["id"] == ab["id"]
    for side in ("a", "b"):
        assert client.get(ab[side]["rollout"]["images"]["pred"][0]).status_code == 200
    # a replay A/B on a dataset, and a model that is not there
    row = first_traj(client, "plain")
    rb = client.post("/api/ab", json={"dataset": {"name": "plain", "traj": row["name"], "t": 3}, "replay_steps": 2,
                                      "a": {"settings": {"steps": 2}}, "b": {"settings": {"steps": 4}}, "wait": True})
    assert rb.status_code == 200 and rb.json()["result"]["truth"]["kind"] == "recorded"
    bad = dict(body, b={"model": "no-such-model"})
    assert client.post("/api/ab", json=bad).status_code == 404
    assert client.post("/api/ab", json=dict(body, replay_steps=2)).status_code == 422
    assert client.get("/api/ab/ab-000000000000").status_code == 404


def test_forbidden_rects_and_circles_violations_and_planning(client):
    ex = client.app_state.explorer
    wid = "tab-zones"
    ws = ex.workspaces.get(wid)
    x, y = float(ws.start[0]), float(ws.start[1])
    ex.set_start(ws, (x, y, 0.0))
    ex.set_waypoints(ws, [[x + 2.0, y]])
    r = client.put(f"/api/planning/workspaces/{wid}/forbidden",
                   json={"zones": [{"xmin": x + 0.9, "ymin": y - 0.2, "xmax": x + 1.1, "ymax": y + 0.2},
                                   {"xmin": x + 0.3, "ymin": y - 0.2, "xmax": x + 0.45, "ymax": y + 0.2}],
                         "circles": [{"x": x + 1.75, "y": y, "radius": 0.1}]})
    assert r.status_code == 200 and r.json()["circles"] == [[x + 1.75, y, 0.1]]
    path = client.get(f"/api/workspaces/{wid}/path").json()
    # Steps of 0.25 m: a step violates when its segment enters a zone, as the planners' rules judge it.
    # 1: 0.25 -> 0.5 m crosses the thin rectangle with both ends outside; 3, 4: into and out of the rectangle
    # around 1.0 m; 6, 7: into and out of the circle at 1.75 m.
    assert path["violations"] == [1, 3, 4, 6, 7]
    bad = {"zones": [], "circles": [{"x": 0, "y": 0, "radius": -1}]}
    assert client.put(f"/api/planning/workspaces/{wid}/forbidden", json=bad).status_code == 422
    bad = {"zones": [], "circles": [{"x": float("nan"), "y": 0, "radius": 1}]}
    assert client.put(f"/api/planning/workspaces/{wid}/forbidden",
                      content=__import__("json").dumps(bad),
                      headers={"content-type": "application/json"}).status_code == 422
    if ex.planner is not None:
        from server.planning_host import PlanningHost
        cons = PlanningHost.constraints(None, ws.forbidden, ws.circles)
        assert {c.kind for c in cons} == {"forbidden_polygon", "forbidden_circle"}
    assert client.put(f"/api/planning/workspaces/{wid}/forbidden", json={"zones": [], "circles": []}).json()["circles"] == []


def test_model_card_and_switcher_listing(client):
    card = client.get("/api/models/current").json()
    assert card["name"] == "untrained-tiny" and "config" in card
    m = client.get("/api/models").json()
    assert m["current"] == "untrained-tiny" and all("loaded" in row for row in m["models"])
    assert client.get("/api/models/untrained-tiny/card").status_code == 200
    assert client.get("/api/models/..%2Fx/card").status_code in (404, 422)


def test_summarise_metrics_and_shipped_extra(tmp_path, monkeypatch):
    import json

    import server.model_host as mh
    rows = mh.summarise_metrics({"one_shot": {"k1": {"psnr": 20.5, "ssim": 0.61}}, "n": 500, "ok": True, "s": "x"})
    assert {"name": "one_shot.k1.psnr", "value": 20.5} in rows and {"name": "n", "value": 500.0} in rows
    assert all(r["name"] != "ok" for r in rows)
    import nwm.checkpoints as ck
    (tmp_path / "m1").mkdir()
    (tmp_path / "m1" / "metrics.json").write_text(json.dumps({"psnr": 21.0}))
    (tmp_path / "manifest.json").write_text(json.dumps({"default": "m1", "models": {"m1": {"metrics": "m1/metrics.json",
                                                        "components": {"world_model": {"config": {"model": "CDiT-Ti/2"}}}}}}))
    monkeypatch.setattr(ck, "MANIFEST", tmp_path / "manifest.json")
    monkeypatch.setattr(ck, "read_manifest", lambda manifest=tmp_path / "manifest.json": json.loads(manifest.read_text()))
    monkeypatch.setattr(ck, "shipped_names", lambda manifest=None: ["m1"])
    card = mh.card_of("m1")
    assert card["metrics"] == {"psnr": 21.0} and card["config"]["world_model"]["model"] == "CDiT-Ti/2"
    assert card["metrics_summary"] == [{"name": "psnr", "value": 21.0}]


def test_dataset_session_saves_and_replays_exactly(client):
    row = first_traj(client, "plain")
    res = client.post(f"/api/datasets/plain/trajectories/{row['name']}/replay",
                      json={"t": 4, "steps": 2, "settings": {**FAST, "seed": 9}, "wait": True}).json()["result"]
    saved = client.post("/api/sessions", json={"rollout_id": res["id"], "name": "dataset replay"})
    assert saved.status_code == 200, saved.text
    doc = saved.json()["session"]
    assert doc["dataset"]["name"] == "plain" and doc["dataset"]["replay"] is True and doc["world"] is None
    again = client.post(f"/api/sessions/{saved.json()['id']}/replay", params={"wait": True}).json()
    assert again["result"]["frames_sha256"] == res["frames_sha256"]
    assert again["result"]["truth"]["kind"] == "recorded"


def test_leaving_the_recorded_poses_of_a_mapless_dataset_is_flagged(client):
    """A dataset with no map has no truth off its recording: a path that leaves the recorded poses is flagged per
    frame and in words, one along them is not; the live drive says so per step."""
    from server.datasets import SUPPORT_RADIUS_STEPS
    row = first_traj(client, "plain")
    poses = np.asarray(client.get(f"/api/datasets/plain/trajectories/{row['name']}").json()["poses"])
    along = client.post(f"/api/datasets/plain/trajectories/{row['name']}/replay",
                        json={"t": 3, "steps": 4, "settings": FAST, "wait": True}).json()["result"]
    assert along["truth"]["kind"] == "recorded" and "off_support" not in along["truth"]
    # sideways, away from the recording: 1.5 m to the left of its start, then on
    body = {"dataset": {"name": "plain", "traj": row["name"], "t": 0},
            "actions": [[0.0, 0.5, 0.0]] * 3 + [[0.25, 0.0, 0.0]], "settings": FAST, "wait": True}
    res = client.post("/api/rollouts", json=body).json()["result"]
    truth = res["truth"]
    spacing = client.get("/api/datasets").json()["datasets"]
    radius = SUPPORT_RADIUS_STEPS * next(d for d in spacing if d["name"] == "plain")["metric_waypoint_spacing"]
    assert truth["support_radius_m"] == pytest.approx(radius, abs=1e-4)
    far = [i for i, d in enumerate(truth["distance"]) if d > radius]
    assert far and truth["off_support"] == far
    assert f"leaves the recorded poses at {len(far)} of 4 frames" in res["warning"]
    # a step on the recorded start pose is on the support
    near = {"dataset": {"name": "plain", "traj": row["name"], "t": 3},
            "actions": [(poses[4, :2] - poses[3, :2]).tolist() + [0.0]], "settings": FAST, "wait": True}
    res = client.post("/api/rollouts", json=near).json()["result"]
    assert res["truth"]["off_support"] == [] and "recorded poses" not in (res["warning"] or "")
    # the live drive, step by step
    wid = "tab-support"
    client.put(f"/api/workspaces/{wid}/dataset-start", json={"name": "plain", "traj": row["name"], "t": 0})
    client.post("/api/drive/start", json={"workspace": wid, "settings": FAST})
    steps = [client.post("/api/drive/step", json={"workspace": wid, "dx": 0.0, "dy": 0.25, "dyaw_deg": 0.0,
                                                     "time_shift": 1}).json() for _ in range(6)]
    assert not steps[0]["off_support"] and steps[-1]["off_support"]
    assert all(s["metrics"]["truth_distance"] > radius for s in steps if s["off_support"])
