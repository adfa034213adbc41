"""Helpers for tests that drive a live app: bounded polling (wait until a condition holds, or fail saying
what) and a real uvicorn on loopback (for what a TestClient cannot do: hang up mid-request, a browser)."""
from __future__ import annotations

import contextlib
import socket
import threading
import time


def wait_for(pred, timeout: float = 30.0, what: str = "condition"):
    """Poll ``pred`` until it returns something truthy (returned), or raise after ``timeout`` seconds."""
    end = time.time() + timeout
    while time.time() < end:
        value = pred()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"{what} not met within {timeout} s")


def wait_ready(client, timeout: float = 60.0, headers=None) -> dict:
    """Wait for the explorer's readiness endpoint (the model worker has loaded its model); its JSON."""
    def ready():
        r = client.get("/api/ready", headers=headers)
        return r.json() if r.status_code == 200 else None
    return wait_for(ready, timeout, "server ready")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serve_on_loopback(app, ready_timeout: float = 60.0, wait_for_model: bool = True, port: int | None = None):
    """Run ``app`` in a uvicorn thread on 127.0.0.1 (on ``port``, else a free one) until it answers (and, with
    ``wait_for_model``, until its model is ready); yield the port, then stop the server."""
    from server.app import Server   # the explorer's: it ends open event streams when it stops
    port = port or free_port()
    server = Server(app, host="127.0.0.1", port=port, log_level="warning", ws="websockets-sansio")
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        wait_for(lambda: server.started, 30, "uvicorn start")
        if wait_for_model:
            wait_for(lambda: app.state.explorer.ready, ready_timeout, "model ready")
        yield port
    finally:
        server.should_exit = True
        thread.join(15)
