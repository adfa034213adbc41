"""The API holds still while the server's inside changes (issue 36): every route, method and the schema each status
answers with (tests/golden/api_surface.json), and the shape of a rollout's JSON, every key path with its JSON type,
for one and two samples, inline or not, and as a job's result (tests/golden/rollout_shape.json), and of a ranking's
and a plan's, from the policy or from noise (tests/golden/planning_shape.json), and of an A/B comparison
(tests/golden/ab_shape.json). Each golden was taken before what it covers was typed end to end. A change to the API is made on purpose: rewrite them with
`python tests/test_api_unchanged.py` and say why in the commit."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parent / "golden"


def api_surface(app) -> dict:
    surface = {}
    for path, methods in sorted(app.openapi()["paths"].items()):
        for method, op in sorted(methods.items()):
            surface[f"{method.upper()} {path}"] = {
                code: json.dumps(next((c.get("schema", {}) for c in r.get("content", {}).values()), {}), sort_keys=True)
                for code, r in sorted(op.get("responses", {}).items())}
    return surface


def shape(value):
    """A JSON value's shape: dicts by their keys, lists by their first item, the rest by type."""
    if isinstance(value, dict):
        return {k: shape(v) for k, v in sorted(value.items())}
    if isinstance(value, list):
        return [shape(value[0])] if value else []
    return type(value).__name__


def rollout_shapes(client) -> dict:
    start = client.get("/api/worlds/rooms/3/start").json()
    out = {}
    for samples in (1, 2):
        body = {"world": {"family": "rooms", "seed": 3}, "start": start, "actions": [[0.25, 0.0, 0.0]] * 3,
                "settings": {"sampler": "ddim", "steps": 2, "seed": 1, "samples": samples}, "wait": True}
        job = client.post("/api/rollouts", json=body).json()
        for inline in (False, True):
            got = client.get(f"/api/rollouts/{job['result']['id']}", params={"inline": inline})
            assert got.status_code == 200, got.text
            out[f"samples{samples}_inline{inline}"] = shape(got.json())
        out[f"samples{samples}_job"] = shape(job["result"])
    return out


def planning_shapes(client) -> dict:
    start = client.get("/api/worlds/rooms/3/start").json()
    goal = {"x": start["x"] + 1.0, "y": start["y"], "yaw": start["yaw"]}
    zone = {"xmin": start["x"] + 0.3, "ymin": start["y"] - 0.2, "xmax": start["x"] + 0.5, "ymax": start["y"] + 0.2}
    base = {"world": {"family": "rooms", "seed": 3}, "start": start, "goal": goal, "horizon": 8, "wait": True,
            "settings": {"sampler": "ddim", "steps": 2, "seed": 4, "time_skip": 8}, "forbidden": [zone]}
    out = {}
    for kind, extra in (("rank", {"n": 4}), ("cem", {"n": 4, "topk": 2, "iterations": 2, "repeats": 1}),
                        ("cem_gauss", {"n": 4, "topk": 2, "iterations": 1, "repeats": 1, "first": "gaussian",
                                       "parameterisation": "per_step"})):
        job = client.post(f"/api/planning/{kind.split('_')[0]}", json={**base, **extra})
        assert job.status_code == 200, job.text
        result = job.json()["result"]
        out[kind + "_job"] = shape(result)
        out[kind] = shape(client.get(f"/api/planning/results/{result['id']}").json())
    return out


def ab_shapes(client) -> dict:
    body = {"world": {"family": "rooms", "seed": 3}, "start": client.get("/api/worlds/rooms/3/start").json(),
            "actions": [[0.25, 0.0, 0.0]] * 3, "a": {"settings": {"sampler": "ddim", "steps": 2, "seed": 1}},
            "b": {"settings": {"sampler": "ddim", "steps": 2, "seed": 2, "samples": 2}, "label": "two"}, "wait": True}
    job = client.post("/api/ab", json=body)
    assert job.status_code == 200, job.text
    result = job.json()["result"]
    return {"world_job": shape(result), "world": shape(client.get(f"/api/ab/{result['id']}").json())}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    from fastapi.testclient import TestClient

    from polling import wait_for
    from server.app import create_app
    from server.settings import Settings
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path_factory.mktemp("api")), default_sampler_steps=2,
                              viser=False))
    with TestClient(app) as client:
        wait_for(lambda: client.get("/api/ready").status_code == 200, 120)
        yield app, client


def test_every_route_answers_with_the_schemas_it_did(served):
    app, _ = served
    assert api_surface(app) == json.loads((GOLDEN / "api_surface.json").read_text())


def test_a_rollouts_json_has_the_shape_it_had(served):
    _, client = served
    assert rollout_shapes(client) == json.loads((GOLDEN / "rollout_shape.json").read_text())


def test_a_rankings_and_a_plans_json_have_the_shapes_they_had(served):
    _, client = served
    assert planning_shapes(client) == json.loads((GOLDEN / "planning_shape.json").read_text())


def test_an_ab_comparisons_json_has_the_shape_it_had(served):
    _, client = served
    assert ab_shapes(client) == json.loads((GOLDEN / "ab_shape.json").read_text())


if __name__ == "__main__":   # rewrite the goldens from the API as it is now
    import tempfile

    from fastapi.testclient import TestClient
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from polling import wait_for
    from server.app import create_app
    from server.settings import Settings
    with tempfile.TemporaryDirectory() as tmp:
        app = create_app(Settings(untrained=True, data_dir=tmp, default_sampler_steps=2, viser=False))
        with TestClient(app) as client:
            wait_for(lambda: client.get("/api/ready").status_code == 200, 120)
            (GOLDEN / "api_surface.json").write_text(json.dumps(api_surface(app), indent=1, sort_keys=True) + "\n")
            for name, shapes in (("rollout_shape", rollout_shapes), ("planning_shape", planning_shapes),
                                 ("ab_shape", ab_shapes)):
                (GOLDEN / f"{name}.json").write_text(json.dumps(shapes(client), indent=1, sort_keys=True) + "\n")
