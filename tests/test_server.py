"""Server tests: every router, bad input -> 4xx (never 500), queue full -> 503 + Retry-After,
cancellation, cache reuse, seed echo, session replay exactness, export, drive, workspaces, viser proxy."""
from __future__ import annotations

import base64
import io
import json
import re
import threading
import time

import numpy as np
import pytest

pytest.importorskip("viser")
from fastapi.testclient import TestClient  # noqa: E402

from polling import wait_ready  # noqa: E402
from server.app import create_app  # noqa: E402
from server.settings import Settings  # noqa: E402

FAST = {"sampler": "ddim", "steps": 2}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    data = tmp_path_factory.mktemp("explorer")
    app = create_app(Settings(untrained=True, data_dir=str(data), queue_size=4, retry_after_s=7,
                              default_sampler_steps=2))
    with TestClient(app) as c:
        wait_ready(c)
        c.app_state = app.state
        yield c


@pytest.fixture(scope="module")
def start(client):
    return client.get("/api/worlds/rooms/3/start").json()


def rollout_body(start, **kw):
    body = {"world": {"family": "rooms", "seed": 3}, "start": start,
            "actions": [[0.25, 0.0, 0.0], [0.25, 0.0, 0.1], [0.25, 0.05, 0.0]],
            "settings": {**FAST, "seed": 11}, "wait": True}
    body.update(kw)
    return body


# ---------------------------------------------------------------------------------------------- health
def test_health_ready_openapi(client):
    assert client.get("/api/health").json()["status"] == "ok"
    ready = client.get("/api/ready").json()
    assert ready["ready"] and ready["model"] == "untrained-tiny" and ready["viser"]
    spec = client.get("/openapi.json").json()
    assert "/api/rollouts" in spec["paths"] and "/api/jobs/{job_id}/events" in spec["paths"]
    card = client.get("/api/models/current").json()
    assert card["trained"] is False and "UNTRAINED" in card["warning"]
    assert any(m["name"] == "untrained-tiny" for m in client.get("/api/models").json()["models"])


def test_index_and_static(client):
    r = client.get("/")
    assert r.status_code == 200 and "NWM Explorer" in r.text
    assert client.get("/static/app.js").status_code == 200
    icon = re.search(r'<link rel="icon" href="([^"]+)"', r.text)   # a tab that shows whose page it is
    assert icon and client.get(icon.group(1)).headers["content-type"].startswith("image/svg")


# ---------------------------------------------------------------------------------------------- worlds
def test_worlds(client, start):
    w = client.get("/api/worlds").json()
    assert w["families"] == ["rooms", "yard", "maze"] and w["metric_waypoint_spacing"] == 0.25
    m = client.get("/api/worlds/maze/1000001").json()
    assert m["split"] == "heldout" and len(m["segments"]) > 0
    png = client.get("/api/worlds/rooms/3/minimap.png")
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
    v = client.get("/api/worlds/rooms/3/view.png", params={"x": start["x"], "y": start["y"], "yaw": start["yaw"]})
    assert v.content[:4] == b"\x89PNG"
    t = client.post("/api/worlds/truth", json={"world": {"family": "rooms", "seed": 3},
                                               "poses": [[start["x"], start["y"], 0.0]] * 2})
    assert len(t.json()["frames"]) == 2
    p = client.post("/api/paths/resample", json={"start": start, "waypoints": [[start["x"] + 1.0, start["y"]]]}).json()
    assert len(p["steps"]) == 4 and len(p["actions"]) == 4
    assert np.allclose(np.linalg.norm(np.asarray(p["steps"])[1:, :2], axis=1), 0.25, atol=1e-6)


def test_path_resampling_matches_actions_module():
    from nwm.data import actions as A
    from server.paths import polyline_to_steps
    start = np.array([1.0, 2.0, 0.3])
    steps, poses = polyline_to_steps(start, [[3.0, 2.0], [3.0, 4.0]], 0.25, 1.0, 64)
    assert len(steps) == 16
    assert np.allclose(A.integrate(start, steps), poses, atol=1e-9)
    assert np.allclose(poses[-1, :2], [3.0, 4.0], atol=1e-9) and np.isclose(poses[-1, 2], np.pi / 2)
    steps2, _ = polyline_to_steps(start, [[3.0, 2.0], [3.0, 4.0]], 0.25, 2.0, 64, multiple_of=3)
    assert len(steps2) == 6


# ---------------------------------------------------------------------------------------------- rollouts
def test_rollout_seed_echo_cache_images(client, start):
    r = client.post("/api/rollouts", json=rollout_body(start))
    assert r.status_code == 200, r.text
    res = r.json()["result"]
    assert res["seed"] == 11 and res["n_predictions"] == 3 and len(res["metrics"]["psnr"]) == 3
    assert len(res["actions"]) == 3 and len(res["actions"][0]["action"]) == 3
    assert res["cached"] is False
    again = client.post("/api/rollouts", json=rollout_body(start)).json()
    assert again["cached"] is True and again["result"]["frames_sha256"] == res["frames_sha256"]
    for kind in ("pred", "truth", "diff", "context"):
        img = client.get(res["images"][kind][0])
        assert img.status_code == 200 and img.content[:4] == b"\x89PNG"
    assert client.get(f"/api/rollouts/{res['id']}/images/pred/99.png").status_code == 404
    assert client.get(f"/api/rollouts/{res['id']}/images/bogus/0.png").status_code == 404
    assert client.get(f"/api/rollouts/{res['id']}").json()["id"] == res["id"]
    inline = client.get(f"/api/rollouts/{res['id']}?inline=true").json()["images"]
    for kind in ("pred", "truth", "diff", "context"):   # the same PNGs, in the one response
        assert len(inline[kind]) == len(res["images"][kind])
        for uri, url in zip(inline[kind], res["images"][kind]):
            prefix, data = uri.split(",", 1)
            assert prefix == "data:image/png;base64" and base64.b64decode(data) == client.get(url).content

    unseeded = rollout_body(start, settings=FAST)
    a = client.post("/api/rollouts", json=unseeded).json()
    b = client.post("/api/rollouts", json=unseeded).json()
    assert a["cached"] is False and b["cached"] is False and a["result"]["seed"] != b["result"]["seed"]
    reseeded = rollout_body(start, settings={**FAST, "seed": a["result"]["seed"]})  # the echoed seed replays it
    replay = client.post("/api/rollouts", json=reseeded).json()
    assert replay["result"]["frames_sha256"] == a["result"]["frames_sha256"] != b["result"]["frames_sha256"]


def test_rollout_waypoints_samples_time_skip(client, start):
    body = rollout_body(start, actions=None, waypoints=[[start["x"] + 0.6, start["y"] + 0.6]],
                        settings={**FAST, "seed": 3, "samples": 2, "time_skip": 2})
    r = client.post("/api/rollouts", json=body)
    assert r.status_code == 200, r.text
    res = r.json()["result"]
    assert res["samples"] == 2 and len(res["metrics"]["spread"]) == res["n_predictions"] == res["n_steps"] // 2


def test_rollout_block_predicts_several_steps_per_hop_and_paths_are_cut_to_whole_hops(client, start, monkeypatch):
    wm = client.app_state.explorer.engine.wm
    blocks, rollout = [], wm.rollout
    monkeypatch.setattr(wm, "rollout", lambda *a, **kw: blocks.append(kw["block"]) or rollout(*a, **kw))
    actions = [[0.25, 0.0, 0.05]] * 4
    per_step = client.post("/api/rollouts", json=rollout_body(start, actions=actions)).json()["result"]
    body = rollout_body(start, actions=actions, settings={**FAST, "seed": 11, "block": 2})
    blocked = client.post("/api/rollouts", json=body).json()["result"]
    assert blocks == [1, 2]  # the hops themselves are tested on the world model (test_world_model)
    assert blocked["settings"]["block"] == 2 and blocked["n_predictions"] == per_step["n_predictions"] == 4
    assert blocked["poses"] == per_step["poses"] and blocked["id"] != per_step["id"]
    assert "Time shifts beyond training" not in (blocked["warning"] or "")

    r = client.post("/api/rollouts", json=rollout_body(start, settings={**FAST, "block": 2}))  # 3 predictions
    assert r.status_code == 422 and "block 2 must divide the number of predictions (3)" in r.json()["detail"]
    far = {**FAST, "seed": 1, "block": 4, "time_skip": 16}  # 64 frames ahead: the most the model was trained on
    r = client.post("/api/rollouts", json=rollout_body(start, actions=[[0.25, 0.0, 0.0]] * 64, settings=far))
    assert r.status_code == 200 and "Time shifts beyond training" not in (r.json()["result"]["warning"] or "")
    wid = client.post("/api/workspaces").json()["id"]
    r = client.patch(f"/api/workspaces/{wid}", json={"world": {"family": "rooms", "seed": 3}, "start": start,
                                                     "waypoints": [[start["x"] + 1.2, start["y"] + 1.2]],
                                                     "settings": {**FAST, "block": 4}})
    assert r.status_code == 200, r.text
    preview = client.get(f"/api/workspaces/{wid}/path").json()
    resampled = client.post("/api/paths/resample", json={"start": start, "block": 4,
                                                         "waypoints": [[start["x"] + 1.2, start["y"] + 1.2]]}).json()
    assert resampled["steps"] == preview["steps"]  # the same whole hops through the stateless endpoint
    assert preview["predictions"] > 0 and preview["predictions"] % 4 == 0 and len(preview["steps"]) % 4 == 0


def test_rollouts_beyond_the_trained_time_shifts_say_so(client, start):
    wm = client.app_state.explorer.engine.wm
    trained, wm.max_time_shift = wm.max_time_shift, 1
    try:
        res = client.post("/api/rollouts", json=rollout_body(start, actions=[[0.25, 0.0, 0.0]] * 4,
                                                             settings={**FAST, "seed": 2, "block": 2})).json()["result"]
    finally:
        wm.max_time_shift = trained
    assert "up to 2 frames ahead" in res["warning"] and "trained on at most 1" in res["warning"]
    assert "UNTRAINED" in res["warning"]  # the model card's own warning stays


def test_rollout_async_job_and_sse(client, start):
    body = rollout_body(start, wait=False, settings={**FAST, "seed": 999})
    r = client.post("/api/rollouts", json=body)
    assert r.status_code in (200, 202)
    job_id = r.json()["id"]
    assert "eta_s" in r.json() and "position" in r.json()
    types = []
    with client.stream("GET", f"/api/jobs/{job_id}/events") as s:
        for line in s.iter_lines():
            if line.startswith("event: "):
                types.append(line[7:])
                if line == "event: result":
                    break
    assert "progress" in types and types[-1] == "result"
    assert client.get(f"/api/jobs/{job_id}").json()["status"] == "done"


def test_queue_full_503_and_cancel(client, start):
    queue = client.app_state.explorer.queue
    gate = threading.Event()
    blocker = queue.submit("test-block", lambda ctx: gate.wait(30))
    try:
        while blocker.status != "running":
            time.sleep(0.01)
        fillers = [queue.submit("test-fill", lambda ctx: None) for _ in range(queue.capacity - 1)]
        r = client.post("/api/rollouts", json=rollout_body(start, wait=False, settings={**FAST, "seed": 1234}))
        assert r.status_code == 202   # the last free place
        queued = r.json()["id"]
        assert r.json()["position"] == queue.capacity and r.json()["eta_s"] > 0
        full = client.post("/api/rollouts", json=rollout_body(start, wait=False, settings={**FAST, "seed": 4321}))
        assert full.status_code == 503 and full.headers["retry-after"] == "7" and "full" in full.json()["detail"]
        c = client.delete(f"/api/jobs/{queued}").json()
        assert c["cancelled"] and client.get(f"/api/jobs/{queued}").json()["status"] == "cancelled"
        for f in fillers:
            queue.cancel(f.id)
    finally:
        gate.set()
    blocker.wait(10)

    # cancel a running job: it stops at its next progress report
    def slow(ctx):
        for i in range(1000):
            time.sleep(0.01)
            ctx.progress(i, 1000)
    job = queue.submit("test-slow", slow)
    while job.status != "running":
        time.sleep(0.01)
    assert client.delete(f"/api/jobs/{job.id}").json()["cancelled"]
    assert job.wait(5) and job.status == "cancelled"

    # a job that raises leaves the worker healthy; one past its deadline times out
    bad = queue.submit("test-raise", lambda ctx: 1 / 0)
    bad.wait(5)
    assert bad.status == "error" and "ZeroDivisionError" in bad.error
    late = queue.submit("test-late", lambda ctx: (time.sleep(0.3), ctx.check()), timeout_s=0.1)
    late.wait(5)
    assert late.status == "timeout"
    assert client.get("/api/ready").status_code == 200


# ---------------------------------------------------------------------------------------------- bad input
BAD_JSON = [
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": NaN, "y": 0}, "actions": [[0.25,0,0]]}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 1e999, "y": 0}, "actions": [[0.25,0,0]]}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": -Infinity, "y": 0}, "actions": [[0.25,0,0]]}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 0, "y": 0}, "actions": [[NaN,0,0]]}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 1e6, "y": 0}, "actions": [[0.25,0,0]]}',
    b'{"world": {"family": "castle", "seed": 3}, "start": {"x": 0, "y": 0}, "actions": [[0.25,0,0]]}',
    b'{"world": {"family": "rooms", "seed": 99999999}, "start": {"x": 0, "y": 0}, "actions": [[0.25,0,0]]}',
    b'{"world": {"family": "rooms", "seed": "abc"}, "start": {"x": 0, "y": 0}, "actions": [[0.25,0,0]]}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": "here", "actions": [[0.25,0,0]]}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 0, "y": 0}, "actions": [[0.25,0]]}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 0, "y": 0}, "actions": [[9,0,0]]}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 0, "y": 0}, "actions": []}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 0, "y": 0}}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 0, "y": 0}, "actions": [[0.25,0,0]], "settings": {"sampler": "euler"}}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 0, "y": 0}, "actions": [[0.25,0,0]], "settings": {"steps": 100000}}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 0, "y": 0}, "actions": [[0.25,0,0]], "settings": {"samples": 64}}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 0, "y": 0}, "actions": [[0.25,0,0],[0.25,0,0],[0.25,0,0]], "settings": {"time_skip": 2}}',
    b'{"world": {"family": "rooms", "seed": 3}, "start": {"x": 0, "y": 0}, "actions": [[0.25,0,0]], "bogus": 1}',
    b'{"upload_id": "up-nothere", "start": {"x": 0, "y": 0}, "actions": [[0.25,0,0]], "wait": true}',
    b'[1, 2, 3]',
    b'not json at all',
    b'',
]


@pytest.mark.parametrize("raw", BAD_JSON)
def test_bad_rollout_bodies_are_4xx(client, raw):
    r = client.post("/api/rollouts", content=raw, headers={"content-type": "application/json"})
    assert 400 <= r.status_code < 500, (r.status_code, r.text)
    assert isinstance(r.json()["detail"], str) and r.json()["detail"]


def test_huge_arrays_and_bodies(client, start):
    body = rollout_body(start, actions=[[0.25, 0, 0]] * 10_000)
    r = client.post("/api/rollouts", json=body)
    assert r.status_code == 422
    r = client.post("/api/rollouts", json=rollout_body(start, actions=[[0.25, 0, 0]] * 200))
    assert r.status_code == 422 and "allows" in r.json()["detail"]
    big = b"{" + b" " * (5 << 20) + b"}"
    assert client.post("/api/rollouts", content=big, headers={"content-type": "application/json"}).status_code == 413


def test_bad_paths_and_names(client):
    cases = [
        ("GET", "/api/worlds/castle/3"), ("GET", "/api/worlds/rooms/-1"), ("GET", "/api/worlds/rooms/5000000"),
        ("GET", "/api/worlds/rooms/3/view.png?x=nan&y=0"), ("GET", "/api/worlds/rooms/3/view.png?x=inf&y=0"),
        ("GET", "/api/worlds/rooms/3/minimap.png?size=100000"),
        ("GET", "/api/rollouts/..%2F..%2Fetc%2Fpasswd"), ("GET", "/api/rollouts/r-000000000000"),
        ("GET", "/api/sessions/..%2F..%2Fetc%2Fpasswd"), ("GET", "/api/sessions/s-000000000000"),
        ("GET", "/api/sessions/passwd"), ("GET", "/api/exports/..%2Fserver.log"), ("GET", "/api/exports/x.gif"),
        ("GET", "/api/jobs/nope"), ("DELETE", "/api/jobs/nope"), ("GET", "/api/workspaces/bad%20id"),
        ("GET", "/viser/..%2F..%2Fsecret"), ("GET", "/api/planning/results/nope"),
    ]
    for method, url in cases:
        r = client.request(method, url)
        assert 400 <= r.status_code < 500, (url, r.status_code, r.text)
    for name in ("../../etc/passwd", "a/b", "no-such-model", ""):
        r = client.post("/api/models/select", json={"name": name})
        assert 400 <= r.status_code < 500, (name, r.status_code)


def test_uploads(client, start):
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (48, 80, 3), dtype=np.uint8)).save(buf, "PNG")
    r = client.post("/api/uploads", content=buf.getvalue(), headers={"content-type": "image/png"})
    assert r.status_code == 200 and "out of the training distribution" in r.json()["warning"]
    uid = r.json()["upload_id"]
    body = {"upload_id": uid, "start": {"x": 0, "y": 0, "yaw": 0}, "actions": [[0.25, 0, 0]] * 2,
            "settings": {**FAST, "seed": 1}, "wait": True}
    res = client.post("/api/rollouts", json=body).json()["result"]
    assert "truth" not in res["images"] and res["warning"].startswith("Unknown environment")
    assert client.post("/api/uploads", content=b"hello, not an image").status_code == 415
    assert client.post("/api/uploads", content=b"").status_code == 400
    assert client.post("/api/uploads", content=b"\x89PNG" + b"0" * (5 << 20)).status_code == 413
    bomb = io.BytesIO()
    Image.new("RGB", (6000, 6000)).save(bomb, "PNG")   # 36 Mpx, small file
    assert client.post("/api/uploads", content=bomb.getvalue()).status_code == 413


# ---------------------------------------------------------------------------------------------- sessions/export
def test_timestep_spacing_defaults_to_the_models_and_sessions_record_the_one_used(client, start):
    default = client.app_state.explorer.engine.wm.default_timestep_spacing
    other = {"leading": "trailing", "trailing": "leading"}[default]
    implicit = client.post("/api/rollouts", json=rollout_body(start, settings={**FAST, "seed": 21})).json()["result"]
    explicit = client.post("/api/rollouts", json=rollout_body(
        start, settings={**FAST, "seed": 21, "timestep_spacing": other})).json()["result"]
    assert implicit["settings"]["timestep_spacing"] == default and explicit["settings"]["timestep_spacing"] == other
    assert implicit["frames_sha256"] != explicit["frames_sha256"]  # other denoising steps, other frames
    sid = client.post("/api/sessions", json={"rollout_id": implicit["id"]}).json()["id"]
    assert client.get(f"/api/sessions/{sid}").json()["settings"]["timestep_spacing"] == default
    bad = rollout_body(start, settings={**FAST, "timestep_spacing": "linspace"})
    assert client.post("/api/rollouts", json=bad).status_code == 422
    # a version-1 session (saved before the option, when every sampler was leading) replays as leading
    doc = client.get(f"/api/sessions/{sid}").json()
    assert doc["version"] == 2
    old = {**doc, "version": 1, "settings": {k: v for k, v in doc["settings"].items() if k != "timestep_spacing"}}
    from server.sessions import SessionStore
    assert SessionStore.parse(json.dumps(old)).settings.timestep_spacing == "leading"
    assert SessionStore.parse(json.dumps({**old, "version": 2})).settings.timestep_spacing is None  # the model's
    # the card names the spacing a request without one gets
    assert client.get("/api/models/current").json()["default_timestep_spacing"] == default


def test_options_list_what_the_settings_accept(client, start):
    from nwm.diffusion import SAMPLERS, TIMESTEP_SPACINGS
    from nwm.world_model import FEEDBACK_MODES
    from nwm.worlds.maps import FAMILIES
    opts = client.get("/api/options").json()
    assert (opts["samplers"], opts["timestep_spacings"]) == (list(SAMPLERS), list(TIMESTEP_SPACINGS))
    assert (opts["feedback_modes"], opts["families"]) == (list(FEEDBACK_MODES), list(FAMILIES))
    assert opts["defaults"] == {"sampler": "ddim", "steps": 2}  # the fixture's settings
    # every listed name is accepted, and a name off the lists is refused
    for sampler in opts["samplers"]:
        for spacing in opts["timestep_spacings"]:
            body = rollout_body(start, actions=[[0.25, 0.0, 0.0]],
                                settings={"sampler": sampler, "steps": 2, "timestep_spacing": spacing, "seed": 1})
            assert client.post("/api/rollouts", json=body).status_code == 200, (sampler, spacing)
    for family in opts["families"]:
        assert client.get(f"/api/worlds/{family}/3/start").status_code == 200
    assert client.post("/api/rollouts", json=rollout_body(start, settings={"sampler": "euler"})).status_code == 422


def test_a_session_restores_the_goal_and_the_forbidden_zones(client):
    """Saved from a workspace, a session keeps its planning goal and zones; opening it restores them, over
    whatever the workspace it opens into had."""
    wid = "sess-goal"
    ws = client.get(f"/api/workspaces/{wid}").json()
    x, y = ws["start"]["x"], ws["start"]["y"]
    client.post(f"/api/workspaces/{wid}/waypoints", json={"x": x + 0.75, "y": y})
    client.patch(f"/api/workspaces/{wid}", json={"goal": {"x": x + 1.0, "y": y, "yaw": 0.5},
                                                 "settings": {**FAST, "seed": 4}})
    zone, circle = {"xmin": x - 2, "ymin": y - 2, "xmax": x - 1, "ymax": y - 1}, {"x": x + 2, "y": y + 2, "radius": 0.5}
    client.put(f"/api/planning/workspaces/{wid}/forbidden", json={"zones": [zone], "circles": [circle]})
    job = client.post(f"/api/workspaces/{wid}/rollout", params={"wait": True}).json()
    saved = client.post("/api/sessions", params={"workspace": wid},
                        json={"rollout_id": job["result"]["id"]}).json()
    doc = client.get(f"/api/sessions/{saved['id']}").json()
    assert doc["goal"] == {"x": x + 1.0, "y": y, "yaw": 0.5} and doc["forbidden"] == [zone] and doc["circles"] == [circle]
    other = "sess-open"
    client.patch(f"/api/workspaces/{other}", json={"goal": {"x": 0.0, "y": 0.0, "yaw": 0.0}})
    client.put(f"/api/planning/workspaces/{other}/forbidden", json={"zones": [], "circles": []})
    opened = client.post(f"/api/sessions/{saved['id']}/replay", params={"workspace": other, "wait": True})
    assert opened.status_code == 200
    ws = client.get(f"/api/workspaces/{other}").json()
    assert ws["goal"] == [x + 1.0, y, 0.5]
    assert ws["forbidden"] == [[zone["xmin"], zone["ymin"], zone["xmax"], zone["ymax"]]]
    assert ws["circles"] == [[circle["x"], circle["y"], circle["radius"]]]
    # a session saved without a goal opens without one, not with the goal the workspace had
    bare = "sess-bare"
    client.post(f"/api/workspaces/{bare}/waypoints", json={"x": x + 0.75, "y": y})
    client.patch(f"/api/workspaces/{bare}", json={"settings": {**FAST, "seed": 4}})
    job = client.post(f"/api/workspaces/{bare}/rollout", params={"wait": True}).json()
    goalless = client.post("/api/sessions", params={"workspace": bare}, json={"rollout_id": job["result"]["id"]}).json()
    assert client.get(f"/api/sessions/{goalless['id']}").json()["goal"] is None
    assert client.post(f"/api/sessions/{goalless['id']}/replay", params={"workspace": other, "wait": True}).status_code == 200
    assert client.get(f"/api/workspaces/{other}").json()["goal"] is None


def test_session_save_replay_exact_and_export(client, start):
    res = client.post("/api/rollouts", json=rollout_body(start, settings={**FAST, "seed": 77})).json()["result"]
    saved = client.post("/api/sessions", json={"rollout_id": res["id"], "name": "demo", "frame": 2}).json()
    sid = saved["id"]
    assert saved["url"] == f"/?session={sid}&frame=2"
    doc = client.get(f"/api/sessions/{sid}").json()
    assert doc["settings"]["seed"] == 77 and len(doc["actions"]) == 3
    assert any(s["id"] == sid for s in client.get("/api/sessions").json()["sessions"])
    # replay bypassing the cache: the frames are recomputed and must be identical
    client.app_state.explorer.queue._cache.clear()
    rep = client.post(f"/api/sessions/{sid}/replay", params={"wait": True}).json()
    assert rep["cached"] is False and rep["result"]["frames_sha256"] == res["frames_sha256"] == doc["frames_sha256"]
    blocked = client.post("/api/rollouts", json=rollout_body(start, actions=[[0.25, 0.0, 0.0]] * 4,
                                                             settings={**FAST, "seed": 5, "block": 2})).json()["result"]
    bsid = client.post("/api/sessions", json={"rollout_id": blocked["id"]}).json()["id"]
    assert client.get(f"/api/sessions/{bsid}").json()["settings"]["block"] == 2
    client.app_state.explorer.queue._cache.clear()
    again = client.post(f"/api/sessions/{bsid}/replay", params={"wait": True}).json()["result"]
    assert again["settings"]["block"] == 2 and again["frames_sha256"] == blocked["frames_sha256"]
    # validation
    bad = dict(doc, actions=[[float("1e3"), 0, 0]])
    assert client.post("/api/sessions/validate", content=json.dumps(bad)).status_code == 422
    assert client.post("/api/sessions/validate", content=b"{oops").status_code == 422
    assert client.post("/api/sessions/validate", content=json.dumps(doc)).json()["valid"]
    # the URL /?session=<id>&frame=2 replays into the tab's workspace and opens at that frame
    opened = client.post(f"/api/sessions/{sid}/replay", params={"workspace": "url-tab", "wait": True})
    assert opened.status_code == 200
    ws = client.get("/api/workspaces/url-tab").json()
    assert ws["rollout_id"] == opened.json()["result"]["id"] and ws["frame"] == 2
    assert opened.json()["result"]["seed"] == 77 and ws["settings"]["seed"] is None   # the next rollout: fresh
    imported = client.post("/api/sessions/import", content=json.dumps(doc)).json()
    assert imported["id"] != sid
    # no temp files left behind
    folder = client.app_state.explorer.sessions.root
    assert not list(folder.glob(".*tmp"))
    # export
    gif = client.post("/api/export", json={"rollout_id": res["id"], "format": "gif"}).json()
    data = client.get(gif["url"]).content
    assert data[:6] in (b"GIF89a", b"GIF87a")
    mp4 = client.get(f"/api/rollouts/{res['id']}/export.mp4")
    assert mp4.status_code == 200 and b"ftyp" in mp4.content[:64] and b"avc1" in mp4.content
    assert client.post("/api/export", json={"rollout_id": "r-000000000000"}).status_code == 404


# ---------------------------------------------------------------------------------------------- drive + workspaces
def test_drive(client):
    r = client.post("/api/drive/start", json={"workspace": "drive-test", "world": {"family": "yard", "seed": 2},
                                              "settings": {**FAST, "seed": 5}})
    assert r.status_code == 200, r.text
    assert r.json()["live"] and r.json()["note"].startswith("Live: about")   # the tiny model answers in ms
    s = client.post("/api/drive/step", json={"workspace": "drive-test", "dx": 0.25, "dyaw_deg": 10}).json()
    assert s["t"] == 1 and s["latency_ms"] > 0 and s["frame_png"] and s["truth_png"] and "psnr" in s["metrics"]
    assert np.isclose(s["metric"][2], np.radians(10))
    bad = client.post("/api/drive/step", json={"workspace": "drive-test", "dx": float("1e3")})
    assert bad.status_code == 422


def test_drive_says_when_a_model_is_too_slow_to_drive_live(client):
    """A step's estimate is the cost model's (a forward per denoising step, a decode), from the hosted model's
    measured speed; over LIVE_STEP_S the drive says it is not live and why."""
    from server.engine import LIVE_STEP_S, DriveEstimate
    slow = DriveEstimate.of(21.2, "official-CDiT-XL_2", "ddim", 4)
    assert not slow.live and slow.note.startswith("Not live: about 21.2 s a step with official-CDiT-XL_2 at ddim 4")
    assert DriveEstimate.of(0.3, "m", "ddim", 2) == DriveEstimate(0.3, True, "Live: about 0.3 s a step with m at ddim 2.")
    engine = client.app_state.explorer.engine
    assert engine.drive_estimate("ddim", 8).step_estimate_s == engine.cost_s(1, 8, 1) < LIVE_STEP_S
    assert engine.card["drive"]["live"] and engine.card["drive"]["step_estimate_s"] > 0


def facing_a_wall(world):
    """A free pose of ``world`` looking head-on (no slide) at a wall 1-3 m straight ahead, and how far it can go."""
    from nwm.worlds import move
    for x, y, _ in world.sample_free_poses(64, np.random.default_rng(0), clearance=0.6):
        for yaw in np.arange(4) * np.pi / 2:
            heading = np.array([np.cos(yaw), np.sin(yaw)])
            moved = move(world, [x, y, yaw], [x + 3 * heading[0], y + 3 * heading[1], yaw])
            off_line = heading[0] * (moved.pose[1] - y) - heading[1] * (moved.pose[0] - x)
            if moved.collided and moved.travelled > 1.0 and abs(off_line) < 1e-6:
                return {"x": float(x), "y": float(y), "yaw": float(yaw)}, moved.travelled
    raise AssertionError("no wall ahead of any sampled pose")


def test_drive_stops_at_a_wall_and_counts_the_bumps(client):
    from nwm.worlds import ROBOT_RADIUS, make_map
    from viser_protocol import SUBPROTOCOL, ProtocolClient
    from polling import wait_for
    world = make_map("rooms", 3)
    start, free_run = facing_a_wall(world)
    wid = "drive-wall"
    with client.websocket_connect(f"/viser/ws/{wid}", subprotocols=[SUBPROTOCOL]) as sock:
        ProtocolClient(sock).handshake()
        view = wait_for(lambda: next((v for v in client.app_state.scene.views.values() if v.ws.id == wid), None))
        r = client.post("/api/drive/start", json={"workspace": wid, "world": {"family": "rooms", "seed": 3},
                                                  "start": start, "settings": {**FAST, "seed": 5}})
        assert r.status_code == 200, r.text
        steps = [client.post("/api/drive/step", json={"workspace": wid, "dx": 0.25}).json()
                 for _ in range(int(free_run / 0.25) + 3)]
        # the scene marks the bump: a red disc under the drive's camera and the words
        wait_for(lambda: "bumped a wall" in view.md_drive.content)
        assert view.client.scene.get_handle_by_name("/drive/bump") is not None
    collided = [s["collided"] for s in steps]
    first = collided.index(True)
    assert first == int(free_run / 0.25) and all(collided[first:])       # it got there, then pushed on in vain
    assert [s["collisions"] for s in steps] == np.cumsum(collided).tolist()
    assert all(world.is_free(s["pose"][:2], ROBOT_RADIUS) for s in steps)  # the drive never enters the wall
    last = np.asarray(steps[-1]["pose"])
    assert np.hypot(last[0] - start["x"], last[1] - start["y"]) == pytest.approx(free_run, abs=1e-6)
    assert steps[-1]["metric"][0] == pytest.approx(0.0, abs=1e-6)          # the model was told it stood still
    assert all(s["seconds"] == 0.25 and s["max_move_m"] == 0.25 and not s["capped"] for s in steps)


def test_drive_moves_at_the_worlds_speed(client):
    from server.paths import at_world_speed
    r = client.post("/api/drive/start", json={"workspace": "drive-speed", "world": {"family": "yard", "seed": 2},
                                              "settings": {**FAST, "seed": 5}})
    before = np.asarray(r.json()["pose"])
    fast = client.post("/api/drive/step", json={"workspace": "drive-speed", "dx": 1.0, "dy": 0.5}).json()
    assert fast["capped"] and fast["max_move_m"] == 0.25 and fast["seconds"] == 0.25
    assert np.hypot(*fast["metric"][:2]) == pytest.approx(0.25) and fast["metric"][1] == pytest.approx(0.25 * 0.5 / np.hypot(1.0, 0.5))
    assert np.hypot(*(np.asarray(fast["pose"][:2]) - before[:2])) == pytest.approx(0.25)
    two = client.post("/api/drive/step", json={"workspace": "drive-speed", "dx": 0.4, "time_shift": 2}).json()
    assert not two["capped"] and two["max_move_m"] == 0.5 and two["seconds"] == 0.5
    assert two["metric"][0] == pytest.approx(0.4)
    step, longest, capped = at_world_speed([0.0, 0.0, 0.3], 3, 0.25)      # a turn in place is never cut
    assert not capped and longest == 0.75 and step.tolist() == [0.0, 0.0, 0.3]


def test_the_truth_of_a_path_through_a_wall_stops_at_the_wall(client):
    from nwm.worlds import ROBOT_RADIUS, make_map
    world = make_map("rooms", 3)
    start, free_run = facing_a_wall(world)
    through = [[start["x"] + 3 * np.cos(start["yaw"]), start["y"] + 3 * np.sin(start["yaw"])]]
    wid = client.post("/api/workspaces").json()["id"]
    client.patch(f"/api/workspaces/{wid}", json={"world": {"family": "rooms", "seed": 3}, "start": start,
                                                 "waypoints": through})
    preview = client.get(f"/api/workspaces/{wid}/path").json()
    n_free = int(free_run / 0.25)
    assert preview["walls"] == list(range(n_free, len(preview["poses"])))
    assert preview["wall_warning"].startswith(f"The robot was stopped by a wall at {len(preview['walls'])} of")
    body = rollout_body(start, actions=None, waypoints=through, settings={**FAST, "seed": 6})
    res = client.post("/api/rollouts", json=body).json()["result"]
    truth, imagined = np.asarray(res["truth"]["poses"]), np.asarray(res["poses"])
    assert res["truth"]["walls"] == preview["walls"] and "stopped by a wall" in res["warning"]
    assert world.is_free(truth[:, :2], ROBOT_RADIUS).all()
    assert np.allclose(truth[:n_free], imagined[:n_free], atol=1e-4)       # the same until the wall
    assert np.hypot(truth[-1, 0] - start["x"], truth[-1, 1] - start["y"]) == pytest.approx(free_run, abs=1e-4)
    assert not world.is_free(imagined[:, :2], ROBOT_RADIUS).all()        # the model imagines the path as drawn


def test_workspace_flow_and_events(client):
    wid = client.post("/api/workspaces").json()["id"]
    ws = client.get(f"/api/workspaces/{wid}").json()
    x, y = ws["start"]["x"], ws["start"]["y"]
    client.post(f"/api/workspaces/{wid}/waypoints", json={"x": x + 0.5, "y": y})
    client.post(f"/api/workspaces/{wid}/waypoints", json={"x": x + 0.5, "y": y + 0.5})
    client.post(f"/api/workspaces/{wid}/waypoints", json={"x": x + 3, "y": y + 3})
    assert len(client.delete(f"/api/workspaces/{wid}/waypoints/last").json()["waypoints"]) == 2
    client.put(f"/api/workspaces/{wid}/waypoints/1", json={"x": x + 0.6, "y": y + 0.4})
    client.patch(f"/api/workspaces/{wid}", json={"settings": {**FAST, "seed": 8}})
    path = client.get(f"/api/workspaces/{wid}/path").json()
    assert path["predictions"] >= 3 and path["cost_s"] > 0
    r = client.post(f"/api/workspaces/{wid}/rollout", params={"wait": True})
    assert r.status_code == 200, r.text
    ws = client.get(f"/api/workspaces/{wid}").json()
    assert ws["rollout_id"] == r.json()["result"]["id"]
    assert client.post(f"/api/workspaces/{wid}/frame", json={"frame": 1}).json()["frame"] == 1
    types = []
    with client.stream("GET", f"/api/workspaces/{wid}/events", params={"since": -1}) as s:
        lines = s.iter_lines()
        for line in lines:
            if line.startswith("event: "):
                types.append(line[7:])
                if line == "event: frame":
                    break
        # an event emitted while the stream idles wakes it (not the next keep-alive ping, 15 s on)
        later = threading.Timer(0.3, lambda: client.post(f"/api/workspaces/{wid}/frame", json={"frame": 0}))
        t0 = time.time()
        later.start()
        for line in lines:
            if line == "event: frame":
                break
        assert time.time() - t0 < 10
    assert {"waypoints", "rollout_started", "rollout_frame", "rollout_done", "frame"} <= set(types)
    empty = client.post("/api/workspaces").json()["id"]
    assert client.post(f"/api/workspaces/{empty}/rollout").status_code == 422
    assert client.delete(f"/api/workspaces/{empty}/waypoints/last").status_code == 404


def test_a_slow_prediction_reports_its_denoising_steps(client, monkeypatch):
    """A model slow enough that one frame takes seconds (an official size on a CPU) says how far into the frame
    its denoising is: ``rollout_progress`` between the ``rollout_frame`` events, with the job's progress; a fast
    one reports frames only. The estimate counts the measured decode of every frame shown."""
    import server.engine
    ex = client.app_state.explorer
    wid = client.post("/api/workspaces").json()["id"]
    start = client.get(f"/api/workspaces/{wid}").json()["start"]
    x, y = start["x"], start["y"]
    for dx in (0.5, 1.0):
        client.post(f"/api/workspaces/{wid}/waypoints", json={"x": x + dx, "y": y})

    def events_of_a_rollout(seed: int) -> list[dict]:
        client.patch(f"/api/workspaces/{wid}", json={"settings": {**FAST, "steps": 4, "seed": seed}})
        r = client.post(f"/api/workspaces/{wid}/rollout", params={"wait": True})
        assert r.status_code == 200, r.text
        events = list(ex.workspaces.get(wid).events)
        started = max(i for i, e in enumerate(events) if e["type"] == "rollout_started")
        return [e for e in events[started:] if e["type"] in ("rollout_frame", "rollout_progress")]

    fast = events_of_a_rollout(9)
    assert fast and {e["type"] for e in fast} == {"rollout_frame"}     # tens of ms a frame: frames only
    monkeypatch.setattr(server.engine, "DENOISE_PROGRESS_S", 0.0)      # as if every denoising step took seconds
    slow = events_of_a_rollout(10)
    n = sum(e["type"] == "rollout_frame" for e in slow)
    assert n == len(fast) and [e["type"] for e in slow] == (["rollout_progress"] * 3 + ["rollout_frame"]) * n
    progress = [e for e in slow if e["type"] == "rollout_progress"]
    assert [e["message"] for e in progress[:3]] == [f"step 1/{n}: denoising {i}/4" for i in (1, 2, 3)]
    assert [e["progress"] for e in progress[:3]] == [round(i / 4 / n, 4) for i in (1, 2, 3)]
    engine = ex.engine
    assert engine.decode_ms > 0 and engine.card["decode_ms_batch1"] == round(engine.decode_ms, 3)
    assert engine.cost_s(8, 2, 4) - engine.cost_s(8, 2, 4, decoded=0) == pytest.approx(32 * engine.decode_ms / 1000,
                                                                                    abs=2e-3)


# ---------------------------------------------------------------------------------------------- client, config, cli
@pytest.fixture
def transport(client):
    """An httpx transport into the app for server.client: each request answered by the TestClient (which uses
    httpx2 when it is installed, huggingface_hub's dependency: its own transport is not httpx's then)."""
    import httpx

    def answer(request: httpx.Request) -> httpx.Response:
        r = client.request(request.method, str(request.url), content=request.content,
                           headers={k: v for k, v in request.headers.items() if k.lower() != "content-length"})
        return httpx.Response(r.status_code, headers=r.headers, content=r.content)
    return httpx.MockTransport(answer)


def test_python_client_over_asgi(client, start, transport):
    from server.client import ExplorerClient, ExplorerError
    with ExplorerClient("http://testserver", transport=transport) as c:
        assert c.wait_ready()["ready"]
        r = c.rollout(world=("rooms", 3), start=start, actions=[[0.25, 0, 0]] * 2, steps=2, seed=21)
        assert r["seed"] == 21 and c.image(r["images"]["pred"][0])[:4] == b"\x89PNG"
        lead = c.rollout(world=("rooms", 3), start=start, actions=[[0.25, 0, 0]] * 2, steps=2, seed=21,
                         timestep_spacing="leading")
        assert lead["settings"]["timestep_spacing"] == "leading"
        with pytest.raises(ExplorerError) as e:
            c.rollout(world=("castle", 3), start=start, actions=[[0.25, 0, 0]])
        assert e.value.status == 422


def test_python_client_covers_the_api(client, start, transport):
    """Every client method against the app: worlds and truth, uploads, async jobs and their events, sessions
    and their replay, export, live driving and both planners."""
    from server.client import ExplorerClient
    with ExplorerClient("http://testserver", transport=transport) as c:
        assert c.health()["status"] == "ok" and c.model()["name"]
        assert c.start_pose("rooms", 3) == start and c.world("rooms", 3)["family"] == "rooms"
        truth = c.truth("rooms", 3, [[start["x"], start["y"], start["yaw"]]], size=64)
        png = base64.b64decode(truth[0])
        assert len(truth) == 1 and png[:4] == b"\x89PNG"
        upload = c.upload(png)
        from_upload = c.rollout(upload_id=upload["upload_id"], start=start, actions=[[0.25, 0, 0]], steps=2, seed=4)
        assert from_upload["n_predictions"] == 1

        job = c.rollout(world=("rooms", 3), start=start, actions=[[0.25, 0, 0]] * 2, steps=2, seed=5, wait=False)
        events = list(c.events(job["id"]))
        assert events[-1]["type"] == "result" and c.job(job["id"])["status"] == "done"
        done = c.rollout(world=("rooms", 3), start=start, actions=[[0.25, 0, 0]] * 2, steps=2, seed=5)

        session = c.save_session(done["id"], name="client test")
        replayed = c.replay(session["id"])
        assert replayed["frames_sha256"] == done["frames_sha256"]
        assert c.export(done["id"], "gif")[:6] == b"GIF89a"

        wid = client.post("/api/workspaces").json()["id"]
        c.drive_start(wid, world=("rooms", 3), start=start, steps=2)
        stepped = c.drive_step(wid, dx=0.25, dyaw_deg=10)
        moved = np.hypot(stepped["pose"][0] - start["x"], stepped["pose"][1] - start["y"])
        assert stepped["t"] == 1 and moved == pytest.approx(0.25, abs=1e-3)
        assert base64.b64decode(stepped["frame_png"])[:4] == b"\x89PNG"

        goal = {"x": start["x"] + 1.0, "y": start["y"], "yaw": 0.0}
        ranked = c.rank(world=("rooms", 3), start=start, goal=goal, n=4, horizon=4, seed=1, steps=2)
        assert len(ranked["candidates"]) == 4 and ranked["best"] == ranked["order"][0]
        assert ranked["world_model"] == "model"
        planned = c.plan(world=("rooms", 3), start=start, goal=goal, n=6, topk=2, repeats=1, horizon=4, seed=1,
                         steps=2, time_skip=2, world_model="oracle")
        assert len(planned["iterations"]) == 1 and len(planned["plan"]["steps"]) == 4
        assert planned["settings"]["time_skip"] == 2 and planned["world_model"] == "oracle"


def test_config_file_and_cli(tmp_path):
    from server.settings import Settings, SettingsError
    cfg = tmp_path / "s.yaml"
    cfg.write_text("port: 9001\nqueue_size: 3\nuntrained: true\n")
    s = Settings.from_yaml(cfg, port=None)
    assert s.port == 9001 and s.queue_size == 3 and s.torch_threads == 1
    cfg.write_text("queue_size: -1\n")
    with pytest.raises(SettingsError):
        Settings.from_yaml(cfg)
    cfg.write_text("bogus_key: 1\n")
    with pytest.raises(SettingsError):
        Settings.from_yaml(cfg)
    from nwm.cli import main
    assert main(["serve", "--host", "0.0.0.0", "--untrained", "--data-dir", str(tmp_path)]) == 2
    Settings.from_yaml(__import__("pathlib").Path(__file__).resolve().parents[1] / "server" / "config.example.yaml")


def test_a_path_through_a_wall_is_flagged_in_its_preview(client, start):
    from nwm.worlds import make_map
    world = make_map("rooms", 3)
    wid = client.post("/api/workspaces").json()["id"]
    free = client.patch(f"/api/workspaces/{wid}", json={"world": {"family": "rooms", "seed": 3}, "start": start,
                                                        "waypoints": [[start["x"] + 0.3, start["y"]]]})
    assert free.status_code == 200, free.text
    assert client.get(f"/api/workspaces/{wid}/path").json()["walls"] == []
    # straight across the whole map: it must leave the room through a wall
    far = [[float(world.bounds[0]) + 0.3 if start["x"] > sum(world.bounds[::2]) / 2 else float(world.bounds[2]) - 0.3,
            start["y"]]]
    client.patch(f"/api/workspaces/{wid}", json={"waypoints": far})
    preview = client.get(f"/api/workspaces/{wid}/path").json()
    assert preview["walls"] and "stopped by a wall" in preview["wall_warning"]


def test_the_spread_of_several_samples_is_a_heat_map_per_frame(client, start):
    import cv2
    from server.engine import spread_image
    same = np.full((3, 8, 8, 3), 90, np.uint8)
    apart = same.copy()
    apart[0, :4] = 0
    assert spread_image(same).max() < 10 and spread_image(apart)[:4].mean() > spread_image(apart)[4:].mean() + 50
    one = client.post("/api/rollouts", json=rollout_body(start, settings={**FAST, "seed": 21})).json()["result"]
    assert "spread" not in one["images"]  # one sample: nothing to compare
    assert client.get(f"/api/rollouts/{one['id']}/images/spread/0.png").status_code == 404
    three = client.post("/api/rollouts", json=rollout_body(start, settings={**FAST, "seed": 21, "samples": 3}))
    result = three.json()["result"]
    assert len(result["images"]["spread"]) == result["n_predictions"]
    png = client.get(result["images"]["spread"][0])
    assert png.status_code == 200
    heat = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_COLOR)
    assert heat.shape[:2] == (64, 64) and heat.max() > 0


def test_a_start_in_or_against_a_wall_is_refused_and_changes_nothing(client):
    from server.sources import get_map
    wid = client.post("/api/workspaces").json()["id"]
    client.patch(f"/api/workspaces/{wid}", json={"world": {"family": "rooms", "seed": 3}})
    before = client.get(f"/api/workspaces/{wid}").json()["start"]
    from nwm.worlds.physics import clearance
    m = get_map("rooms", 3)
    xmin, ymin, xmax, ymax = m.bounds
    y = float(before["y"])
    near = next(x for x in np.arange(xmin, xmax, 0.02)      # just off the outer wall, less room than the robot's
                if not m.inside_solid(np.array([x, y])) and 0 < clearance(m, np.array([x, y])) < 0.2)
    for x, said in ((near, "the robot needs 0.30 m"), (xmin - 2.0, "off the map"), (xmin + 0.05, "inside a wall")):
        r = client.patch(f"/api/workspaces/{wid}", json={"start": {"x": x, "y": y, "yaw": 0.0}})
        assert r.status_code == 422 and said in r.json()["detail"], r.text
        assert client.get(f"/api/workspaces/{wid}").json()["start"] == before
    moved = {"x": before["x"], "y": before["y"], "yaw": 1.0}
    assert client.patch(f"/api/workspaces/{wid}", json={"start": moved}).status_code == 200
    assert client.get(f"/api/workspaces/{wid}").json()["start"]["yaw"] == pytest.approx(1.0)


def test_serve_refuses_a_dataset_given_without_its_folder(tmp_path, capsys):
    from nwm.cli import main
    assert main(["serve", "--untrained", "--dataset", "bad", "--data-dir", str(tmp_path)]) == 2
    assert "give NAME=DIR" in capsys.readouterr().err
