"""Explorer latency on this CPU, measured server-side with the in-process app (one torch thread):

- click "rollout" -> last frame encoded, 8 predictions (POST /api/workspaces/{id}/rollout; the server's own
  request_to_last_frame_ms, which includes decoding and PNG-encoding every imagined and true frame);
- rank 16 policy samples toward a goal (POST /api/planning/rank);
- CEM with the default settings (POST /api/planning/cem: 32 candidates, top 5, 2 iterations, horizon 8);
- live drive: frames per second of consecutive /api/drive/step calls.

All with the server's default sampler (nwm.diffusion.DEFAULT_SAMPLER_*); ``--compile`` runs the server as
`make serve` does (compiled model, warmed up before the first request). The model is the shipped default
when checkpoints/manifest.json exists, else the untrained tiny model (same CDiT-Ti/2 architecture, 4x16x16
latents, same cost); the JSON says which.

    nice -n 19 python bench/bench_explorer.py [--compile] [--out bench/results/explorer.json] [--repeats 3]
"""
from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.costs import write_result  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "bench" / "results" / "explorer.json"))
    p.add_argument("--repeats", type=int, default=3, help="rollout repeats (rank and CEM run fewer)")
    p.add_argument("--drive-steps", type=int, default=12)
    p.add_argument("--compile", action="store_true", help="as `make serve`: the compiled, warmed-up model")
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    from fastapi.testclient import TestClient

    from nwm.checkpoints import MANIFEST, shipped_names
    from server.app import create_app
    from server.settings import Settings
    shipped = MANIFEST.is_file() and bool(shipped_names())
    settings = Settings(untrained=not shipped, viser=False, torch_threads=1, queue_size=16, job_timeout_s=1800,
                        data_dir=tempfile.mkdtemp(prefix="nwm-bench-"), compile=args.compile)
    app = create_app(settings)
    out: dict = {"threads": 1, "torch": torch.__version__, "machine": platform.machine(),
                 "measured": "server-side, in-process app (fastapi TestClient), one torch thread",
                 "sampler": {"kind": settings.default_sampler, "steps": settings.default_sampler_steps},
                 "compile": settings.compile, "precision": settings.precision}
    with TestClient(app) as c:
        end = time.time() + 900   # a compiled model warms up before it reports ready
        while c.get("/api/ready").status_code != 200:
            if time.time() > end:
                raise SystemExit(f"server not ready: {c.get('/api/ready').json()}")
            time.sleep(0.05)
        card = c.get("/api/models/current").json()
        out["model"] = {"name": card["name"], "source": card["source"], "trained": card["trained"],
                        "config": {k: card["config"][k] for k in ("cdit_params", "hidden_size", "depth", "latent_size",
                                                                   "image_size", "context_size")},
                        "forward_ms_batch1": card.get("forward_ms_batch1"), "speed": card.get("speed"),
                        "note": ("the shipped default checkpoint" if shipped else
                                 "no checkpoints/manifest.json: the untrained tiny model (same CDiT-Ti/2 architecture "
                                 "and latent size as the shipped one, so the same cost)")}
        family, seed = "rooms", 3
        start = c.get(f"/api/worlds/{family}/{seed}/start").json()

        # ---- rollout: 8 predictions along a drawn path (2 m at 0.25 m/frame)
        import math
        wid = c.post("/api/workspaces").json()["id"]
        c.patch(f"/api/workspaces/{wid}", json={"world": {"family": family, "seed": seed}})
        c.patch(f"/api/workspaces/{wid}", json={"start": start})
        fx, fy = math.cos(start["yaw"]), math.sin(start["yaw"])
        c.put(f"/api/workspaces/{wid}/waypoints",
              json={"waypoints": [[start["x"] + 1.0 * fx, start["y"] + 1.0 * fy],
                                  [start["x"] + 2.0 * fx - 0.3 * fy, start["y"] + 2.0 * fy + 0.3 * fx]]})
        preds = c.get(f"/api/workspaces/{wid}/path").json()["predictions"]
        server_ms, wall_ms, compute_ms = [], [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            r = c.post(f"/api/workspaces/{wid}/rollout", params={"wait": True, "wait_s": 600})
            wall_ms.append((time.perf_counter() - t0) * 1000)
            res = r.json()["result"]
            assert res["n_predictions"] == preds == 8, (res["n_predictions"], preds)
            rid = c.get(f"/api/workspaces/{wid}").json()["rollout_id"]
            timing = c.get(f"/api/rollouts/{rid}").json()["timing"]
            server_ms.append(timing.get("request_to_last_frame_ms", res["timing"]["compute_ms"]))
            compute_ms.append(res["timing"]["compute_ms"])
        out["sampler"]["timestep_spacing"] = res["settings"]["timestep_spacing"]  # as the server resolved it
        out["rollout_8"] = {"predictions": 8, "request_to_last_frame_ms_median": round(statistics.median(server_ms), 1),
                            "request_to_last_frame_ms": [round(v, 1) for v in server_ms],
                            "model_compute_ms_median": round(statistics.median(compute_ms), 1),
                            "http_wall_ms_median": round(statistics.median(wall_ms), 1), "repeats": args.repeats}
        print("rollout 8:", out["rollout_8"], flush=True)

        # ---- rank 16 toward a goal 2 m ahead
        goal = {"x": start["x"] + 2.0 * fx, "y": start["y"] + 2.0 * fy, "yaw": start["yaw"]}
        body = {"world": {"family": family, "seed": seed}, "start": start, "goal": goal, "n": 16, "horizon": 8,
                "wait": True, "wait_s": 600}
        rank_ms, rank_compute = [], []
        for _ in range(max(1, args.repeats - 1)):
            t0 = time.perf_counter()
            r = c.post("/api/planning/rank", json=body)
            rank_ms.append((time.perf_counter() - t0) * 1000)
            assert r.status_code == 200, r.text
            rank_compute.append(r.json()["result"]["timing"]["compute_ms"])
        out["rank_16"] = {"n": 16, "horizon": 8, "request_to_result_ms_median": round(statistics.median(rank_ms), 1),
                          "request_to_result_ms": [round(v, 1) for v in rank_ms],
                          "model_compute_ms_median": round(statistics.median(rank_compute), 1)}
        print("rank 16:", out["rank_16"], flush=True)

        # ---- CEM, default settings
        t0 = time.perf_counter()
        r = c.post("/api/planning/cem", json={"world": {"family": family, "seed": seed}, "start": start, "goal": goal,
                                              "wait": True, "wait_s": 600})
        cem_ms = (time.perf_counter() - t0) * 1000
        assert r.status_code == 200, r.text
        res = r.json()["result"]
        from server.schemas import PlanRequest
        d = PlanRequest(world={"family": family, "seed": seed}, start=start, goal=goal)
        out["cem_default"] = {"n_candidates": d.n, "topk": d.topk, "iterations": d.iterations, "repeats": d.repeats,
                              "horizon": d.horizon, "request_to_result_ms": round(cem_ms, 1),
                              "model_compute_ms": res["timing"]["compute_ms"]}
        print("CEM:", out["cem_default"], flush=True)

        # ---- live drive
        c.post("/api/drive/start", json={"workspace": wid})
        lat, server_lat = [], []
        t_all = time.perf_counter()
        for i in range(args.drive_steps):
            t0 = time.perf_counter()
            r = c.post("/api/drive/step", json={"workspace": wid, "dx": 0.25, "dy": 0.0,
                                                "dyaw_deg": 10.0 if i % 4 == 3 else 0.0})
            lat.append((time.perf_counter() - t0) * 1000)
            server_lat.append(r.json()["latency_ms"])
        total = time.perf_counter() - t_all
        out["drive"] = {"steps": args.drive_steps, "frames_per_second": round(args.drive_steps / total, 2),
                        "latency_ms_median": round(statistics.median(server_lat), 1),
                        "http_wall_ms_median": round(statistics.median(lat), 1)}
        print("drive:", out["drive"], flush=True)
    out["browser_note"] = ("what a headless software-rendered browser shows adds ~110-180 ms per image update "
                           "(docs/reference.md, viser); not included here")
    print(f"wrote {write_result(args.out, out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
