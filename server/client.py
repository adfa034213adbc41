"""A small Python client for the explorer's HTTP API.

    from server.client import ExplorerClient
    c = ExplorerClient("http://127.0.0.1:8000")            # token="..." for a protected server
    c.wait_ready()
    start = c.start_pose("rooms", 3)
    r = c.rollout(world=("rooms", 3), start=start, waypoints=[(start["x"] + 2, start["y"])], seed=0)
    r["metrics"]["psnr"], c.image(r["images"]["pred"][0])  # PNG bytes
    for event in c.events(c.rollout(..., wait=False)["id"]): ...
"""
from __future__ import annotations

import json
import time
from typing import Iterator, Optional

import httpx
from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS


class ExplorerError(RuntimeError):
    def __init__(self, status: int, detail: str, retry_after: Optional[float] = None):
        super().__init__(f"{status}: {detail}")
        self.status, self.detail, self.retry_after = status, detail, retry_after


class ExplorerClient:
    def __init__(self, base_url: str = "http://127.0.0.1:8000", token: str | None = None, timeout: float = 120.0,
                 transport=None):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=base_url, headers=headers, timeout=timeout, transport=transport)

    def close(self) -> None:
        self.http.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ plumbing
    def _check(self, r: httpx.Response):
        if r.status_code >= 400:
            try:
                detail = r.json().get("detail", r.text)
            except ValueError:
                detail = r.text
            ra = r.headers.get("retry-after")
            raise ExplorerError(r.status_code, str(detail), float(ra) if ra else None)
        return r

    def get(self, url, **kw):
        return self._check(self.http.get(url, **kw)).json()

    def post(self, url, body=None, retries: int = 3, **kw):
        """POST; a full queue (503 + Retry-After) is retried up to ``retries`` times."""
        for attempt in range(retries + 1):
            r = self.http.post(url, json=body, **kw)
            if r.status_code == 503 and attempt < retries:
                time.sleep(float(r.headers.get("retry-after", "1")))
                continue
            return self._check(r).json()

    # ------------------------------------------------------------------ API
    def health(self) -> dict:
        return self.get("/api/health")

    def wait_ready(self, timeout: float = 120.0) -> dict:
        end = time.time() + timeout
        while True:
            r = self.http.get("/api/ready")
            if r.status_code == 200:
                return r.json()
            if time.time() > end:
                raise ExplorerError(r.status_code, f"not ready after {timeout} s: {r.text}")
            time.sleep(0.2)

    def model(self) -> dict:
        return self.get("/api/models/current")

    def start_pose(self, family: str, seed: int, draw: int = 0) -> dict:
        return self.get(f"/api/worlds/{family}/{seed}/start", params={"draw": draw})

    def world(self, family: str, seed: int) -> dict:
        return self.get(f"/api/worlds/{family}/{seed}")

    def rollout(self, *, world=None, upload_id=None, start, waypoints=None, actions=None, speed=1.0,
                sampler=DEFAULT_SAMPLER_KIND, steps=DEFAULT_SAMPLER_STEPS, timestep_spacing=None, time_skip=1, block=1,
                samples=1, seed=None, wait=True, wait_s=300.0) -> dict:
        body = {"start": start, "speed": speed, "wait": wait, "wait_s": wait_s,
                "settings": {"sampler": sampler, "steps": steps, "timestep_spacing": timestep_spacing,
                             "time_skip": time_skip, "block": block, "samples": samples, "seed": seed}}
        if world is not None:
            body["world"] = {"family": world[0], "seed": world[1]} if isinstance(world, (tuple, list)) else world
        if upload_id is not None:
            body["upload_id"] = upload_id
        if waypoints is not None:
            body["waypoints"] = [list(map(float, w)) for w in waypoints]
        if actions is not None:
            body["actions"] = [list(map(float, a)) for a in actions]
        out = self.post("/api/rollouts", body)
        return out["result"] if wait and "result" in out else out

    def job(self, job_id: str) -> dict:
        return self.get(f"/api/jobs/{job_id}")

    def cancel(self, job_id: str) -> dict:
        return self._check(self.http.delete(f"/api/jobs/{job_id}")).json()

    def events(self, job_id: str, cancel_on_disconnect: bool = True) -> Iterator[dict]:
        """Yield a job's server-sent events ({"type": ..., ...}) until its result."""
        params = {"cancel_on_disconnect": str(cancel_on_disconnect).lower()}
        with self.http.stream("GET", f"/api/jobs/{job_id}/events", params=params) as r:
            self._check(r)
            kind = None
            for line in r.iter_lines():
                if line.startswith("event: "):
                    kind = line[7:]
                elif line.startswith("data: "):
                    data = json.loads(line[6:])
                    data.setdefault("type", kind)
                    yield data
                    if kind == "result":
                        return

    def image(self, url: str) -> bytes:
        return self._check(self.http.get(url)).content

    def truth(self, family: str, seed: int, poses, size: int = 64) -> list[str]:
        return self.post("/api/worlds/truth", {"world": {"family": family, "seed": seed},
                                               "poses": [list(map(float, p)) for p in poses], "size": size})["frames"]

    def upload(self, image_bytes: bytes, content_type: str = "image/png") -> dict:
        return self._check(self.http.post("/api/uploads", content=image_bytes,
                                          headers={"content-type": content_type})).json()

    def drive_start(self, workspace: str, world=None, start=None, **settings) -> dict:
        body = {"workspace": workspace, "settings": settings}
        if world is not None:
            body["world"] = {"family": world[0], "seed": world[1]}
        if start is not None:
            body["start"] = start
        return self.post("/api/drive/start", body)

    def drive_step(self, workspace: str, dx=0.25, dy=0.0, dyaw_deg=0.0, time_shift=1) -> dict:
        return self.post("/api/drive/step", {"workspace": workspace, "dx": dx, "dy": dy, "dyaw_deg": dyaw_deg,
                                             "time_shift": time_shift})

    def save_session(self, rollout_id: str, name: str = "session", frame: int = 0) -> dict:
        return self.post("/api/sessions", {"rollout_id": rollout_id, "name": name, "frame": frame})

    def replay(self, session_id: str) -> dict:
        out = self.post(f"/api/sessions/{session_id}/replay", params={"wait": True})
        return out.get("result", out)

    def export(self, rollout_id: str, fmt: str = "gif", **kw) -> bytes:
        info = self.post("/api/export", {"rollout_id": rollout_id, "format": fmt, **kw})
        return self.image(info["url"])

    def rank(self, *, world, start, goal, n=16, horizon=8, seed=None, steps=DEFAULT_SAMPLER_STEPS,
             sampler=DEFAULT_SAMPLER_KIND, timestep_spacing=None, time_skip=1, feedback="latent", preset=None,
             forbidden=(), world_model="model") -> dict:
        body = {"world": {"family": world[0], "seed": world[1]}, "start": start, "goal": goal, "n": n,
                "horizon": horizon,
                "settings": {"sampler": sampler, "steps": steps, "timestep_spacing": timestep_spacing,
                             "time_skip": time_skip, "feedback": feedback, "seed": seed},
                "preset": preset, "forbidden": list(forbidden), "world_model": world_model, "wait": True, "wait_s": 600}
        return self.post("/api/planning/rank", body)["result"]

    def plan(self, *, world, start, goal, n=120, topk=5, iterations=1, repeats=3, horizon=8, seed=None,
             steps=DEFAULT_SAMPLER_STEPS, sampler=DEFAULT_SAMPLER_KIND, timestep_spacing=None, time_skip=1,
             feedback="latent", preset=None, forbidden=(), world_model="model") -> dict:
        body = {"world": {"family": world[0], "seed": world[1]}, "start": start, "goal": goal, "n": n, "topk": topk,
                "iterations": iterations, "repeats": repeats, "horizon": horizon,
                "settings": {"sampler": sampler, "steps": steps, "timestep_spacing": timestep_spacing,
                             "time_skip": time_skip, "feedback": feedback, "seed": seed},
                "preset": preset, "forbidden": list(forbidden), "world_model": world_model, "wait": True,
                "wait_s": 600}
        return self.post("/api/planning/cem", body)["result"]
