"""Access and loading safety: loopback by default and no non-loopback bind without a token; with a token,
every operation of the OpenAPI schema (and the viser proxy, HTTP and WebSocket) refuses a missing or wrong
token; checkpoints given to the server go only through the weights-only loader (a code-carrying pickle is
refused before it runs) and bad ones give clear errors; uploads are decoded safely (crafted headers, a
decompression bomb, truncation, foreign formats, chunked oversize bodies); ids are never paths; and no
endpoint reads or writes outside the project's folders (checked with a Python audit hook)."""
from __future__ import annotations

import io
import os
import struct
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("viser")
from fastapi.testclient import TestClient  # noqa: E402
from starlette.websockets import WebSocketDisconnect  # noqa: E402

from polling import wait_ready  # noqa: E402
from server.app import create_app  # noqa: E402
from server.settings import Settings, SettingsError  # noqa: E402
from viser_protocol import SUBPROTOCOL, ProtocolClient  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TOKEN = "hardening-token-0123456789"
FAST = {"sampler": "ddim", "steps": 2}


# ---------------------------------------------------------------------------------------------- binding
@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.10", "10.0.0.1", "example.com", "127.0.0.1.nip.io",
                                  "localhost.example.com", ""])
def test_non_loopback_without_token_refuses_to_start(host, tmp_path):
    with pytest.raises(SettingsError, match="token"):
        Settings(host=host, untrained=True, data_dir=str(tmp_path)).check_access()
    with pytest.raises(SettingsError):
        create_app(Settings(host=host, untrained=True, data_dir=str(tmp_path)))


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "::1", "localhost"])
def test_loopback_needs_no_token(host):
    Settings(host=host).check_access()


def test_defaults_bind_loopback_and_tokens_are_not_trivial():
    from server.cli import build_settings
    assert Settings().host == "127.0.0.1" and Settings().cors_origins == []

    class Args:
        host = port = checkpoint = shipped = token = threads = data_dir = config = None
        untrained, no_viser = True, False
    assert build_settings(Args()).host == "127.0.0.1"
    with pytest.raises(Exception):
        Settings(host="0.0.0.0", token="short")


# ---------------------------------------------------------------------------------------------- the token everywhere
@pytest.fixture(scope="module")
def guarded(tmp_path_factory):
    app = create_app(Settings(host="0.0.0.0", token=TOKEN, untrained=True, default_sampler_steps=2,
                              data_dir=str(tmp_path_factory.mktemp("guarded"))))
    with TestClient(app) as c:
        wait_ready(c, headers={"Authorization": f"Bearer {TOKEN}"})
        yield c


def _filled(path: str) -> str:
    values = {"family": "rooms", "seed": "3", "index": "0", "fmt": "gif", "kind": "pred"}
    out = path
    while "{" in out:
        a, b = out.index("{"), out.index("}")
        name = out[a + 1:b].split(":")[0]
        out = out[:a] + values.get(name, "x1") + out[b + 1:]
    return out


def test_every_operation_needs_the_token(guarded):
    spec = guarded.get("/openapi.json", headers={"Authorization": f"Bearer {TOKEN}"}).json()
    open_ops = {("GET", "/api/health"), ("GET", "/api/auth"), ("POST", "/api/auth"), ("DELETE", "/api/auth")}
    bad = {"none": {}, "wrong bearer": {"Authorization": "Bearer " + "x" * len(TOKEN)},
           "wrong cookie": {"cookie": "nwm_token=" + TOKEN[:-1] + "y"}, "basic": {"Authorization": f"Basic {TOKEN}"},
           "token prefix": {"Authorization": f"Bearer {TOKEN[:-2]}"}}
    checked = 0
    for path, ops in spec["paths"].items():
        for method in ops:
            m = method.upper()
            if (m, path) in open_ops:
                continue
            url = _filled(path)
            for what, headers in bad.items():
                r = guarded.request(m, url, headers=headers, params={"token": TOKEN}, json={})
                assert r.status_code == 401, (what, m, url, r.status_code)
                assert "token" in r.json()["detail"]
            checked += 1
    assert checked >= 40
    for url in ("/viser/", "/viser", "/openapi.json", "/docs"):
        assert guarded.get(url, follow_redirects=False).status_code == 401, url
    for path in ("/api/ready", "/api/models", "/api/jobs"):   # the right token passes, as bearer or cookie
        assert guarded.get(path, headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
        assert guarded.get(path, headers={"cookie": f"nwm_token={TOKEN}"}).status_code == 200


def test_websocket_needs_the_token_as_cookie_or_bearer(guarded):
    for headers in ({}, {"cookie": "nwm_token=wrong-wrong-wrong-wrong"}, {"Authorization": "Bearer nope"}):
        with pytest.raises(WebSocketDisconnect) as no:
            with guarded.websocket_connect("/viser/ws/t-x", subprotocols=[SUBPROTOCOL], headers=headers) as s:
                s.receive_bytes()
        assert no.value.code == 1008
    with guarded.websocket_connect("/viser/ws/t-y", subprotocols=[SUBPROTOCOL],
                                   headers={"Authorization": f"Bearer {TOKEN}"}) as s:
        ProtocolClient(s).handshake()


# ---------------------------------------------------------------------------------------------- checkpoints
class _Payload:
    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_server_refuses_a_code_carrying_checkpoint_before_it_runs(tmp_path):
    marker = tmp_path / "pwned"
    payload = _Payload()
    payload.marker = marker
    evil = tmp_path / "evil.pt"
    from nwm.models.cdit import CDiT_models
    m = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=8)
    torch.save({"model": m.state_dict(), "ema": m.state_dict(), "config": {"model": "CDiT-Ti/2"}, "x": payload}, evil)
    app = create_app(Settings(checkpoint=str(evil), data_dir=str(tmp_path / "d"), viser=False))
    with TestClient(app) as c:
        end = time.time() + 30
        while time.time() < end and not app.state.explorer.queue.ready.is_set():
            time.sleep(0.05)
        r = c.get("/api/ready")
        assert r.status_code == 503 and "retry-after" in r.headers
        assert "Refusing to load" in r.json()["error"]
        rollout = c.post("/api/rollouts", json={"world": {"family": "rooms", "seed": 3}, "start": {"x": 0, "y": 0},
                                                "actions": [[0.25, 0, 0]]})
        assert rollout.status_code == 503 and "retry-after" in rollout.headers
    assert not marker.exists()


def _ckpt(tmp_path, name, config, latent=8, truncate=False):
    from nwm.checkpoints import save_checkpoint
    from nwm.models.cdit import CDiT_models
    m = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=latent)
    p = tmp_path / f"{name}.pt"
    save_checkpoint(p, model=m.state_dict(), ema=m.state_dict(), config=config)
    if truncate:
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 3])
    return p


@pytest.mark.parametrize("name,config,truncate,expect", [
    ("shape", {"model": "CDiT-Ti/2", "latent_size": 16, "context_size": 4}, False, "wrong shape"),
    ("arch", {"model": "CDiT-S/2", "latent_size": 8, "context_size": 4}, False, "does not fit"),
    ("unknown", {"model": "CDiT-Huge/9"}, False, "unknown model"),
    ("types", {"model": "CDiT-Ti/2", "latent_size": "sixteen", "context_size": 4}, False, "config does not describe"),
    ("ae-type", {"model": "CDiT-Ti/2", "latent_size": 8, "context_size": 4, "autoencoder": "tiny"}, False,
     "config does not describe"),
    ("no-ae", {"model": "CDiT-Ti/2", "latent_size": 8, "context_size": 4}, False, "names no autoencoder"),
    ("sd-vae-no-path", {"model": "CDiT-Ti/2", "latent_size": 8, "context_size": 4, "autoencoder": {"kind": "sd-vae"}},
     False, "its config lacks entry 'path'"),
    ("truncated", {"model": "CDiT-Ti/2"}, True, "truncated or corrupt"),
])
def test_bad_checkpoints_give_clear_errors(tmp_path, name, config, truncate, expect):
    from server.model_host import ModelUnavailable, load_world_model
    path = _ckpt(tmp_path, name, config, truncate=truncate)
    with pytest.raises(ModelUnavailable, match=expect):
        load_world_model(Settings(checkpoint=str(path), data_dir=str(tmp_path)))


def test_random_bytes_and_other_files_as_checkpoints(tmp_path):
    from server.model_host import ModelUnavailable, load_world_model
    for name, data in (("zeros.pt", b"\0" * 4096), ("text.pt", b"hello"), ("empty.pt", b""),
                       ("zip.pt", b"PK\x03\x04" + os.urandom(2000))):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ModelUnavailable, match="not a readable PyTorch checkpoint|Refusing"):
            load_world_model(Settings(checkpoint=str(tmp_path / name), data_dir=str(tmp_path)))
    with pytest.raises(ModelUnavailable, match="No checkpoint file"):
        load_world_model(Settings(checkpoint=str(tmp_path / "absent.pt"), data_dir=str(tmp_path)))


# ---------------------------------------------------------------------------------------------- uploads
@pytest.fixture(scope="module")
def client(tmp_path_factory):
    data = tmp_path_factory.mktemp("safe")
    app = create_app(Settings(untrained=True, data_dir=str(data), default_sampler_steps=2, viser=False,
                              max_upload_bytes=1 << 20, max_upload_pixels=2048 * 2048))
    with TestClient(app) as c:
        wait_ready(c)
        c.data_dir = data
        yield c


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _png(width: int, height: int, rows: bytes | None = None) -> bytes:
    """A PNG whose header claims width x height (the data may be far less: a crafted file)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    rows = rows if rows is not None else zlib.compress(b"\0" * 64)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", rows) + _chunk(b"IEND", b"")


def _img(fmt, size=(64, 48), **kw):
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (*size[::-1], 3), dtype=np.uint8)).save(buf, fmt, **kw)
    return buf.getvalue()


def test_uploads_are_decoded_safely(client):
    from PIL import Image
    good = _img("PNG")
    cases = {
        "crafted 100000x100000 header": (_png(100_000, 100_000), 413),
        "crafted 4096x4096 header, no data": (_png(4096, 4096), (413, 415)),
        "zlib bomb: 3000x3000 of zeros in a few kB": (_png(3000, 3000, zlib.compress(b"\0" * (3000 * 3001 * 3), 9)), 413),
        "thin 5000x4": (_img("PNG", (5000, 4)), 413),
        "truncated PNG": (good[: len(good) // 2], 415),
        "PNG header only": (good[:40], 415),
        "TIFF": (_img("TIFF"), 415),
        "SVG": (b'<?xml version="1.0"?><svg xmlns="http://www.w3.org/2000/svg" width="64" height="64"/>', 415),
        "HTML": (b"<html><script>alert(1)</script></html>", 415),
        "pickle": (b"\x80\x04\x95" + os.urandom(64), 415),
        "too large": (b"\x89PNG" + b"0" * ((1 << 20) + 1), 413),
    }
    for what, (raw, expect) in cases.items():
        r = client.post("/api/uploads", content=raw, headers={"content-type": "image/png"})
        assert r.status_code in ((expect,) if isinstance(expect, int) else expect), (what, r.status_code, r.text)
        assert len(r.json()["detail"].split()) > 2, what
    # chunked (no Content-Length) and larger than the limit: cut off by the middleware
    r = client.post("/api/uploads", content=iter([b"\x89PNG" + b"0" * (256 << 10)] * 8))
    assert r.status_code == 413
    # what is accepted is decoded into a bounded RGB array, whatever the source format
    frames = [Image.fromarray(np.full((40, 40, 3), i, np.uint8)) for i in range(200)]
    buf = io.BytesIO()
    frames[0].save(buf, "GIF", save_all=True, append_images=frames[1:])
    for what, raw in {"PNG": good, "JPEG": _img("JPEG"), "WebP": _img("WEBP"), "200-frame GIF": buf.getvalue(),
                      "RGBA PNG": _img("PNG", (32, 32))}.items():
        t0 = time.perf_counter()
        r = client.post("/api/uploads", content=raw)
        assert r.status_code == 200, (what, r.text)
        assert time.perf_counter() - t0 < 5 and r.json()["width"] * r.json()["height"] <= 2048 * 2048


# ---------------------------------------------------------------------------------------------- ids, never paths
TRAVERSALS = ["..", "...", "../../../../etc/passwd", "..%2F..%2F..%2Fetc%2Fpasswd", "%2e%2e%2f%2e%2e%2fetc%2fpasswd",
              "%2Fetc%2Fpasswd", "....%2F%2F....%2F%2Fetc%2Fpasswd", "..%5C..%5Cwindows", "a%00b", "%252e%252e%252f",
              "~root", "s-000000000000.json", ".s-000000000000.json.tmp", "server.log", "%2E"]


def test_path_parameters_are_ids_never_paths(client):
    spec = client.get("/openapi.json").json()
    tried = 0
    for path, ops in spec["paths"].items():
        names = [seg[1:-1] for seg in path.split("/") if seg.startswith("{")]
        for method, op in ops.items():
            params = {p["name"]: p for p in op.get("parameters", []) if p["in"] == "path"}
            for name in names:
                if params.get(name, {}).get("schema", {}).get("type") not in ("string", None):
                    continue
                for bad in TRAVERSALS:
                    url = path
                    for other in names:
                        url = url.replace("{" + other + "}", bad if other == name else
                                          {"family": "rooms", "seed": "3", "fmt": "gif", "kind": "pred",
                                           "index": "0"}.get(other, "x1"))
                    r = client.request(method.upper(), url, json={})
                    tried += 1
                    assert 400 <= r.status_code < 500 or r.status_code == 200 and name in ("wid",) and bad in (
                        "...", "~root", "%2E"), (method, url, r.status_code, r.text[:200])
                    assert b"root:" not in r.content and b"[tool." not in r.content, url
    assert tried > 200
    for url in ("/static/..%2f..%2fpyproject.toml", "/static/../pyproject.toml", "/static/%2e%2e/server/app.py",
                "/viser/..%2f..%2fpyproject.toml", "/api/exports/..%2f..%2fserver.log", "/api/exports/.hidden.gif"):
        r = client.get(url)
        assert r.status_code in (400, 404), (url, r.status_code)
        assert b"[project]" not in r.content and b"def create_app" not in r.content


# ---------------------------------------------------------------------------------------------- files touched
class FileAudit:
    """Record files opened, created, renamed or removed while on (a sys.addaudithook; hooks cannot be removed,
    so this one is switched off after use)."""

    def __init__(self):
        self.on = False
        self.writes, self.reads, self.spawned = [], [], []
        sys.addaudithook(self)

    def __call__(self, event, args):
        if not self.on:
            return
        if event == "open":
            path, mode, flags = args
            if not isinstance(path, (str, bytes, os.PathLike)):
                return
            path = os.fsdecode(path)
            writing = (mode is not None and any(ch in str(mode) for ch in "wax+")) or \
                (mode is None and isinstance(flags, int) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT))
            (self.writes if writing else self.reads).append(os.path.abspath(path))
        elif event in ("os.rename", "os.remove", "os.mkdir", "os.rmdir", "os.symlink", "os.link", "os.truncate"):
            for a in args[:2]:
                if isinstance(a, (str, bytes, os.PathLike)):
                    self.writes.append(os.path.abspath(os.fsdecode(a)))
        elif event == "subprocess.Popen":
            self.spawned.append([os.fsdecode(a) for a in (args[1] or []) if isinstance(a, (str, bytes, os.PathLike))])


def test_no_endpoint_reads_or_writes_outside_the_project_folders(client):
    data = Path(client.data_dir).resolve()
    audit = FileAudit()
    start = client.get("/api/worlds/rooms/3/start").json()
    audit.on = True
    try:
        res = client.post("/api/rollouts", json={"world": {"family": "rooms", "seed": 3}, "start": start,
                                                 "actions": [[0.25, 0, 0]] * 2, "settings": {**FAST, "seed": 4},
                                                 "wait": True}).json()["result"]
        rid = res["id"]
        for url in (res["images"]["pred"][0], res["images"]["truth"][0], f"/api/rollouts/{rid}",
                    "/api/worlds/rooms/3/minimap.png", "/api/models", "/api/models/current", "/api/sessions", "/",
                    "/static/app.js", "/openapi.json", "/api/planning/presets", f"/api/rollouts/{rid}/export.mp4"):
            assert client.get(url).status_code == 200, url
        sid = client.post("/api/sessions", json={"rollout_id": rid, "name": "audit"}).json()["id"]
        doc = client.get(f"/api/sessions/{sid}").json()
        assert client.post("/api/sessions/import", content=__import__("json").dumps(doc)).status_code == 200
        assert client.post(f"/api/sessions/{sid}/replay", params={"wait": True}).status_code == 200
        gif = client.post("/api/export", json={"rollout_id": rid, "format": "gif"}).json()
        assert client.get(gif["url"]).status_code == 200
        assert client.post("/api/export", json={"rollout_id": rid, "format": "mp4"}).status_code == 200
        assert client.post("/api/uploads", content=_img("PNG")).status_code == 200
        assert client.post("/api/drive/start", json={"workspace": "aud", "world": {"family": "yard", "seed": 2},
                                                     "settings": {**FAST, "seed": 1}}).status_code == 200
        assert client.post("/api/drive/step", json={"workspace": "aud"}).status_code == 200
        assert client.post("/api/planning/rank", json={"world": {"family": "rooms", "seed": 3}, "start": start,
                                                       "goal": {**start, "x": start["x"] + 1}, "n": 4, "horizon": 2,
                                                       "settings": FAST, "wait": True}).status_code == 200
        assert client.post("/api/models/select", json={"name": "untrained-tiny"}).status_code == 200
        assert client.delete(f"/api/sessions/{sid}").json()["deleted"]
    finally:
        audit.on = False
    allowed_reads = [str(REPO), str(data), sys.prefix, sys.base_prefix, "/usr/", "/proc/", "/sys/", "/dev/",
                     "/etc/localtime", "/etc/mime.types", "/etc/ld.so", "/lib", "/etc/ssl", "/etc/fonts"]
    outside_writes = [p for p in audit.writes if not p.startswith(str(data) + os.sep) and not p.startswith("/dev/")]
    outside_reads = sorted({p for p in audit.reads if not any(p.startswith(a) for a in allowed_reads)})
    assert not outside_writes, outside_writes[:20]
    assert not outside_reads, outside_reads[:20]
    assert any(p.startswith(str(data / "sessions")) for p in audit.writes)     # the audit did see the saves
    assert any(p.startswith(str(data / "exports")) for p in audit.writes)
    for argv in audit.spawned:   # ffmpeg writes only into the exports folder
        outs = [a for a in argv if a.endswith(".mp4")]
        assert all(Path(a).resolve().is_relative_to(data / "exports") for a in outs), argv
