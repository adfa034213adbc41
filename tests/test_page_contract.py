"""What the page and the scene read from the server to tell a new user the truth: the model host's start-up
(GET /api/ready), the limits of every numeric field (GET /api/options, from the request schemas' bounds),
the frames of a drawn path where the robot bumps a wall (server.paths.wall_frames), and the fields of a
ranking or a plan that the page's ranking table (web/ranking.js) shows."""
from __future__ import annotations

import re
import threading
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from polling import wait_for, wait_ready  # noqa: E402

WEB = Path(__file__).resolve().parents[1] / "web"


def test_ready_reports_each_phase_of_the_start_up(tmp_path, monkeypatch):
    import server.model_host as model_host
    from server.app import create_app
    from server.settings import Settings
    gate = threading.Event()
    load = model_host.load_world_model
    monkeypatch.setattr(model_host, "load_world_model", lambda s: (gate.wait(60), load(s))[1])
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path), viser=False, retry_after_s=3))
    with TestClient(app) as c:
        r = c.get("/api/ready")
        assert r.status_code == 503 and r.headers["retry-after"] == "3"
        body = r.json()
        assert body["phase"] == "loading" and not body["ready"] and "Loading" in body["message"]
        assert body["retry_after_s"] == 3
        polled = c.get("/api/ready?probe=false")     # a page's poll: the same state, no error in its console
        assert polled.status_code == 200 and polled.json()["phase"] == "loading" and not polled.json()["ready"]
        rollout = c.post(f"/api/workspaces/w1/rollout")
        assert rollout.status_code in (422, 503)   # refused while loading (422: no path drawn yet)
        gate.set()
        ready = wait_ready(c)
        assert ready["phase"] == "ready" and ready["ready"] and ready["warm_up_batches"] == [1]
        assert ready["warm_ups_done"] == 1 and ready["speeding_up"] == 0   # eager: nothing to build after


def test_a_model_switch_answers_at_once_and_readiness_says_switching(tmp_path, monkeypatch):
    import server.model_host as model_host
    from server.app import create_app
    from server.settings import Settings
    gate = threading.Event()
    load = model_host.load_named
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path), viser=False, retry_after_s=2))
    with TestClient(app) as c:
        wait_ready(c)
        monkeypatch.setattr(model_host, "load_named", lambda name: (gate.wait(60), load(name))[1])
        ws = app.state.explorer.workspaces.get("w1")
        r = c.post("/api/models/select?wait=false", json={"name": "embedded-ti"})
        assert r.status_code == 202 and r.json()["kind"] == "load_model"
        ready = c.get("/api/ready")
        assert ready.status_code == 503 and ready.json()["phase"] == "switching"
        assert ready.json()["message"].startswith("Switching to embedded-ti: loading its weights")
        assert c.post("/api/models/select", json={"name": "untrained-tiny"}).status_code == 409   # one at a time
        assert c.post("/api/workspaces/w1/random-start").status_code == 200   # edits go on meanwhile
        gate.set()
        wait_ready(c)
        assert c.get("/api/models/current").json()["name"] == "embedded-ti"
        kinds = [e["type"] for e in ws.events]
        assert kinds.index("model_switching") < kinds.index("model")


def test_readiness_names_the_warm_up_the_graphs_left_and_the_failure():
    from types import SimpleNamespace

    from server.model_host import WarmUpProgress, readiness
    from server.settings import Settings
    queue = SimpleNamespace(init_error=None, alive=True, ready=threading.Event())
    engine = SimpleNamespace(wm=object(), card={"name": "m"}, warm_up=WarmUpProgress(), switching=None)
    settings = Settings(compile=True, compile_batches=[1, 16, 32])
    engine.warm_up.start((1,))
    engine.warm_up.started -= 12.0
    state = readiness(engine, queue, settings)
    assert state.phase == "warming_up" and "one prediction; 12 s so far" in state.message
    assert state.warm_ups_done == 0 and state.batch_sizes == (1,)
    engine.warm_up.finished(1, 2.0)
    engine.card["speed"] = {"pending": []}
    assert readiness(engine, queue, settings).phase == "measuring"
    queue.ready.set()
    engine.card["speed"] = {"pending": [{"parts": ["denoiser", "decoder"], "batch": 16},
                                        {"parts": ["denoiser", "decoder"], "batch": 32}]}
    state = readiness(engine, queue, settings)
    assert state.ready and state.speeding_up == 2 and "batch 16, 32 in the background" in state.message
    engine.card["speed"] = {"pending": []}
    state = readiness(engine, queue, settings)
    assert state.ready and state.speeding_up == 0 and state.message == "The model m is ready."
    queue.init_error = "ModelUnavailable: no model"
    assert readiness(engine, queue, Settings()).phase == "failed"


def test_options_publish_the_schemas_limits_capped_by_the_server(tmp_path):
    from server.app import create_app
    from server.schemas import MAX_SAMPLES, SamplerSettings, WorkspacePlan
    from server.settings import Settings
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path), viser=False, max_samples=12,
                              max_rollout_steps=40), start_worker=False)
    with TestClient(app) as c:
        limits = c.get("/api/options").json()["limits"]
        schema = c.get("/openapi.json").json()["components"]["schemas"]["SamplerSettings"]["properties"]
    assert limits["steps"] == {"label": "Steps", "minimum": schema["steps"]["minimum"],
                               "maximum": schema["steps"]["maximum"], "integer": True}
    assert limits["samples"]["maximum"] == 12 < MAX_SAMPLES   # the server's cap, not the schema's 64
    assert limits["replay_steps"]["maximum"] == 40
    assert limits["map_seed"]["maximum"] == 1_999_999        # the schema's exclusive bound, one in
    assert limits["seed"]["minimum"] == 0
    assert SamplerSettings.model_fields["steps"].default >= limits["steps"]["minimum"]
    # the page's planning field checks what the workspace endpoints it posts to accept (not /rank's 128)
    workspace_n = WorkspacePlan.model_json_schema()["properties"]["n"]
    assert (limits["planning_n"]["minimum"], limits["planning_n"]["maximum"]) == (workspace_n["minimum"],
                                                                                   workspace_n["maximum"])
    page = (Path(__file__).resolve().parents[1] / "web" / "index.html").read_text()
    named = set(re.findall(r'data-limit="([a-z_]+)"', page))
    assert "planning_n" in named and named <= set(limits)   # every field the page checks has its limit


def test_wall_frames_marks_where_the_robot_bumps_a_wall():
    from nwm.worlds import make_map
    from server import paths
    from server.schemas import PathPreview
    world = make_map("rooms", 3)
    xmin, ymin, xmax, ymax = world.bounds
    start = [xmin + 0.5, (ymin + ymax) / 2, 0.0]
    _, poses = paths.polyline_to_steps(start, [[xmax - 0.5, (ymin + ymax) / 2]], 0.25, 1.0, 512)
    bad = paths.wall_frames(start, poses, world)
    assert 0 < len(bad) < len(poses)
    free = np.asarray([i not in bad for i in range(len(poses))])
    assert world.is_free(poses[free, :2]).all() and not world.is_free(poses[~free, :2]).all()
    walked, _ = paths.walk(world, start, poses)   # where the truth stands: never in a wall
    assert world.is_free(walked[:, :2]).all() and walked[-1, 0] < poses[-1, 0] - 1.0
    # a short step in free space crosses nothing
    x, y = world.sample_free_poses(1, np.random.default_rng(0), clearance=1.0)[0, :2]
    assert paths.wall_frames([x, y, 0.0], [[x + 0.25, y, 0.0]], world) == []
    preview = PathPreview(poses=poses.tolist(), walls=bad)
    assert preview.model_dump()["wall_warning"].startswith(
        f"The robot was stopped by a wall at {len(bad)} of {len(poses)} frames")
    assert PathPreview().model_dump()["wall_warning"] == ""


def ranking_table_reads() -> tuple[set[str], set[str]]:
    """The fields web/ranking.js reads from a planning result and from each of its candidates (the checks in
    tests/test_server_planning.py hold them to the results the API answers)."""
    source = (WEB / "ranking.js").read_text()
    return set(re.findall(r"\bresult\.(\w+)", source)), set(re.findall(r"\bcandidate\.(\w+)", source))


def test_the_page_shows_a_ranking_in_the_ranking_table():
    assert 'id="ranking-table"' in (WEB / "index.html").read_text()
    planning = (WEB / "planning.js").read_text()
    assert re.search(r'import \{[^}]*\bshowRankingTable\b[^}]*\} from "\./ranking\.js";', planning)
    assert 'showRankingTable($("ranking-table"), r,' in planning   # on each rank_done / plan_done result
    result, candidate = ranking_table_reads()
    assert result == {"id", "start", "order", "candidates", "best", "energy_truth_spearman", "message"}
    assert candidate == {"index", "energy", "feasible", "poses", "goal_error_m", "colour"}
