"""`nwm serve` stops on SIGTERM (`docker stop`, a service manager) and on Ctrl-C while a page is open (issue 35).
uvicorn waits for every open connection to close before it stops, so a page's event stream has to end by itself."""
import contextlib
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from polling import wait_for

pytest.importorskip("viser")

REPO = Path(__file__).resolve().parents[1]
EXIT_WITHIN_S = 10.0


def ready(client: httpx.Client) -> bool:
    """Whether the server answers ready; it prints its URL before it listens, so refusals come first."""
    try:
        return client.get("/api/ready").status_code == 200
    except httpx.ConnectError:
        return False


@contextlib.contextmanager
def nwm_serve(data_dir: Path):
    """A real ``nwm serve`` process on an untrained model and the 3D scene (the page's setup), once it is ready:
    yields (the process, a client of it); kills the process if it is still running at the end."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "nwm.cli", "serve", "--untrained", "--port", "0", "--threads", "1",
                             "--data-dir", str(data_dir)], cwd=REPO, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        url = re.search(r"http://127\.0\.0\.1:\d+", proc.stdout.readline())
        assert url, f"nwm serve printed no URL (exit {proc.poll()}): {proc.stderr.read()[-2000:]}"
        with httpx.Client(base_url=url.group(0), timeout=10) as client:
            wait_for(lambda: ready(client), 60, "nwm serve ready")
            yield proc, client
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_serve_exits_promptly_on_a_signal_while_a_page_follows_a_workspace(tmp_path, sig):
    with nwm_serve(tmp_path) as (proc, client):
        with client.stream("GET", "/api/workspaces/ws-open/events") as events:
            lines = events.iter_lines()
            assert next(lines) == "event: state"            # the page follows the workspace
            proc.send_signal(sig)
            try:
                code = proc.wait(EXIT_WITHIN_S)
            except subprocess.TimeoutExpired:
                pytest.fail(f"nwm serve still runs {EXIT_WITHIN_S} s after {sig.name} with an event stream open")
            list(lines)                                      # the stream ended cleanly, not cut off
        stderr, stdout = proc.stderr.read(), proc.stdout.read()
    # uvicorn stops cleanly, then raises SIGTERM again with its default action (so the exit says SIGTERM)
    assert code in (0, -sig), stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-2000:]
    page = client.base_url
    printed = re.findall(r"\w+://[\w.:]+", stdout)
    assert all(u.rstrip("/") == str(page).rstrip("/") for u in printed), printed   # no address but the page's
