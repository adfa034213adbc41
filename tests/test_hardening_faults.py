"""Faults: a waiting client that disconnects cancels its job (unless another request shares it); a job
that raises anything, even SystemExit, leaves the worker healthy; a full disk during a session save or an
export answers 503 + Retry-After and leaves the old file whole; kill -9 of a real training process
resumes from its last checkpoint with nothing lost or corrupt; kill -9 of a process that keeps saving a
session and an export leaves each file old or new, never torn.

(The SSE stream's disconnect -> cancel and a ZeroDivisionError job are tested in test_server*.py.)"""
from __future__ import annotations

import errno
import json
import os
import random
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("viser")
from fastapi.testclient import TestClient  # noqa: E402
from polling import serve_on_loopback, wait_for  # noqa: E402

from server.app import create_app  # noqa: E402
from server.jobs import JobQueue  # noqa: E402
from server.settings import Settings  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


# ---------------------------------------------------------------------------------------------- the worker
def test_worker_survives_jobs_that_raise_anything():
    q = JobQueue(capacity=4, timeout_s=10)
    q.start()
    try:
        wait_for(q.ready.is_set, 30)

        def leave():
            raise SystemExit(3)

        def memory():
            raise MemoryError("pretend")

        def nested(ctx):
            raise KeyError("deep inside")
        for fn in (lambda ctx: leave(), lambda ctx: memory(), nested, lambda ctx: 1 / 0):
            job = q.submit("bad", fn)
            assert job.wait(10) and job.status == "error" and job.error
            assert q.alive
        ok = q.submit("good", lambda ctx: 42)
        assert ok.wait(10) and ok.status == "done" and ok.result == 42
        assert q.stats["error"] == 4 and q.stats["done"] == 1
    finally:
        q.stop()


# ---------------------------------------------------------------------------------------------- disconnect
@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A real uvicorn on loopback (a TestClient cannot disconnect mid-request)."""
    import httpx
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path_factory.mktemp("live")), viser=False))
    with serve_on_loopback(app) as port, httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as c:
        yield app, port, c


def _post_and_hang_up(port, body: dict, after_s: float):
    """Send a POST, then close the socket without reading the answer (a closed tab, a killed client)."""
    raw = json.dumps(body).encode()
    s = socket.create_connection(("127.0.0.1", port))
    s.sendall(b"POST /api/rollouts HTTP/1.1\r\nhost: 127.0.0.1\r\ncontent-type: application/json\r\n"
              + f"content-length: {len(raw)}\r\n\r\n".encode() + raw)
    time.sleep(after_s)
    s.close()


def _slow_body(seed, steps=60):
    return {"world": {"family": "rooms", "seed": 3}, "start": {"x": 0.0, "y": 0.0, "yaw": 0.0},
            "actions": [[0.25, 0.0, 0.0]] * 6, "settings": {"sampler": "ddim", "steps": steps, "seed": seed},
            "wait": True, "wait_s": 120}


def test_waiting_client_that_disconnects_cancels_its_job(live):
    app, port, c = live
    q = app.state.explorer.queue
    before = set(q._jobs)
    _post_and_hang_up(port, _slow_body(seed=501), after_s=0.6)
    job = wait_for(lambda: next((q.get(j) for j in q._jobs if j not in before), None), 10)
    assert job.wait(60), "the job was neither cancelled nor finished"
    assert job.status == "cancelled", job.status
    assert q.alive and c.get("/api/ready").status_code == 200


def test_a_shared_job_survives_one_of_its_clients_leaving(live):
    app, port, c = live
    q = app.state.explorer.queue
    body = _slow_body(seed=502, steps=30)
    before = set(q._jobs)
    out = {}
    waiter = threading.Thread(target=lambda: out.setdefault("r", c.post("/api/rollouts", json=body)))
    waiter.start()
    job = wait_for(lambda: next((q.get(j) for j in q._jobs if j not in before), None), 10)
    _post_and_hang_up(port, body, after_s=0.6)     # the same seeded request: it shares the job, then leaves
    waiter.join(120)
    assert job.requesters == 2
    assert out["r"].status_code == 200 and job.status == "done", out["r"].text[:300]


# ---------------------------------------------------------------------------------------------- full disk
class _FullDisk:
    """os.fdopen for writing that accepts half of what it is given, then fails with ENOSPC."""

    def __init__(self, real):
        self.real = real
        self.calls = 0

    def __call__(self, fd, mode="r", *args, **kwargs):
        f = self.real(fd, mode, *args, **kwargs)
        if "w" not in mode:
            return f
        self.calls += 1

        class Torn:
            def __init__(self, inner):
                self.inner = inner

            def write(self, data):
                self.inner.write(data[: len(data) // 2])
                self.inner.flush()
                raise OSError(errno.ENOSPC, "No space left on device")

            def __getattr__(self, name):
                return getattr(self.inner, name)

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self.inner.close()
                return False
        return Torn(f)


def test_a_server_bug_answers_500_with_an_error_id_not_422(tmp_path, monkeypatch, caplog):
    """A route or a job that raises something unexpected is the server's fault: 500 with an error id that the
    log names beside the traceback, never a 422 that blames the request."""
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path), viser=False))
    ex = app.state.explorer
    with TestClient(app, raise_server_exceptions=False) as c:
        wait_for(lambda: c.get("/api/ready").status_code == 200, 60)

        def broken(*args, **kwargs):
            raise RuntimeError("a bug in the server")
        monkeypatch.setattr(ex.engine.datasets, "listing", broken)
        monkeypatch.setattr(ex.engine, "rollout", broken)
        with caplog.at_level("ERROR", logger="nwm.server"):
            route = c.get("/api/datasets")
            body = {"world": {"family": "rooms", "seed": 3}, "start": {"x": 0.0, "y": 0.0},
                    "actions": [[0.25, 0.0, 0.0]], "settings": {"steps": 2, "seed": 1}, "wait": True}
            job = c.post("/api/rollouts", json=body)
        assert route.status_code == 500, route.text
        error_id = route.json()["error_id"]
        assert error_id.startswith("e-") and error_id in route.json()["detail"]
        assert any(error_id in r.getMessage() and r.exc_info and "a bug in the server" in str(r.exc_info[1])
                   for r in caplog.records)
        assert job.status_code == 500 and "error id e-" in job.json()["detail"], job.text
        assert c.get("/api/ready").status_code == 200


def test_full_disk_during_session_save_and_export_fails_cleanly(tmp_path, monkeypatch):
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path), viser=False, retry_after_s=3))
    with TestClient(app) as c:
        wait_for(lambda: c.get("/api/ready").status_code == 200, 60)
        body = {"world": {"family": "rooms", "seed": 3}, "start": c.get("/api/worlds/rooms/3/start").json(),
                "actions": [[0.25, 0.0, 0.0]] * 2, "settings": {"sampler": "ddim", "steps": 2, "seed": 9}, "wait": True}
        rid = c.post("/api/rollouts", json=body).json()["result"]["id"]
        saved = c.post("/api/sessions", json={"rollout_id": rid, "name": "kept"}).json()["id"]
        gif = c.post("/api/export", json={"rollout_id": rid, "format": "gif"}).json()
        sessions, exports = tmp_path / "sessions", tmp_path / "exports"
        old_session = (sessions / f"{saved}.json").read_bytes()
        old_gif = (exports / gif["name"]).read_bytes()
        listing = sorted(p.name for p in sessions.iterdir()) + sorted(p.name for p in exports.iterdir())

        full = _FullDisk(os.fdopen)
        monkeypatch.setattr(os, "fdopen", full)
        r1 = c.post("/api/sessions", json={"rollout_id": rid, "name": "new"})
        doc = c.get(f"/api/sessions/{saved}").json()
        r2 = c.post("/api/sessions/import", content=json.dumps(doc))
        r3 = c.post("/api/export", json={"rollout_id": rid, "format": "gif"})      # the same file, rewritten
        monkeypatch.setattr(os, "fdopen", full.real)
        assert full.calls >= 3
        for r in (r1, r2, r3):
            assert r.status_code == 503 and r.headers["retry-after"] == "3", (r.status_code, r.text)
            assert "No space left on device" in r.json()["detail"] and str(tmp_path) not in r.json()["detail"]
        # nothing torn, nothing half-written left behind, the old files whole
        assert sorted(p.name for p in sessions.iterdir()) + sorted(p.name for p in exports.iterdir()) == listing
        assert (sessions / f"{saved}.json").read_bytes() == old_session
        assert (exports / gif["name"]).read_bytes() == old_gif
        assert c.get(f"/api/sessions/{saved}").status_code == 200
        # space again: saving works
        assert c.post("/api/sessions", json={"rollout_id": rid, "name": "later"}).status_code == 200
        assert c.get("/api/ready").status_code == 200


# ---------------------------------------------------------------------------------------------- kill -9: saves
SAVER = textwrap.dedent("""
    import os, secrets, sys, time, numpy as np
    from pathlib import Path
    _fsync = os.fsync
    def fsync(fd):                                       # announce the window between write and rename
        print("writing", flush=True)
        time.sleep(0.2)
        _fsync(fd)
    os.fsync = fsync
    secrets.token_hex = lambda n=6: "0" * (2 * n)       # one session id, rewritten again and again
    from server.engine import RolloutResult, RolloutSpec
    from server.export import export_rollout
    from server.schemas import SessionDoc, WorldSource
    from server.sessions import SessionStore
    root = Path(sys.argv[1])
    store = SessionStore(root / "sessions")
    i = int(sys.argv[2])
    while True:
        i += 1
        doc = SessionDoc(name=f"v{i}", model="untrained-tiny", world={"family": "rooms", "seed": 3},
                         start={"x": 0, "y": 0, "yaw": 0}, actions=[(0.25, 0.0, 0.001 * (i % 100))] * 512,
                         settings={"sampler": "ddim", "steps": 2, "seed": i}, created=1.0)
        store.save(doc)
        rng = np.random.default_rng(i)
        spec = RolloutSpec(model="untrained-tiny", source=WorldSource(family="rooms", seed=3),
                           start=[0.0, 0.0, 0.0], steps=[[0.25, 0.0, 0.0]] * 12, seed=i)
        res = RolloutResult(id="r-000000000000", spec=spec, pred=rng.integers(0, 255, (1, 12, 64, 64, 3), np.uint8),
                            truth=None, context=np.zeros((4, 64, 64, 3), np.uint8), poses=np.zeros((12, 3)),
                            step_poses=np.zeros((12, 3)), pred_steps=np.zeros((12, 3)), timestep_spacing="leading")
        export_rollout(res, "gif", root / "exports", fps=4, scale=6, truth=False)
        print("saved", i, flush=True)
""")


@pytest.mark.slow
def test_kill_9_while_saving_sessions_and_exports_leaves_old_or_new(tmp_path):
    from PIL import Image

    from server.sessions import SessionStore
    rounds, seen_tmp, last = 6, set(), 0
    rng = random.Random(0)
    for r in range(rounds):
        proc = subprocess.Popen([sys.executable, "-c", SAVER, str(tmp_path), str(last)], env=ENV, cwd=REPO,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            while not (line := proc.stdout.readline()).startswith("saved"):
                assert line, proc.stderr.read()[-2000:]
            if r % 2:      # at a random moment
                time.sleep(rng.uniform(0.0, 1.5))
            else:          # inside a save: the new file is written but not yet renamed over the old one
                for _ in range(rng.randint(1, 2)):
                    while not (line := proc.stdout.readline()).startswith("writing"):
                        assert line, proc.stderr.read()[-2000:]
                time.sleep(0.05)
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        seen_tmp |= {p.name for p in tmp_path.rglob(".*.tmp")}
        doc = SessionStore(tmp_path / "sessions").load("s-000000000000")     # validates; raises if torn
        i = int(doc.name[1:])
        assert doc.settings.seed == i and len(doc.actions) == 512 and doc.actions[-1][2] == pytest.approx(0.001 * (i % 100))
        gif = Image.open(tmp_path / "exports" / "r-000000000000-6x-p-4fps.gif")
        assert gif.n_frames == 12
        for k in range(12):
            gif.seek(k)
            gif.load()
        last = i + 1000 * (r + 1)
    print(f"\nkill -9 while saving: {rounds} kills, session and GIF whole each time; "
          f"{len(seen_tmp)} orphaned temp files seen (kills that landed mid-save)")
    assert len(seen_tmp) >= rounds // 2


# ---------------------------------------------------------------------------------------------- kill -9: training
@pytest.mark.slow
def test_kill_9_during_training_resumes_from_the_last_checkpoint(tmp_path):
    import yaml

    from nwm.checkpoints import load_checkpoint
    from nwm.train import autoencoder
    from nwm.train.common import read_jsonl
    from nwm.world_model import WorldModel
    from nwm.worlds.dataset import make_dataset
    world, runs = tmp_path / "world", tmp_path / "runs"
    make_dataset(world, n_maps=1, n_test_maps=1, trajectories_per_map=2, steps=30, supersample=1, progress=False)
    data = {"root": str(world), "train_split": str(world / "splits/train"), "test_split": str(world / "splits/test"),
            "data_config": str(world / "data_config.yaml"), "image_size": 64}
    autoencoder.train({"run_name": "ae", "results_dir": str(runs), "data": data, "model": {"channels": [8, 16, 32]},
                       "train": {"batch_size": 4, "lr": 1e-3, "total_steps": 2, "log_every": 1, "val_every": 100,
                                 "ckpt_every": 2, "threads": 1}}, progress=False)
    wm = {"run_name": "wm", "results_dir": str(runs), "autoencoder": str(runs / "ae/checkpoints/latest.pt"),
          "data": {**data, "context_size": 4, "goals_per_obs": 2, "min_offset": 1, "max_offset": 4, "len_traj_pred": 4},
          "model": {"name": "CDiT-Ti/2", "latent_size": 16}, "diffusion": {"predict_v": True},
          "train": {"batch_size": 2, "lr": 1e-4, "total_steps": 10_000, "log_every": 1, "val_every": 10_000,
                    "ckpt_every": 3, "sample_every": 10**9, "keep_every": 10**9, "threads": 1}}
    config = tmp_path / "wm.yaml"
    config.write_text(yaml.safe_dump(wm))
    latest = runs / "wm" / "checkpoints" / "latest.pt"
    log = runs / "wm" / "log.jsonl"
    cmd = [sys.executable, "-m", "nwm.train.world_model", str(config)]

    proc = subprocess.Popen(cmd, env=ENV, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        # kill once a checkpoint exists and training has gone past it (the kill lands between checkpoints)
        wait_for(lambda: proc.poll() is None and log.is_file() and len(read_jsonl(log)) >= 7, 180, 0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    ckpt = load_checkpoint(latest)                                  # whole: it loads
    step = int(ckpt["train_steps"])
    assert step >= 6 and step % 3 == 0 and {"model", "ema", "opt", "rng", "config"} <= set(ckpt)
    WorldModel.from_checkpoint(latest, device="cpu")                # and builds a model
    logged = [row["step"] for row in read_jsonl(log)]
    assert set(range(1, step + 1)) <= set(logged)                   # nothing before the checkpoint is lost
    stray = [p.name for p in latest.parent.iterdir() if p.name != "latest.pt"]

    resumed = subprocess.run(cmd + ["--max-steps", "2"], env=ENV, cwd=REPO, capture_output=True, text=True, timeout=180)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"resumed from {latest} at step {step}" in resumed.stdout
    after = load_checkpoint(latest)
    assert after["train_steps"] == step + 2
    rows = read_jsonl(log)
    # the records past the checkpoint were dropped on resume and logged again: every step exactly once
    assert [r["step"] for r in rows] == list(range(1, step + 3))
    print(f"\nkill -9 during training: killed after {max(logged)} logged steps, checkpoint at {step} loaded, "
          f"resumed to {step + 2}; stray files beside latest.pt: {stray}")


def test_estimates_are_calibrated_by_the_jobs_timed_here():
    q = JobQueue(capacity=4, timeout_s=10)
    q.start()
    try:
        wait_for(q.ready.is_set, 30)
        assert q.calibrated("rollout", 2.0) == 2.0  # nothing timed yet: the cost model's own figure
        job = q.submit("rollout", lambda ctx: time.sleep(0.2), estimate_s=10.0)  # the model guessed 50x too long
        assert job.wait(10) and job.status == "done"
        elapsed = job.finished - job.started
        assert q.calibrated("rollout", 10.0) == pytest.approx(elapsed, rel=0.02) and elapsed < 1.0
        assert q.calibrated("rank", 10.0) == 10.0  # each kind has its own rate
    finally:
        q.stop()
